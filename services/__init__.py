"""Networked services over Zenoh, one thin module each (router, planner, trajectory generator, controller, encoder, recorder, Foxglove viewer), and their shared runtime: inputs, stats, logging, observation writers.

Every service is started as ``clarke run <service>``; docs/services.md describes them.
"""
