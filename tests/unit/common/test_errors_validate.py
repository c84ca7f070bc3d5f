"""The exception tree (common/errors.py) and the shared input checks (common/validate.py)."""

import numpy as np
import pytest

from common import validate
from common.errors import ClarkeError, ConfigError, LayoutError, SchemaError, ValidationError
from common.clarke import clarke_from_joints, joints_from_clarke, modulus_from_joints
from common.sampler import sample_clarke
from common.trajectory import path_primitive


def test_exception_tree_matches_the_documented_hierarchy():
    """ValidationError, SchemaError, ConfigError derive from ClarkeError and ValueError; LayoutError from ValidationError."""
    for cls in (ValidationError, SchemaError, ConfigError):
        assert issubclass(cls, ClarkeError) and issubclass(cls, ValueError)
    assert issubclass(LayoutError, ValidationError)
    assert not issubclass(ConfigError, ValidationError) and not issubclass(SchemaError, ValidationError)
    assert issubclass(ClarkeError, Exception) and not issubclass(ClarkeError, ValueError)


def test_schema_error_message_is_reason_then_detail():
    """str(SchemaError(reason, detail)) is 'reason: detail'."""
    assert str(SchemaError("non_finite", "field 'position'[0] must be finite, got nan")) == \
        "non_finite: field 'position'[0] must be finite, got nan"


@pytest.mark.parametrize("call, message", [
    (lambda: validate.positive("v_max", -0.01, "segment 2: "), "segment 2: v_max must be > 0, got -0.01"),
    (lambda: validate.positive("v_max", 0), "v_max must be > 0, got 0"),
    (lambda: validate.positive("v_max", np.nan), "v_max must be finite, got nan"),
    (lambda: validate.positive("v_max", True), "v_max must be a number, got True"),
    (lambda: validate.positive("v_max", "fast"), "v_max must be a number, got 'fast'"),
    (lambda: validate.positive("v_max", None), "v_max must be a number, got None"),
    (lambda: validate.non_negative("t_user", -1e-9), "t_user must be >= 0, got -1e-09"),
    (lambda: validate.non_negative("t_user", -np.inf), "t_user must be finite, got -inf"),
    (lambda: validate.joint_count(2, "segment 0: "), "segment 0: n must be >= 3 joints, got 2"),
    (lambda: validate.joint_count(3.0), "n must be an integer number of joints, got 3.0"),
    (lambda: validate.joint_count(True), "n must be an integer number of joints, got True"),
    (lambda: validate.finite_array("rho", [[0.0, 1.0], [np.inf, 0.0]]), "rho must be finite, got inf at index (1, 0)"),
    (lambda: validate.finite_array("rho", np.nan), "rho must be finite, got nan at index ()"),
    (lambda: validate.finite_array("rho", ["a", "b"]), "rho must be numeric, got ['a', 'b']"),
    (lambda: validate.finite_array("rho", [1.0, 2.0], last_dim=3), "rho must have shape (..., 3), got (2,)"),
    (lambda: validate.finite_array("rho", 1.0, last_dim=3), "rho must have shape (..., 3), got ()"),
    (lambda: validate.finite_array("rho", [1.0, 2.0], min_last=3),
     "rho must have at least 3 entries on its last axis, got shape (2,)"),
])
def test_validation_messages_name_segment_parameter_and_value(call, message):
    """Each check raises ValidationError with exactly the documented 'where + name + rule + value' message."""
    with pytest.raises(ValidationError) as info:
        call()
    assert str(info.value) == message


def test_valid_values_pass_through_converted():
    """Valid inputs are returned as float, int or float64 arrays."""
    assert validate.positive("x", 2) == 2.0 and isinstance(validate.positive("x", 2), float)
    assert validate.non_negative("x", 0) == 0.0
    assert validate.joint_count(np.int64(5)) == 5 and type(validate.joint_count(np.int64(5))) is int
    arr = validate.finite_array("x", [1, 2, 3], last_dim=3, min_last=2)
    assert arr.dtype == np.float64 and arr.tolist() == [1.0, 2.0, 3.0]


# --- the math API's bad-input edges (issue 14, item 5) -----------------------------------------

@pytest.mark.parametrize("call,words", [
    (lambda: clarke_from_joints("abc"), "rho must be numeric"),
    (lambda: clarke_from_joints([[0.0, 1.0, -1.0], [1.0, 2.0]]), "rho must be a regular array of numbers"),
    (lambda: clarke_from_joints(np.array([1j, 0.0, -1j])), "rho must be real, got complex"),
    (lambda: clarke_from_joints([True, False, True]), "rho must be numbers, got booleans"),
    (lambda: joints_from_clarke(np.array([1e-3j, 0.0]), 3), "rho_bar must be real"),
    (lambda: path_primitive(np.inf), "tau must be finite"),
    (lambda: path_primitive(-np.inf), "tau must be finite"),
    (lambda: sample_clarke(np.random.default_rng(0), 3, phi_max=1.0, theta_max=3.5, distance_m=0.01),
     r"theta_max must be in \[0, pi\]"),
    (lambda: sample_clarke(np.random.default_rng(0), -2, phi_max=1.0, theta_max=1.0, distance_m=0.01),
     "count must be a non-negative integer"),
    (lambda: modulus_from_joints([0.003, 0.0, 0.0]), r"rho must sum to zero \(eq. \(3\)\)"),
])
def test_bad_input_at_the_math_edges_names_the_parameter(call, words):
    with pytest.raises(ValidationError, match=words):
        call()


def test_modulus_projects_the_common_mode_when_asked_and_then_agrees_with_the_transform():
    """Joint values of a robot (the decoder's range) plus a common-mode offset: projected, eq. (13) holds again."""
    rho_bar = np.array([0.004, -0.0015])
    rho = joints_from_clarke(rho_bar, 5) + 0.002
    projected = modulus_from_joints(rho, project=True)
    assert projected == pytest.approx(np.hypot(*rho_bar), rel=1e-12)
    assert projected == pytest.approx(np.hypot(*clarke_from_joints(rho)), rel=1e-12)
    assert modulus_from_joints(rho - 0.002) == pytest.approx(projected, rel=1e-12)
