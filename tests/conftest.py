"""Shared by every test folder: makes tests/ importable (zenoh_harness)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _netns_unavailable() -> str | None:
    import os
    import shutil

    if os.geteuid() != 0:
        return "needs root (network namespaces)"
    missing = [tool for tool in ("ip", "nft", "ss") if shutil.which(tool) is None]
    if missing:
        return f"needs {', '.join(missing)} (.ci/netns/prepare.sh installs them)"
    return None


@pytest.fixture(autouse=True)
def _netns_requirements(request):
    """Tests marked ``netns`` skip without root and the tools, unless CLARKE_REQUIRE_NETNS=1 (CI): then they fail."""
    if request.node.get_closest_marker("netns") is None:
        return
    import os

    problem = _netns_unavailable()
    if problem:
        if os.environ.get("CLARKE_REQUIRE_NETNS") == "1":
            pytest.fail(f"CLARKE_REQUIRE_NETNS=1 but this {problem}", pytrace=False)
        pytest.skip(problem)
