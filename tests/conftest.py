"""Shared by every test folder: makes tests/ importable (zenoh_harness), and the checkout's packages first.

The test folders without ``__init__.py`` are on ``sys.path`` (pytest's default import mode), and
some are named like the packages they test (tests/cli, tests/unit/common, ...): without the
checkout on the path too, ``import common`` run from another folder would find such a folder as
a namespace package before the editable install's finder is asked.
"""

import sys
from pathlib import Path

import pytest

_TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(_TESTS))
if str(_TESTS.parent) not in sys.path:
    sys.path.insert(1, str(_TESTS.parent))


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
