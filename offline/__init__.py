"""Running and examining the system: `clarke demo` and `simulate`, MCAP recordings with their figures, summaries and Foxglove export, benchmarks and profiling, network test benches, certificates.

Issue 25 splits this package by purpose; until then the modules are listed in
docs/architecture.md ("Who owns what").
"""
