"""What the vehicle reports: HEARTBEAT and its 1 Hz companions, the streamed state at its
message intervals, the messages sent on request, and STATUSTEXT.

ATTITUDE, ATTITUDE_QUATERNION and LOCAL_POSITION_NED are local NED; ODOMETRY carries the NED
position with body FRD velocity and rates. The position messages wait for the estimate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.model.rotations import to_rotation_matrix
from sitl.px4.commander import Commander, CommandOutcome, MavResult
from sitl.px4.mavlink.onboard import Onboard

MAV_TYPE_SUBMARINE = 12
MAV_AUTOPILOT_PX4 = 12

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_SYSTEM_TIME = 2
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
MSG_ODOMETRY = 331

PX4_VERSION = (1, 15, 0)
"""PX4 release the stand-in claims to be (AUTOPILOT_VERSION.flight_sw_version)."""

CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

SEVERITY_WARNING = 4
SEVERITY_INFO = 6

_SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
)

_STREAMED = (MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED, MSG_ODOMETRY)
_SLOW = (MSG_HEARTBEAT, MSG_SYS_STATUS, MSG_SYSTEM_TIME, MSG_EXTENDED_SYS_STATE)


def send_statustext(mav: Any, severity: int, text: str) -> None:
    """STATUSTEXT through codec ``mav``: ``text`` cut to MAVLink's 50 ASCII characters."""
    mav.statustext_send(severity, text[:50].encode("ascii", errors="replace"))


@dataclass
class _Stream:
    interval: float
    """Wall seconds between sends; math.inf = disabled."""
    default: float
    next_due: float = 0.0


class Telemetry:
    """The messages the vehicle sends on its own and on request, through codec ``mav``.

    The streamed messages start at ``telemetry_rate`` [Hz], the 1 Hz group (HEARTBEAT,
    SYS_STATUS, SYSTEM_TIME, EXTENDED_SYS_STATE) at ``heartbeat_rate`` [Hz], both on the wall
    clock; ``home_deg`` is the (latitude, longitude) [deg] of the local origin.
    """

    def __init__(
        self,
        mav: Any,
        onboard: Onboard,
        commander: Commander,
        *,
        system_id: int,
        telemetry_rate: float,
        heartbeat_rate: float,
        home_deg: tuple[float, float],
    ) -> None:
        self._mav = mav
        self._onboard = onboard
        self._commander = commander
        self._system_id = system_id
        self._home_deg = home_deg
        telemetry = 1.0 / telemetry_rate
        slow = 1.0 / heartbeat_rate
        self._streams: dict[int, _Stream] = {m: _Stream(telemetry, telemetry) for m in _STREAMED}
        self._streams.update({m: _Stream(slow, slow) for m in _SLOW})

    # ------------------------------------------------------------------ streams
    def send_due(self, now: float) -> None:
        """Send every stream due at ``now`` [s, monotonic]."""
        for msg_id, stream in self._streams.items():
            if now < stream.next_due:
                continue
            sender = self.sender(msg_id)
            if sender is not None:
                sender()
            # Keep the phase, but never try to catch up on missed sends.
            following = stream.next_due + stream.interval
            stream.next_due = following if following > now else now + stream.interval
            if math.isinf(stream.interval):
                stream.next_due = math.inf

    def next_due(self) -> float:
        """When [s, monotonic] the next stream is due (math.inf: all disabled)."""
        return min(s.next_due for s in self._streams.values())

    def set_interval(self, msg_id_f: float, interval_us: float) -> CommandOutcome:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, else [us]."""
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us)):
            return CommandOutcome(MavResult.DENIED, "SET_MESSAGE_INTERVAL: non-finite")
        stream = self._streams.get(int(msg_id_f))
        if stream is None:
            return CommandOutcome(MavResult.UNSUPPORTED)
        if interval_us < -1:
            return CommandOutcome(MavResult.DENIED, "SET_MESSAGE_INTERVAL: bad interval")
        if interval_us == -1:
            stream.interval = math.inf
        elif interval_us == 0:
            stream.interval = stream.default
        else:
            stream.interval = max(interval_us * 1e-6, 1e-3)
        stream.next_due = math.inf if math.isinf(stream.interval) else time.monotonic()
        return CommandOutcome(MavResult.ACCEPTED)

    def interval_us(self, msg_id: int) -> int | None:
        """The interval [us] of stream ``msg_id`` (-1 = disabled); None if it is no stream."""
        stream = self._streams.get(msg_id)
        if stream is None:
            return None
        return -1 if math.isinf(stream.interval) else int(stream.interval * 1e6)

    def sender(self, msg_id: int) -> Callable[[], None] | None:
        """What sends message ``msg_id`` now (streamed or on request); None if we have none."""
        senders: dict[int, Callable[[], None]] = {
            MSG_AUTOPILOT_VERSION: self._send_autopilot_version,
            MSG_HOME_POSITION: self._send_home_position,
            MSG_HEARTBEAT: self.send_heartbeat,
            MSG_SYS_STATUS: self._send_sys_status,
            MSG_SYSTEM_TIME: self._send_system_time,
            MSG_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            MSG_ATTITUDE: self._send_attitude_euler,
            MSG_ATTITUDE_QUATERNION: self._send_attitude,
            MSG_LOCAL_POSITION_NED: self._send_local_position,
            MSG_ODOMETRY: self._send_odometry,
        }
        return senders.get(msg_id)

    # ----------------------------------------------------------------- messages
    def _time_boot_ms(self) -> int:
        return int(self._onboard.vehicle_time() * 1000.0) & 0xFFFFFFFF

    def send_heartbeat(self) -> None:
        """HEARTBEAT: type SUBMARINE, autopilot PX4, the commander's modes and status."""
        commander = self._commander
        self._mav.heartbeat_send(
            MAV_TYPE_SUBMARINE,
            MAV_AUTOPILOT_PX4,
            commander.base_mode(),
            commander.mode.custom_mode,
            commander.system_status(),
        )

    def _send_sys_status(self) -> None:
        health = (
            _SENSORS
            if self._onboard.estimator_ready()
            else _SENSORS & ~(mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
        )
        self._mav.sys_status_send(_SENSORS, _SENSORS, health, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0)

    def _send_system_time(self) -> None:
        self._mav.system_time_send(int(time.time() * 1e6), self._time_boot_ms())

    def _send_extended_sys_state(self) -> None:
        landed = (
            mavlink2.MAV_LANDED_STATE_IN_AIR
            if self._commander.armed
            else mavlink2.MAV_LANDED_STATE_ON_GROUND
        )
        self._mav.extended_sys_state_send(mavlink2.MAV_VTOL_STATE_UNDEFINED, landed)

    def _send_attitude(self) -> None:
        state = self._onboard.state
        q = [float(x) for x in state.quaternion]
        w = [float(x) for x in state.angular_velocity]
        self._mav.attitude_quaternion_send(self._time_boot_ms(), *q, *w)

    def _send_attitude_euler(self) -> None:
        # Euler angles only here, at the edge, for clients that read ATTITUDE (ZYX, rad).
        state = self._onboard.state
        w, x, y, z = (float(c) for c in state.quaternion)
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        rates = [float(c) for c in state.angular_velocity]
        self._mav.attitude_send(self._time_boot_ms(), roll, pitch, yaw, *rates)

    def _send_local_position(self) -> None:
        if not self._onboard.estimator_ready():
            return
        state = self._onboard.state
        p = [float(x) for x in state.position]
        v = [float(x) for x in state.velocity]
        self._mav.local_position_ned_send(self._time_boot_ms(), *p, *v)

    def _send_odometry(self) -> None:
        if not self._onboard.estimator_ready():
            return
        state = self._onboard.state
        q = np.asarray(state.quaternion, dtype=np.float64)
        v_body = to_rotation_matrix(q).T @ np.asarray(state.velocity, dtype=np.float64)
        w = [float(x) for x in state.angular_velocity]
        unknown = [math.nan] + [0.0] * 20
        self._mav.odometry_send(
            int(self._onboard.vehicle_time() * 1e6),
            mavlink2.MAV_FRAME_LOCAL_NED,
            mavlink2.MAV_FRAME_BODY_FRD,
            *[float(x) for x in state.position],
            [float(x) for x in q],
            *[float(x) for x in v_body],
            *w,
            unknown,
            unknown,
            0,
            mavlink2.MAV_ESTIMATOR_TYPE_NAIVE,
            100,
        )

    def _send_home_position(self) -> None:
        latitude_deg, longitude_deg = self._home_deg
        self._mav.home_position_send(
            round(latitude_deg * 1e7),
            round(longitude_deg * 1e7),
            0,
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self._onboard.vehicle_time() * 1e6),
        )

    def _send_autopilot_version(self) -> None:
        major, minor, patch = PX4_VERSION
        version = (major << 24) | (minor << 16) | (patch << 8) | 255  # 255 = FIRMWARE_RELEASE
        self._mav.autopilot_version_send(
            CAPABILITIES,
            version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x4849505053494D00 | self._system_id,  # "HIPPSIM" + sysid
        )


__all__ = [
    "CAPABILITIES",
    "PX4_VERSION",
    "SEVERITY_INFO",
    "SEVERITY_WARNING",
    "Telemetry",
    "send_statustext",
]
