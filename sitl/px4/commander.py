"""PX4's commander as the SITL stand-in needs it: arming, flight modes, offboard and its loss.

Pure state machine, no I/O: the MAVLink endpoint (:mod:`sitl.px4.mavlink`) feeds it
decoded commands and setpoints together with the *vehicle* time (simulation seconds) and turns
the :class:`~sitl.px4.commander.MavResult` it returns into COMMAND_ACKs. What it reproduces
(docs/design.md §8):

- PX4 custom modes ``custom_mode = main_mode << 16 | sub_mode << 24`` and the HEARTBEAT
  ``base_mode`` / ``system_status`` fields derived from arming state and mode.
- Arming with pre-arm checks (estimator initialised, vehicle inside the tank, offboard signal
  present when the selected mode is offboard, no flight termination); a failed check is
  ``DENIED`` unless forced with the magic number 21196 in param2.
- Offboard is accepted only while setpoints stream: the last one is at most ``COM_OF_LOSS_T``
  old (PX4's ``offboard_control_signal_lost`` rule). When armed in offboard and the stream has
  been silent for ``COM_OF_LOSS_T``, the ``COM_OBL_RC_ACT`` action is applied once.

What the vehicle does outside offboard is a stand-in simplification: disarmed means neutral
outputs; any other armed mode holds the attitude it had on entry with zero thrust.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FORCE_ARM_MAGIC = 21196
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips the pre-arm checks (PX4, MAVSDK)."""


class MavResult(enum.IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class MainMode(enum.IntEnum):
    """PX4 ``PX4_CUSTOM_MAIN_MODE``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(enum.IntEnum):
    """PX4 ``PX4_CUSTOM_SUB_MODE_AUTO`` (sub modes of :attr:`MainMode.AUTO`)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


@dataclass(frozen=True)
class FlightMode:
    """A PX4 flight mode as (main mode, sub mode); sub mode 0 unless main mode is AUTO."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT ``custom_mode`` encoding (main << 16 | sub << 24)."""
        return (self.main << 16) | (self.sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode:
        """Decode a HEARTBEAT ``custom_mode``."""
        return cls(main=(custom_mode >> 16) & 0xFF, sub=(custom_mode >> 24) & 0xFF)

    @property
    def name(self) -> str:
        """PX4's display name, e.g. ``OFFBOARD`` or ``AUTO.LOITER``."""
        try:
            main = MainMode(self.main)
        except ValueError:
            return f"UNKNOWN({self.main},{self.sub})"
        if main is MainMode.AUTO:
            try:
                return f"AUTO.{AutoSubMode(self.sub).name}"
            except ValueError:
                return f"AUTO.UNKNOWN({self.sub})"
        return main.name


MANUAL = FlightMode(MainMode.MANUAL)
ALTCTL = FlightMode(MainMode.ALTCTL)
POSCTL = FlightMode(MainMode.POSCTL)
STABILIZED = FlightMode(MainMode.STABILIZED)
ACRO = FlightMode(MainMode.ACRO)
OFFBOARD = FlightMode(MainMode.OFFBOARD)
HOLD = FlightMode(MainMode.AUTO, AutoSubMode.LOITER)
RTL = FlightMode(MainMode.AUTO, AutoSubMode.RTL)
LAND = FlightMode(MainMode.AUTO, AutoSubMode.LAND)

SUPPORTED_MODES = frozenset({MANUAL, ALTCTL, POSCTL, STABILIZED, ACRO, OFFBOARD, HOLD, RTL, LAND})
"""Modes the stand-in accepts in DO_SET_MODE (all behave as attitude hold except OFFBOARD)."""


class OffboardLossAction(enum.IntEnum):
    """PX4 ``COM_OBL_RC_ACT``: what to do when the offboard setpoint stream is lost."""

    POSITION = 0
    ALTITUDE = 1
    MANUAL = 2
    RETURN = 3
    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7


_LOSS_MODE = {
    OffboardLossAction.POSITION: POSCTL,
    OffboardLossAction.ALTITUDE: ALTCTL,
    OffboardLossAction.MANUAL: MANUAL,
    OffboardLossAction.RETURN: RTL,
    OffboardLossAction.LAND: LAND,
    OffboardLossAction.HOLD: HOLD,
}

# MAV_MODE_FLAG bits of HEARTBEAT.base_mode
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_GUIDED_ENABLED = 8
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_AUTO_ENABLED = 4
MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MODE_FLAG_SAFETY_ARMED = 128

# MAV_STATE
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_FLIGHT_TERMINATION = 8

# ATTITUDE_TARGET_TYPEMASK bits of SET_ATTITUDE_TARGET.type_mask
TYPEMASK_ROLL_RATE_IGNORE = 1
TYPEMASK_PITCH_RATE_IGNORE = 2
TYPEMASK_YAW_RATE_IGNORE = 4
TYPEMASK_THRUST_BODY_SET = 32
TYPEMASK_THROTTLE_IGNORE = 64
TYPEMASK_ATTITUDE_IGNORE = 128


def _as_int(param: float) -> int:
    """A command parameter as an integer; unused parameters (NaN, as MAVSDK sends) are 0."""
    if not math.isfinite(param) or abs(param) > 2**31:
        return 0
    return int(param)


@dataclass(frozen=True)
class OffboardSetpoint:
    """A decoded SET_ATTITUDE_TARGET, in body FRD / world NED.

    ``quaternion`` is None when the attitude is ignored (rates only: the attitude controller
    then damps towards the rate setpoint, ``τ = −D (ω − ω_sp)``). ``body_rates`` is None
    unless the message is a rates-only setpoint: with an attitude, PX4's receiver drops the
    roll and pitch rates (it keeps only the yaw rate, as a ``yaw_sp_move_rate`` that
    ``uuv_att_control`` never reads) and publishes no rates setpoint [PX4 ``mavlink_receiver``].
    """

    quaternion: NDArray[np.float64] | None
    """(4,) desired attitude w, x, y, z body FRD -> world NED, unit length; or None."""
    thrust_body: NDArray[np.float64]
    """(3,) normalised thrust in [-1, 1], body FRD."""
    body_rates: NDArray[np.float64] | None
    """(3,) body-rate feed-forward [rad/s] FRD, or None."""
    received_at: float
    """Vehicle time [s] when it arrived."""


class SetpointError(ValueError):
    """A SET_ATTITUDE_TARGET whose numbers cannot be used (non-finite, zero quaternion)."""


def decode_attitude_target(
    type_mask: int,
    q: tuple[float, float, float, float],
    body_rates: tuple[float, float, float],
    thrust: float,
    thrust_body: tuple[float, float, float] | None,
    received_at: float,
) -> OffboardSetpoint:
    """Interpret SET_ATTITUDE_TARGET fields the way PX4 does for a submarine.

    The scalar ``thrust`` becomes forward thrust (body x) with its sign (negative: reverse, for
    reversible rotors); with ``THRUST_BODY_SET`` the ``thrust_body`` extension is used instead.
    Thrust is clipped to [-1, 1]. Body rates count only when the attitude is ignored (see
    :class:`OffboardSetpoint`). Raises :class:`SetpointError` on non-finite numbers, a zero
    quaternion, or a message that ignores both the attitude and the roll/pitch rates.
    """
    values = [*q, *body_rates, thrust, *(thrust_body or (0.0, 0.0, 0.0))]
    if not all(math.isfinite(v) for v in values):
        raise SetpointError("SET_ATTITUDE_TARGET contains non-finite numbers")
    quaternion: NDArray[np.float64] | None = None
    if not type_mask & TYPEMASK_ATTITUDE_IGNORE:
        quat = np.array(q, dtype=np.float64)
        norm = float(np.linalg.norm(quat))
        if norm < 1e-6:
            raise SetpointError("SET_ATTITUDE_TARGET quaternion has zero length")
        quaternion = quat / norm
    rate_bits = (TYPEMASK_ROLL_RATE_IGNORE, TYPEMASK_PITCH_RATE_IGNORE, TYPEMASK_YAW_RATE_IGNORE)
    rates: NDArray[np.float64] | None = None
    if quaternion is None:
        # PX4 takes a rates setpoint only with both roll and pitch rates given
        if type_mask & (TYPEMASK_ROLL_RATE_IGNORE | TYPEMASK_PITCH_RATE_IGNORE):
            raise SetpointError("SET_ATTITUDE_TARGET ignores the attitude and the body rates")
        rates = np.array(
            [0.0 if type_mask & bit else float(r) for bit, r in zip(rate_bits, body_rates)]
        )
    thrust_vec = np.zeros(3)
    if type_mask & TYPEMASK_THRUST_BODY_SET and thrust_body is not None:
        thrust_vec = np.array(thrust_body, dtype=np.float64)
    elif not type_mask & TYPEMASK_THROTTLE_IGNORE:
        thrust_vec[0] = thrust
    return OffboardSetpoint(
        quaternion=quaternion,
        thrust_body=np.clip(thrust_vec, -1.0, 1.0),
        body_rates=rates,
        received_at=received_at,
    )


@dataclass(frozen=True)
class PreArmInputs:
    """What the pre-arm checks look at, sampled by the caller at the time of the request."""

    estimator_ready: bool
    """The state estimate is valid (PX4: EKF initialised)."""
    inside_tank: bool
    """The vehicle's position lies inside the tank."""


@dataclass(frozen=True)
class CommandOutcome:
    """Result of a command for the COMMAND_ACK plus a reason text for STATUSTEXT."""

    result: MavResult
    reason: str = ""


class Commander:
    """Arming state, flight mode and offboard watchdog of one simulated PX4 vehicle.

    Times are vehicle (simulation) seconds. Offboard loss parameters are read live through
    ``offboard_loss_timeout`` and ``offboard_loss_action`` before each use, so PARAM_SET
    changes take effect immediately (the caller assigns them).
    """

    def __init__(self, offboard_loss_timeout: float = 1.0, offboard_loss_action: int = 5) -> None:
        self.armed = False
        self.mode: FlightMode = HOLD
        self.terminated = False
        self.offboard_loss_timeout = offboard_loss_timeout
        self.offboard_loss_action = offboard_loss_action
        self.setpoint: OffboardSetpoint | None = None
        self._latched_rates: NDArray[np.float64] | None = None
        self.hold_quaternion: NDArray[np.float64] | None = None
        self.events: list[str] = []
        """Human-readable log of state changes since the caller last cleared it."""
        self.offboard_losses = 0

    # ----------------------------------------------------------------- queries
    def offboard_signal_present(self, now: float) -> bool:
        """Whether a setpoint arrived within ``COM_OF_LOSS_T`` before ``now``."""
        if self.setpoint is None:
            return False
        return now - self.setpoint.received_at <= max(self.offboard_loss_timeout, 0.0)

    def base_mode(self) -> int:
        """HEARTBEAT ``base_mode`` for the current state."""
        flags = MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= MODE_FLAG_SAFETY_ARMED
        if self.mode == OFFBOARD:
            flags |= MODE_FLAG_AUTO_ENABLED | MODE_FLAG_GUIDED_ENABLED
            flags |= MODE_FLAG_STABILIZE_ENABLED
        elif self.mode.main == MainMode.AUTO:
            flags |= MODE_FLAG_AUTO_ENABLED | MODE_FLAG_GUIDED_ENABLED
            flags |= MODE_FLAG_STABILIZE_ENABLED
        else:
            flags |= MODE_FLAG_MANUAL_INPUT_ENABLED
            if self.mode != MANUAL and self.mode != ACRO:
                flags |= MODE_FLAG_STABILIZE_ENABLED
        return flags

    def system_status(self) -> int:
        """HEARTBEAT ``system_status`` (MAV_STATE)."""
        if self.terminated:
            return MAV_STATE_FLIGHT_TERMINATION
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    # ---------------------------------------------------------------- commands
    def arm(
        self, param1: float, param2: float, prearm: PreArmInputs, now: float, attitude: NDArray
    ) -> CommandOutcome:
        """MAV_CMD_COMPONENT_ARM_DISARM (400): param1 1 arm / 0 disarm, param2 21196 force."""
        force = math.isfinite(param2) and round(param2) == FORCE_ARM_MAGIC
        if param1 not in (0.0, 1.0):
            return CommandOutcome(MavResult.DENIED, f"invalid arm param1 {param1}")
        if param1 == 0.0:
            if self.armed:
                self._set_armed(False)
            return CommandOutcome(MavResult.ACCEPTED)
        if self.armed:
            return CommandOutcome(MavResult.ACCEPTED)
        if not force:
            reason = self._prearm_failure(prearm, now)
            if reason:
                self.events.append(f"Arming denied: {reason}")
                return CommandOutcome(MavResult.DENIED, f"Arming denied: {reason}")
        self._set_armed(True)
        self.hold_quaternion = np.array(attitude, dtype=np.float64)
        return CommandOutcome(MavResult.ACCEPTED)

    def set_mode(
        self, base_mode: float, custom_main: float, custom_sub: float, now: float, attitude: NDArray
    ) -> CommandOutcome:
        """MAV_CMD_DO_SET_MODE (176) with PX4 custom modes (base_mode bit 1 set)."""
        if not _as_int(base_mode) & MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandOutcome(MavResult.UNSUPPORTED, "only PX4 custom modes are supported")
        target = FlightMode(_as_int(custom_main), _as_int(custom_sub))
        if target.main != MainMode.AUTO:
            target = FlightMode(target.main, 0)
        if target not in SUPPORTED_MODES:
            return CommandOutcome(MavResult.UNSUPPORTED, f"mode {target.name} not supported")
        if target == OFFBOARD and not self.offboard_signal_present(now):
            return CommandOutcome(
                MavResult.TEMPORARILY_REJECTED, "Switching to OFFBOARD denied: no setpoints"
            )
        self._set_mode(target, attitude)
        return CommandOutcome(MavResult.ACCEPTED)

    def terminate(self) -> None:
        """MAV_CMD_DO_FLIGHTTERMINATION: outputs off (disarmed), no re-arming until restart."""
        if not self.terminated:
            self.terminated = True
            self.events.append("Flight termination")
        self._set_armed(False)

    def receive_setpoint(self, setpoint: OffboardSetpoint) -> None:
        """Store the latest offboard setpoint (resets the loss watchdog).

        Like ``uuv_att_control``, which keeps the last ``vehicle_rates_setpoint`` it received:
        an attitude setpoint is controlled with the rates of the last *rates-only* setpoint as
        ω_sp (zero if there never was one), never with rates sent beside the attitude.
        """
        if setpoint.quaternion is None:
            self._latched_rates = setpoint.body_rates
        else:
            setpoint = dataclasses.replace(setpoint, body_rates=self._latched_rates)
        self.setpoint = setpoint

    # ------------------------------------------------------------------ ticking
    def tick(self, now: float, attitude: NDArray) -> None:
        """Run the offboard-loss watchdog at vehicle time ``now`` [s]."""
        if not (self.armed and self.mode == OFFBOARD):
            return
        if self.offboard_signal_present(now):
            return
        self.offboard_losses += 1
        try:
            action = OffboardLossAction(int(self.offboard_loss_action))
        except ValueError:
            action = OffboardLossAction.HOLD
        self.events.append(f"Offboard lost: failsafe {action.name}")
        if action is OffboardLossAction.DISARM:
            self._set_armed(False)
            self._set_mode(HOLD, attitude)
        elif action is OffboardLossAction.TERMINATE:
            self.terminate()
            self._set_mode(HOLD, attitude)
        else:
            self._set_mode(_LOSS_MODE[action], attitude)

    # ----------------------------------------------------------------- internal
    def _prearm_failure(self, prearm: PreArmInputs, now: float) -> str:
        if self.terminated:
            return "flight termination active"
        if not prearm.estimator_ready:
            return "estimate not ready"
        if not prearm.inside_tank:
            return "vehicle outside the tank"
        if self.mode == OFFBOARD and not self.offboard_signal_present(now):
            return "offboard selected without setpoints"
        return ""

    def _set_armed(self, armed: bool) -> None:
        if armed != self.armed:
            self.armed = armed
            self.events.append("Armed" if armed else "Disarmed")

    def _set_mode(self, mode: FlightMode, attitude: NDArray) -> None:
        if mode != self.mode:
            self.events.append(f"Mode {self.mode.name} -> {mode.name}")
            self.mode = mode
        self.hold_quaternion = np.array(attitude, dtype=np.float64)
