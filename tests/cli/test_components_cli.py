"""`--controller` and robot-file components as a user runs them (issue 21): the docs' controller runs in
`clarke simulate`, and a bad component is one stderr line and exit 2 before anything starts."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAPER = (ROOT / "common/data/paper_demo.toml").read_text()
HELPERS = str(ROOT / "tests")


def clarke(*args, pythonpath: str = HELPERS, timeout: float = 120.0, **env) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if not k.startswith("CLARKE_")}
    environ.update(PYTHONPATH=pythonpath, CLARKE_ZENOH_CONNECT="tcp/127.0.0.1:9", **env)
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, env=environ, capture_output=True,
                          text=True, timeout=timeout)


def robot_file(tmp_path: Path, framework_table: str = "", segment0: str = "") -> Path:
    text = PAPER.replace("[plant]", framework_table + "\n[plant]", 1)
    if segment0:
        text = text.replace("distance_m = 0.01\n", f"distance_m = 0.01\n{segment0}\n", 1)
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def docs_controller(folder: Path) -> Path:
    """The controller of docs/components.md, written as the user would: mylab.py in a folder of its own."""
    text = (ROOT / "docs" / "components.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "class MyCtl" in b)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "mylab.py").write_text(code)
    return folder


def summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def test_the_docs_controller_runs_in_simulate_by_flag_and_by_robot_file(tmp_path):
    """docs/components.md's MyCtl (about 30 lines) tracks in clarke simulate, named by --controller or in the robot file."""
    lab = docs_controller(tmp_path / "elsewhere")
    lines = len([line for line in (lab / "mylab.py").read_text().splitlines() if line.strip()])
    assert lines <= 30, lines
    done = clarke("simulate", "--controller", "mylab:MyCtl", "--out", str(tmp_path / "flag"), "--settle", "1",
                  pythonpath=str(lab))
    assert done.returncode == 0, done.stderr
    assert "controller mylab:MyCtl" in done.stdout
    by_flag = summary(tmp_path / "flag")
    assert by_flag["overall"]["max_final_error_m"] < 1e-4, by_flag["overall"]
    path = robot_file(tmp_path, '[framework.controller]\ncomponent = "mylab:MyCtl"\n')
    done = clarke("simulate", "--robot-file", str(path), "--out", str(tmp_path / "file"), "--settle", "1",
                  pythonpath=str(lab))
    assert done.returncode == 0, done.stderr
    assert summary(tmp_path / "file")["segments"] == by_flag["segments"]


def test_controller_p_by_flag_is_the_default(tmp_path):
    """--controller p and no flag give the same run (the built-in through the plugin path)."""
    for name, extra in (("default", []), ("p", ["--controller", "p"])):
        done = clarke("simulate", "--out", str(tmp_path / name), "--settle", "1", *extra)
        assert done.returncode == 0, done.stderr
    assert summary(tmp_path / "default")["segments"] == summary(tmp_path / "p")["segments"]


BAD = [
    ({"flag": "mpc"}, "controller 'mpc' is not installed"),
    ({"flag": "component_helpers:NoStep"}, "NoStep is not a controller class: it lacks step()"),
    ({"flag": "no_such_lab_module:Ctl"}, "module 'no_such_lab_module' does not import: ModuleNotFoundError"),
    ({"table": '[framework.controller]\ncomponent = "pd"\nk_i = 1.0\n'},
     "segment 0: controller 'pd': unknown parameter(s) k_i"),
    ({"table": '[framework.controller]\ncomponent = "p"\nk_p = "ten"\n'}, "controller 'p': k_p must be"),
    ({"segment": 'controller = { component = "component_helpers:Sleeper", sleep_s = "long" }'},
     "segment 0: controller 'component_helpers:Sleeper': sleep_s must be float"),
]


@pytest.mark.parametrize("command", ["simulate", "demo", "run controller"])
@pytest.mark.parametrize("case,fragment", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_a_bad_controller_is_one_line_and_exit_2_before_anything_starts(command, case, fragment, tmp_path):
    path = robot_file(tmp_path, case.get("table", ""), case.get("segment", ""))
    out = tmp_path / "out"
    args = command.split() + ["--robot-file", str(path)]
    if command != "run controller":
        args += ["--out", str(out)]
    if "flag" in case:
        if command == "run controller":
            args += ["--set", f"controller_component={case['flag']}"]
        else:
            args += ["--controller", case["flag"]]
    done = clarke(*args, timeout=30)
    head = command.split()[0]
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"clarke {head}: error: ") and fragment in lines[0], lines
    assert not (out / "summary.json").exists() and not (out / "recording.mcap").exists()


def test_components_lists_the_installed_controllers_and_a_robot_files_segments(tmp_path):
    done = clarke("components", "--json")
    assert done.returncode == 0, done.stderr
    listing = json.loads(done.stdout)["controllers"]
    assert listing["p"] == {"class": "common.components:PController",
                            "parameters": {"k_p": 10.0, "precompensation": "sampled"}}
    assert listing["pd"]["parameters"] == {"k_p": 10.0, "k_d_s": 0.0, "precompensation": "sampled"}
    path = robot_file(tmp_path, '[framework.controller]\ncomponent = "pd"\n',
                      'controller = { component = "component_helpers:TimeAware" }')
    done = clarke("components", "--robot-file", str(path))
    assert done.returncode == 0, done.stderr
    assert "segment 0: component_helpers:TimeAware" in done.stdout and "segment 3: pd" in done.stdout


def test_the_docs_planner_runs_in_simulate_and_its_via_point_is_followed(tmp_path):
    """docs/components.md's Detour planner, written to a folder of the user's, plans two legs in clarke simulate."""
    text = (ROOT / "docs" / "components.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "class Detour" in b)
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "myplanner.py").write_text(code)
    out = tmp_path / "out"
    done = clarke("simulate", "--planner", "myplanner:Detour", "--out", str(out), "--settle", "1.0",
                  pythonpath=str(lab), timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "over 2 waypoints; planner myplanner:Detour" in done.stdout
    for e in summary(out)["segments"]:
        assert e["closed_loop"]["final_m"] < 1e-4, e
