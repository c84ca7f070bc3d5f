"""The Foxglove layout shipped in ``docs/foxglove/clarke-layout.json``, built with ``foxglove.layouts``.

Left: the 3D panel (the robot's backbones and goal tip, fixed frame ``base``). Right, top to
bottom, in the manner of the paper's Fig. 9: rho_Re and rho_Im per segment, desired (dashed)
against measured (solid); the tracking error |desired - measured| per segment; the status
table of every service (holding, silent nodes, faults).

Regenerate after changing the channels: ``.venv/bin/python -m recordings.foxglove_layout``
(``--check`` exits 1 when the shipped file differs; a unit test runs it).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SHIPPED = Path(__file__).resolve().parent.parent / "docs" / "foxglove" / "clarke-layout.json"
# Matplotlib's tab10, one per segment (as the figures of clarke plot).
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")


def build(segments: int = 4):
    """The layout for a robot of ``segments`` segments (``foxglove.layouts.Layout``)."""
    import foxglove.layouts as fl

    from services.foxglove_view import BASE_FRAME, SCENE_TOPIC, STATUS_TOPIC, clarke_topic, error_topic

    def clarke_plot(part: str, title: str):
        series = []
        for s in range(segments):
            color = COLORS[s % len(COLORS)]
            series.append(fl.PlotSeries(value=f"{clarke_topic(s, 'desired')}.{part}", label=f"S{s} desired",
                                        color=color, line_style="dashed"))
            series.append(fl.PlotSeries(value=f"{clarke_topic(s, 'measured')}.{part}", label=f"S{s} measured",
                                        color=color))
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=series, show_legend=True,
                                                              y_axis_label=f"rho_{part.title()} [m]"))

    error = fl.PlotPanel(title="tracking error |desired - measured|", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{error_topic(s)}.norm", label=f"S{s}", color=COLORS[s % len(COLORS)])
               for s in range(segments)], show_legend=True, y_axis_label="[m]"))
    scene = fl.ThreeDeePanel(title="robot", config=fl.ThreeDeeConfig(
        follow_tf=BASE_FRAME, topics={SCENE_TOPIC: {"visible": True}}))
    status = fl.TablePanel(title="status", config=fl.TableConfig(topic_path=STATUS_TOPIC))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=clarke_plot("re", "rho_Re (Fig. 9)")),
        fl.SplitItem(content=clarke_plot("im", "rho_Im (Fig. 9)")),
        fl.SplitItem(content=error),
        fl.SplitItem(proportion=0.6, content=status)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.2, content=scene), fl.SplitItem(content=plots)]))


def text(segments: int = 4) -> str:
    """The layout as the JSON text of the shipped file (indented, one trailing newline)."""
    return json.dumps(json.loads(build(segments).to_json()), indent=2) + "\n"


def main(argv: list[str]) -> int:
    """Write the shipped layout, or with ``--check`` say whether it is current."""
    if "--check" in argv:
        current = SHIPPED.is_file() and SHIPPED.read_text() == text()
        print(f"{SHIPPED}: {'current' if current else 'out of date: run python -m recordings.foxglove_layout'}")
        return 0 if current else 1
    SHIPPED.parent.mkdir(parents=True, exist_ok=True)
    SHIPPED.write_text(text())
    print(f"wrote {SHIPPED}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
