"""``summary.json``: what a run achieved against the limits and how well it tracked.

Everything is computed from recordings (so the networked demo gets the same summary as the
offline simulation); the simulation adds the noise-free plant state where it knows it.

Definitions, per segment (joint values from the segment's decoder, eq. (6)):

- motion window: from the start of the first synchronized goal to the end of the last (a
  planner's path is one goal per waypoint, each a leg from rest at the one before);
- peak joint velocity / acceleration: the largest ``|D v_d|`` / ``|D a_d|`` over the desired
  stream's samples, and the analytic peak ``Delta rho * 35/16 / T`` / ``Delta rho * 84/(5 sqrt5) / T^2``
  of eq. (18), the largest over the legs (``Delta rho`` and ``T`` of each leg);
- own duration: the sum over the legs of each leg's shortest duration for the segment alone (eq. (17));
- displacement-constraint residual: the largest ``|sum_i rho_i|`` of the desired and of the
  commanded joint values (eq. (3));
- RMS tracking error: the RMS over the motion window and all joints of ``rho_m - rho_d``;
- final error: ``|| mean(rho_m over the last 0.5 s) - rho_goal ||_inf`` (the mean averages the
  sensor noise out; the noise-free value is given too when the simulation knows it).

With ``[[obstacles]]`` in the robot file, ``overall.obstacles`` gives per obstacle the smallest
clearance between the backbone and the sphere (:func:`common.obstacles.clearances`, the backbone
sampled every 1 mm) over the run, of the recorded measured state and of the desired state: the
segments' streams are put on one time axis (segment 0's stamps) by linear interpolation.
"""

from __future__ import annotations

import numpy as np

from common.obstacles import clearances
from common.trajectory import S1_MAX, S2_MAX, clarke_duration

FINAL_WINDOW_S = 0.5
LIMIT_TOLERANCE = 1e-9


def _errors(time_s, joints, desired_time_s, desired_joints, goal_joints, t0, t1):
    """RMS over the motion window and final error; desired values are interpolated to the
    measurement times (in a networked recording the two streams have their own stamps)."""
    window = (time_s >= t0) & (time_s <= t1)
    ref = np.stack([np.interp(time_s[window], desired_time_s, desired_joints[:, j])
                    for j in range(desired_joints.shape[1])], axis=1)
    err = joints[window] - ref
    tail = time_s >= time_s[-1] - FINAL_WINDOW_S
    final = np.abs(joints[tail].mean(axis=0) - goal_joints).max()
    return {"rms_m": float(np.sqrt(np.mean(err * err))), "final_m": float(final)}


def _legs(rec, segment: int) -> list[tuple[float, float]]:
    """Start [s, on the recording's clock] and duration [s] of each goal of the segment's last motion (a path's legs)."""
    goal = rec.stream(segment, "goal")
    out = []
    for i in rec.last_path(segment):
        T = float(goal["duration"][i]) if "duration" in goal.fields else float("nan")
        if "start_stamp" in goal.fields and np.isfinite(goal["start_stamp"][i]):
            out.append((float(goal["start_stamp"][i]) * 1e-9, T))
        else:
            out.append((float(goal.time_s[i]), T))
    return out


def _window(rec, segment: int) -> tuple[float, float]:
    """Start [s, on the recording's clock] and duration [s] of the segment's motion: first goal's start to last goal's end."""
    legs = _legs(rec, segment)
    return legs[0][0], legs[-1][0] + legs[-1][1] - legs[0][0]


def _on_one_axis(rec, kind: str):
    """Every segment's Clarke coordinates of ``kind`` on segment 0's stamps: ``(K, S, 2)`` [m] (linear interpolation)."""
    streams = [rec.stream(s, kind) for s in rec.segments]
    t = streams[0].time_s
    t = t[(t >= max(st.time_s[0] for st in streams)) & (t <= min(st.time_s[-1] for st in streams))]
    return np.stack([np.stack([np.interp(t, st.time_s, st["position"][:, i]) for i in (0, 1)], axis=1)
                     for st in streams], axis=1)


def obstacle_clearances(rec) -> list[dict]:
    """Per obstacle of the robot file, the smallest clearance [m] over the run of the measured and the desired backbone."""
    robot = rec.robot
    if not robot.obstacles:
        return []
    worst = {kind: clearances(robot, _on_one_axis(rec, kind)).min(axis=0) for kind in ("measured", "desired")}
    return [{"obstacle": i, "center_m": list(o.center_m), "radius_m": o.radius_m,
             "min_clearance_measured_m": float(worst["measured"][i]),
             "min_clearance_desired_m": float(worst["desired"][i])} for i, o in enumerate(robot.obstacles)]


def summarize(closed, open_loop=None, true_joints=None, true_joints_open=None) -> dict:
    """Build the summary dict.

    Parameters
    ----------
    closed : recordings.recording.Recording
        The closed-loop recording.
    open_loop : Recording, optional
        The open-loop recording of the same motion, for comparison.
    true_joints, true_joints_open : list of (K, n) arrays, optional
        Noise-free plant joints per segment (simulation only), on the stamps of ``measured``.

    Long because it fills one flat table of figures per segment in the order summary.json shows
    them; each entry is one or two lines.
    """
    robot = closed.robot
    fw = robot.framework
    mode = closed.run_info.get("mode") or fw.trajectory_mode     # a lab generator has none: eq. (17) of the robot's mode
    segments = []
    for s, seg in enumerate(robot.segments):
        layout = seg.layout
        goal = closed.stream(s, "goal")
        desired = closed.stream(s, "desired")
        command = closed.stream(s, "command")
        measured = closed.stream(s, "measured")
        t0, T = _window(closed, s)
        goal_c = goal["position"][-1]
        start_c = desired["position"][0]
        dj = layout.joints_from_clarke(desired["position"])
        vj = layout.joints_from_clarke(desired["velocity"])
        aj = layout.joints_from_clarke(desired["acceleration"])
        delta = float(np.abs(layout.joints_from_clarke(goal_c - start_c)).max())
        own, ana_v, ana_a, here = 0.0, 0.0, 0.0, start_c
        legs = closed.last_path(s)
        if legs[0] > 0:                  # an earlier motion: this one starts where the goal before it ended
            here = goal["position"][legs[0] - 1]
        for (_, T_leg), leg_goal in zip(_legs(closed, s), goal["position"][legs]):   # each leg from rest, eq. (18)
            leg_delta = float(np.abs(layout.joints_from_clarke(leg_goal - here)).max())
            own += float(clarke_duration(here, leg_goal, layout, fw.v_max_m_s, fw.a_max_m_s2, mode, fw.t_user_s))
            if T_leg > 0:
                ana_v, ana_a = max(ana_v, leg_delta * S1_MAX / T_leg), max(ana_a, leg_delta * S2_MAX / T_leg**2)
            here = leg_goal
        peak_v, peak_a = float(np.abs(vj).max()), float(np.abs(aj).max())
        goal_j = layout.joints_from_clarke(goal_c)
        entry = {
            "segment": s,
            "n": seg.n,
            "start_clarke_m": start_c.tolist(),
            "goal_clarke_m": goal_c.tolist(),
            "joint_extent_m": delta,
            "waypoints": len(legs),
            "own_duration_s": own,
            "duration_s": T,
            "peak_joint_velocity_m_s": peak_v,
            "peak_joint_velocity_analytic_m_s": ana_v,
            "v_max_m_s": fw.v_max_m_s,
            "peak_joint_acceleration_m_s2": peak_a,
            "peak_joint_acceleration_analytic_m_s2": ana_a,
            "a_max_m_s2": fw.a_max_m_s2,
            "within_limits": bool(max(peak_v, ana_v) <= fw.v_max_m_s * (1 + LIMIT_TOLERANCE)
                                  and max(peak_a, ana_a) <= fw.a_max_m_s2 * (1 + LIMIT_TOLERANCE)),
            "displacement_residual_desired_m": float(np.abs(dj.sum(axis=1)).max()),
            "displacement_residual_command_m": float(
                np.abs(layout.joints_from_clarke(command["position"]).sum(axis=1)).max()),
            "closed_loop": _errors(measured.time_s, measured["joints"], desired.time_s, dj, goal_j, t0, t0 + T),
        }
        if true_joints is not None:
            entry["closed_loop_true"] = _errors(measured.time_s, true_joints[s], desired.time_s, dj, goal_j, t0, t0 + T)
        if open_loop is not None:
            om = open_loop.stream(s, "measured")
            odesired = open_loop.stream(s, "desired")
            od = layout.joints_from_clarke(odesired["position"])
            o0, oT = _window(open_loop, s)          # the open loop's own clock
            entry["open_loop"] = _errors(om.time_s, om["joints"], odesired.time_s, od, goal_j, o0, o0 + oT)
            entry["rms_ratio_open_over_closed"] = entry["open_loop"]["rms_m"] / entry["closed_loop"]["rms_m"]
            if true_joints_open is not None and true_joints is not None:
                entry["open_loop_true"] = _errors(om.time_s, true_joints_open[s], odesired.time_s, od, goal_j,
                                                  o0, o0 + oT)
                entry["rms_ratio_open_over_closed_true"] = (
                    entry["open_loop_true"]["rms_m"] / entry["closed_loop_true"]["rms_m"])
        segments.append(entry)
    durations = [e["duration_s"] for e in segments]
    overall = {
        "robot": robot.name,
        "segments": len(segments),
        "mode": mode,
        "synchronized": bool(np.ptp(durations) == 0.0),
        "duration_s": max(durations),
        "all_within_limits": all(e["within_limits"] for e in segments),
        "max_final_error_m": max(e["closed_loop"]["final_m"] for e in segments),
    }
    if robot.obstacles:
        overall["obstacles"] = obstacle_clearances(closed)
    if open_loop is not None:
        overall["rms_open_over_closed_all_joints"] = _pooled(segments, "open_loop") / _pooled(segments, "closed_loop")
        if true_joints_open is not None and true_joints is not None:
            overall["rms_open_over_closed_all_joints_true"] = (
                _pooled(segments, "open_loop_true") / _pooled(segments, "closed_loop_true"))
    return {"overall": overall, "run": dict(closed.run_info), "segments": segments}


def _pooled(segments, key) -> float:
    """RMS over all joints of all segments (weighted by joint count)."""
    num = sum(e[key]["rms_m"] ** 2 * e["n"] for e in segments)
    return float(np.sqrt(num / sum(e["n"] for e in segments)))


def format_table(summary: dict) -> str:
    """A terminal table of the summary, in mm and mm/s."""
    o = summary["overall"]
    lines = [f"robot {o['robot']}: {o['segments']} segments, mode {o['mode']}, duration {o['duration_s']:.3f} s, "
             f"synchronized {o['synchronized']}, all within limits {o['all_within_limits']}"
             + "".join(f"; obstacle {c['obstacle']}: clearance {1e3 * c['min_clearance_measured_m']:.2f} mm measured"
                       for c in o.get("obstacles", [])),
             "seg  own T[s]  peak v[mm/s]  peak a[mm/s2]  residual[m]  RMS closed[mm]  RMS open[mm]  ratio  final[mm]"]
    for e in summary["segments"]:
        ol = e.get("open_loop", {}).get("rms_m", float("nan"))
        lines.append(
            f"{e['segment']:>3}  {e['own_duration_s']:8.3f}  {1e3 * e['peak_joint_velocity_analytic_m_s']:12.3f}"
            f"  {1e3 * e['peak_joint_acceleration_analytic_m_s2']:13.3f}  {e['displacement_residual_desired_m']:11.1e}"
            f"  {1e3 * e['closed_loop']['rms_m']:14.4f}  {1e3 * ol:12.4f}  {e.get('rms_ratio_open_over_closed', float('nan')):5.1f}"
            f"  {1e3 * e['closed_loop']['final_m']:9.4f}")
    return "\n".join(lines)
