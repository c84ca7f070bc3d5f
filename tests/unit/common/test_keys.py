"""Zenoh key expressions built in one place (common/keys.py)."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.errors import ValidationError
from common.keys import (KINDS, ROOT, description_key, external_joints_key, parse_segment_key,
                         segment_key)

# a valid key chunk: any non-empty text without / * ? $ # or space
chunks = st.text(alphabet=st.characters(blacklist_characters="/*?$# ", blacklist_categories=("Cs",)),
                 min_size=1, max_size=20)
segments = st.integers(min_value=0, max_value=10**6)
kinds = st.sampled_from(KINDS)


def test_key_builders_follow_the_documented_layout():
    """segment_key, external_joints_key and description_key spell clarke/<robot>/... as documented."""
    assert ROOT == "clarke"
    assert KINDS == ("goal", "desired", "command", "measured")
    assert segment_key("demo", 0, "goal") == "clarke/demo/0/goal"
    assert segment_key("demo", 3, "measured") == "clarke/demo/3/measured"
    assert external_joints_key("demo", 2, "robotA") == "clarke/demo/2/external/robotA/joints"
    assert description_key("demo") == "clarke/demo/description"


@given(robot=chunks, segment=segments, kind=kinds)
def test_parse_segment_key_inverts_segment_key(robot, segment, kind):
    """parse_segment_key(segment_key(r, s, k)) == (r, s, k) for every valid chunk, index and kind."""
    assert parse_segment_key(segment_key(robot, segment, kind)) == (robot, segment, kind)


@pytest.mark.parametrize("robot", ["", "a/b", "a*", "**", "wh?", "$x", "a#b", "two words", None, 3, b"demo"])
def test_invalid_robot_chunk_is_rejected_by_every_builder(robot):
    """A robot name that is not one key chunk raises ValidationError naming robot and the value."""
    for build in (lambda: segment_key(robot, 0, "goal"), lambda: external_joints_key(robot, 0, "src"),
                  lambda: description_key(robot)):
        with pytest.raises(ValidationError) as info:
            build()
        assert "robot must be a non-empty key chunk" in str(info.value)
        assert repr(robot) in str(info.value)


@pytest.mark.parametrize("source", ["", "a/b", "*", "x y"])
def test_invalid_source_chunk_is_rejected(source):
    """An external source name that is not one key chunk raises ValidationError naming source."""
    with pytest.raises(ValidationError, match="source must be a non-empty key chunk"):
        external_joints_key("demo", 0, source)


@pytest.mark.parametrize("segment", [-1, 1.0, "0", True, None])
def test_invalid_segment_index_is_rejected(segment):
    """A segment that is not an integer >= 0 (bools included) raises ValidationError naming segment."""
    with pytest.raises(ValidationError, match=f"segment must be an integer >= 0, got {segment!r}"):
        segment_key("demo", segment, "goal")
    with pytest.raises(ValidationError, match="segment must be an integer"):
        external_joints_key("demo", segment, "src")


@pytest.mark.parametrize("kind", ["goals", "", "Goal", "external", None])
def test_unknown_kind_is_rejected(kind):
    """A kind outside KINDS raises ValidationError naming kind and the value."""
    with pytest.raises(ValidationError, match=f"kind must be one of .*got {kind!r}"):
        segment_key("demo", 0, kind)


@pytest.mark.parametrize("key", [
    "clarke/demo/0", "clarke/demo/0/goal/x", "zenoh/demo/0/goal", "clarke/demo/x/goal",
    "clarke/demo/-1/goal", "clarke/demo/0/goals", "clarke/demo/description",
    "clarke/demo/0/external/a/joints", "", "clarke/demo/1.0/goal",
])
def test_parse_segment_key_rejects_other_keys(key):
    """Keys that are not clarke/<robot>/<segment>/<kind> raise ValidationError quoting the key."""
    with pytest.raises(ValidationError, match="not a segment key"):
        parse_segment_key(key)


@pytest.mark.parametrize("key", ["clarke//0/goal", "clarke/two words/0/goal", "clarke/a*/1/command"])
def test_parse_segment_key_rejects_invalid_robot_chunk(key):
    """parse_segment_key rejects a robot chunk that segment_key would refuse to build."""
    with pytest.raises(ValidationError):
        parse_segment_key(key)


def test_parse_segment_key_raises_validation_error_for_unicode_digit_segment():
    """A segment chunk of a non-decimal Unicode digit raises ValidationError, the documented type."""
    with pytest.raises(ValidationError):
        parse_segment_key("clarke/demo/\u00b2/goal")


@pytest.mark.parametrize("key", ["clarke/demo/01/goal", "clarke/demo/\u0661/goal"])
def test_parse_segment_key_accepts_only_keys_segment_key_builds(key):
    """parse_segment_key either rejects a key or returns parts that segment_key turns back into it."""
    try:
        parts = parse_segment_key(key)
    except ValidationError:
        return
    assert segment_key(*parts) == key


def test_patterns_follow_the_documented_layout():
    """segment_pattern, robot_pattern, liveliness_pattern and stats_pattern are key expressions of one robot."""
    from common.keys import liveliness_pattern, robot_pattern, segment_pattern, stats_pattern

    assert segment_pattern("demo", "measured") == "clarke/demo/*/measured"
    assert robot_pattern("demo") == "clarke/demo/**"
    assert liveliness_pattern("demo") == "clarke/demo/live/**"
    assert stats_pattern("demo") == "clarke/demo/stats/**"
    with pytest.raises(ValidationError, match="kind must be one of"):
        segment_pattern("demo", "joints")
    for build in (lambda: segment_pattern("a/b", "goal"), lambda: robot_pattern("*")):
        with pytest.raises(ValidationError, match="robot must be a non-empty key chunk"):
            build()


@given(robot=chunks, service=chunks, segments=st.lists(segments, max_size=6), instance=chunks)
def test_parse_liveliness_key_inverts_liveliness_key(robot, service, segments, instance):
    """parse_liveliness_key(liveliness_key(r, s, c, i)) == (r, s, c, i); expand_segments inverts compact_segments."""
    from common.keys import compact_segments, expand_segments, liveliness_key, parse_liveliness_key

    compact = compact_segments(segments)
    assert parse_liveliness_key(liveliness_key(robot, service, compact, instance)) == (robot, service, compact,
                                                                                       instance)
    assert expand_segments(compact) == sorted(set(segments))


@pytest.mark.parametrize("key", [
    "clarke/demo/live/planner/0-3", "clarke/demo/live/planner/0-3/host-1-ab/x", "zenoh/demo/live/planner/0-3/h",
    "clarke/demo/stats/planner/0-3/h", "clarke/demo/live//0-3/h", "clarke//live/planner/0-3/h",
    "clarke/demo/live/planner/0-3/*", "clarke/demo/live/planner/**/h", "", "clarke/demo/0/goal",
])
def test_parse_liveliness_key_rejects_other_keys(key):
    """Keys that are not clarke/<robot>/live/<service>/<segments>/<instance> raise ValidationError quoting the key."""
    from common.keys import parse_liveliness_key

    with pytest.raises(ValidationError, match="not a liveliness key"):
        parse_liveliness_key(key)


def test_expand_segments_examples():
    from common.keys import expand_segments

    assert expand_segments("none") == []
    assert expand_segments("0-3") == [0, 1, 2, 3]
    assert expand_segments("0_2") == [0, 2]
    assert expand_segments("0-1_4_6-7") == [0, 1, 4, 6, 7]
