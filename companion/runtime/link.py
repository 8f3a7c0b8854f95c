"""The MAVSDK link to PX4: vehicle estimate in, offboard attitude + thrust setpoints out.

An asyncio edge around the MAVSDK ≥ 4 native binding (``mavsdk.asyncio``). It

* connects (``udpin://127.0.0.1:14540`` by default) and waits for the autopilot;
* keeps the latest :class:`VehicleEstimate` from ODOMETRY (position NED, attitude quaternion,
  body rates) and LOCAL_POSITION_NED (velocity NED), plus armed state and flight mode;
* arms, starts offboard with a first setpoint (PX4 requires the stream to run before the
  switch), sends one setpoint per control step, stops offboard (PX4 goes to hold) and disarms.

Conversions happen here and only here: MAVSDK's ``set_attitude`` takes ZYX Euler angles in
degrees, so the quaternion setpoint is decomposed at the edge (robustly at pitch ±90°: the
vehicle dives vertically) and MAVSDK recomposes the quaternion it sends in SET_ATTITUDE_TARGET.
The scalar thrust goes to PX4's ``thrust_body[0]`` (forward) on a submarine, with its sign: a
negative thrust is reverse thrust on the reversible rotors (MAVSDK passes it unchanged although
it documents 0..1; PX4's receiver, ``uuv_att_control`` and the allocator keep it, docs/design.md
§8.3). The command is clipped to [−1, 1].

Link loss: no estimate for ``telemetry_timeout`` seconds, or MAVSDK reporting the system
disconnected, raises :class:`LinkLost` from :meth:`MavsdkLink.latest_estimate`; PX4's own
offboard-loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) then takes the vehicle to safety.

Commands use MAVSDK's blocking plugins (``mavsdk.plugins.*``, ctypes over libcmavsdk) run in
executor threads — exactly what ``mavsdk.asyncio``'s wrappers do — so that
:meth:`MavsdkLink.emergency_stop` can use the *same* Offboard plugin from another thread (the
watchdog's, :mod:`companion.runtime.watchdog`) while the event loop is stalled. A lock and a
latch order the two: after an emergency stop every further setpoint is refused.

PX4's clock: every estimate carries ODOMETRY's ``time_usec`` (PX4's time since boot);
:attr:`MavsdkLink.px4_boot_time` is the wall-clock time of PX4's boot estimated from it
(the smallest receive time minus PX4 time seen: the offset with the least transport delay),
which lines the run log up with PX4's ULog. For camera-frame detections the link also keeps
the odometry of the last ``pose_history`` seconds by PX4 time
(:attr:`MavsdkLink.pose_history`) and the offset wall − PX4 time over a sliding window
(:attr:`MavsdkLink.clock_offset`, following the clocks' drift), from which
:class:`~companion.estimation.camera_frame.CameraPlacement` takes the vehicle's pose at a
capture stamp.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import AttitudeThrustCommand
from companion.estimation.camera_frame import ClockOffset, PoseHistory
from companion.model.rotations import quat_from_euler, to_rotation_matrix
from companion.params import ConfigError, require_positive

FloatArray = NDArray[np.float64]
log = logging.getLogger(__name__)


class LinkError(RuntimeError):
    """The autopilot refused or did not answer a request (message says which and why)."""


class LinkLost(LinkError):
    """The vehicle estimate went stale or the autopilot disconnected."""


MAVSDK_SCHEMES = ("udpin", "udpout", "tcpin", "tcpout", "serial", "serial_flowcontrol")
"""Connection URL schemes MAVSDK accepts (``udp://`` and ``tcp://`` are its deprecated ones)."""


@dataclass(frozen=True)
class LinkParams:
    """The ``[link]`` table."""

    url: str = "udpin://127.0.0.1:14540"
    """MAVSDK connection URL of the autopilot's offboard link (loopback by default)."""
    connect_timeout: float = 10.0
    """How long to wait for the autopilot to appear [s]."""
    estimate_timeout: float = 5.0
    """How long to wait for the first complete vehicle estimate after connecting [s]."""
    telemetry_timeout: float = 0.5
    """An estimate older than this [s] means the link is lost."""
    telemetry_rate: float = 50.0
    """Rate requested for attitude/position/odometry telemetry [Hz]."""
    pose_history: float = 1.5
    """Seconds of PX4 odometry kept to place camera-frame detections at their capture stamp
    (at least ``detections.max_age`` is useful: older detections are refused anyway)."""
    clock_window: float = 1.0
    """Window [s] of the sliding minimum that maps PX4's time to the wall clock: the least
    delayed of 50 samples at 50 Hz; short, so that it follows a clock that drifts (a stand-in
    running at 97 % of real time under load drifts 30 ms in it) or steps."""

    def __post_init__(self) -> None:
        if not self.url or "://" not in self.url:
            raise ConfigError(
                f"link.url must be a MAVSDK URL like udpin://127.0.0.1:14540, got {self.url!r}"
            )
        if self.url.startswith("udp://"):
            raise ConfigError(
                "link.url: 'udp://' is deprecated in MAVSDK; use udpin:// or udpout://"
            )
        scheme = self.url.split("://", 1)[0]
        if scheme not in MAVSDK_SCHEMES:
            raise ConfigError(
                f"link.url: unknown scheme {scheme + '://'!r} in {self.url!r}; MAVSDK takes "
                + ", ".join(f"{s}://" for s in MAVSDK_SCHEMES)
            )
        require_positive("link.connect_timeout", self.connect_timeout)
        require_positive("link.estimate_timeout", self.estimate_timeout)
        require_positive("link.telemetry_timeout", self.telemetry_timeout)
        require_positive("link.telemetry_rate", self.telemetry_rate)
        require_positive("link.pose_history", self.pose_history)
        require_positive("link.clock_window", self.clock_window)


@dataclass(frozen=True)
class VehicleEstimate:
    """PX4's state estimate as received (world NED, body FRD, SI)."""

    stamp: float
    """Local monotonic receive time [s]."""
    position: FloatArray
    """(3,) [m] NED."""
    velocity: FloatArray
    """(3,) [m/s] NED."""
    quaternion: FloatArray
    """(4,) w, x, y, z body FRD → world NED."""
    angular_velocity: FloatArray
    """(3,) [rad/s] body FRD."""
    px4_time: float = math.nan
    """PX4's timestamp of the odometry [s since PX4 boot] (NaN if the autopilot sent none)."""


def euler_zyx_from_quaternion(q: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a quaternion, ZYX convention, exact also at pitch ±90°.

    Edge use only (MAVSDK's ``set_attitude``). At gimbal lock (|cos pitch| < 1e-9) roll is set
    to 0 and yaw carries the whole rotation about the vertical, so that recomposing the three
    angles gives back the same rotation.
    """
    R = to_rotation_matrix(np.asarray(q, dtype=np.float64))
    sin_pitch = float(np.clip(-R[2, 0], -1.0, 1.0))
    pitch = math.asin(sin_pitch)
    cos_pitch = math.hypot(R[2, 1], R[2, 2])
    if cos_pitch > 1e-9:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
        pitch = math.atan2(-R[2, 0], cos_pitch)  # better conditioned than asin near ±90°
    else:
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


_MAVSDK_LEVELS = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}
_mavsdk_log = logging.getLogger("mavsdk")


def route_mavsdk_logging() -> None:
    """Send MAVSDK's own log lines to the ``mavsdk`` Python logger instead of stdout."""
    from mavsdk.logging import log_subscribe

    def forward(level: Any, message: str, file: str | None, line: int) -> bool:
        _mavsdk_log.log(_MAVSDK_LEVELS.get(int(level), logging.INFO), "%s", message)
        return True  # suppress MAVSDK's default printing

    log_subscribe(forward)


def _vec(*values: float) -> FloatArray:
    return np.array(values, dtype=np.float64)


class MavsdkLink:
    """One MAVSDK connection to one autopilot. Use ``async with MavsdkLink(params) as link``."""

    def __init__(
        self,
        params: LinkParams | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.params = params or LinkParams()
        self._clock = clock
        self._wall_clock = wall_clock
        self._mavsdk: Any = None
        self._system: Any = None
        self._offboard: Any = None  # blocking mavsdk.plugins.offboard.Offboard (one instance)
        self._action: Any = None  # blocking mavsdk.plugins.action.Action
        self._param: Any = None  # mavsdk.asyncio ParamAsync
        self._telemetry: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._pose: tuple[float, FloatArray, FloatArray, FloatArray, float] | None = None
        self._velocity: tuple[float, FloatArray] | None = None
        self.armed = False
        self.flight_mode = "UNKNOWN"
        self.connected = False
        self.offboard_started = False
        self.px4_boot_time: float | None = None
        """Wall-clock time [s] of PX4's boot (``time.time() - px4_time``, smallest seen)."""
        self.pose_history = PoseHistory(self.params.pose_history)
        """PX4's odometry of the last ``link.pose_history`` seconds, by PX4 time."""
        self.clock_offset = ClockOffset(self.params.clock_window)
        """wall clock − PX4 time, from the odometry's receive times."""
        self.pose_listeners: list[Callable[[], None]] = []
        """Called (on the loop) after each odometry joined :attr:`pose_history`."""
        self._estimate_event = asyncio.Event()
        self._setpoint_lock = threading.Lock()
        self._latched = False

    # ---- lifecycle ----
    async def __aenter__(self) -> MavsdkLink:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> None:
        """Connect, find the autopilot and start the telemetry subscriptions."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard

        route_mavsdk_logging()
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.params.url)
        except Exception as exc:
            raise LinkError(f"cannot open {self.params.url}: {exc}") from exc
        system = await self._mavsdk.first_autopilot(timeout_s=self.params.connect_timeout)
        if system is None:
            raise LinkError(
                f"no autopilot on {self.params.url} within {self.params.connect_timeout} s"
            )
        self._system = system
        self.connected = True
        # the blocking plugins on the wrapped system, as mavsdk.asyncio's wrappers build them
        self._offboard = Offboard(system._system)
        self._action = Action(system._system)
        self._param = ParamAsync(system)
        self._telemetry = TelemetryAsync(system)
        rate = self.params.telemetry_rate
        for setter in ("set_rate_odometry", "set_rate_position_velocity_ned"):
            with contextlib.suppress(Exception):  # an autopilot may refuse rates it streams anyway
                await getattr(self._telemetry, setter)(rate)
        self._spawn(self._watch_odometry())
        self._spawn(self._watch_velocity())
        self._spawn(self._watch_armed())
        self._spawn(self._watch_flight_mode())
        self._spawn(self._watch_connection())

    async def close(self) -> None:
        """Stop the subscriptions and destroy the MAVSDK instance (idempotent)."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()
        if self._mavsdk is not None:
            with self._setpoint_lock:  # never destroy under a running emergency stop
                self._latched = True
                self._mavsdk.destroy()
                self._mavsdk = None

    def _spawn(self, coro: Any) -> None:
        self._tasks.append(asyncio.get_running_loop().create_task(coro))

    # ---- telemetry ----
    async def _consume(self, stream: AsyncIterator[Any], handle: Callable[[Any], None]) -> None:
        async for item in stream:
            try:
                handle(item)
            except (TypeError, ValueError) as exc:  # malformed telemetry: skip, keep listening
                log.warning("ignoring malformed telemetry %r: %s", item, exc)

    async def _watch_odometry(self) -> None:
        def handle(odo: Any) -> None:
            q = _vec(odo.q.w, odo.q.x, odo.q.y, odo.q.z)
            p = _vec(odo.position_body.x_m, odo.position_body.y_m, odo.position_body.z_m)
            w = _vec(
                odo.angular_velocity_body.roll_rad_s,
                odo.angular_velocity_body.pitch_rad_s,
                odo.angular_velocity_body.yaw_rad_s,
            )
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p)) and np.all(np.isfinite(w))):
                raise ValueError("non-finite odometry")
            q /= np.linalg.norm(q)
            px4_time = int(odo.time_usec) / 1e6 if int(odo.time_usec) > 0 else math.nan
            if math.isfinite(px4_time):
                received = self._wall_clock()
                boot = received - px4_time
                if self.px4_boot_time is None or boot < self.px4_boot_time:
                    self.px4_boot_time = boot
                self.clock_offset.add(received, px4_time)
                v = _vec(odo.velocity_body.x_m_s, odo.velocity_body.y_m_s, odo.velocity_body.z_m_s)
                velocity = to_rotation_matrix(q) @ v if np.all(np.isfinite(v)) else np.zeros(3)
                self.pose_history.add(px4_time, p, q, velocity, w)
                for listener in self.pose_listeners:
                    try:
                        listener()
                    except Exception as exc:  # a listener's failure never stops telemetry
                        log.warning("pose listener failed: %r", exc)
            self._pose = (self._clock(), p, q, w, px4_time)
            self._notify()

        await self._consume(self._telemetry.subscribe_odometry(), handle)

    async def _watch_velocity(self) -> None:
        def handle(pv: Any) -> None:
            v = _vec(pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
            if not np.all(np.isfinite(v)):
                raise ValueError("non-finite velocity")
            self._velocity = (self._clock(), v)
            self._notify()

        await self._consume(self._telemetry.subscribe_position_velocity_ned(), handle)

    async def _watch_armed(self) -> None:
        async for armed in self._telemetry.subscribe_armed():
            self.armed = bool(armed)

    async def _watch_flight_mode(self) -> None:
        async for mode in self._telemetry.subscribe_flight_mode():
            self.flight_mode = getattr(mode, "name", str(mode))

    async def _watch_connection(self) -> None:
        async for connected in self._system.is_connected_state():
            self.connected = bool(connected)

    def _notify(self) -> None:
        if self._pose is not None and self._velocity is not None:
            self._estimate_event.set()

    def latest_estimate(self) -> VehicleEstimate:
        """The newest complete estimate; raises LinkLost when it is stale or disconnected."""
        if not self.connected:
            raise LinkLost("autopilot disconnected")
        if self._pose is None or self._velocity is None:
            raise LinkLost("no vehicle estimate received yet")
        stamp, p, q, w, px4_time = self._pose
        v_stamp, v = self._velocity
        age = self._clock() - min(stamp, v_stamp)
        if age > self.params.telemetry_timeout:
            raise LinkLost(
                f"vehicle estimate is {age:.2f} s old (limit {self.params.telemetry_timeout} s)"
            )
        return VehicleEstimate(
            stamp=stamp, position=p, velocity=v, quaternion=q, angular_velocity=w, px4_time=px4_time
        )

    def latest_quaternion(self) -> FloatArray | None:
        """The newest attitude (4,), however old (any thread; None before the first one)."""
        pose = self._pose
        return None if pose is None else pose[2].copy()

    async def wait_for_estimate(self, fresh: bool = False) -> VehicleEstimate:
        """Wait (up to estimate_timeout) for the first complete estimate (``fresh``: for the
        next one from now — pose and velocity both received since the call, e.g. after the
        loop was busy with something else; one stream's update alone while the other lags
        is not yet an estimate)."""
        since = self._clock()

        async def complete() -> None:
            while True:
                if fresh:
                    self._estimate_event.clear()
                await self._estimate_event.wait()
                if not fresh:
                    return
                assert self._pose is not None and self._velocity is not None
                if min(self._pose[0], self._velocity[0]) >= since:
                    return

        try:
            await asyncio.wait_for(complete(), self.params.estimate_timeout)
        except TimeoutError as exc:
            raise LinkLost(f"no vehicle estimate within {self.params.estimate_timeout} s") from exc
        return self.latest_estimate()

    # ---- parameters ----
    async def read_param(self, name: str, integer: bool) -> int | float:
        """One PX4 parameter (``integer``: an INT32 one); LinkError with MAVSDK's reason."""
        if integer:
            return int(await self._call(self._param.get_param_int(name), f"read {name}"))
        return float(await self._call(self._param.get_param_float(name), f"read {name}"))

    # ---- commands ----
    async def arm(self) -> None:
        """Arm the vehicle; LinkError with PX4's reason if refused."""
        self._refuse_if_latched("arm")
        await self._blocking(self._action.arm, "arm")

    async def disarm(self) -> None:
        """Disarm the vehicle."""
        await self._blocking(self._action.disarm, "disarm")

    async def start_offboard(self, first: AttitudeThrustCommand) -> None:
        """Set the first setpoint, then switch PX4 to offboard."""
        await self.send(first)
        self._refuse_if_latched("offboard start")
        await self._blocking(self._offboard.start, "offboard start")
        self.offboard_started = True

    async def send(self, command: AttitudeThrustCommand) -> None:
        """Send one attitude + thrust setpoint (MAVSDK repeats the last one at 20 Hz)."""
        attitude = _mavsdk_attitude(command)

        def set_attitude() -> None:
            with self._setpoint_lock:
                self._refuse_if_latched("set_attitude")
                self._offboard.set_attitude(attitude)

        await self._blocking(set_attitude, "set_attitude")

    async def stop_offboard(self) -> None:
        """Leave offboard (PX4 holds); safe to call when offboard never started."""
        if not self.offboard_started:
            return
        await self._blocking(self._offboard.stop, "offboard stop")
        self.offboard_started = False

    @property
    def latched(self) -> bool:
        """Whether :meth:`emergency_stop` ran (setpoints and arming are refused since)."""
        return self._latched

    def emergency_stop(
        self, neutral: AttitudeThrustCommand | None, disarm: bool
    ) -> list[tuple[str, str]]:
        """From any thread, blocking: neutral setpoint, offboard stop, disarm (if ``disarm``).

        Latches the link first, so that no later :meth:`send` overwrites the neutral setpoint.
        Returns (step, outcome) pairs; every step is tried even if an earlier one failed.
        """
        outcomes: list[tuple[str, str]] = []
        with self._setpoint_lock:
            if self._latched or self._offboard is None:
                return [("emergency_stop", "skipped: link closed or already stopped")]
            self._latched = True
            if neutral is not None:
                outcomes.append(
                    ("neutral_setpoint", _outcome(self._offboard.set_attitude, neutral))
                )
        if self.offboard_started:
            outcome = _outcome(self._offboard.stop)
            outcomes.append(("offboard_stopped", outcome))
            if outcome == "ok":
                self.offboard_started = False
        if disarm:
            outcomes.append(("disarmed", _outcome(self._action.disarm)))
        return outcomes

    def _refuse_if_latched(self, what: str) -> None:
        if self._latched:
            raise LinkError(f"{what} refused: the link was made safe by an emergency stop")

    async def _blocking(self, function: Callable[[], Any], what: str) -> Any:
        """Run a blocking MAVSDK call in an executor thread (as ``mavsdk.asyncio`` does)."""
        loop = asyncio.get_running_loop()
        return await self._call(loop.run_in_executor(None, function), what)

    async def _call(self, awaitable: Any, what: str) -> Any:
        try:
            return await awaitable
        except LinkError:
            raise
        except Exception as exc:  # MAVSDK raises ActionError/OffboardError carrying a result
            result = getattr(getattr(exc, "result", None), "name", None)
            raise LinkError(f"{what} failed: {result or exc}") from exc


def _mavsdk_attitude(command: AttitudeThrustCommand) -> Any:
    """MAVSDK's Euler-degree Attitude of ``command`` (ValueError if it is not finite)."""
    from mavsdk.plugins.offboard import Attitude

    thrust = float(np.clip(command.thrust_command, -1.0, 1.0))  # < 0: reverse (the brake)
    if not math.isfinite(thrust) or not np.all(np.isfinite(command.quaternion)):
        raise ValueError(f"refusing to send a non-finite setpoint: {command}")
    roll, pitch, yaw = euler_zyx_from_quaternion(command.quaternion)
    return Attitude(math.degrees(roll), math.degrees(pitch), math.degrees(yaw), thrust)


def _outcome(function: Callable[..., Any], command: AttitudeThrustCommand | None = None) -> str:
    """Run one blocking MAVSDK call: "ok" or the reason it failed."""
    try:
        if command is None:
            function()
        else:
            function(_mavsdk_attitude(command))
    except Exception as exc:
        result = getattr(getattr(exc, "result", None), "name", None)
        return f"failed: {result or exc!r}"
    return "ok"


def command_quaternion_after_mavsdk(command: AttitudeThrustCommand) -> FloatArray:
    """The quaternion MAVSDK will put on the wire for ``command`` (round trip through Euler)."""
    roll, pitch, yaw = euler_zyx_from_quaternion(command.quaternion)
    return quat_from_euler(roll, pitch, yaw)
