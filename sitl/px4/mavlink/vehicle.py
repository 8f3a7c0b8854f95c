"""The stand-in's MAVLink endpoint: :class:`MavlinkVehicle` composes the transport, telemetry,
commands and PARAM protocol around the vehicle model.

The endpoint runs in one dedicated thread: it steps the vehicle model in real time against the
wall clock (vehicle time advances ``speed`` times faster than the wall clock) in control steps
of ``1 / control_rate`` seconds (the model integrates at its own 1 ms physics step inside),
and in between services the UDP socket. Malformed bytes, unknown messages and messages for
other systems are counted and dropped; nothing a peer sends can stop the loop.

Each valid message is routed by id to its handler after the target check (our sysid; our compid
or 0); PING and TIMESYNC are answered here.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.params import ConfigError, require_positive, require_range
from sitl.px4.commander import OFFBOARD, Commander
from sitl.px4.mavlink.commands import CommandHandler
from sitl.px4.mavlink.onboard import Onboard, VehicleModel
from sitl.px4.mavlink.params import ParamServer
from sitl.px4.mavlink.telemetry import Telemetry
from sitl.px4.mavlink.transport import LinkCounters, UdpLink, parse_mavlink_url
from sitl.px4.param_table import ParamTable

_MAX_CATCH_UP = 0.05
"""Most vehicle time [s] simulated in one loop iteration before the clock is re-anchored."""


class Sensor(Protocol):
    """Something that observes the vehicle after every control step (e.g. the camera)."""

    def update(self, time: float, state: Any, world: Any) -> None: ...


SetpointFactory = Callable[
    [NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None], Any
]
"""Builds the model's setpoint from (quaternion (4,), thrust_body (3,), body_rates (3,)|None)."""


@dataclass(frozen=True)
class MavlinkVehicleConfig:
    """Timing and identity of the MAVLink endpoint (TOML section ``sitl.mavlink``)."""

    telemetry_rate: float = 50.0
    """Rate [Hz] of ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ODOMETRY."""
    heartbeat_rate: float = 1.0
    """Rate [Hz] of HEARTBEAT, SYS_STATUS, SYSTEM_TIME and EXTENDED_SYS_STATE."""
    control_rate: float = 250.0
    """Rate [Hz, vehicle time] of commander + attitude setpoint updates (PX4: 250 Hz)."""
    speed: float = 1.0
    """Vehicle time per wall-clock time (1 = real time)."""
    estimator_init_time: float = 0.5
    """Vehicle time [s] after start before the estimate is valid (arming is denied before)."""
    peer_timeout: float = 5.0
    """A peer that sent nothing valid for this long [s, wall] no longer receives our stream."""
    home_latitude_deg: float = 53.4668
    """Latitude of the local origin reported in HOME_POSITION [deg]."""
    home_longitude_deg: float = 9.9686
    """Longitude of the local origin reported in HOME_POSITION [deg]."""

    def __post_init__(self) -> None:
        require_positive("sitl.mavlink.telemetry_rate", self.telemetry_rate)
        require_positive("sitl.mavlink.heartbeat_rate", self.heartbeat_rate)
        require_range("sitl.mavlink.control_rate", self.control_rate, 10.0, 1000.0)
        require_range("sitl.mavlink.speed", self.speed, 0.01, 100.0)
        require_range("sitl.mavlink.estimator_init_time", self.estimator_init_time, 0.0, 3600.0)
        require_positive("sitl.mavlink.peer_timeout", self.peer_timeout)
        require_range("sitl.mavlink.home_latitude_deg", self.home_latitude_deg, -90.0, 90.0)
        require_range("sitl.mavlink.home_longitude_deg", self.home_longitude_deg, -180.0, 180.0)


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot of the stand-in for status lines and tests."""

    time: float
    """Vehicle time [s]."""
    armed: bool
    mode: str
    """PX4 mode name, e.g. ``OFFBOARD``, ``AUTO.LOITER``."""
    position: tuple[float, float, float]
    """NED [m]."""
    quaternion: tuple[float, float, float, float]
    """w, x, y, z body FRD -> NED."""
    realtime_factor: float
    """Vehicle seconds per wall second over the last status interval."""
    offboard_losses: int
    counters: LinkCounters
    peers: int
    error: str | None = None
    """Set when the loop stopped because the model raised."""
    last_handler_error: str | None = None
    """The latest unexpected handler exception (message type and repr), if any."""


class MavlinkVehicle:
    """The stand-in: a vehicle model behind a PX4-like MAVLink endpoint, in its own thread.

    Use as a context manager (``with MavlinkVehicle(...) as v:``) or call :meth:`start` and
    :meth:`stop`. ``setpoint_factory`` turns the commander's attitude/thrust/rates into the
    model's setpoint type; ``on_params_changed`` is called (in the vehicle thread) with the
    table after every successful PARAM_SET and once at start, so the model can use the live
    values. ``sensors`` are updated after every control step; ``on_step`` receives what the
    model's ``step`` returned (the simulation's StepReport), ``inside_tank`` is the pre-arm
    position check. Callbacks run in the vehicle thread and must be quick.
    """

    def __init__(
        self,
        model: VehicleModel,
        params: ParamTable,
        setpoint_factory: SetpointFactory,
        url: str = "udpout://127.0.0.1:14540",
        config: MavlinkVehicleConfig | None = None,
        *,
        sensors: Sequence[Sensor] = (),
        on_params_changed: Callable[[ParamTable], None] | None = None,
        inside_tank: Callable[[NDArray[np.float64]], bool] | None = None,
        on_step: Callable[[Any], None] | None = None,
    ) -> None:
        self._model = model
        self._params = params
        self._make_setpoint = setpoint_factory
        endpoint = parse_mavlink_url(url)
        self._config = config or MavlinkVehicleConfig()
        self._sensors = tuple(sensors)
        self._on_params_changed = on_params_changed
        self._on_step = on_step
        self.system_id = int(params.value("MAV_SYS_ID", 1))
        self.component_id = int(params.value("MAV_COMP_ID", 1))
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ConfigError("MAV_SYS_ID and MAV_COMP_ID must be in 1..255")
        self._commander = Commander()
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._lock = threading.Lock()
        self._counters = LinkCounters()
        self._link = UdpLink(endpoint, self._config.peer_timeout, self._counters)
        self._mav = self._link.codec(self.system_id, self.component_id)
        self._onboard = Onboard(model, self._config.estimator_init_time)
        self._telemetry = Telemetry(
            self._mav,
            self._onboard,
            self._commander,
            system_id=self.system_id,
            telemetry_rate=self._config.telemetry_rate,
            heartbeat_rate=self._config.heartbeat_rate,
            home_deg=(self._config.home_latitude_deg, self._config.home_longitude_deg),
        )
        self._commands = CommandHandler(
            self._mav,
            self._commander,
            self._onboard,
            self._telemetry,
            self._counters,
            inside_tank=inside_tank,
            on_change=self._update_status,
        )
        self._param_server = ParamServer(params, self._mav, on_params_changed)
        self._status: VehicleStatus | None = None
        self._error: BaseException | None = None
        self._realtime_factor = 0.0
        self._last_handler_error: str | None = None
        self._wall_anchor = 0.0
        self._sim_anchor = 0.0

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Open the socket and start the vehicle thread (returns immediately)."""
        if self._thread is not None:
            raise RuntimeError("MavlinkVehicle already started")
        self._link.open()
        try:
            self._onboard.refresh()
            if self._on_params_changed is not None:
                self._on_params_changed(self._params)
        except BaseException:
            self._link.close()
            raise
        self._update_status()
        self._thread = threading.Thread(target=self._run, name="mavlink-vehicle", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread, close the socket; re-raises an error that stopped the loop."""
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise RuntimeError("MAVLink vehicle thread did not stop")
            self._thread = None
        self._link.close()
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError(f"SITL vehicle loop failed: {error!r}") from error

    def __enter__(self) -> MavlinkVehicle:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def local_address(self) -> tuple[str, int]:
        """The (host, port) our socket is bound to (send here to reach the vehicle)."""
        if not self._link.is_open:
            raise RuntimeError("MavlinkVehicle not started")
        return self._link.local_address

    @property
    def config(self) -> MavlinkVehicleConfig:
        """The endpoint's configuration."""
        return self._config

    @property
    def running(self) -> bool:
        """Whether the vehicle thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def params(self) -> ParamTable:
        """The live parameter table (mutated only by the vehicle thread while running)."""
        return self._params

    def monotonic_at(self, vehicle_time: float) -> float:
        """The ``time.monotonic()`` [s] at which the loop is due to reach ``vehicle_time`` [s]
        (its pacing; call from the vehicle thread, e.g. a sensor's ``update``)."""
        return self._wall_anchor + (vehicle_time - self._sim_anchor) / self._config.speed

    def status(self) -> VehicleStatus:
        """Latest snapshot (updated every loop iteration)."""
        with self._lock:
            assert self._status is not None, "start() first"
            return self._status

    # --------------------------------------------------------------------- loop
    def _run(self) -> None:
        control_dt = 1.0 / self._config.control_rate
        speed = self._config.speed
        self._wall_anchor = time.monotonic()
        self._sim_anchor = self._model.time
        rtf_wall, rtf_sim = self._wall_anchor, self._sim_anchor
        try:
            while not self._stop_event.is_set():
                now = time.monotonic()
                self._receive(now)
                target = self._sim_anchor + (now - self._wall_anchor) * speed
                if target - self._model.time > _MAX_CATCH_UP:
                    # Too slow to keep up: simulate what we can and let the clock slip.
                    target = self._model.time + _MAX_CATCH_UP
                    self._sim_anchor = target
                    self._wall_anchor = now
                while self._model.time + 0.5 * control_dt <= target:
                    self._control_step(control_dt)
                self._telemetry.send_due(now)
                self._param_server.send_batch()
                if now - rtf_wall >= 1.0:
                    self._realtime_factor = (self._model.time - rtf_sim) / (now - rtf_wall)
                    rtf_wall, rtf_sim = now, self._model.time
                self._update_status()
                next_control = (
                    self._wall_anchor + (self._model.time + control_dt - self._sim_anchor) / speed
                )
                next_stream = self._telemetry.next_due()
                wait = min(next_control, next_stream) - time.monotonic()
                if self._param_server.listing:
                    wait = 0.0
                self._link.wait(max(0.0, min(wait, 0.05)))
        except Exception as exc:  # the model or a callback failed: stop, report at stop()
            self._error = exc
            with self._lock:
                if self._status is not None:
                    self._status = replace(self._status, error=repr(exc))

    def _control_step(self, dt: float) -> None:
        state = self._onboard.state
        commander = self._commander
        commander.offboard_loss_timeout = self._params.value("COM_OF_LOSS_T", 1.0)
        commander.offboard_loss_action = int(self._params.value("COM_OBL_RC_ACT", 5))
        commander.tick(self._model.time, np.asarray(state.quaternion))
        self._commands.report_events()
        setpoint = self._physics_setpoint(state)
        report = self._model.step(setpoint, dt)
        if self._on_step is not None:
            self._on_step(report)
        self._onboard.refresh()
        for sensor in self._sensors:
            sensor.update(self._model.time, self._onboard.state, self._model.world)

    def _physics_setpoint(self, state: Any) -> Any:
        commander = self._commander
        if not commander.armed:
            return None
        sp = commander.setpoint
        if commander.mode == OFFBOARD and sp is not None:
            quat = sp.quaternion if sp.quaternion is not None else np.asarray(state.quaternion)
            return self._make_setpoint(quat, sp.thrust_body, sp.body_rates)
        hold = commander.hold_quaternion
        quat = hold if hold is not None else np.asarray(state.quaternion)
        return self._make_setpoint(quat, np.zeros(3), None)

    def _update_status(self) -> None:
        state = self._onboard.state
        peers = self._link.live_peers(time.monotonic())
        status = VehicleStatus(
            time=float(self._model.time),
            armed=self._commander.armed,
            mode=self._commander.mode.name,
            position=tuple(float(x) for x in state.position),  # type: ignore[arg-type]
            quaternion=tuple(float(x) for x in state.quaternion),  # type: ignore[arg-type]
            realtime_factor=self._realtime_factor,
            offboard_losses=self._commander.offboard_losses,
            counters=replace(self._counters),
            peers=len(peers),
            last_handler_error=self._last_handler_error,
        )
        with self._lock:
            self._status = status

    # ------------------------------------------------------------------ receive
    def _receive(self, now: float) -> None:
        for msg in self._link.receive(now):
            try:
                self._dispatch(msg)
            except (ValueError, TypeError, KeyError, IndexError, struct.error):
                self._counters.malformed += 1  # fields that do not make sense
            except Exception as exc:  # a bug in a handler must not stop the vehicle
                self._counters.handler_errors += 1
                self._last_handler_error = f"{msg.get_type()}: {exc!r}"

    def _for_us(self, target_system: int, target_component: int) -> bool:
        ok = target_system == self.system_id and target_component in (0, self.component_id)
        if not ok:
            self._counters.ignored += 1
        return ok

    def _dispatch(self, msg: Any) -> None:
        msg_id = msg.get_msgId()
        if msg_id == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
            if self._for_us(msg.target_system, msg.target_component):
                self._commands.handle_command_long(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_COMMAND_INT:
            if self._for_us(msg.target_system, msg.target_component):
                self._commands.handle_command_int(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if self._for_us(msg.target_system, msg.target_component):
                self._commands.handle_attitude_target(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_server.request_list()
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_server.handle_read(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_server.handle_set(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:  # a request: answer with our clock (ns), echo theirs
                # tc1 = 0 would be a request
                now_ns = max(1, int(self._onboard.vehicle_time() * 1e9))
                self._mav.timesync_send(now_ns, msg.ts1)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PING:
            if msg.target_system == 0 and msg.target_component == 0:
                self._mav.ping_send(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
        # HEARTBEAT and everything else: nothing to do (the peer is already recorded).


__all__ = ["MavlinkVehicle", "MavlinkVehicleConfig", "Sensor", "SetpointFactory", "VehicleStatus"]
