"""``clarke simulate``: the paper's demonstration offline, closed and open loop, with outputs.

Writes into the output folder: ``closed_loop.mcap``, ``open_loop.mcap`` (recordings in the wire
format), ``fig8_clarke.png``, ``fig9_tracking.png``, ``fig10_sequence.png`` and ``summary.json``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from common.robot import load_robot
from common.simulation import plan_demo_motion, simulate

from . import figures
from .foxglove_export import export_beside
from .recording import read_recording, write_simulation
from .summary import format_table, summarize

log = logging.getLogger(__name__)


def run_simulation(out_dir: str | Path, seed: int = 0, segment_count: int | None = None, mode: str | None = None,
                   robot_file: str | Path | None = None, settle_s: float = 2.0,
                   progress=lambda line: None) -> dict:
    """Simulate, record, plot and summarize; returns the summary dict.

    ``segment_count``: simulate that many segments (the robot file's first ones, the last one
    repeated beyond them); default, the robot file's segments. ``progress`` receives one
    human-readable line per stage.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot(robot_file)
    if segment_count is not None:
        robot = robot.with_segment_count(segment_count)
    segments = len(robot.segments)
    mode = mode or robot.framework.trajectory_mode
    motion = plan_demo_motion(robot, seed, mode)
    progress(f"planned {segments} segments (seed {seed}, mode {mode}): own durations "
             + ", ".join(f"{d:.2f}" for d in motion.durations_s)
             + f" s -> synchronized {motion.trajectory.duration_s:.3f} s")
    results = {}
    for loop in ("closed", "open"):
        res = simulate(robot, motion, seed, closed_loop=(loop == "closed"), settle_s=settle_s)
        simulated = res.time_s[-1] + robot.framework.sample_time_s
        progress(f"{loop} loop: {len(res.time_s)} samples of {robot.framework.sample_time_s * 1e3:g} ms, "
                 f"{simulated:.2f} s simulated in {res.wall_time_s * 1e3:.1f} ms "
                 f"({simulated / res.wall_time_s:.0f}x real time)")
        t = time.perf_counter()
        info = {"loop": loop, "seed": seed, "mode": mode, "segments": segments, "source": "clarke simulate"}
        path = out / f"{loop}_loop.mcap"
        count = write_simulation(path, res, info)
        progress(f"recorded {count} messages to {path} in {(time.perf_counter() - t) * 1e3:.0f} ms")
        results[loop] = res
    export_beside(out / "closed_loop.mcap", out, progress)
    closed, open_loop = read_recording(out / "closed_loop.mcap"), read_recording(out / "open_loop.mcap")
    t = time.perf_counter()
    paths = figures.draw_all(closed, out, open_loop=open_loop)
    progress(f"drew {', '.join(p.name for p in paths)} in {time.perf_counter() - t:.1f} s")
    summary = summarize(closed, open_loop, results["closed"].true_joints, results["open"].true_joints)
    summary["overall"]["real_time_factor"] = float(
        (results["closed"].time_s[-1] + robot.framework.sample_time_s) / results["closed"].wall_time_s)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    progress(format_table(summary))
    progress(f"wrote {out / 'summary.json'}")
    return summary
