"""PX4 commander state machine and SET_ATTITUDE_TARGET decoding (pure logic, no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.px4.commander import (
    HOLD,
    MANUAL,
    OFFBOARD,
    POSCTL,
    Commander,
    FlightMode,
    MavResult,
    PreArmInputs,
    SetpointError,
    decode_attitude_target,
)

READY = PreArmInputs(estimator_ready=True, inside_tank=True)
Q = np.array([1.0, 0.0, 0.0, 0.0])


def _setpoint(t: float, mask: int = 0x07, thrust: float = 0.3):
    return decode_attitude_target(mask, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), thrust, None, t)


def test_custom_mode_encoding_round_trips():
    assert OFFBOARD.custom_mode == 6 << 16
    assert HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert FlightMode.from_custom_mode(HOLD.custom_mode) == HOLD
    assert HOLD.name == "AUTO.LOITER" and OFFBOARD.name == "OFFBOARD"
    assert FlightMode(99).name.startswith("UNKNOWN")


def test_heartbeat_fields_follow_arming_and_mode():
    c = Commander()
    assert c.base_mode() & 1 and not c.base_mode() & 128
    assert c.system_status() == 3
    assert c.arm(1.0, 0.0, READY, 0.0, Q).result is MavResult.ACCEPTED
    assert c.base_mode() & 128 and c.system_status() == 4
    c.receive_setpoint(_setpoint(0.0))
    assert c.set_mode(1, 6, 0, 0.0, Q).result is MavResult.ACCEPTED
    assert c.base_mode() & (4 | 8 | 16) == 4 | 8 | 16


@pytest.mark.parametrize(
    ("prearm", "reason"),
    [
        (PreArmInputs(estimator_ready=False, inside_tank=True), "estimate"),
        (PreArmInputs(estimator_ready=True, inside_tank=False), "outside the tank"),
    ],
)
def test_prearm_failures_deny_arming_unless_forced(prearm, reason):
    c = Commander()
    outcome = c.arm(1.0, 0.0, prearm, 0.0, Q)
    assert outcome.result is MavResult.DENIED and reason in outcome.reason
    assert not c.armed
    assert any("Arming denied" in e for e in c.events)
    assert c.arm(1.0, 21196.0, prearm, 0.0, Q).result is MavResult.ACCEPTED
    assert c.armed


def test_arm_parameter_validation_and_idempotence():
    c = Commander()
    assert c.arm(math.nan, 0.0, READY, 0.0, Q).result is MavResult.DENIED
    assert c.arm(2.0, 0.0, READY, 0.0, Q).result is MavResult.DENIED
    assert c.arm(1.0, math.nan, READY, 0.0, Q).result is MavResult.ACCEPTED
    assert c.arm(1.0, 0.0, READY, 0.0, Q).result is MavResult.ACCEPTED  # already armed
    assert c.arm(0.0, 0.0, READY, 0.0, Q).result is MavResult.ACCEPTED
    assert not c.armed


def test_offboard_needs_a_recent_setpoint():
    c = Commander(offboard_loss_timeout=0.5)
    assert c.set_mode(1, 6, 0, 0.0, Q).result is MavResult.TEMPORARILY_REJECTED
    c.receive_setpoint(_setpoint(1.0))
    assert c.set_mode(1, 6, 0, 1.6, Q).result is MavResult.TEMPORARILY_REJECTED  # stale
    assert c.set_mode(1, 6, 0, 1.4, Q).result is MavResult.ACCEPTED
    assert c.mode == OFFBOARD


def test_modes_unsupported_and_nan_parameters():
    c = Commander()
    assert c.set_mode(0, 4, 3, 0.0, Q).result is MavResult.UNSUPPORTED  # not custom
    assert c.set_mode(1, 42, 0, 0.0, Q).result is MavResult.UNSUPPORTED
    assert c.set_mode(1, 1, math.nan, 0.0, Q).result is MavResult.ACCEPTED  # MAVSDK's NaN
    assert c.mode == MANUAL
    assert c.set_mode(1, 4, 3, 0.0, Q).result is MavResult.ACCEPTED and c.mode == HOLD


@pytest.mark.parametrize(
    ("action", "mode", "armed", "terminated"),
    [
        (0, POSCTL, True, False),
        (5, HOLD, True, False),
        (7, HOLD, False, False),
        (6, HOLD, False, True),
        (99, HOLD, True, False),  # unknown action: PX4 falls back to hold
    ],
)
def test_offboard_loss_applies_the_action_once(action, mode, armed, terminated):
    c = Commander(offboard_loss_timeout=0.5, offboard_loss_action=action)
    c.arm(1.0, 0.0, READY, 0.0, Q)
    c.receive_setpoint(_setpoint(0.0))
    c.set_mode(1, 6, 0, 0.0, Q)
    c.tick(0.5, Q)
    assert c.mode == OFFBOARD  # exactly COM_OF_LOSS_T old: still present
    hold_q = np.array([0.0, 1.0, 0.0, 0.0])
    c.tick(0.51, hold_q)
    assert (c.mode, c.armed, c.terminated) == (mode, armed, terminated)
    assert c.offboard_losses == 1
    np.testing.assert_array_equal(c.hold_quaternion, hold_q)
    c.tick(5.0, Q)
    assert c.offboard_losses == 1
    if terminated:
        assert c.system_status() == 8  # MAV_STATE_FLIGHT_TERMINATION
        assert c.arm(1.0, 0.0, READY, 5.0, Q).result is MavResult.DENIED


def test_disarmed_offboard_has_no_failsafe():
    c = Commander(offboard_loss_timeout=0.5)
    c.receive_setpoint(_setpoint(0.0))
    c.set_mode(1, 6, 0, 0.0, Q)
    c.tick(10.0, Q)
    assert c.mode == OFFBOARD and c.offboard_losses == 0


def test_decode_attitude_target_like_px4_for_a_submarine():
    sp = decode_attitude_target(0x07, (2.0, 0.0, 0.0, 0.0), (9.0, 9.0, 9.0), 0.4, None, 1.0)
    np.testing.assert_allclose(sp.quaternion, [1, 0, 0, 0])
    np.testing.assert_allclose(sp.thrust_body, [0.4, 0.0, 0.0])  # scalar thrust = forward
    assert sp.body_rates is None and sp.received_at == 1.0
    # rates beside an attitude are dropped, as PX4's receiver does
    beside = decode_attitude_target(0x04, (1.0, 0, 0, 0), (0.1, 0.2, 0.3), 2.0, None, 0.0)
    assert beside.body_rates is None
    np.testing.assert_allclose(beside.thrust_body, [1.0, 0.0, 0.0])  # clipped
    reverse = decode_attitude_target(0x07, (1.0, 0, 0, 0), (0, 0, 0), -0.6, None, 0.0)
    np.testing.assert_allclose(reverse.thrust_body, [-0.6, 0.0, 0.0])  # reverse passes
    rates = decode_attitude_target(128 | 0x04, (0.0, 0, 0, 0), (0.1, 0.2, 0.3), 0.2, None, 0.0)
    assert rates.quaternion is None
    np.testing.assert_allclose(rates.body_rates, [0.1, 0.2, 0.0])
    with pytest.raises(SetpointError, match="ignores the attitude and the body rates"):
        decode_attitude_target(128 | 0x02, (0.0, 0, 0, 0), (0.1, 0.2, 0.3), 0.2, None, 0.0)
    body = decode_attitude_target(0x07 | 32, (1.0, 0, 0, 0), (0, 0, 0), 0.9, (0.1, 0.2, -3), 0)
    np.testing.assert_allclose(body.thrust_body, [0.1, 0.2, -1.0])
    rate_only = decode_attitude_target(128, (0.0, 0, 0, 0), (0.5, 0, 0), 0.1, None, 0.0)
    assert rate_only.quaternion is None
    no_throttle = decode_attitude_target(0x07 | 64, (1.0, 0, 0, 0), (0, 0, 0), 0.9, None, 0)
    np.testing.assert_allclose(no_throttle.thrust_body, 0.0)
    with pytest.raises(SetpointError):
        decode_attitude_target(0x07, (math.nan, 0, 0, 0), (0, 0, 0), 0.1, None, 0.0)
    with pytest.raises(SetpointError):
        decode_attitude_target(0x07, (0.0, 0, 0, 0), (0, 0, 0), 0.1, None, 0.0)


def test_protocol_constants_agree_with_pymavlink():
    from pymavlink.dialects.v20 import common as mavlink2

    from sitl.px4 import commander as c

    for name in ("STANDBY", "ACTIVE", "CRITICAL", "FLIGHT_TERMINATION"):
        assert getattr(c, f"MAV_STATE_{name}") == getattr(mavlink2, f"MAV_STATE_{name}")
    for name in ("CUSTOM_MODE_ENABLED", "GUIDED_ENABLED", "STABILIZE_ENABLED", "AUTO_ENABLED"):
        assert getattr(c, f"MODE_FLAG_{name}") == getattr(mavlink2, f"MAV_MODE_FLAG_{name}")
    assert c.MODE_FLAG_SAFETY_ARMED == mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert c.MODE_FLAG_MANUAL_INPUT_ENABLED == mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    prefix = "ATTITUDE_TARGET_TYPEMASK_"
    assert c.TYPEMASK_ROLL_RATE_IGNORE == getattr(mavlink2, prefix + "BODY_ROLL_RATE_IGNORE")
    assert c.TYPEMASK_PITCH_RATE_IGNORE == getattr(mavlink2, prefix + "BODY_PITCH_RATE_IGNORE")
    assert c.TYPEMASK_YAW_RATE_IGNORE == getattr(mavlink2, prefix + "BODY_YAW_RATE_IGNORE")
    assert c.TYPEMASK_THROTTLE_IGNORE == getattr(mavlink2, prefix + "THROTTLE_IGNORE")
    assert c.TYPEMASK_ATTITUDE_IGNORE == getattr(mavlink2, prefix + "ATTITUDE_IGNORE")
    # THRUST_BODY_SET (32) is newer than pymavlink 2.4.50's common.xml: checked by value
    assert c.TYPEMASK_THRUST_BODY_SET == 32
    for result in c.MavResult:
        assert result.value == getattr(mavlink2, f"MAV_RESULT_{result.name}")


def test_custom_modes_decode_with_pymavlinks_px4_table():
    from pymavlink import mavutil

    from sitl.px4.commander import SUPPORTED_MODES

    for mode in SUPPORTED_MODES:
        decoded = mavutil.interpret_px4_mode(1, mode.custom_mode)
        assert decoded == mode.name.removeprefix("AUTO."), mode


def test_attitude_setpoints_use_only_latched_rates_like_uuv_att_control():
    """ω_sp of an attitude setpoint is the last rates-only setpoint's (stale), never its own."""
    c = Commander()
    att = decode_attitude_target(0x00, (1.0, 0, 0, 0), (0.5, 0.5, 0.5), 0.3, None, 0.0)
    c.receive_setpoint(att)
    assert c.setpoint is not None and c.setpoint.body_rates is None
    c.receive_setpoint(decode_attitude_target(128, (0.0, 0, 0, 0), (0.1, -0.2, 0.3), 0, None, 1))
    c.receive_setpoint(att)
    assert c.setpoint.quaternion is not None
    np.testing.assert_allclose(c.setpoint.body_rates, [0.1, -0.2, 0.3])
