"""Controller components (common/components.py): names resolve, robot files name them, bad ones are refused in one line."""

from __future__ import annotations

import copy
import math
import sys

import numpy as np
import pytest

from common import components
from common.components import (BUILTIN_CONTROLLERS, Desired, PController, PDController, build_controllers,
                               controller_specs, load_controller_class, step_command)
from common.control import ClarkeController
from common.errors import ComponentError, ConfigError
from common.robot import paper_demo, robot_from_dict


def _robot(framework=None, segments=None):
    data = copy.deepcopy(paper_demo().to_dict())
    data["framework"].update(framework or {})
    for i, extra in (segments or {}).items():
        data["segments"][i].update(extra)
    return robot_from_dict(data)


def _one_line_config_error(call, *fragments):
    with pytest.raises(ConfigError) as info:
        call()
    text = str(info.value)
    assert "\n" not in text, text
    for fragment in fragments:
        assert fragment in text, text
    return text


def test_the_builtins_resolve_as_installed_names_and_as_module_class():
    """p and pd resolve through the entry points of the installed project and by their module:Class."""
    assert load_controller_class("p") is PController
    assert load_controller_class("pd") is PDController
    assert load_controller_class("common.components:PDController") is PDController
    assert BUILTIN_CONTROLLERS.items() <= components._installed.__wrapped__(components.CONTROLLER_GROUP).items()


def test_the_builtins_resolve_without_entry_points(monkeypatch):
    """From a plain checkout (no installed metadata) p and pd still resolve, from the fallback table."""
    monkeypatch.setattr(components.importlib.metadata, "entry_points", lambda **kw: [])
    components._installed.cache_clear()
    try:
        assert load_controller_class("p") is PController and load_controller_class("pd") is PDController
        assert [h.name for h in build_controllers(paper_demo()).values()] == ["p"] * 4
    finally:
        components._installed.cache_clear()


def test_a_lab_class_resolves_by_module_and_class():
    """A class outside the project (tests/component_helpers.py) loads as module:Class and gets its context."""
    robot = _robot(framework={"controller": {"component": "component_helpers:TimeAware", "gain": 3.0}})
    hosted = build_controllers(robot, [2], sample_time_s=0.005)
    ctx = hosted[2].context
    assert hosted[2].name == "component_helpers:TimeAware" and hosted[2].component.gain == 3.0
    assert (ctx.segment, ctx.n, ctx.sample_time_s, ctx.plant_time_constant_s) == (2, 5, 0.005, 0.2)
    assert (ctx.v_max_m_s, ctx.a_max_m_s2, ctx.distance_m) == (0.01, 0.01, 0.01)
    assert ctx.phi_max_rad == robot.framework.phi_max_rad and ctx.layout is robot.segments[2].layout


@pytest.mark.parametrize("name,fragments", [
    ("mpc", ["controller 'mpc' is not installed", "installed: ", "p, pd", "module:Class"]),
    ("broken_lab:Ctl", ["controller 'broken_lab:Ctl'", "module 'broken_lab' does not import",
                        "ImportError: no such lab library"]),
    ("component_helpers:Missing", ["module 'component_helpers' has no 'Missing'"]),
    ("component_helpers:NoStep", ["NoStep is not a controller class: it lacks step()"]),
    ("component_helpers:this_module_imports_fine", ["lacks reset() and step()"]),
])
def test_a_bad_name_is_one_line_naming_it(name, fragments, monkeypatch, tmp_path):
    (tmp_path / "broken_lab.py").write_text('raise ImportError("no such lab library: lablib")\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("broken_lab", None)
    _one_line_config_error(lambda: build_controllers(_robot(framework={"controller": {"component": name}})),
                           *fragments)


@pytest.mark.parametrize("table,fragments", [
    ({"component": "pd", "k_i": 1.0}, ["segment 0: controller 'pd': unknown parameter(s) k_i",
                                        "known: k_p, k_d_s, precompensation"]),
    ({"component": "p", "k_p": "ten"}, ["segment 0: controller 'p': k_p must be", "got 'ten' (str)"]),
    ({"component": "p", "k_p": True}, ["k_p must be", "(bool)"]),
    ({"component": "p", "k_p": 100.0}, ["segment 0: controller 'p': ValidationError", "unstable"]),
    ({"component": "p", "precompensation": "magic"}, ["precompensation must be one of"]),
    ({"component": "component_helpers:Sleeper", "sleep_s": "long"}, ["sleep_s must be float"]),
])
def test_a_bad_parameter_is_one_line_naming_segment_component_and_parameter(table, fragments):
    _one_line_config_error(lambda: build_controllers(_robot(framework={"controller": table})), *fragments)


def test_a_bad_table_in_the_robot_file_is_refused_when_read():
    """component must be a non-empty string; parameters are scalars or arrays; the table is a table."""
    for fw, fragment in ((["p"], "framework.controller must be a table"),
                         ({"component": 3}, "framework.controller.component must be"),
                         ({"component": "p", "k_p": {"a": 1}}, "framework.controller.k_p must be")):
        _one_line_config_error(lambda: _robot(framework={"controller": fw}), fragment)
    _one_line_config_error(lambda: _robot(segments={1: {"controller": "pd"}}), "segment 1: controller must be a table")


def test_legacy_keys_keep_their_meaning():
    """No component named: p with framework.k_p; k_d_s > 0 means pd with it, as before components."""
    assert [s.name for s in controller_specs(paper_demo())] == ["p"] * 4
    robot = _robot(framework={"k_p": 8.0, "k_d_s": 0.02})
    hosted = build_controllers(robot)
    assert {h.name for h in hosted.values()} == {"pd"}
    law = hosted[0].component._law
    assert law.k_p[0, 0] == 8.0 and law.k_d[0, 0] == 0.02
    _one_line_config_error(lambda: build_controllers(_robot(framework={"k_d_s": 0.02, "controller": {"component": "p"}})),
                           "framework.k_d_s = 0.02 is a parameter of pd")


def test_a_segment_overrides_the_robot_wide_component_and_override_wins_over_both():
    robot = _robot(framework={"k_p": 9.0, "controller": {"component": "pd", "k_d_s": 0.01}},
                   segments={2: {"controller": {"component": "p", "k_p": 7.0}}, 3: {"controller": {"k_d_s": 0.03}}})
    specs = controller_specs(robot)
    assert [(s.name, s.params) for s in specs] == [("pd", {"k_d_s": 0.01}), ("pd", {"k_d_s": 0.01}),
                                                   ("p", {"k_p": 7.0}), ("pd", {"k_d_s": 0.03})]
    hosted = build_controllers(robot)
    assert hosted[0].component._law.k_p[0, 0] == 9.0 and hosted[2].component._law.k_p[0, 0] == 7.0
    assert [s.name for s in controller_specs(robot, override="p")] == ["p"] * 4
    assert [s.params for s in controller_specs(robot, override="pd")] == [{"k_d_s": 0.01}] * 4


def test_controller_tables_round_trip_through_to_dict():
    robot = _robot(framework={"controller": {"component": "pd", "k_d_s": 0.01, "k_p": [[9.0, 0.0], [0.0, 9.0]]}},
                   segments={1: {"controller": {"component": "p"}}})
    again = robot_from_dict(robot.to_dict())
    assert again.to_dict() == robot.to_dict() and again.controller == robot.controller
    assert "controller" not in paper_demo().to_dict()["framework"]
    assert "controller" not in paper_demo().to_dict()["segments"][0]


@pytest.mark.parametrize("k_p,k_d", [(10.0, 0.0), (10.0, 0.02), ([[8.0, 1.0], [-1.0, 9.0]], 0.01)])
def test_the_builtin_components_are_the_controller_law_step_for_step(k_p, k_d):
    """p and pd through step_command give what ClarkeController.step_one gives, bit for bit."""
    rng = np.random.default_rng(21)
    robot = _robot(framework={"controller": {"component": "pd", "k_p": k_p, "k_d_s": k_d}})
    hosted = build_controllers(robot, [0])[0]
    law = ClarkeController(k_p, 0.2, 0.01, k_d=k_d)
    for k in range(60):
        d, v, a, m = (tuple(rng.normal(0, 0.005, 2)) for _ in range(4))
        assert step_command(hosted, Desired(d, v, a), m, k * 0.01) == law.step_one(d, v, a, m)


@pytest.mark.parametrize("cls,kind", [("Raiser", "raised"), ("NanReturner", "non_finite"), ("WrongShape", "shape")])
def test_a_failing_step_is_a_component_error_naming_segment_and_component(cls, kind):
    robot = _robot(segments={1: {"controller": {"component": f"component_helpers:{cls}"}}})
    hosted = build_controllers(robot, [1])[1]
    with pytest.raises(ComponentError) as info:
        step_command(hosted, Desired((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)), (0.0, 0.0), 0.0)
    assert info.value.kind == kind and f"segment 1: controller 'component_helpers:{cls}'" in str(info.value)


def test_results_that_are_not_two_numbers_are_shape_errors():
    class Returns:
        def __init__(self, value):
            self.value = value

        def step(self, *args):
            return self.value

    for value in (None, 1.0, "ab", (True, 0.0), np.zeros((2, 2)), [0.0]):
        hosted = components.HostedController("x", Returns(value), components.controller_context(paper_demo(), 0))
        with pytest.raises(ComponentError) as info:
            step_command(hosted, Desired(*((0.0, 0.0),) * 3), (0.0, 0.0), 0.0)
        assert info.value.kind == "shape", value
    ok = components.HostedController("x", Returns(np.array([1.0, math.pi])), components.controller_context(paper_demo(), 0))
    assert step_command(ok, None, None, 0.0) == (1.0, math.pi)


@pytest.mark.parametrize("k_d_s", [0.0, 0.02])
def test_simulate_through_the_components_is_the_batched_controller_of_before(k_d_s):
    """clarke simulate's per-segment component calls give exactly the commands of ClarkeController.step
    over all segments at once (the offline loop before components), on the same desired and measured."""
    from common.simulation import plan_demo_motion, simulate

    robot = _robot(framework={"k_d_s": k_d_s})
    res = simulate(robot, plan_demo_motion(robot, 5), 5)
    batched = ClarkeController(robot.framework.k_p, robot.plant.time_constant_s, robot.framework.sample_time_s,
                               k_d=k_d_s, segments=len(robot.segments))
    expected = np.array([batched.step(res.desired_position[k], res.desired_velocity[k], res.desired_acceleration[k],
                                      res.measured_position[k]) for k in range(len(res.time_s))])
    assert np.array_equal(res.command, expected)
