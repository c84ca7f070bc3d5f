"""The drive table of the CANopen protocol: node ids, counts <-> metres, errors (common/drives.py)."""

import pytest

from common.drives import INT32_MAX, JointDrive, drives_from_dict, robot_drives
from common.errors import ConfigError, ValidationError
from common.robot import paper_demo, robot_from_dict


def _robot(*segments):
    return robot_from_dict({"robot": {"name": "t"}, "segments": list(segments)})


def test_default_node_ids_are_consecutive_from_one_base_segment_first():
    drives = robot_drives(paper_demo(4))
    assert [d.node_id for d in drives] == list(range(1, 21))
    assert (drives[7].segment, drives[7].joint, drives[7].node_id) == (1, 2, 8)


def test_default_ids_count_the_joints_below_for_uneven_layouts():
    robot = _robot({"n": 3, "length_m": 0.1}, {"n": 6, "length_m": 0.1}, {"n": 4, "length_m": 0.1})
    ids = [(d.segment, d.joint, d.node_id) for d in robot_drives(robot)]
    assert ids[3] == (1, 0, 4) and ids[9] == (2, 0, 10) and ids[-1] == (2, 3, 13)


def test_counts_map_with_polarity_offset_and_back():
    d = JointDrive(0, 0, 1, counts_per_m=2e6, polarity=-1, offset_counts=1000, following_error_window_m=0.01)
    assert d.counts(0.0) == 1000
    assert d.counts(0.001) == 1000 - 2000
    assert d.counts(-0.0025) == 1000 + 5000
    for rho in (0.0, 0.0123, -0.004):
        assert d.metres(d.counts(rho)) == pytest.approx(rho, abs=0.5 / 2e6)
    assert d.following_error_window_counts == 20000


def test_a_target_beyond_int32_is_an_error_naming_the_node():
    d = JointDrive(2, 4, 15, counts_per_m=1e9, polarity=1, offset_counts=INT32_MAX - 10, following_error_window_m=0.01)
    with pytest.raises(ValidationError, match=r"S2J4 \(node 15\).*int32"):
        d.counts(1.0)
    with pytest.raises(ValidationError, match="node 15"):
        d.counts(float("nan"))


def test_a_drives_table_per_segment_round_trips_through_to_dict():
    table = {"node_ids": [11, 12, 13], "counts_per_m": [1e6, 2e6, 3e6], "polarity": [1, -1, 1],
             "offset_counts": 5, "following_error_window_m": 0.005}
    robot = _robot({"n": 3, "length_m": 0.1, "drives": table})
    drives = robot_drives(robot)
    assert [d.node_id for d in drives] == [11, 12, 13]
    assert [d.polarity for d in drives] == [1, -1, 1] and drives[2].counts_per_m == 3e6
    again = robot_from_dict(robot.to_dict())
    assert robot_drives(again) == drives


@pytest.mark.parametrize("table, named", [
    ({"node_id": [1, 2, 3]}, "unknown key"),
    ({"node_ids": [0, 2, 3]}, "node_ids"),
    ({"node_ids": [1, 2, 128]}, "node_ids"),
    ({"node_ids": [1, 2]}, "node_ids"),
    ({"node_ids": 4}, "node_ids"),
    ({"counts_per_m": 0}, "counts_per_m"),
    ({"counts_per_m": float("inf")}, "counts_per_m"),
    ({"polarity": [1, 2, 1]}, "polarity"),
    ({"polarity": True}, "polarity"),
    ({"offset_counts": 2 ** 31}, "offset_counts"),
    ({"offset_counts": 1.5}, "offset_counts"),
    ({"following_error_window_m": -1}, "following_error_window_m"),
])
def test_bad_drive_tables_are_refused_naming_the_key(table, named):
    with pytest.raises(ConfigError, match=named):
        drives_from_dict(table, 3, "segment 0: ")


def test_duplicate_node_ids_across_segments_are_refused():
    robot = _robot({"n": 3, "length_m": 0.1},
                   {"n": 3, "length_m": 0.1, "drives": {"node_ids": [7, 8, 3]}})
    with pytest.raises(ConfigError, match="node id 3 is given to both S0J2 and S1J2"):
        robot_drives(robot)


def test_default_ids_beyond_127_ask_for_explicit_ids():
    robot = _robot(*[{"n": 6, "length_m": 0.1}] * 22)
    with pytest.raises(ConfigError, match="beyond 127"):
        robot_drives(robot)
