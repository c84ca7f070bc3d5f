"""Settings.sample_time_for and Settings.robot_id: the expressions the services shared, in one place."""

from dataclasses import replace
from types import SimpleNamespace

from common.config import Settings


def test_sample_time_for_prefers_the_setting_over_the_robot_file():
    robot = SimpleNamespace(framework=SimpleNamespace(sample_time_s=0.01))
    assert Settings().sample_time_for(robot) == 0.01
    assert Settings(sample_time_s=0.002).sample_time_for(robot) == 0.002


def test_robot_id_is_none_for_11_bit_ids_and_the_setting_otherwise():
    assert Settings().robot_id is None
    assert replace(Settings(), can_robot_id=-1).robot_id is None
    assert replace(Settings(), can_robot_id=0).robot_id == 0
    assert replace(Settings(), can_robot_id=255).robot_id == 255
