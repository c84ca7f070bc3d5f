"""The figures as an optional part of ``clarke simulate`` and ``clarke demo``: drawn when matplotlib is there.

matplotlib belongs to the extra ``figures`` (``pip install 'clarke-framework[figures]'``). A
plain ``pip install clarke-framework`` lacks it; the two main jobs then write everything else
(recordings, bus log, ``summary.json``, ``recording.foxglove.mcap``) and say in one line which
figures they skipped and what draws them (:func:`draw_or_skip`). ``clarke plot``, whose only job
is the figures, still stops with :class:`FiguresUnavailable` (exit code 2). This module imports
nothing heavy, so the names and the hint are known without matplotlib.
"""

from __future__ import annotations

from pathlib import Path

from common.errors import ClarkeError

#: How to get what :mod:`offline.figures` needs, as the messages say it.
FIGURES_EXTRA_HINT = "pip install 'clarke-framework[figures]'"
#: The PNG files of :func:`offline.figures.draw_all`, in the order Fig. 8, 9, 10.
FIG8_NAME, FIG9_NAME, FIG10_NAME = "fig8_clarke.png", "fig9_tracking.png", "fig10_sequence.png"
FIGURE_NAMES = (FIG8_NAME, FIG9_NAME, FIG10_NAME)


class FiguresUnavailable(ClarkeError, ImportError):
    """matplotlib, of the optional extra ``figures``, is not installed."""


def skipped_line() -> str:
    """The one line ``simulate`` and ``demo`` print when they skip the figures."""
    return (f"figures skipped ({', '.join(FIGURE_NAMES)}): matplotlib is not installed; "
            f"{FIGURES_EXTRA_HINT} draws them (then clarke plot <recording> --out <folder>)")


def draw_or_skip(closed, out_dir: Path, open_loop=None, progress=lambda line: None) -> list[Path]:
    """:func:`offline.figures.draw_all`, or, without matplotlib, :func:`skipped_line` to ``progress`` and ``[]``.

    Only a missing matplotlib is skipped; any other error (a broken install, a bad recording)
    propagates.
    """
    try:
        from . import figures
    except FiguresUnavailable:
        progress(skipped_line())
        return []
    return figures.draw_all(closed, out_dir, open_loop=open_loop)
