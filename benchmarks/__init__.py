"""Benchmarks and profiling: `clarke bench` (the math, the simulation), `bench-net` (the chain over Zenoh and its floor), `bench-paths` (the deployment's paths), py-spy on the chain.

- :mod:`benchmarks.bench`: ``clarke bench``;
- :mod:`benchmarks.bench_net`: ``clarke bench-net``, with the Zenoh floor
  (:mod:`benchmarks.bench_floor`) and the lean chain (:mod:`benchmarks.bench_lean_chain`);
- :mod:`benchmarks.bench_paths`: ``clarke bench-paths``;
- :mod:`benchmarks.profile_chain`: ``python -m benchmarks.profile_chain``.
"""
