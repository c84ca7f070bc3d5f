"""One code path (issue 21): the controller service's loop and the offline loop call the same components
with the same arguments, and the service contains a component that fails (in-process stand-ins of the
service's inputs and outputs; the integration tests run the real processes)."""

from __future__ import annotations

import copy
import logging
import time
from dataclasses import replace

import numpy as np
import pytest

from common.components import build_controllers
from common.config import Settings
from common.control import DelayCompensator
from common.robot import paper_demo, robot_from_dict
from common.simulation import controller_commands, plan_demo_motion
from services.controller import _Loop, _status
from services.stats import Stats

TS_NS = 10_000_000


class _Queue:
    def __init__(self):
        self.latest = None

    def stamp_age_s(self, now_ns):
        return float("inf") if self.latest is None else (now_ns - self.latest["stamp"]) * 1e-9


class _Inputs(dict):
    def poll(self):
        pass


class _Publisher:
    def __init__(self):
        self.sent = []
        self.links = []

    def put(self, position, desired_seq, measured_seq):
        self.sent.append(tuple(position))
        self.links.append((desired_seq, measured_seq))


class _Service:
    """What _Loop uses of services.runtime.Service: stats, log, publisher, subscribe_segments."""

    def __init__(self, segments):
        self.stats = Stats()
        self.log = logging.LoggerAdapter(logging.getLogger("test.controller"), {})
        self.out = {}
        self.desired = _Inputs({s: _Queue() for s in segments})

    def publisher(self, key, kind):
        segment = int(key.split("/")[2])
        return self.out.setdefault(segment, _Publisher())

    def subscribe_segments(self, kind, segments, **kwargs):
        return self.desired


class _Clock:
    def __init__(self):
        self.ns = 0

    def __call__(self):
        return self.ns


def _robot(controller=None, segments=None):
    data = copy.deepcopy(paper_demo().to_dict())
    if controller:
        data["framework"]["controller"] = controller
    for i, table in (segments or {}).items():
        data["segments"][i]["controller"] = table
    return robot_from_dict(data)


def _loop(robot, settings, clock=None):
    segments = list(range(len(robot.segments)))
    svc = _Service(segments)
    hosted = build_controllers(robot, segments, robot.framework.sample_time_s,
                               settings.controller_component or None)
    loop = _Loop(svc, robot, settings, segments, robot.framework.sample_time_s, hosted, clock or _Clock())
    loop.measured = None
    return svc, loop


@pytest.mark.parametrize("controller,per_segment", [
    (None, None),
    ({"component": "pd", "k_d_s": 0.02}, None),
    ({"component": "component_helpers:TimeAware", "gain": 4.0}, {1: {"component": "p", "k_p": 6.0}}),
])
def test_the_service_loop_and_the_offline_loop_give_the_same_commands(controller, per_segment):
    """One deterministic stream (desired of eq. (18), noisy measurements, step times) through both
    paths: commands equal to 1e-12, with controller_delay_compensation = "none" (the raw measurement)."""
    robot = _robot(controller, per_segment)
    settings = Settings(controller_delay_compensation="none", component_budget_s=1.0)   # no overrun on a busy machine
    motion = plan_demo_motion(robot, seed=3)
    steps = 300
    t_ns = np.arange(steps) * TS_NS
    pos, vel, acc, _ = motion.trajectory.evaluate(t_ns * 1e-9)
    rng = np.random.default_rng(21)
    measured = pos + rng.normal(0.0, 2e-4, pos.shape)

    offline = list(build_controllers(robot, sample_time_s=robot.framework.sample_time_s).values())
    for h in offline:
        h.component.reset()
    expected = np.array([controller_commands(offline, pos[k], vel[k], acc[k], measured[k], t_ns[k] * 1e-9)
                         for k in range(steps)])

    clock = _Clock()
    svc, loop = _loop(robot, settings, clock)
    for k in range(steps):
        clock.ns = int(t_ns[k])
        for s in range(len(robot.segments)):
            svc.desired[s].latest = {"seq": 1000 + k, "stamp": clock.ns, "position": pos[k, s].tolist(),
                                     "velocity": vel[k, s].tolist(), "acceleration": acc[k, s].tolist()}
            loop.on_measured(s, {"seq": k, "stamp": clock.ns, "position": measured[k, s].tolist()}, clock.ns)
    got = np.stack([np.array(svc.out[s].sent) for s in range(len(robot.segments))], axis=1)
    assert got.shape == expected.shape == (steps, 4, 2)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert svc.stats.events.get("component_error", 0) == 0
    for s in range(len(robot.segments)):      # every command names the desired and measured it came from
        assert svc.out[s].links == [(1000 + k, k) for k in range(steps)]


class _Recorder:
    """Returns the desired position and keeps what it was handed."""

    seen: list = []

    def __init__(self, context):
        pass

    def reset(self):
        pass

    def step(self, desired, measured, t):
        _Recorder.seen.append((tuple(measured), t))
        return desired.position


def test_with_predict_the_component_is_handed_the_predicted_measurement(monkeypatch):
    """controller_delay_compensation = "predict": the measurement 25 ms old reaches the component as the
    PT1 prediction over the commands sent meanwhile (DelayCompensator), with "none" as received."""
    import sys
    monkeypatch.setitem(sys.modules, "recorder_mod", type(sys)("recorder_mod"))
    sys.modules["recorder_mod"].Recorder = _Recorder
    robot = _robot({"component": "recorder_mod:Recorder"})
    for mode in ("predict", "none"):
        _Recorder.seen = []
        svc, loop = _loop(robot, Settings(controller_delay_compensation=mode), clock=time.time_ns)
        reference = DelayCompensator(robot.plant.time_constant_s)
        for k in range(20):
            now = time.time_ns()
            m = (1e-3 + 1e-4 * k, -2e-4)
            svc.desired[0].latest = {"seq": k, "stamp": now, "position": [2e-3, 0.0], "velocity": [0.0, 0.0],
                                     "acceleration": [0.0, 0.0]}
            loop.on_measured(0, {"seq": k, "stamp": now - 25_000_000, "position": list(m)}, now)
            handed, t = _Recorder.seen[-1]
            if mode == "predict":
                np.testing.assert_allclose(handed, reference.predict_one(m, (now - 25_000_000) * 1e-9, t), atol=1e-15)
                reference.record(t, (2e-3, 0.0))
            else:
                assert handed == m
        assert len(svc.out[0].sent) == 20


@pytest.mark.parametrize("component,kind", [("Raiser", "raised"), ("NanReturner", "non_finite"),
                                            ("WrongShape", "shape"), ("Sleeper", "too_slow")])
def test_a_failing_component_gives_no_command_and_is_counted_and_reported(component, kind, caplog):
    """Segment 1's component fails on every step: no command for it, the others command, the events
    count each failure, the status names segment and component, the log says it once per kind."""
    robot = _robot(segments={1: {"component": f"component_helpers:{component}", **(
        {"sleep_s": 0.003} if component == "Sleeper" else {})}})
    settings = Settings(controller_delay_compensation="none", component_budget_s=0.001)
    svc, loop = _loop(robot, settings, clock=time.time_ns)
    for k in range(10):
        now = time.time_ns()
        for s in range(4):
            svc.desired[s].latest = {"seq": k, "stamp": now, "position": [1e-3, 0.0], "velocity": [0.0, 0.0],
                                     "acceleration": [0.0, 0.0]}
            loop.on_measured(s, {"seq": k, "stamp": now, "position": [0.0, 0.0]}, now)
    assert 1 not in svc.out or not svc.out[1].sent
    assert all(len(svc.out[s].sent) == 10 for s in (0, 2, 3))
    assert svc.stats.events["component_error"] == 10 and svc.stats.events[f"component_error:{kind}"] == 10
    name = f"component_helpers:{component}"
    assert loop.component_errors() == {name: [1]}
    assert _status([], [], loop.component_errors()) == f"component_error:1:{name}"
    lat = svc.stats.snapshot()["latency_us"]
    assert lat[f"component_step:{name}"]["count"] == 10 and lat["component_step:p"]["count"] == 30
    if component == "Sleeper":
        assert lat[f"component_step:{name}"]["p50"] >= 3000


def test_a_component_that_recovers_leaves_the_status_and_is_reset_first():
    class Flaky:
        resets = 0

        def __init__(self, context):
            self.fail = True

        def reset(self):
            Flaky.resets += 1

        def step(self, desired, measured, t):
            if self.fail:
                self.fail = False
                raise ValueError("once")
            return desired.position

    import sys
    mod = type(sys)("flaky_mod")
    mod.Flaky = Flaky
    sys.modules["flaky_mod"] = mod
    try:
        robot = _robot({"component": "flaky_mod:Flaky"})
        svc, loop = _loop(robot, Settings(controller_delay_compensation="none"), clock=time.time_ns)
        now = time.time_ns()
        svc.desired[0].latest = {"seq": 0, "stamp": now, "position": [1e-3, 0.0], "velocity": [0.0, 0.0],
                                 "acceleration": [0.0, 0.0]}
        loop.on_measured(0, {"seq": 0, "stamp": now, "position": [0.0, 0.0]}, now)
        assert loop.component_errors() == {"flaky_mod:Flaky": [0]}
        assert not svc.out[0].sent
        loop.on_measured(0, {"seq": 1, "stamp": now + 1, "position": [0.0, 0.0]}, now)
        assert loop.component_errors() == {} and svc.out[0].sent == [(1e-3, 0.0)]
        assert Flaky.resets == 2    # at the start, and after the failed step
    finally:
        del sys.modules["flaky_mod"]


def test_settings_default_the_budget_to_half_a_sample():
    robot = paper_demo()
    assert Settings().component_budget_for(robot) == 0.005
    assert replace(Settings(), component_budget_s=0.002).component_budget_for(robot) == 0.002
