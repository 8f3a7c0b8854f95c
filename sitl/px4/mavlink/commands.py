"""Commands and offboard setpoints: COMMAND_LONG / COMMAND_INT executed on the
:class:`~sitl.px4.commander.Commander`, each answered with a COMMAND_ACK; SET_ATTITUDE_TARGET
fed to it; and the commander's events reported as STATUSTEXT and HEARTBEAT.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from sitl.px4.commander import (
    Commander,
    CommandOutcome,
    MavResult,
    PreArmInputs,
    SetpointError,
    decode_attitude_target,
)
from sitl.px4.mavlink.onboard import Onboard
from sitl.px4.mavlink.telemetry import (
    MSG_AUTOPILOT_VERSION,
    MSG_HOME_POSITION,
    SEVERITY_INFO,
    SEVERITY_WARNING,
    Telemetry,
    send_statustext,
)
from sitl.px4.mavlink.transport import LinkCounters

CMD_DO_SET_MODE = 176
CMD_DO_FLIGHTTERMINATION = 185
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

_THRUST_BODY_OFFSET = 39
"""Byte offset of SET_ATTITUDE_TARGET's ``thrust_body`` extension in the payload."""


def _thrust_body_extension(msg: Any) -> tuple[float, float, float] | None:
    """The ``thrust_body`` extension of a MAVLink 2 SET_ATTITUDE_TARGET, if present.

    pymavlink's ``common`` dialect predates the field, so it is read from the raw frame
    (trailing zero bytes are truncated on the wire and restored here).
    """
    raw = getattr(msg, "_msgbuf", None)
    header = getattr(msg, "_header", None)
    if raw is None or header is None or raw[0] != mavlink2.PROTOCOL_MARKER_V2:
        return None
    payload = bytes(raw[10 : 10 + header.mlen])
    if len(payload) <= _THRUST_BODY_OFFSET:
        return None
    ext = payload[_THRUST_BODY_OFFSET : _THRUST_BODY_OFFSET + 12].ljust(12, b"\x00")
    x, y, z = struct.unpack("<3f", ext)
    return (x, y, z)


class CommandHandler:
    """Executes the commands addressed to us and feeds the offboard setpoints, through codec
    ``mav``.

    ``on_change`` is called whenever the commander may have changed, before anything about it
    is sent (the vehicle refreshes its status snapshot); ``inside_tank`` is the pre-arm
    position check (None: always inside). Acknowledged commands and undecodable setpoints are
    counted into ``counters``.
    """

    def __init__(
        self,
        mav: Any,
        commander: Commander,
        onboard: Onboard,
        telemetry: Telemetry,
        counters: LinkCounters,
        *,
        inside_tank: Callable[[NDArray[np.float64]], bool] | None,
        on_change: Callable[[], None],
    ) -> None:
        self._mav = mav
        self._commander = commander
        self._onboard = onboard
        self._telemetry = telemetry
        self._counters = counters
        self._inside_tank = inside_tank
        self._on_change = on_change

    # ----------------------------------------------------------------- commands
    def handle_command_long(self, msg: Any) -> None:
        """A COMMAND_LONG addressed to us."""
        params: tuple[float, ...] = (msg.param1, msg.param2, msg.param3, msg.param4)
        params += (msg.param5, msg.param6, msg.param7)
        self._handle_command(msg, msg.command, params)

    def handle_command_int(self, msg: Any) -> None:
        """A COMMAND_INT addressed to us (x, y, z become params 5..7)."""
        params: tuple[float, ...] = (msg.param1, msg.param2, msg.param3, msg.param4)
        params += (float(msg.x), float(msg.y), float(msg.z))
        self._handle_command(msg, msg.command, params)

    def _handle_command(self, msg: Any, command: int, p: tuple[float, ...]) -> None:
        try:
            outcome, after = self._execute_command(command, p)
        except (ValueError, TypeError, OverflowError) as exc:  # never leave a command unanswered
            outcome, after = CommandOutcome(MavResult.DENIED, f"invalid parameters: {exc}"), None
        self._counters.commands += 1
        self._on_change()  # the snapshot shows the command's effect before its ACK leaves
        self._mav.command_ack_send(
            command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if after is not None:
            after()
        if outcome.reason:
            send_statustext(self._mav, SEVERITY_WARNING, outcome.reason)
        self.report_events()

    def _execute_command(
        self, command: int, p: tuple[float, ...]
    ) -> tuple[CommandOutcome, Callable[[], None] | None]:
        """Run one command; returns its outcome and what to send after the ACK."""
        attitude = np.asarray(self._onboard.state.quaternion)
        now = self._onboard.model.time
        outcome: CommandOutcome
        after: Callable[[], None] | None = None
        if command == CMD_COMPONENT_ARM_DISARM:
            prearm = PreArmInputs(
                estimator_ready=self._onboard.estimator_ready(),
                inside_tank=self._is_inside_tank(),
            )
            outcome = self._commander.arm(p[0], p[1], prearm, now, attitude)
        elif command == CMD_DO_SET_MODE:
            outcome = self._commander.set_mode(p[0], p[1], p[2], now, attitude)
        elif command == CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                self._commander.terminate()
            outcome = CommandOutcome(MavResult.ACCEPTED)
        elif command in (
            CMD_REQUEST_MESSAGE,
            CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            CMD_GET_HOME_POSITION,
        ):
            requested = {
                CMD_REQUEST_MESSAGE: int(p[0]) if math.isfinite(p[0]) else -1,
                CMD_REQUEST_AUTOPILOT_CAPABILITIES: MSG_AUTOPILOT_VERSION,
                CMD_GET_HOME_POSITION: MSG_HOME_POSITION,
            }[command]
            sender = self._telemetry.sender(requested)
            if sender is None:
                outcome = CommandOutcome(MavResult.UNSUPPORTED)
            else:
                outcome, after = CommandOutcome(MavResult.ACCEPTED), sender
        elif command == CMD_SET_MESSAGE_INTERVAL:
            outcome = self._telemetry.set_interval(p[0], p[1])
        elif command == CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            interval_us = self._telemetry.interval_us(msg_id)
            if interval_us is None:
                outcome = CommandOutcome(MavResult.UNSUPPORTED)
            else:
                outcome = CommandOutcome(MavResult.ACCEPTED)

                def after() -> None:
                    self._mav.message_interval_send(msg_id, interval_us)
        else:
            outcome = CommandOutcome(MavResult.UNSUPPORTED)
        return outcome, after

    def _is_inside_tank(self) -> bool:
        if self._inside_tank is None:
            return True
        return bool(self._inside_tank(np.asarray(self._onboard.state.position)))

    # ----------------------------------------------------------------- offboard
    def handle_attitude_target(self, msg: Any) -> None:
        """A SET_ATTITUDE_TARGET addressed to us: the commander's next offboard setpoint."""
        try:
            setpoint = decode_attitude_target(
                type_mask=msg.type_mask,
                q=tuple(msg.q),
                body_rates=(msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                thrust=msg.thrust,
                thrust_body=_thrust_body_extension(msg),
                received_at=self._onboard.model.time,
            )
        except SetpointError:
            self._counters.malformed += 1
            return
        self._commander.receive_setpoint(setpoint)

    # ------------------------------------------------------------------- events
    def report_events(self) -> None:
        """Send the commander's pending events as STATUSTEXT, then a HEARTBEAT at once."""
        events = self._commander.events
        if not events:
            return
        self._on_change()
        for text in events:
            denied = text.startswith(("Arming denied", "Offboard lost"))
            send_statustext(self._mav, SEVERITY_WARNING if denied else SEVERITY_INFO, text)
        events.clear()
        # Report arming/mode changes at once (MAVSDK's offboard watchdog looks at heartbeats).
        self._telemetry.send_heartbeat()


__all__ = ["CommandHandler"]
