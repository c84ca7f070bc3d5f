"""clarke export --foxglove: the exported file read back with the mcap reader and the schemas' decoders."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from common.kinematics import chain_shape
from common.robot import paper_demo
from common.simulation import plan_demo_motion, simulate
from foxglove_decode import decoder
from recordings.foxglove_export import export_foxglove
from recordings.recording import read_recording, write_simulation
from services.foxglove_view import quaternion

TOLERANCE_M = 1e-4


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fg")
    robot = paper_demo()
    res = simulate(robot, plan_demo_motion(robot, 0), 0, closed_loop=True, settle_s=0.5)
    write_simulation(tmp / "run.mcap", res, {"loop": "closed", "source": "test"})
    summary = export_foxglove(tmp / "run.mcap", tmp / "run.foxglove.mcap")
    with open(tmp / "run.foxglove.mcap", "rb") as f:
        reader = make_reader(f)
        info = reader.get_summary()
        decoders = {cid: decoder(info.schemas[ch.schema_id].name, info.schemas[ch.schema_id].encoding,
                                 info.schemas[ch.schema_id].data)
                    for cid, ch in info.channels.items() if ch.schema_id}
        messages = [(ch.topic, m.log_time, decoders[ch.id](m.data)) for _, ch, m in reader.iter_messages()]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return robot, read_recording(tmp / "run.mcap"), summary, info, messages, metadata


def test_every_channel_has_a_schema_and_every_message_decodes(exported):
    robot, _, summary, info, messages, _ = exported
    assert all(ch.schema_id for ch in info.channels.values()), [ch.topic for ch in info.channels.values() if not ch.schema_id]
    assert len(messages) == info.statistics.message_count > 0
    topics = {t for t, _, _ in messages}
    for s in range(len(robot.segments)):
        assert {f"/clarke/S{s}/{k}" for k in ("goal", "desired", "command", "measured")} <= topics
        assert {f"/joints/S{s}/{k}" for k in ("desired", "command", "measured")} | {f"/tracking_error/S{s}"} <= topics
    assert {"/scene", "/tf"} <= topics
    assert summary.skipped == {} and summary.scenes > 100


def test_the_log_times_are_the_message_stamps(exported):
    _, rec, _, _, messages, _ = exported
    measured = rec.stream(0, "measured")
    logged = [(log_time, m) for t, log_time, m in messages if t == "/clarke/S0/measured"]
    assert [lt for lt, _ in logged] == measured.stamp_ns.tolist()
    assert all(m["stamp"] == lt for lt, m in logged)
    np.testing.assert_allclose([[m["re"], m["im"]] for _, m in logged], measured["position"], atol=0)


def test_the_scene_matches_the_kinematics_of_the_recorded_measured_state(exported):
    """Every scene's measured line strips and tip transforms, against common.kinematics at the recorded state."""
    robot, rec, _, _, messages, _ = exported
    S = len(robot.segments)
    streams = [rec.stream(s, "measured") for s in range(S)]
    d = [seg.reference_distance_m for seg in robot.segments]
    length = [seg.length_m for seg in robot.segments]
    tf = {lt: m for t, lt, m in messages if t == "/tf"}
    checked = 0
    for topic, log_time, scene in messages:
        if topic != "/scene":
            continue
        rho = np.zeros((S, 2))
        for s, st in enumerate(streams):       # the newest recorded measurement at or before the scene
            i = np.searchsorted(st.stamp_ns, log_time, side="right") - 1
            if i >= 0:
                rho[s] = st["position"][i]
        points, tips = chain_shape(rho, d, length, 20)
        lines = {e["id"]: e for e in scene["entities"]}
        for s in range(S):
            strip = np.array([[p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0)]
                              for p in lines[f"measured/S{s}"]["lines"][0]["points"]])
            assert np.abs(strip - points[s]).max() < TOLERANCE_M, (log_time, s)
            frame = next(t for t in tf[log_time]["transforms"] if t["child_frame_id"] == f"S{s}_tip")
            tr = frame["translation"]
            assert np.abs([tr.get("x", 0.0), tr.get("y", 0.0), tr.get("z", 0.0)] - tips[s][:3, 3]).max() < TOLERANCE_M
            q = frame["rotation"]
            expect = quaternion(tips[s][:3, :3])
            got = [q.get(k, 0.0) for k in ("x", "y", "z", "w")]
            assert min(np.abs(np.subtract(got, expect)).max(), np.abs(np.add(got, expect)).max()) < 1e-6
        checked += 1
    assert checked > 100


def test_the_robot_description_goes_along(exported):
    robot, _, _, _, _, metadata = exported
    assert "clarke.robot" in metadata and robot.name in metadata["clarke.robot"]["description"]


def test_quaternion_round_trips_every_branch():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x, y, z, w = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        got = np.array(quaternion(R))
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9


def test_the_shipped_layout_is_current_and_names_only_exported_channels(exported):
    import json

    from recordings import foxglove_layout

    assert foxglove_layout.SHIPPED.read_text() == foxglove_layout.text(), \
        "docs/foxglove/clarke-layout.json is out of date: run python -m recordings.foxglove_layout"
    _, _, _, info, _, _ = exported
    topics = {ch.topic for ch in info.channels.values()}
    named = set()

    def walk(node):
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("value", "topicPath") and isinstance(value, str):
                    named.add(value.split(".")[0])
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)
    layout = json.loads(foxglove_layout.SHIPPED.read_text())
    walk(layout)
    named |= set(layout["content"]["items"][0]["content"]["config"]["topics"])
    # /status carries the services' stats: a networked recording has them, a simulation has none.
    assert "/status" in named and named - {"/status"} <= topics, named - topics


def test_malformed_messages_are_skipped_and_counted(tmp_path):
    from common import schema
    from services.recording_writer import McapRecorder

    robot = paper_demo()
    with McapRecorder(tmp_path / "run.mcap", robot, {"source": "test"}) as rec:
        for i in range(10):
            rec.write("clarke/demo/0/measured", 1_000 + i,
                      schema.encode("measured", i, 1_000 + i, position=[0.001, 0.0], joints=[0.0] * 5))
        rec.write("clarke/demo/0/measured", 2_000, b"\xc1garbage")
        rec.write("clarke/demo/1/desired", 2_001, schema.encode("desired", 0, 2_001, position=[float("nan"), 0.0],
                                                               velocity=[0.0, 0.0], acceleration=[0.0, 0.0]))
        rec.write("clarke/demo/stats/bridge/x", 2_002, b"\x93\x01\x02")
    summary = export_foxglove(tmp_path / "run.mcap", tmp_path / "out.mcap")
    assert summary.messages == 10
    assert sum(summary.skipped.values()) == 3 and "stats" in summary.skipped, summary.skipped
    assert "skipped 3" in summary.line()


def test_a_missing_recording_is_one_clear_error(tmp_path):
    from common.errors import ClarkeError

    with pytest.raises(ClarkeError, match="no such recording"):
        export_foxglove(tmp_path / "none.mcap", tmp_path / "out.mcap")


def test_the_scene_shows_the_obstacles_and_the_planned_path_through_every_waypoint(tmp_path):
    """A via-point planner's path and two obstacles of the robot file: the scene's obstacle spheres are the
    robot file's, and its planned tip path passes through the tip of every waypoint (common.path_motion.tip_path)."""
    import copy

    from common.path_motion import tip_path
    from common.robot import robot_from_dict

    data = copy.deepcopy(paper_demo().to_dict())
    data["obstacles"] = [{"center_m": [0.05, 0.0, 0.2], "radius_m": 0.01}, {"center_m": [-0.1, 0.1, 0.1],
                                                                           "radius_m": 0.02}]
    robot = robot_from_dict(data)
    motion = plan_demo_motion(robot, 1, planner="component_helpers:ViaPlanner")
    res = simulate(robot, motion, 1, closed_loop=True, settle_s=0.2)
    write_simulation(tmp_path / "run.mcap", res, {"loop": "closed", "source": "test"})
    export_foxglove(tmp_path / "run.mcap", tmp_path / "run.foxglove.mcap")
    with open(tmp_path / "run.foxglove.mcap", "rb") as f:
        reader = make_reader(f)
        info = reader.get_summary()
        scene_channel = next(cid for cid, ch in info.channels.items() if ch.topic == "/scene")
        decode = decoder(info.schemas[info.channels[scene_channel].schema_id].name, "protobuf",
                         info.schemas[info.channels[scene_channel].schema_id].data)
        last = [decode(m.data) for _, ch, m in reader.iter_messages() if ch.id == scene_channel][-1]
    entities = {e["id"]: e for e in last["entities"]}
    spheres = entities["obstacles"]["spheres"]
    assert [[s["pose"]["position"].get(a, 0.0) for a in "xyz"] for s in spheres] == [[0.05, 0.0, 0.2], [-0.1, 0.1, 0.1]]
    assert [s["size"]["x"] for s in spheres] == [0.02, 0.04]
    path = np.array([[p.get(a, 0.0) for a in "xyz"] for p in entities["plan/tip_path"]["lines"][0]["points"]])
    legs = motion.trajectory.legs
    want = tip_path(robot, motion.starts, [leg.goals for leg in legs])
    np.testing.assert_allclose(path, want, atol=1e-12)
    assert entities["plan/tip_path"]["metadata"][0]["value"] == "2"
