"""orchestration.demo: the wait for the services (a setting, naming only the missing ones) and the progress lines (issue 13)."""

import pytest

from common.config import load_settings
from common.errors import ClarkeError, ConfigError
from orchestration import demo

NAMES = ["router", "recorder", "bridge", "controller", "trajectory", "planner", "actuator-sim"]


class _Procs:
    def __init__(self):
        self.checks = 0

    def check(self):
        self.checks += 1


@pytest.fixture(autouse=True)
def _fast(monkeypatch):
    monkeypatch.setattr(demo, "WAIT_POLL_S", 0.01)


def test_the_wait_ends_when_every_service_is_live():
    """Services seen once stay seen (one watch); the wait returns as soon as the last one is there."""
    seen = iter([set(), {"router"}, {"router", "controller", "trajectory", "planner"}, set(NAMES)])
    lines = []
    demo._wait_services(NAMES, 5.0, _Procs(), lines.append, lambda: next(seen))
    assert lines[0] == "  waiting for " + ", ".join(NAMES)
    assert lines[-1] == "  waiting for recorder, bridge, actuator-sim"


def test_the_error_names_only_the_services_still_missing():
    live = {"router", "controller", "trajectory", "planner"}
    with pytest.raises(ClarkeError) as info:
        demo._wait_services(NAMES, 0.1, _Procs(), lambda line: None, lambda: live)
    text = str(info.value)
    assert text.startswith("recorder, bridge, actuator-sim not live after 0.1 s")
    assert "demo_start_timeout_s" in text and "CLARKE_DEMO_START_TIMEOUT_S" in text
    for name in live:
        assert name not in text.split(" not live")[0]


def test_the_wait_is_a_checked_setting():
    """demo_start_timeout_s: default 60 s, from the environment or the robot file, (0, 3600] s."""
    assert load_settings({}, {})[0].demo_start_timeout_s == 60.0
    assert load_settings({}, {"CLARKE_DEMO_START_TIMEOUT_S": "300"})[0].demo_start_timeout_s == 300.0
    for bad in ("0", "-1", "inf", "1e9"):
        with pytest.raises(ConfigError, match=r"demo_start_timeout_s \(CLARKE_DEMO_START_TIMEOUT_S\)"):
            load_settings({}, {"CLARKE_DEMO_START_TIMEOUT_S": bad})


def test_progress_says_motion_then_settle():
    """7.9 s of motion and 2 s of settling are two phases, not one '9.9 s'."""
    assert demo._progress_line(3.0, 7.9, 2.0) == "  moving:   3.0 / 7.9 s of motion (then 2.0 s settle)"
    assert demo._progress_line(8.4, 7.9, 2.0) == "  settling:   0.5 / 2.0 s after the 7.9 s motion"
    assert demo._progress_line(10.5, 7.9, 2.0).startswith("  settling:   2.0 / 2.0 s")
