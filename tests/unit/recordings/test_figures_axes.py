"""recordings.figures: Fig. 8's title says no loop (it is the plan); Fig. 9 has one time axis in every column (issue 13)."""

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from common.robot import paper_demo  # noqa: E402
from common.simulation import plan_demo_motion, simulate  # noqa: E402
from recordings import figures  # noqa: E402
from recordings.recording import Stream, read_recording, write_simulation  # noqa: E402

HOLD_NS = 8_000_000_000      # a networked run's recording starts with the services, 8 s before the motion


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """A two-segment run closed and open loop; the closed one with 8 s of hold before the motion, as in the demo."""
    out = tmp_path_factory.mktemp("fig")
    robot = paper_demo().with_segment_count(2)
    motion = plan_demo_motion(robot, 0, None)
    recs = {}
    for loop in ("closed", "open"):
        write_simulation(out / f"{loop}.mcap", simulate(robot, motion, 0, closed_loop=loop == "closed", settle_s=0.5),
                         {"loop": loop})
        recs[loop] = read_recording(out / f"{loop}.mcap")
    closed = recs["closed"]
    for key, st in list(closed.streams.items()):
        if key[1] == "goal":
            continue
        pad = np.arange(st.stamp_ns[0] - HOLD_NS, st.stamp_ns[0], 10_000_000, dtype=np.int64)
        closed.streams[key] = Stream(np.concatenate([pad, st.stamp_ns]),
                                     {k: np.concatenate([np.repeat(v[:1], len(pad), axis=0), v]) for k, v in st.fields.items()})
    return recs


@pytest.fixture
def drawn(monkeypatch):
    """The figures the functions draw, kept open instead of saved."""
    figs = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: figs.append(fig) or path)
    yield figs
    for fig in figs:
        figures.plt.close(fig)


def test_fig9_columns_share_one_time_axis(recordings, drawn):
    """Open-loop model (from 0 s) and closed-loop recording (from -8 s): every panel has the same time range,
    at most 1 s of the hold before the motion."""
    figures.figure_tracking(recordings["closed"], recordings["open"], "fig9.png")
    limits = {tuple(np.round(ax.get_xlim(), 9)) for ax in drawn[0].axes}
    assert len(limits) == 1, limits
    lo, hi = limits.pop()
    assert lo == pytest.approx(-figures.HOLD_SHOWN_S) and hi > 5.0


def test_time_limits_span_every_recording():
    closed = [{"t_desired": np.array([-8.0, 9.9]), "t_measured": np.array([-7.5, 10.1])}]
    opened = [{"t_desired": np.array([0.0, 9.9]), "t_measured": np.array([0.0, 9.9])}]
    assert figures._time_limits([closed, opened]) == (-1.0, 10.1)
    assert figures._time_limits([opened]) == (0.0, 9.9)


def test_fig8_title_names_no_loop(recordings, drawn):
    """The plan is the same in open and closed loop: the title says neither."""
    figures.figure_clarke(recordings["closed"], "fig8.png")
    title = drawn[0].axes[0].get_title()
    assert title == "Planned trajectory in Clarke coordinates (robot 'demo')"
