"""``clarke export RUN.mcap --foxglove OUT.mcap``: a recording in Foxglove's schemas.

The recording (``clarke simulate`` or ``clarke demo``, complete or cut short) is read as stored
(:func:`recordings.recording.read_raw`); each segment message is validated as the services do
(:func:`common.schema.decode`) and fed, in log-time order, to the same
:class:`services.foxglove_view.RobotView` as the live viewer, whose context writes the MCAP
file. The scene is drawn at every ``scene_period_s`` of stamp time (default: every sample time
of the robot), log times are the message stamps. Messages that fail validation are skipped and
counted. The msgpack recording is not changed: it stays the wire format.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import ClarkeError, SchemaError
from .recording import ROBOT_METADATA, RUN_METADATA, read_raw


@dataclass
class ExportSummary:
    """What an export wrote: message counts, scenes, skipped messages by reason."""

    path: Path
    messages: int = 0
    scenes: int = 0
    status: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    truncated: bool = False

    def line(self) -> str:
        """One line for the terminal."""
        skipped = f", skipped {sum(self.skipped.values())} ({self.skipped})" if self.skipped else ""
        cut = " (source truncated: what was intact)" if self.truncated else ""
        return (f"wrote {self.path}: {self.messages} segment messages, {self.scenes} scenes, "
                f"{self.status} status messages{skipped}{cut}")


def export_foxglove(src: str | Path, dst: str | Path, scene_period_s: float | None = None,
                    overwrite: bool = True) -> ExportSummary:
    """Write ``dst`` from the recording ``src`` (module docstring); ClarkeError on unreadable input."""
    from services.foxglove_view import RobotView, decode_sample, foxglove

    raw = read_raw(src)
    dst = Path(dst)
    if dst.exists() and not overwrite:
        raise ClarkeError(f"{dst} exists (give another path)")
    dst.parent.mkdir(parents=True, exist_ok=True)
    summary = ExportSummary(dst, truncated=raw.truncated)
    robot = raw.robot
    period = robot.framework.sample_time_s if scene_period_s is None else scene_period_s
    ctx = foxglove.Context()
    try:
        writer = foxglove.open_mcap(str(dst), allow_overwrite=overwrite, context=ctx)
    except Exception as exc:
        raise ClarkeError(f"cannot write {dst}: {exc}") from None
    try:
        writer.write_metadata(ROBOT_METADATA, {"description": json.dumps(robot.to_dict())})
        writer.write_metadata(RUN_METADATA, {**raw.run_info, "exported_from": str(src)})
        view = RobotView(robot, ctx, scene_period_s=period)
        for topic, message in raw.messages:
            try:
                sample = decode_sample(robot, topic, message.data)
            except SchemaError as exc:
                summary.skipped[exc.reason] = summary.skipped.get(exc.reason, 0) + 1
                continue
            if sample is None:
                continue
            if sample[0] == "stats":
                try:
                    view.on_stats(sample[1])
                    summary.status += 1
                except Exception:  # noqa: BLE001 -- a stats map with malformed fields is skipped and counted
                    summary.skipped["stats"] = summary.skipped.get("stats", 0) + 1
            else:
                view.on_segment(*sample[1:])
                summary.messages += 1
        view.flush()
        summary.scenes = view.scenes
    finally:
        writer.close()
    return summary


FOXGLOVE_NAME = "recording.foxglove.mcap"


def export_beside(recording: Path, out_dir: Path, progress=lambda line: None) -> Path | None:
    """``clarke demo`` / ``clarke simulate``: write ``recording.foxglove.mcap`` into ``out_dir``.

    Without the optional ``viewer`` extra (foxglove-sdk) it says so in one progress line and
    writes nothing (returns None).
    """
    try:
        summary = export_foxglove(recording, Path(out_dir) / FOXGLOVE_NAME)
    except ImportError as exc:     # services.foxglove_view.MissingExtra
        progress(f"{FOXGLOVE_NAME} not written: {exc}")
        return None
    progress(summary.line())
    return summary.path
