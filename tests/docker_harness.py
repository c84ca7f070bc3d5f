"""What the container tests share: the image they test and whether a Docker engine with Compose v2 can run it."""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np

from common import keys
from common.robot import paper_demo

IMAGE = os.environ.get("CLARKE_IMAGE", "clarke-framework:ci")
ROBOT = paper_demo()


def docker_unavailable(image: str = IMAGE) -> str | None:
    """Why the container tests cannot run here (None: they can)."""
    if shutil.which("docker") is None:
        return "no docker command"
    if subprocess.run(["docker", "info"], capture_output=True, timeout=30).returncode != 0:
        return "no Docker engine answers (dockerd not running)"
    if subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30).returncode != 0:
        return "no Docker Compose v2 (`docker compose`)"
    if subprocess.run(["docker", "image", "inspect", image], capture_output=True, timeout=30).returncode != 0:
        return f"no image {image} (build it with .ci/docker/build.sh)"
    return None


def clarke_goals(goals) -> dict[str, list[float]]:
    """Goals given as (bend phi, plane theta) [rad] per segment, in Clarke coordinates [m] (d = 0.01 m)."""
    return {str(s): [0.01 * p * np.cos(t), 0.01 * p * np.sin(t)] for s, (p, t) in goals.items()}


def at_goals(bus, goals, tol: float = 1e-4) -> bool:
    """Whether the mean of each segment's last 30 measured joint values is within ``tol`` of its goal."""
    for s, g in clarke_goals(goals).items():
        s = int(s)
        measured = bus.get(keys.segment_key("demo", s, "measured"))[-30:]
        if len(measured) < 30:
            return False
        mean = np.mean([m["joints"] for m in measured], axis=0)
        if np.abs(mean - ROBOT.segments[s].layout.joints_from_clarke(g)).max() >= tol:
            return False
    return True
