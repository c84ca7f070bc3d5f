"""The ``clarke`` command line: one entry point for every service, the demo, the simulation and the tools."""
