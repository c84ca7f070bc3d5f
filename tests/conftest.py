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


#: The other lab's package (examples/lab_components), importable in a test module through :func:`lab_on_path`.
LAB_COMPONENTS = _TESTS.parent / "examples" / "lab_components"


@pytest.fixture(scope="module")
def lab_on_path():
    """examples/lab_components on sys.path for one test module (``pytestmark = pytest.mark.usefixtures("lab_on_path")``)."""
    sys.path.insert(0, str(LAB_COMPONENTS))
    yield LAB_COMPONENTS
    sys.path.remove(str(LAB_COMPONENTS))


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


# ---- layer tags for bin/test's summary (on only with CLARKE_TEST_LAYERS=1) --------------------
# Here rather than in a plugin object of bin/test's, because with pytest-xdist (bin/test --quick)
# the workers collect and run the tests, and they load conftest.py but not such an object.
LAYER_MARKERS = ("vcan", "netns", "docker", "integration")


def _layer(item) -> str:
    """The first of :data:`LAYER_MARKERS` that ``item`` has, else its folder under tests/."""
    names = {m.name for m in item.iter_markers()}
    layer = next((m for m in LAYER_MARKERS if m in names), None)
    if layer is None:
        parts = item.nodeid.split("::")[0].split("/")
        layer = parts[1] if len(parts) > 2 and parts[0] == "tests" else "other"
    return layer


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    """Each test carries its layer as a JUnit property (bin/test reads it for the summary)."""
    import os

    if os.environ.get("CLARKE_TEST_LAYERS") != "1":
        return
    for item in items:
        item.user_properties.append(("layer", _layer(item)))


def pytest_deselected(items):
    """What a marker selection left out, per layer, added to the file CLARKE_TEST_LEFT_OUT names.

    With pytest-xdist every worker collects the same tests: only the first worker counts.
    """
    import collections
    import json
    import os

    path = os.environ.get("CLARKE_TEST_LEFT_OUT")
    if not path or os.environ.get("PYTEST_XDIST_WORKER", "gw0") != "gw0":
        return
    left = collections.Counter(
        "timing" if item.get_closest_marker("timing") else _layer(item) for item in items
    )
    try:
        with open(path) as f:
            left.update(json.load(f))
    except (OSError, ValueError):
        pass
    with open(path, "w") as f:
        json.dump(left, f)
