"""The bridge's per-sample fast paths give exactly what the general functions give (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import ValidationError
from robot_bridge.clarke_can.can_ids import Kind, frame_id
from robot_bridge.clarke_can.e2e import AliveCounters, E2EChecker, e2e_crc, e2e_crc_from, id_crc_state
from robot_bridge.clarke_can.frames import (CommandPacker, FeedbackStatus, accepted_feedback_position_m, decode, pack_command,
                                 pack_feedback)


@pytest.mark.parametrize("robot_id", [None, 0, 7, 255])
def test_the_crc_from_an_ids_start_state_is_the_frames_crc(robot_id):
    rng = np.random.default_rng(1)
    for kind in (Kind.COMMAND, Kind.FEEDBACK, Kind.HEARTBEAT):
        for segment in (0, 5, 15):
            ident = frame_id(kind, segment, int(rng.integers(16)), robot_id)
            for length in (1, 3, 7, 63):
                payload = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
                assert e2e_crc_from(id_crc_state(ident), payload) == e2e_crc(ident, payload)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 16])
@pytest.mark.parametrize("fd", [False, True])
@pytest.mark.parametrize("robot_id", [None, 3])
def test_the_packer_gives_pack_commands_frames_byte_for_byte(n, fd, robot_id):
    rng = np.random.default_rng(n)
    packer = CommandPacker(9, n, fd=fd, robot_id=robot_id)
    mine, theirs = AliveCounters(), AliveCounters()
    for round_ in range(40):    # through several counter wraps
        targets = rng.normal(0.0, 0.02, n)        # some beyond +-32.767 mm: saturated
        targets[rng.integers(n)] = [0.0, 1e-6 * 2.5, -1e-6 * 2.5, 5.0, -5.0][round_ % 5]   # ties and far out
        frames, saturated = packer.pack(targets, mine)
        expected, expected_saturated = pack_command(9, targets, theirs, fd=fd, robot_id=robot_id)
        assert frames == expected
        assert saturated == bool(expected_saturated.any())


def test_the_packer_refuses_what_pack_command_refuses_and_draws_no_counter():
    packer = CommandPacker(0, 5)
    counters = AliveCounters()
    for bad in ([0.0, 0.0, math.nan, 0.0, 0.0], [0.0, math.inf, 0.0, 0.0, 0.0]):
        with pytest.raises(ValidationError, match=r"targets_m\[\d\] must be finite"):
            packer.pack(bad, counters)
        with pytest.raises(ValidationError):
            pack_command(0, bad, AliveCounters())
    with pytest.raises(ValidationError, match="must have 5 entries, got 4"):   # the segment's joint count
        packer.pack([0.0] * 4, counters)
    frames, _ = packer.pack([0.0] * 5, counters)
    assert [f.data[1] & 0xF for f in frames] == [0, 0]      # the failed calls drew nothing


def test_an_accepted_feedback_frames_position_is_decodes():
    checker = E2EChecker()
    for k, position in enumerate((0.0, 1e-6, -1e-6, 0.0123456, -0.032768, 0.032767, 0.05)):
        frame = pack_feedback(2, 4, position, FeedbackStatus(0), k % 15)
        assert checker.check(frame, float(k)) == ("initial" if k == 0 else "ok")
        assert accepted_feedback_position_m(frame) == decode(frame).position_m


def test_the_checker_classifies_as_before_with_its_id_cache_full(monkeypatch):
    import robot_bridge.clarke_can.e2e as e2e
    monkeypatch.setattr(e2e, "_ID_CACHE", 3)     # cleared every few ids: the verdicts stay the same
    checker = E2EChecker()
    for k in range(30):
        good = pack_feedback(k % 7, 1, 0.001, FeedbackStatus(0), (k // 7) % 15)
        assert checker.check(good, float(k)) == ("initial" if k < 7 else "ok")
        bad = type(good)(good.arbitration_id, bytes((good.data[0] ^ 1,)) + good.data[1:])
        assert checker.check(bad, float(k)) == "crc"
        assert checker.check(type(good)(good.arbitration_id, good.data[:3]), float(k)) == "bad_length"


@pytest.mark.parametrize("psi", [None, [0.0, 1.0, 2.5, 4.0], [0.0, 2.0, 4.0, 4.5, 5.0, 6.0]])
def test_the_float_encoder_and_decoder_are_the_layouts(psi):
    from common.layout import JointLayout, float_decoder, float_encoder
    layout = JointLayout.symmetric(5, 0.01) if psi is None else JointLayout(psi, 0.012)
    rng = np.random.default_rng(3)
    for _ in range(20):
        rho, clarke = rng.normal(0, 0.003, layout.n), rng.normal(0, 0.003, 2)
        np.testing.assert_allclose(float_encoder(layout)(list(rho)), layout.clarke_from_joints(rho), rtol=1e-12,
                                   atol=1e-17)
        np.testing.assert_allclose(float_decoder(layout)(tuple(clarke)), layout.joints_from_clarke(clarke),
                                   rtol=1e-12, atol=1e-17)
