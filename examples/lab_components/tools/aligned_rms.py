"""Tracking RMS of a recording with the measurements put back at their sensing time (run from the project root).

summary.json's ``closed_loop.rms_m`` compares each measured message with the desired position
at the message's stamp. With a late feedback path (offline ``--feedback-delay-s``, live
``sim_delay_s``) that stamp is the arrival, ``delay_s`` after the sensing, so the figure holds
the motion of the delay too, and it favours a controller that leads the desired path by the
delay. This script gives the same RMS (motion window, all joints, pooled over segments) with
every measured stamp moved back by ``delay_s``:

    .venv/bin/python examples/lab_components/tools/aligned_rms.py out/lqr-live/recording.mcap --delay-s 0.02

It uses the project's recording reader; the package lab_components does not.
"""

from __future__ import annotations

import argparse

import numpy as np

from recordings.recording import read_recording
from recordings.summary import _window


def aligned_rms_m(path: str, delay_s: float) -> tuple[float, list[float]]:
    """Pooled RMS [m] over all joints and per segment [m] of ``measured(t + delay_s) - desired(t)`` over the motion window."""
    rec = read_recording(path)
    squares, counts, per_segment = 0.0, 0, []
    for s, seg in enumerate(rec.robot.segments):
        desired, measured = rec.stream(s, "desired"), rec.stream(s, "measured")
        t0, duration = _window(rec, s)
        sensed = measured.time_s - delay_s
        window = (sensed >= t0) & (sensed <= t0 + duration)
        dj = seg.layout.joints_from_clarke(desired["position"])
        ref = np.stack([np.interp(sensed[window], desired.time_s, dj[:, j]) for j in range(seg.n)], axis=1)
        err = measured["joints"][window] - ref
        per_segment.append(float(np.sqrt(np.mean(err * err))))
        squares, counts = squares + float(np.sum(err * err)), counts + err.size
    return float(np.sqrt(squares / counts)), per_segment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording")
    parser.add_argument("--delay-s", type=float, default=0.02, help="feedback delay [s] to take off each measured stamp")
    args = parser.parse_args()
    pooled, per_segment = aligned_rms_m(args.recording, args.delay_s)
    print(f"{args.recording}: delay {args.delay_s * 1e3:g} ms: aligned tracking RMS {pooled * 1e3:.4f} mm "
          f"(segments: {', '.join(f'{x * 1e3:.4f}' for x in per_segment)} mm)")


if __name__ == "__main__":
    main()
