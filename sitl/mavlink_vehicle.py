"""A PX4-faithful MAVLink 2 endpoint in front of the simulated vehicle (the SITL stand-in).

MAVSDK (or any MAVLink client) talks to this exactly as to a PX4 HippoCampus (docs/design.md §8):

- HEARTBEAT (type SUBMARINE, autopilot PX4, PX4 custom modes), SYS_STATUS, SYSTEM_TIME and
  EXTENDED_SYS_STATE at 1 Hz (HEARTBEAT also at once on every arming/mode change);
  ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ODOMETRY (local NED, body FRD velocity
  and rates) at ``telemetry_rate`` (default 50 Hz), each changeable with
  MAV_CMD_SET_MESSAGE_INTERVAL.
- COMMAND_LONG / COMMAND_INT addressed to us (our sysid; our compid or 0) always get a
  COMMAND_ACK: arm/disarm (400, pre-arm checks, 21196 forces), DO_SET_MODE (176),
  REQUEST_MESSAGE (512: AUTOPILOT_VERSION, HOME_POSITION, the streamed messages),
  REQUEST_AUTOPILOT_CAPABILITIES (520), GET_HOME_POSITION (410), SET/GET_MESSAGE_INTERVAL
  (511/510), DO_FLIGHTTERMINATION (185); anything else is answered MAV_RESULT_UNSUPPORTED —
  among them REQUEST_PROTOCOL_VERSION (519): pymavlink 2.4.50's dialects lack PROTOCOL_VERSION,
  and MAVSDK does not need it.
- SET_ATTITUDE_TARGET feeds offboard control (:mod:`sitl.px4_commander`); offboard loss after
  ``COM_OF_LOSS_T`` applies ``COM_OBL_RC_ACT``.
- The PARAM protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE) over
  the :class:`~sitl.param_table.ParamTable` built from ``px4_params/``; values set persist for
  the run and are read live (offboard loss settings here, attitude gains by the model through
  ``on_params_changed``). A PARAM_SET with the wrong type, a non-finite float or a value the
  model refuses (e.g. a negative gain) keeps the old value and answers with it (MAVSDK then
  reports WRONG_TYPE or TIMEOUT); an unknown name gets only a STATUSTEXT, as in PX4.
- PING and TIMESYNC requests are answered; SYSTEM_TIME goes out at 1 Hz.

The endpoint runs in one dedicated thread: it steps the vehicle model in real time against the
wall clock (vehicle time advances ``speed`` times faster than the wall clock) in control steps
of ``1 / control_rate`` seconds (the model integrates at its own 1 ms physics step inside),
and in between services the UDP socket. Malformed bytes, unknown messages and messages for
other systems are counted and dropped; nothing a peer sends can stop the loop.

Transport URLs: ``udpout://HOST:PORT`` sends to HOST:PORT from an ephemeral local port (PX4's
offboard link to a companion listening with ``udpin://``), ``udpin://HOST:PORT`` binds
HOST:PORT. Every peer that sent valid MAVLink within the last ``peer_timeout`` seconds also
receives everything we send.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.model.rotations import to_rotation_matrix
from companion.params import (
    ConfigError,
    require_positive,
    require_range,
)
from sitl.param_table import MAV_PARAM_TYPE_REAL32, ParamTable, encode_bytewise
from sitl.px4_commander import (
    OFFBOARD,
    Commander,
    CommandOutcome,
    MavResult,
    PreArmInputs,
    SetpointError,
    decode_attitude_target,
)

# ----------------------------------------------------------------------------- constants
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

CMD_DO_SET_MODE = 176
CMD_DO_FLIGHTTERMINATION = 185
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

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
_THRUST_BODY_OFFSET = 39
"""Byte offset of SET_ATTITUDE_TARGET's ``thrust_body`` extension in the payload."""
_MAX_DATAGRAMS_PER_CYCLE = 256
_PARAMS_PER_CYCLE = 16
_MAX_PEERS = 8
_MAX_CATCH_UP = 0.05
"""Most vehicle time [s] simulated in one loop iteration before the clock is re-anchored."""
_SEVERITY_WARNING = 4
_SEVERITY_INFO = 6


# --------------------------------------------------------------------------- interfaces
class VehicleModel(Protocol):
    """What the endpoint needs from the simulation (``sitl.sim.Simulation`` provides it)."""

    @property
    def time(self) -> float: ...

    @property
    def state(self) -> Any: ...

    @property
    def world(self) -> Any: ...

    def step(self, setpoint: Any, dt: float) -> Any: ...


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
class UdpEndpoint:
    """A parsed MAVLink URL: ``udpout`` sends to (host, port), ``udpin`` binds it."""

    mode: Literal["udpin", "udpout"]
    host: str
    port: int


def parse_mavlink_url(url: str) -> UdpEndpoint:
    """Parse ``udpout://HOST:PORT`` or ``udpin://HOST:PORT``; ValueError naming the URL."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in ("udpin", "udpout"):
        raise ValueError(
            f"MAVLink URL {url!r} must be udpout://HOST:PORT or udpin://HOST:PORT "
            "(udp:// is deprecated and ambiguous)"
        )
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host or not port_text.isdigit():
        raise ValueError(f"MAVLink URL {url!r} must end in HOST:PORT")
    port = int(port_text)
    if not (0 < port < 65536 or (scheme == "udpin" and port == 0)):
        raise ValueError(f"MAVLink URL {url!r}: port must be 1..65535")
    return UdpEndpoint(mode="udpin" if scheme == "udpin" else "udpout", host=host, port=port)


@dataclass
class LinkCounters:
    """Traffic statistics of the endpoint (the vehicle thread counts into its own instance;
    :meth:`MavlinkVehicle.status` hands out copies)."""

    received: int = 0
    """Valid MAVLink messages received."""
    malformed: int = 0
    """Bad bytes / failed CRC / unknown message ids (pymavlink bad_data)."""
    ignored: int = 0
    """Valid messages addressed to another system or component."""
    commands: int = 0
    """Commands acknowledged (any result)."""
    sent: int = 0
    """Messages sent (per destination)."""
    send_errors: int = 0
    """sendto() failures (e.g. nobody listening on the remote port)."""
    handler_errors: int = 0
    """Messages whose handler raised unexpectedly (a bug; see VehicleStatus.last_handler_error)."""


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


# ----------------------------------------------------------------------------- helpers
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


class _Writer:
    """File-like sink for pymavlink: each write() is one datagram to every destination."""

    def __init__(self, owner: MavlinkVehicle) -> None:
        self._owner = owner

    def write(self, data: bytes) -> None:
        self._owner._send_datagram(bytes(data))


@dataclass
class _Stream:
    interval: float
    """Wall seconds between sends; math.inf = disabled."""
    default: float
    next_due: float = 0.0


# --------------------------------------------------------------------------- the vehicle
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
        self._endpoint = parse_mavlink_url(url)
        self._config = config or MavlinkVehicleConfig()
        self._sensors = tuple(sensors)
        self._on_params_changed = on_params_changed
        self._inside_tank = inside_tank
        self._on_step = on_step
        self.system_id = int(params.value("MAV_SYS_ID", 1))
        self.component_id = int(params.value("MAV_COMP_ID", 1))
        if not (1 <= self.system_id <= 255 and 1 <= self.component_id <= 255):
            raise ConfigError("MAV_SYS_ID and MAV_COMP_ID must be in 1..255")
        self._commander = Commander()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._lock = threading.Lock()
        self._counters = LinkCounters()
        self._peers: dict[tuple[str, int], float] = {}
        self._remote: tuple[str, int] | None = None
        self._mav = mavlink2.MAVLink(_Writer(self), self.system_id, self.component_id)
        self._mav.robust_parsing = True
        telemetry = 1.0 / self._config.telemetry_rate
        slow = 1.0 / self._config.heartbeat_rate
        self._streams: dict[int, _Stream] = {m: _Stream(telemetry, telemetry) for m in _STREAMED}
        self._streams.update({m: _Stream(slow, slow) for m in _SLOW})
        self._param_cursor: int | None = None
        self._state: Any = None
        self._status: VehicleStatus | None = None
        self._error: BaseException | None = None
        self._boot_time = model.time
        self._realtime_factor = 0.0
        self._last_handler_error: str | None = None
        self._wall_anchor = 0.0
        self._sim_anchor = 0.0

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Open the socket and start the vehicle thread (returns immediately)."""
        if self._thread is not None:
            raise RuntimeError("MavlinkVehicle already started")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if self._endpoint.mode == "udpin":
                sock.bind((self._endpoint.host, self._endpoint.port))
            else:
                try:  # resolve once: sendto() with a host name would resolve every time
                    remote_ip = socket.gethostbyname(self._endpoint.host)
                except OSError as exc:
                    raise ConfigError(f"cannot resolve {self._endpoint.host!r}: {exc}") from exc
                sock.bind(("127.0.0.1" if remote_ip.startswith("127.") else "0.0.0.0", 0))
                self._remote = (remote_ip, self._endpoint.port)
            sock.setblocking(False)
        except (OSError, ConfigError):
            sock.close()
            raise
        try:
            self._state = self._model.state
            if self._on_params_changed is not None:
                self._on_params_changed(self._params)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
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
        if self._sock is not None:
            self._sock.close()
            self._sock = None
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
        if self._sock is None:
            raise RuntimeError("MavlinkVehicle not started")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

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

    def status(self) -> VehicleStatus:
        """Latest snapshot (updated every loop iteration)."""
        with self._lock:
            assert self._status is not None, "start() first"
            return self._status

    # --------------------------------------------------------------------- loop
    def _run(self) -> None:
        assert self._sock is not None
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
                self._send_streams(now)
                self._send_param_batch()
                if now - rtf_wall >= 1.0:
                    self._realtime_factor = (self._model.time - rtf_sim) / (now - rtf_wall)
                    rtf_wall, rtf_sim = now, self._model.time
                self._update_status()
                next_control = (
                    self._wall_anchor + (self._model.time + control_dt - self._sim_anchor) / speed
                )
                next_stream = min(s.next_due for s in self._streams.values())
                wait = min(next_control, next_stream) - time.monotonic()
                if self._param_cursor is not None:
                    wait = 0.0
                select.select([self._sock], [], [], max(0.0, min(wait, 0.05)))
        except Exception as exc:  # the model or a callback failed: stop, report at stop()
            self._error = exc
            with self._lock:
                if self._status is not None:
                    self._status = _replace_error(self._status, repr(exc))

    def _control_step(self, dt: float) -> None:
        state = self._state
        commander = self._commander
        commander.offboard_loss_timeout = self._params.value("COM_OF_LOSS_T", 1.0)
        commander.offboard_loss_action = int(self._params.value("COM_OBL_RC_ACT", 5))
        commander.tick(self._model.time, np.asarray(state.quaternion))
        self._flush_events()
        setpoint = self._physics_setpoint(state)
        report = self._model.step(setpoint, dt)
        if self._on_step is not None:
            self._on_step(report)
        self._state = self._model.state
        for sensor in self._sensors:
            sensor.update(self._model.time, self._state, self._model.world)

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

    def _vehicle_time(self) -> float:
        return self._model.time - self._boot_time

    def _estimator_ready(self) -> bool:
        return self._vehicle_time() >= self._config.estimator_init_time

    def _update_status(self) -> None:
        state = self._state
        peers = self._live_peers(time.monotonic())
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
        assert self._sock is not None
        for _ in range(_MAX_DATAGRAMS_PER_CYCLE):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable surfaced on a UDP socket
                self._counters.send_errors += 1
                continue
            # A fresh parser per datagram: a truncated frame cannot corrupt the next one.
            parser = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            try:
                messages = parser.parse_buffer(data) or []
            except Exception:
                self._counters.malformed += 1
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self._counters.malformed += 1
                    continue
                self._counters.received += 1
                if addr not in self._peers and len(self._peers) >= _MAX_PEERS:
                    self._live_peers(now)  # expire old ones
                if addr in self._peers or len(self._peers) < _MAX_PEERS:
                    self._peers[(str(addr[0]), int(addr[1]))] = now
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
                params: tuple[float, ...] = (msg.param1, msg.param2, msg.param3, msg.param4)
                params += (msg.param5, msg.param6, msg.param7)
                self._handle_command(msg, msg.command, params)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_COMMAND_INT:
            if self._for_us(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4)
                params += (float(msg.x), float(msg.y), float(msg.z))
                self._handle_command(msg, msg.command, params)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if self._for_us(msg.target_system, msg.target_component):
                self._handle_attitude_target(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_us(msg.target_system, msg.target_component):
                self._param_cursor = 0
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_us(msg.target_system, msg.target_component):
                self._handle_param_read(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_us(msg.target_system, msg.target_component):
                self._handle_param_set(msg)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:  # a request: answer with our clock (ns), echo theirs
                now_ns = max(1, int(self._vehicle_time() * 1e9))  # tc1 = 0 would be a request
                self._mav.timesync_send(now_ns, msg.ts1)
        elif msg_id == mavlink2.MAVLINK_MSG_ID_PING:
            if msg.target_system == 0 and msg.target_component == 0:
                self._mav.ping_send(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
        # HEARTBEAT and everything else: nothing to do (the peer is already recorded).

    # ----------------------------------------------------------------- commands
    def _handle_command(self, msg: Any, command: int, p: tuple[float, ...]) -> None:
        try:
            outcome, after = self._execute_command(command, p)
        except (ValueError, TypeError, OverflowError) as exc:  # never leave a command unanswered
            outcome, after = CommandOutcome(MavResult.DENIED, f"invalid parameters: {exc}"), None
        self._counters.commands += 1
        self._update_status()  # the snapshot shows the command's effect before its ACK leaves
        self._mav.command_ack_send(
            command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if after is not None:
            after()
        if outcome.reason:
            self._statustext(_SEVERITY_WARNING, outcome.reason)
        self._flush_events()

    def _execute_command(
        self, command: int, p: tuple[float, ...]
    ) -> tuple[CommandOutcome, Callable[[], None] | None]:
        """Run one command; returns its outcome and what to send after the ACK."""
        attitude = np.asarray(self._state.quaternion)
        now = self._model.time
        outcome: CommandOutcome
        after: Callable[[], None] | None = None
        if command == CMD_COMPONENT_ARM_DISARM:
            prearm = PreArmInputs(
                estimator_ready=self._estimator_ready(),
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
            sender = self._message_sender(requested)
            if sender is None:
                outcome = CommandOutcome(MavResult.UNSUPPORTED)
            else:
                outcome, after = CommandOutcome(MavResult.ACCEPTED), sender
        elif command == CMD_SET_MESSAGE_INTERVAL:
            outcome = self._set_message_interval(p[0], p[1])
        elif command == CMD_GET_MESSAGE_INTERVAL:
            stream = self._streams.get(int(p[0])) if math.isfinite(p[0]) else None
            if stream is None:
                outcome = CommandOutcome(MavResult.UNSUPPORTED)
            else:
                interval_us = -1 if math.isinf(stream.interval) else int(stream.interval * 1e6)
                outcome = CommandOutcome(MavResult.ACCEPTED)
                msg_id = int(p[0])

                def after() -> None:
                    self._mav.message_interval_send(msg_id, interval_us)
        else:
            outcome = CommandOutcome(MavResult.UNSUPPORTED)
        return outcome, after

    def _message_sender(self, msg_id: int) -> Callable[[], None] | None:
        senders: dict[int, Callable[[], None]] = {
            MSG_AUTOPILOT_VERSION: self._send_autopilot_version,
            MSG_HOME_POSITION: self._send_home_position,
            MSG_HEARTBEAT: self._send_heartbeat,
            MSG_SYS_STATUS: self._send_sys_status,
            MSG_SYSTEM_TIME: self._send_system_time,
            MSG_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            MSG_ATTITUDE: self._send_attitude_euler,
            MSG_ATTITUDE_QUATERNION: self._send_attitude,
            MSG_LOCAL_POSITION_NED: self._send_local_position,
            MSG_ODOMETRY: self._send_odometry,
        }
        return senders.get(msg_id)

    def _set_message_interval(self, msg_id_f: float, interval_us: float) -> CommandOutcome:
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

    def _is_inside_tank(self) -> bool:
        if self._inside_tank is None:
            return True
        return bool(self._inside_tank(np.asarray(self._state.position)))

    def _handle_attitude_target(self, msg: Any) -> None:
        try:
            setpoint = decode_attitude_target(
                type_mask=msg.type_mask,
                q=tuple(msg.q),
                body_rates=(msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                thrust=msg.thrust,
                thrust_body=_thrust_body_extension(msg),
                received_at=self._model.time,
            )
        except SetpointError:
            self._counters.malformed += 1
            return
        self._commander.receive_setpoint(setpoint)

    # ------------------------------------------------------------------ params
    def _send_param(self, index: int) -> None:
        entry = self._params.by_index(index)
        self._mav.param_value_send(
            entry.name.encode("ascii"),
            encode_bytewise(entry.value, entry.param_type),
            entry.param_type,
            len(self._params),
            index,
        )

    def _send_param_batch(self) -> None:
        if self._param_cursor is None:
            return
        end = min(self._param_cursor + _PARAMS_PER_CYCLE, len(self._params))
        for index in range(self._param_cursor, end):
            self._send_param(index)
        self._param_cursor = end if end < len(self._params) else None

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).rstrip("\x00")

    def _handle_param_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self._params):
                self._send_param(msg.param_index)
            return
        name = self._param_name(msg.param_id)
        if name in self._params:
            self._send_param(self._params.index_of(name))
        else:
            self._statustext(_SEVERITY_WARNING, f"[pm] unknown param: {name}")

    def _handle_param_set(self, msg: Any) -> None:
        name = self._param_name(msg.param_id)
        if name not in self._params:
            self._statustext(_SEVERITY_WARNING, f"[pm] unknown param: {name}")
            return
        entry = self._params.get(name)
        try:
            if msg.param_type != entry.param_type:
                raise ValueError(f"type {msg.param_type} is not the parameter's {entry.param_type}")
            if entry.param_type == MAV_PARAM_TYPE_REAL32 and not math.isfinite(msg.param_value):
                raise ValueError("not finite")
            self._params.set_from_wire(name, msg.param_value)
            if self._on_params_changed is not None:
                self._on_params_changed(self._params)
        except ValueError as exc:
            self._params.set(name, entry.value)  # keep the old value (also in the model)
            self._statustext(_SEVERITY_WARNING, f"[pm] rejected {name}: {exc}")
        self._send_param(self._params.index_of(name))

    # ------------------------------------------------------------------- output
    def _send_datagram(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            return
        destinations = set(self._live_peers(time.monotonic()))
        if self._remote is not None:
            destinations.add(self._remote)
        for addr in destinations:
            try:
                sock.sendto(data, addr)
                self._counters.sent += 1
            except OSError:
                self._counters.send_errors += 1

    def _live_peers(self, now: float) -> list[tuple[str, int]]:
        timeout = self._config.peer_timeout
        for addr in [a for a, seen in self._peers.items() if now - seen > timeout]:
            del self._peers[addr]
        return list(self._peers)

    def _statustext(self, severity: int, text: str) -> None:
        self._mav.statustext_send(severity, text[:50].encode("ascii", errors="replace"))

    def _flush_events(self) -> None:
        events = self._commander.events
        if not events:
            return
        self._update_status()
        for text in events:
            denied = text.startswith(("Arming denied", "Offboard lost"))
            self._statustext(_SEVERITY_WARNING if denied else _SEVERITY_INFO, text)
        events.clear()
        # Report arming/mode changes at once (MAVSDK's offboard watchdog looks at heartbeats).
        self._send_heartbeat()

    def _send_streams(self, now: float) -> None:
        for msg_id, stream in self._streams.items():
            if now < stream.next_due:
                continue
            sender = self._message_sender(msg_id)
            if sender is not None:
                sender()
            # Keep the phase, but never try to catch up on missed sends.
            following = stream.next_due + stream.interval
            stream.next_due = following if following > now else now + stream.interval
            if math.isinf(stream.interval):
                stream.next_due = math.inf

    def _time_boot_ms(self) -> int:
        return int(self._vehicle_time() * 1000.0) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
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
            if self._estimator_ready()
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
        state = self._state
        q = [float(x) for x in state.quaternion]
        w = [float(x) for x in state.angular_velocity]
        self._mav.attitude_quaternion_send(self._time_boot_ms(), *q, *w)

    def _send_attitude_euler(self) -> None:
        # Euler angles only here, at the edge, for clients that read ATTITUDE (ZYX, rad).
        w, x, y, z = (float(c) for c in self._state.quaternion)
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        rates = [float(c) for c in self._state.angular_velocity]
        self._mav.attitude_send(self._time_boot_ms(), roll, pitch, yaw, *rates)

    def _send_local_position(self) -> None:
        if not self._estimator_ready():
            return
        state = self._state
        p = [float(x) for x in state.position]
        v = [float(x) for x in state.velocity]
        self._mav.local_position_ned_send(self._time_boot_ms(), *p, *v)

    def _send_odometry(self) -> None:
        if not self._estimator_ready():
            return
        state = self._state
        q = np.asarray(state.quaternion, dtype=np.float64)
        v_body = to_rotation_matrix(q).T @ np.asarray(state.velocity, dtype=np.float64)
        w = [float(x) for x in state.angular_velocity]
        unknown = [math.nan] + [0.0] * 20
        self._mav.odometry_send(
            int(self._vehicle_time() * 1e6),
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
        self._mav.home_position_send(
            round(self._config.home_latitude_deg * 1e7),
            round(self._config.home_longitude_deg * 1e7),
            0,
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self._vehicle_time() * 1e6),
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
            0x4849505053494D00 | self.system_id,  # "HIPPSIM" + sysid
        )


def _replace_error(status: VehicleStatus, error: str) -> VehicleStatus:
    return replace(status, error=error)


__all__ = [
    "LinkCounters",
    "MavlinkVehicle",
    "MavlinkVehicleConfig",
    "Sensor",
    "UdpEndpoint",
    "VehicleModel",
    "VehicleStatus",
    "parse_mavlink_url",
]
