"""A plain ``pip install clarke-framework`` (no ``figures`` extra): ``simulate`` and ``demo`` still do their job.

The venv. ``python -m venv --without-pip`` (the interpreter of the test's own venv, 0.3 s), whose
site-packages holds a symbolic link to every entry of the test venv's site-packages except
matplotlib's own (``matplotlib``, ``matplotlib-*.dist-info``, ``mpl_toolkits``, ``pylab.py``)
and the project's editable hook (its ``.dist-info`` stays: the version in the recordings'
metadata); one ``.pth`` file puts this checkout on ``sys.path`` (so a worktree tests its own code), and ``bin/clarke`` is the console script pip writes for
``cli.main:main``. matplotlib is then absent for every import and for ``importlib.metadata``,
exactly as after a ``pip install`` without the extra, while every required dependency
(zenoh, numpy, mcap, ...) and the ``viewer`` extra are the ones the suite tests with. Chosen
over a real ``pip install``: that needs the network or a wheelhouse (this machine has neither
for every dependency), and setuptools new enough for the project's metadata; over a blocking
import hook: a hook hides the module from ``import`` but not from ``importlib.metadata`` or
``find_spec``, and would have to be inherited by each service process the demo starts. The
children the demo starts run on the venv's interpreter (``sys.executable``), so they lack
matplotlib too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIGURES = ("fig8_clarke.png", "fig9_tracking.png", "fig10_sequence.png")
HINT = "pip install 'clarke-framework[figures]'"
LEFT_OUT = ("matplotlib", "mpl_toolkits", "pylab", "__editable__")


@pytest.fixture(scope="module")
def bare(tmp_path_factory):
    """(clarke command, environment) of a venv that has every dependency but matplotlib."""
    venv = tmp_path_factory.mktemp("bare") / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    shared = Path(sysconfig.get_paths()["purelib"])
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    for entry in shared.iterdir():
        if not entry.name.startswith(LEFT_OUT) and entry.name != "__pycache__":
            (site / entry.name).symlink_to(entry)
    (site / "clarke_checkout.pth").write_text(f"{ROOT}\n")
    clarke = venv / "bin" / "clarke"
    clarke.write_text(f"#!{python}\nimport sys\nfrom cli.main import main\nif __name__ == '__main__':\n"
                      "    sys.exit(main())\n")
    clarke.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")
           and not k.startswith("CLARKE_")}
    check = subprocess.run([str(python), "-c", "import importlib.util as u, importlib.metadata as m, recordings, zenoh, "
                            "foxglove\nprint(u.find_spec('matplotlib'), recordings.__file__)\n"
                            "try:\n    m.version('matplotlib')\nexcept m.PackageNotFoundError:\n    print('no dist')"],
                           capture_output=True, text=True, env=env, cwd=venv, timeout=60)
    assert check.returncode == 0, check.stderr
    assert check.stdout.split() == ["None", str(ROOT / "recordings" / "__init__.py"), "no", "dist"], check.stdout
    return [str(clarke)], env, venv


def _run(bare, *args, timeout=180):
    cmd, env, cwd = bare
    return subprocess.run([*cmd, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout)


def _skipped_line(stdout: str) -> str:
    lines = [line for line in stdout.splitlines() if "figures" in line and "skipped" in line]
    assert len(lines) == 1, stdout[-3000:]
    line = lines[0]
    assert all(name in line for name in FIGURES) and HINT in line, line
    return line


def test_simulate_without_matplotlib_writes_everything_but_the_figures_and_exits_0(bare, tmp_path):
    """``clarke simulate`` in a venv without the extra: exit 0, both recordings, summary and Foxglove file, no PNG, one line naming the skipped figures and the extra."""
    out = tmp_path / "sim"
    done = _run(bare, "simulate", "--out", str(out), "--settle", "0.5")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    print(_skipped_line(done.stdout))
    for name in ("closed_loop.mcap", "open_loop.mcap", "summary.json", "recording.foxglove.mcap"):
        assert (out / name).stat().st_size > 1000, name
    assert json.loads((out / "summary.json").read_text())["overall"]["all_within_limits"]
    assert not list(out.glob("*.png"))
    assert "matplotlib" not in done.stderr, done.stderr


@pytest.mark.integration
def test_demo_without_matplotlib_writes_recording_bus_log_summary_and_foxglove_file_and_exits_0(bare, tmp_path):
    """``clarke demo`` (every service a process of the bare venv): exit 0, recording, bus log, summary, Foxglove file, no PNG, the one line."""
    out = tmp_path / "demo"
    done = _run(bare, "demo", "--out", str(out), "--settle", "0.5")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    print(_skipped_line(done.stdout))
    for name in ("recording.mcap", "bus.log", "open_loop_model.mcap", "summary.json", "recording.foxglove.mcap"):
        assert (out / name).stat().st_size > 1000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overall"]["all_within_limits"] and summary["overall"]["segments"] == 4
    assert not list(out.glob("*.png"))
    assert "stopped every service" in done.stdout


def test_plot_without_matplotlib_fails_in_one_line_naming_the_extra(bare, tmp_path):
    """``clarke plot`` needs the figures: one line on stderr naming matplotlib and the extra, exit 2, nothing drawn."""
    sim = tmp_path / "sim"
    assert _run(bare, "simulate", "--out", str(sim), "--settle", "0.5").returncode == 0
    done = _run(bare, "plot", str(sim / "closed_loop.mcap"), "--out", str(tmp_path / "plot"))
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "matplotlib" in lines[0] and HINT in lines[0], done.stderr
    assert not list(tmp_path.glob("plot/*.png"))
