"""Components of another lab, as a lab would use them (issue 21, "Done when"): real processes.

``examples/lab_components`` is installed with pip (into a folder of the test's, on
``PYTHONPATH``: the same distribution and entry points as an install into the venv, without
changing the venv other tests share), then ``clarke demo`` and ``clarke simulate`` run
``examples/robots/obstacle.toml``: its LQR controller and obstacle-avoiding planner, over the
network and offline. Every goal is reached within 0.1 mm and the smallest clearance between the
recorded measured backbone (sampled at 1 mm) and each obstacle is positive.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from zenoh_harness import ROOT

pytestmark = pytest.mark.integration
ROBOT_FILE = ROOT / "examples" / "robots" / "obstacle.toml"


@pytest.fixture(scope="module")
def lab_env(tmp_path_factory):
    target = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target),
                           str(ROOT / "examples" / "lab_components")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    env = {k: v for k, v in os.environ.items() if not k.startswith("CLARKE_")}
    env["PYTHONPATH"] = str(target)
    return env


def clarke(env, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_the_installed_package_makes_its_components_installed_names(lab_env):
    done = clarke(lab_env, "components", "--json", "--robot-file", str(ROBOT_FILE))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["controllers"]["lqr"]["class"] == "lab_components.lqr:LqrController"
    assert report["planners"]["obstacle"]["class"] == "lab_components.obstacle_planner:ObstaclePlanner"
    assert report["planner"] == "lab_components.obstacle_planner:ObstaclePlanner"
    assert set(report["segments"].values()) == {"lab_components.lqr:LqrController"}


def _check(summary, what):
    for e in summary["segments"]:
        assert e["closed_loop"]["final_m"] < 1e-4, (what, e["segment"], e["closed_loop"])
        assert e["waypoints"] >= 2, (what, e)
    obstacles = summary["overall"]["obstacles"]
    assert len(obstacles) == 2
    for c in obstacles:
        assert c["min_clearance_measured_m"] > 0, (what, c)
    print(f"{what}: final errors " + ", ".join(f"{1e3 * e['closed_loop']['final_m']:.4f}" for e in summary["segments"])
          + " mm; clearances " + ", ".join(f"{1e3 * c['min_clearance_measured_m']:.2f}" for c in obstacles) + " mm")


def test_the_obstacle_demo_runs_the_labs_planner_and_controller_over_the_network(lab_env, tmp_path):
    out = tmp_path / "obs"
    done = clarke(lab_env, "demo", "--robot-file", str(ROBOT_FILE), "--out", str(out))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    _check(summary, "demo")
    services = {s["service"]: s for s in summary["services"]}
    assert services["planner"]["stats"]["detail"]["planner"] == "lab_components.obstacle_planner:ObstaclePlanner"
    assert set(services["controller"]["stats"]["detail"]["controllers"].values()) == {"lab_components.lqr:LqrController"}


def test_the_same_holds_offline(lab_env, tmp_path):
    out = tmp_path / "obs-sim"
    done = clarke(lab_env, "simulate", "--robot-file", str(ROBOT_FILE), "--out", str(out))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "over 2 waypoints; planner lab_components.obstacle_planner:ObstaclePlanner" in done.stdout
    _check(json.loads((out / "summary.json").read_text()), "simulate")
