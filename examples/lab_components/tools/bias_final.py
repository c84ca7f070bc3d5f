"""A recording's final error split into the part the Clarke coordinates see and the part they cannot (run from the project root).

summary.json's ``final_m`` of a segment is :math:`\\lVert \\bar y - \\rho_\\mathrm{goal}\\rVert_\\infty` with
:math:`\\bar y` the mean of the measured joints over the last 0.5 s. Under a constant joint bias b
(``clarke simulate --joint-bias-m``, live ``sim_joint_bias_m``) the joints hold a part that no
controller on the manifold can act on: the encoder eq. (5) keeps :math:`E\\bar y`, the decoder eq. (6)
commands only joints :math:`D\\bar\\rho` in its image, so :math:`(I - DE)\\bar y = (I - DE) b`
(the common mode :math:`\\tfrac1n\\sum_i b_i` that breaks eq. (3), and for n > 4 the higher
harmonics) stays whatever the controller does. This script prints per segment

- ``final``: summary.json's ``final_m`` [mm];
- ``clarke``: :math:`\\lVert E\\bar y - \\bar\\rho_\\mathrm{goal}\\rVert_\\infty` [mm], the final error of the
  Clarke coordinates, the part a controller can remove (P keeps :math:`E b/(1 + k_p)` of it);
- ``outside``: :math:`\\lVert (I - DE)\\bar y\\rVert_\\infty` [mm], the part no controller on the manifold can act on.

    .venv/bin/python examples/lab_components/tools/bias_final.py out/sim-p/closed_loop.mcap

With ``--before-last-command`` the 0.5 s end at the segment's last ``command`` instead of its last
``measured``: in a ``clarke demo`` recording the controller stops first and the bridge holds its
last (noisy) target, so the recording's last 0.1 s or so are the plant without feedback.

It uses the project's recording reader; the package lab_components does not.
"""

from __future__ import annotations

import argparse

import numpy as np

from recordings.recording import read_recording
from recordings.summary import FINAL_WINDOW_S


def final_errors_m(path: str, before_last_command: bool = False) -> list[dict]:
    """Per segment ``{"final_m", "clarke_m", "outside_m"}`` [m] of the recording at ``path`` (module docstring);
    ``before_last_command``: the window ends at the segment's last command instead of its last measurement."""
    rec = read_recording(path)
    out = []
    for s, seg in enumerate(rec.robot.segments):
        measured, goal = rec.stream(s, "measured"), rec.stream(s, "goal")
        end_s = rec.stream(s, "command").time_s[-1] if before_last_command else measured.time_s[-1]
        tail = (measured.time_s >= end_s - FINAL_WINDOW_S) & (measured.time_s <= end_s)
        mean_j = measured["joints"][tail].mean(axis=0)                      # y bar [m]
        goal_c = goal["position"][-1]
        clarke = seg.layout.clarke_from_joints(mean_j)                      # E y bar, eq. (5)
        out.append({"final_m": float(np.abs(mean_j - seg.layout.joints_from_clarke(goal_c)).max()),
                    "clarke_m": float(np.abs(clarke - goal_c).max()),
                    "outside_m": float(np.abs(mean_j - seg.layout.joints_from_clarke(clarke)).max())})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording")
    parser.add_argument("--before-last-command", action="store_true",
                        help="end the window at each segment's last command (a clarke demo recording)")
    args = parser.parse_args()
    rows = final_errors_m(args.recording, args.before_last_command)
    until = "before the last command" if args.before_last_command else "of the recording"
    print(f"{args.recording}: final error over the last {FINAL_WINDOW_S:g} s {until} [mm]")
    print("seg     final    clarke   outside")
    for s, row in enumerate(rows):
        print(f"{s:>3}  {row['final_m'] * 1e3:8.4f}  {row['clarke_m'] * 1e3:8.4f}  {row['outside_m'] * 1e3:8.4f}")
    print(f"max  {max(r['final_m'] for r in rows) * 1e3:8.4f}  {max(r['clarke_m'] for r in rows) * 1e3:8.4f}  "
          f"{max(r['outside_m'] for r in rows) * 1e3:8.4f}")


if __name__ == "__main__":
    main()
