"""The plugin-overhead benchmark (benchmarks/bench_components.py) runs and reports every figure (a few steps only)."""

from __future__ import annotations

from benchmarks.bench_components import plugin_overhead


def test_plugin_overhead_reports_the_three_timings_and_their_difference():
    figures = plugin_overhead(steps=200, repeat=2)
    assert set(figures) == {"direct", "step_command", "service", "overhead_us"}
    assert all(figures[k] > 0 for k in ("direct", "step_command", "service"))
    assert figures["overhead_us"] == figures["service"] - figures["direct"]
