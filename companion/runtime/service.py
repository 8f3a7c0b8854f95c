"""The on-board service: detections in, MAVSDK out, one mission step per control period.

:func:`run_service` is what the systemd unit (``hippo run``) and the SITL demo run. It

1. takes the link's instance lock (:mod:`~companion.runtime.instance_lock`): a second
   instance on the same link raises :class:`InstanceLocked` before touching anything;
2. opens a fresh run log (refusing a used run directory): header, every step, every event,
   the effective configuration — written by a thread of its own;
3. starts the detection listener (its own receiver thread) feeding the ring estimator;
4. connects to PX4 through MAVSDK, waits for a vehicle estimate (systemd: READY=1), runs the
   PX4 preflight (:mod:`~companion.runtime.preflight`: wrong parameters end the run before
   arming), then — by default — waits *disarmed* until the ring track is CONFIRMED (announced
   once a second in the log and in the systemd STATUS), arms and starts offboard with a
   neutral setpoint (``--no-arm``: waits for an operator to arm instead);
5. runs :class:`~companion.mission.RingCatchingMission` at the control rate on absolute time
   (late steps are counted as overruns, never bunched up); each step kicks the control-loop
   watchdog (:mod:`~companion.runtime.watchdog`, a thread that makes the vehicle safe if the
   steps stop) and pings systemd's watchdog (WATCHDOG=1);
6. ends in a safe state whatever happens — catch, abort, a lost link, a refused command,
   a failed preflight, a stalled loop, SIGTERM/SIGINT (the ``stop`` event), an exception: a
   neutral setpoint, offboard stopped (PX4 holds), disarmed if the service armed, sockets
   closed, logs flushed (systemd: STOPPING=1).

The clock of the detections (wall time, ``time.time``) is the mission's clock; control periods
are scheduled on the event loop's monotonic clock.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import numpy as np

from companion.control.controller import TrajectoryController
from companion.estimation.camera_frame import CameraPlacement
from companion.estimation.detection_format import RingDetection
from companion.estimation.ring_estimator import RingEstimator, TrackState
from companion.mission import MissionPhase, RingCatchingMission, VehicleSnapshot
from companion.model.px4_attitude import AttitudeGains
from companion.params import ConfigError
from companion.planning.planner import Planner
from companion.runtime.collector import StepCollector
from companion.runtime.config import CompanionConfig
from companion.runtime.detections import DetectionListener, PlacingSink, estimator_sink
from companion.runtime.instance_lock import InstanceLock, InstanceLocked
from companion.runtime.link import LinkError, LinkLost, MavsdkLink
from companion.runtime.preflight import run_preflight
from companion.runtime.px4_param_file import ParamFile
from companion.runtime.sd_notify import SystemdNotifier
from companion.runtime.step_log import RunLog
from companion.runtime.watchdog import ControlWatchdog
from px4_params import param_file as shipped_param_file

log = logging.getLogger(__name__)

__all__ = ["InstanceLocked", "ServiceSummary", "run_service"]


class WatchdogTripped(RuntimeError):
    """The control loop stalled and the watchdog made the vehicle safe."""


@dataclass
class ServiceSummary:
    """How a run ended."""

    phase: str
    reason: str
    steps: int
    catch_time: float | None
    overruns: int
    run_directory: str
    plan_times: list[float] = field(default_factory=list)
    detection_counts: dict[str, int] = field(default_factory=dict)
    estimator_counts: dict[str, int] = field(default_factory=dict)
    preflight: dict[str, Any] | None = None
    watchdog: dict[str, Any] | None = None
    detection_seq_span: int | None = None
    """Detections the camera numbered between the first and the last accepted one."""
    detection_cpu_seconds: float = 0.0
    """CPU time of the detection receiver thread [s]."""
    detections_waited: int = 0
    """Camera-frame detections that arrived before the odometry of their capture instant and
    waited for it."""
    budget_exhausted: int = 0
    """Steps whose planning ran into the mission's planning budget."""
    warm_up: dict[str, float] | None = None
    """Seconds the warm-up before arming took (``kernel_seconds``: compiling or loading the
    planner's kernels)."""
    collect_longest: float = 0.0
    """The longest garbage collection between two control steps [s]."""

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for JSON output."""
        times = np.asarray(self.plan_times) if self.plan_times else np.zeros(0)
        return {
            "phase": self.phase,
            "reason": self.reason,
            "steps": self.steps,
            "catch_time": self.catch_time,
            "overruns": self.overruns,
            "overrun_fraction": self.overruns / self.steps if self.steps else 0.0,
            "budget_exhausted": self.budget_exhausted,
            "warm_up": self.warm_up,
            "run_directory": self.run_directory,
            "plan_time_median_ms": float(np.median(times) * 1e3) if times.size else None,
            "plan_time_p99_ms": float(np.percentile(times, 99) * 1e3) if times.size else None,
            "plan_time_max_ms": float(times.max() * 1e3) if times.size else None,
            "collect_time_max_ms": self.collect_longest * 1e3,
            "detections": self.detection_counts,
            "estimator": self.estimator_counts,
            "preflight": self.preflight,
            "watchdog": self.watchdog,
            "detection_seq_span": self.detection_seq_span,
            "detection_cpu_seconds": self.detection_cpu_seconds,
            "detections_waited": self.detections_waited,
        }


class StepDeferredSink:
    """The detection callback while control steps run in a worker thread.

    Detections arrive on the event loop; a step reads the ring estimator in the planning
    thread. While a step is in flight (``busy``) detections are kept, in order, and fused
    when it has returned (:meth:`flush`, on the loop): the estimator is never touched by two
    threads, and a detection waits at most one planning time (its receive time is kept, so
    the filter fuses it at the right time).
    """

    def __init__(self, sink: Callable[[RingDetection, float], None]) -> None:
        self._sink = sink
        self.busy = False
        self._pending: list[tuple[RingDetection, float]] = []

    def __call__(self, detection: RingDetection, received_at: float) -> None:
        if self.busy:
            self._pending.append((detection, received_at))
        else:
            self._sink(detection, received_at)

    def flush(self) -> None:
        """Fuse the detections kept during the step, in their order of arrival."""
        pending, self._pending = self._pending, []
        for detection, received_at in pending:
            self._sink(detection, received_at)


def build_mission(
    config: CompanionConfig, planner_clock: Callable[[], float] = time.perf_counter
) -> RingCatchingMission:
    """The mission with planner, controller and estimator as the configuration says.

    ``planner_clock`` [s] measures the planning and ends it at the budget (a simulation can
    pass a clock of its own to model a slower computer).
    """
    gains = px4_attitude_gains(config)
    limits = config.feasibility.resolve(config.vehicle)
    check_rate_limit(limits.omega_max, gains)
    planner = Planner(
        config.vehicle,
        limits,
        environment=config.environment,
        sampling=config.sampling,
        ring=config.ring,
        params=config.planner,
        clock=planner_clock,
        braking=config.braking,
        detours=config.detours,
    )
    return RingCatchingMission(
        planner,
        TrajectoryController(config.vehicle, config.controller, gains),
        RingEstimator(config.ring_estimator),
        config.mission,
    )


RATE_HEADROOM = 0.85
"""Share of PX4's largest steady rate P/D the planner may plan with: the rest of the attitude
error signal (sin θ ≤ 1) stays for tracking feedback."""


def px4_attitude_gains(config: CompanionConfig) -> AttitudeGains:
    """PX4's attitude gains on the vehicle: those of the parameter file the preflight checks
    the vehicle against (``[preflight] param_file``), or of the shipped HippoCampus file where
    that file is not on this machine (a laptop with the vehicle's configuration)."""
    try:
        source: Path | Traversable = config.preflight.resolve_param_file()
    except ConfigError:
        source = shipped_param_file()
    return AttitudeGains.from_param_file(ParamFile.load(source))


def check_rate_limit(omega_max: float, gains: AttitudeGains) -> None:
    """ConfigError unless the planner's body-rate limit ``omega_max`` [rad/s] is one PX4's
    attitude law can command: at most RATE_HEADROOM · P/D on pitch and yaw (docs/design.md
    §7.1; the roll axis is not turned by the planned rotation)."""
    steady = float(min(gains.max_steady_rate[1:]))
    if omega_max > RATE_HEADROOM * steady:
        raise ConfigError(
            f"feasibility.omega_max = {omega_max:g} rad/s cannot be flown: with "
            f"UUV_PITCH_P/D = {gains.pitch_p:g}/{gains.pitch_d:g} and UUV_YAW_P/D = "
            f"{gains.yaw_p:g}/{gains.yaw_d:g} PX4's attitude law commands at most P/D = "
            f"{steady:g} rad/s; plan with at most {RATE_HEADROOM * steady:.3g} rad/s or raise P"
        )


def warm_up(config: CompanionConfig, steps: int = 5) -> dict[str, float]:
    """Compile the planner's kernels, then run a throwaway mission on synthetic data.

    The first planning step pays one-off costs (compiling or loading the fused kernels, lazily
    built tables, first calls into numpy and scipy, allocator growth) that can exceed the
    watchdog's limit on a busy machine; paid here, before arming, the first real step is as
    fast as any other. Returns ``{"seconds": total, "kernel_seconds": compile or load}``.
    """
    started = time.perf_counter()
    mission = build_mission(config)
    kernels = mission.planner.warm_up()
    lower = np.asarray(config.environment.tank.lower, dtype=np.float64)
    upper = np.asarray(config.environment.tank.upper, dtype=np.float64)
    centre = 0.5 * (lower + upper)
    ring = centre + np.array([0.0, 0.25 * (upper[1] - lower[1]), 0.0])
    vehicle = VehicleSnapshot(
        position=centre - np.array([0.0, 0.25 * (upper[1] - lower[1]), 0.0]),
        velocity=np.zeros(3),
        quaternion=np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]),  # nose along +y
        angular_velocity=np.zeros(3),
    )
    now = 1000.0
    for seq in range(10):
        stamp = now - 0.5 + 0.05 * seq
        detection = RingDetection(stamp, ring, np.array([0.0, 1.0, 0.0]), seq=seq)
        mission.estimator.add(detection, now=stamp)
    for k in range(steps):
        mission.step(now + k / config.mission.rate, vehicle)
    return {"seconds": time.perf_counter() - started, "kernel_seconds": kernels}


def new_run_directory(parent: str | Path) -> Path:
    """A fresh ``parent/YYYYmmdd-HHMMSS[-n]`` directory."""
    base = Path(parent) / time.strftime("%Y%m%d-%H%M%S")
    candidate, n = base, 1
    while candidate.exists():
        candidate = base.with_name(f"{base.name}-{n}")
        n += 1
    candidate.mkdir(parents=True)
    return candidate


async def run_service(
    config: CompanionConfig,
    stop: asyncio.Event | None = None,
    run_directory: str | Path | None = None,
    clock: Callable[[], float] = time.time,
    notifier: SystemdNotifier | None = None,
) -> ServiceSummary:
    """Run one ring-catching mission to its end; always leaves the vehicle safe.

    Raises :class:`InstanceLocked` (another instance serves the link) or
    :class:`~companion.runtime.step_log.RunDirectoryError` before anything is touched.
    """
    lock = InstanceLock(config.link.url, config.service.lock_directory or None)
    lock.acquire()
    try:
        directory = (
            Path(run_directory)
            if run_directory
            else new_run_directory(config.service.run_directory)
        )
        run_log = RunLog(directory, config_toml=config.to_toml())
        try:
            return await _run(
                config,
                stop or asyncio.Event(),
                run_log,
                clock,
                notifier if notifier is not None else SystemdNotifier(None),
            )
        finally:
            run_log.close()
    finally:
        lock.release()


async def _run(
    config: CompanionConfig,
    stop: asyncio.Event,
    run_log: RunLog,
    clock: Callable[[], float],
    notifier: SystemdNotifier,
) -> ServiceSummary:
    mission = build_mission(config)
    link = MavsdkLink(config.link, wall_clock=clock)
    detections = StepDeferredSink(estimator_sink(mission.estimator))
    # camera-frame detections are placed in the world as they arrive (the link's odometry
    # history is updated on this loop too), before the step may defer them
    placement = CameraPlacement(config.camera, link.pose_history, link.clock_offset)
    placing = PlacingSink(placement, detections, clock, config.camera.max_wait)
    listener = DetectionListener(config.detections, placing, clock=clock)
    placing.refused = listener.reclassify
    link.pose_listeners.append(placing.poses_arrived)
    summary = ServiceSummary(
        phase=MissionPhase.WAITING.name,
        reason="",
        steps=0,
        catch_time=None,
        overruns=0,
        run_directory=str(run_log.directory),
    )
    armed = {"by_us": False}
    collector = StepCollector()
    keepalive = _spawn_keepalive(notifier)
    try:
        notifier.status("starting: detection input")
        host, port = await listener.start()
        run_log.event("detections_listening", host=host, port=port)
        notifier.status(f"connecting to PX4 on {config.link.url}")
        log.info("listening for ring detections on %s:%d", host, port)
        await link.connect()
        run_log.event("connected", url=config.link.url)
        log.info("connected to the autopilot on %s", config.link.url)
        await link.wait_for_estimate()
        run_log.update_header(px4_boot_time=link.px4_boot_time)
        notifier.ready("linked to PX4")
        if not await _preflight(config, link, run_log, notifier, summary):
            return summary
        # off the loop, which keeps serving telemetry meanwhile
        summary.warm_up = await asyncio.to_thread(warm_up, config)
        run_log.event("warmed_up", **summary.warm_up)
        # everything allocated so far lives for the run: collected once and frozen out of the
        # collector's way now (most of a second after a kernel compilation: before arming)
        collector.freeze()
        await link.wait_for_estimate(fresh=True)
        if config.service.arm:
            if config.service.arm_when == "ring_confirmed" and not await _wait_for_ring(
                config, mission, link, run_log, notifier, stop, clock
            ):
                return summary
            notifier.status("arming")
            await link.arm()
            armed["by_us"] = True
            run_log.event("armed")
            log.info("armed")
        elif not await _wait_for_operator_arming(link, run_log, notifier, stop):
            mission.reason = "stopped (signal) before the vehicle was armed"
            return summary
        estimate = link.latest_estimate()
        await link.start_offboard(mission.controller.neutral(estimate.quaternion))
        run_log.event("offboard_started")
        log.info("offboard started: mission running at %g Hz", config.mission.rate)
        if keepalive is not None:  # from now on only the control steps ping systemd
            keepalive.cancel()
        # the automatic collections off: they run between the steps (collector.StepCollector)
        collector.start()
        await _control_loop(
            config, mission, link, run_log, stop, clock, summary, notifier, armed, detections,
            collector,
        )  # fmt: skip
    except WatchdogTripped as exc:
        summary.reason = f"watchdog: {exc}"
        log.error("watchdog: %s", exc)
    except (LinkLost, LinkError) as exc:
        summary.reason = f"link: {exc}"
        run_log.event("link_error", message=str(exc))
        log.error("link: %s", exc)
    except Exception as exc:  # anything else: log it, make the vehicle safe, re-raise
        summary.reason = f"error: {exc!r}"
        run_log.event("error", message=repr(exc))
        raise
    finally:
        collector.stop()  # automatic collections again, the frozen objects collectable
        summary.collect_longest = collector.longest
        if keepalive is not None:
            keepalive.cancel()
        summary.phase = mission.phase.name  # where it was, also when interrupted
        summary.reason = mission.reason or summary.reason
        notifier.stopping(f"stopping: {summary.reason or summary.phase}")
        summary.catch_time = (
            None
            if mission.catch_time is None or mission.start_time is None
            else mission.catch_time - mission.start_time
        )
        await _make_safe(link, mission, run_log, armed["by_us"] and config.service.disarm_at_end)
        placing.poses_arrived()  # what still waits is placed or refused now
        summary.detections_waited = placing.waited
        summary.detection_counts = listener.counts
        if listener.seq_span is not None:
            summary.detection_seq_span = listener.seq_span[1] - listener.seq_span[0] + 1
        summary.estimator_counts = {str(k): v for k, v in mission.estimator.counts.items()}
        await listener.close()
        summary.detection_cpu_seconds = listener.cpu_seconds
        await link.close()
        if link.px4_boot_time is not None:
            run_log.update_header(px4_boot_time=link.px4_boot_time)
        run_log.event("finished", **summary.as_dict())
        log.info("finished: %s (%s), %d steps", summary.phase, summary.reason, summary.steps)
    return summary


def _spawn_keepalive(notifier: SystemdNotifier) -> asyncio.Task[None] | None:
    """WATCHDOG=1 from the event loop while there is no control loop (start-up, waiting)."""
    interval = notifier.watchdog_interval
    if interval is None:
        return None

    async def keepalive() -> None:
        while True:
            notifier.watchdog()
            await asyncio.sleep(interval / 4)

    return asyncio.get_running_loop().create_task(keepalive())


async def _preflight(
    config: CompanionConfig,
    link: MavsdkLink,
    run_log: RunLog,
    notifier: SystemdNotifier,
    summary: ServiceSummary,
) -> bool:
    """Check PX4's parameters; False (with the reason in ``summary``) if they are wrong."""
    if not config.preflight.enabled:
        run_log.event("preflight_skipped")
        log.warning("PX4 preflight skipped (--skip-preflight)")
        return True
    notifier.status("preflight: reading PX4 parameters")
    try:
        report = await asyncio.wait_for(
            run_preflight(config.preflight, link.read_param), config.preflight.timeout
        )
    except TimeoutError as exc:
        raise LinkError(
            f"preflight: PX4 parameters not read within {config.preflight.timeout} s"
        ) from exc
    summary.preflight = report.as_dict()
    run_log.event("preflight", **report.as_dict())
    if report.ok:
        log.info("%s", report.summary())
        return True
    summary.reason = report.summary()
    log.error("%s", report.summary())
    return False


async def _wait_for_ring(
    config: CompanionConfig,
    mission: RingCatchingMission,
    link: MavsdkLink,
    run_log: RunLog,
    notifier: SystemdNotifier,
    stop: asyncio.Event,
    clock: Callable[[], float],
) -> bool:
    """Wait disarmed for a CONFIRMED ring track; False on timeout or ``stop`` (reason set)."""
    loop = asyncio.get_running_loop()
    start = next_announcement = loop.time()
    timeout = config.service.ring_wait_timeout
    while True:
        link.latest_estimate()  # raises LinkLost if the vehicle goes silent meanwhile
        track = mission.estimator.state(clock())
        if track is TrackState.CONFIRMED:
            run_log.event("ring_confirmed", waited=loop.time() - start)
            return True
        now = loop.time()
        if now - start > timeout:
            mission.reason = f"no confirmed ring track within {timeout:g} s (never armed)"
            run_log.event("ring_wait_timeout", waited=now - start)
            return False
        if now >= next_announcement:
            text = f"waiting disarmed for the ring: track {track.name}, {now - start:.0f} s"
            log.info("%s", text)
            run_log.event("waiting_for_ring", track=track.name, waited=now - start)
            notifier.status(text)
            next_announcement += 1.0
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 0.05)
        if stop.is_set():
            mission.reason = "stopped (signal) before the ring was confirmed"
            run_log.event("stopped")
            return False


async def _wait_for_operator_arming(
    link: MavsdkLink, run_log: RunLog, notifier: SystemdNotifier, stop: asyncio.Event
) -> bool:
    """Wait until someone else arms the vehicle; False if ``stop`` came first."""
    run_log.event("waiting_for_arming")
    notifier.status("waiting for the operator to arm")
    log.info("waiting for an operator to arm the vehicle")
    while not link.armed:
        link.latest_estimate()  # raises LinkLost if the vehicle goes silent meanwhile
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 0.1)
        if stop.is_set():
            run_log.event("stopped")
            return False
    run_log.event("armed_by_operator")
    log.info("armed by the operator")
    return True


def _start_watchdog(
    config: CompanionConfig,
    mission: RingCatchingMission,
    link: MavsdkLink,
    run_log: RunLog,
    armed: dict[str, bool],
    wake: Callable[[], None],
) -> ControlWatchdog | None:
    if not config.watchdog.enabled:
        return None
    limit = config.watchdog.timeout

    def on_trip(stall: float) -> None:  # in the watchdog thread: no asyncio here
        q = link.latest_quaternion()
        neutral = mission.controller.neutral(q) if q is not None else None
        disarm = armed["by_us"] and config.service.disarm_at_end
        outcomes = link.emergency_stop(neutral, disarm=disarm)
        run_log.event(
            "watchdog_tripped",
            stall=stall,
            limit=limit,
            actions={step: outcome for step, outcome in outcomes},
        )
        wake()

    watchdog = ControlWatchdog(limit, on_trip)
    watchdog.start()
    return watchdog


async def _control_loop(
    config: CompanionConfig,
    mission: RingCatchingMission,
    link: MavsdkLink,
    run_log: RunLog,
    stop: asyncio.Event,
    clock: Callable[[], float],
    summary: ServiceSummary,
    notifier: SystemdNotifier,
    armed: dict[str, bool],
    detections: StepDeferredSink,
    collector: StepCollector,
) -> None:
    loop = asyncio.get_running_loop()
    period = 1.0 / config.mission.rate
    next_tick = loop.time()
    woken = asyncio.Event()

    def wake() -> None:  # from the watchdog thread: end the wait for the next tick
        loop.call_soon_threadsafe(woken.set)

    watchdog = _start_watchdog(config, mission, link, run_log, armed, wake)
    planning = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hippo-planning")
    try:
        while not stop.is_set():
            if watchdog is not None and watchdog.tripped.is_set():
                break
            estimate = link.latest_estimate()  # raises LinkLost when stale
            if (
                link.flight_mode not in ("OFFBOARD", "UNKNOWN")
                and mission.steps > config.mission.rate
            ):
                raise LinkError(f"PX4 left offboard (flight mode {link.flight_mode})")
            # the step (planning) runs in its own thread — the kernels release the GIL — so
            # the loop keeps serving telemetry and the detection link meanwhile
            detections.busy = True  # the estimator belongs to the step until it returns
            try:
                result = await loop.run_in_executor(
                    planning,
                    mission.step,
                    clock(),
                    VehicleSnapshot.of(estimate).ahead(loop.time() - estimate.stamp),
                )
            finally:
                detections.busy = False
                detections.flush()
            await link.send(result.command)
            collector.after_step()  # the setpoint is out: this step's garbage collection
            if watchdog is not None:
                watchdog.kick()
            notifier.watchdog()
            notifier.status(f"offboard: {result.phase.name.lower()}")
            result.record["estimate_age"] = loop.time() - estimate.stamp
            result.record["px4_time"] = estimate.px4_time
            run_log.step(result.record)
            summary.steps += 1  # steps sent and logged (a step that a trip cut off is neither)
            if result.plan is not None:
                summary.plan_times.append(result.plan.calculation_duration)
                summary.budget_exhausted += int(result.plan.budget_exhausted)
            if result.phase.terminal:
                run_log.event(result.phase.name.lower(), reason=mission.reason)
                log.info("mission %s: %s", result.phase.name, mission.reason)
                break
            next_tick += period
            delay = next_tick - loop.time()
            if delay < 0:  # overran: skip the missed ticks instead of bunching them up
                summary.overruns += 1
                next_tick = loop.time()
                delay = 0.0
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(_first(stop, woken), delay)
    except LinkError:
        if watchdog is None or not link.latched:
            raise
        watchdog.stop()  # a setpoint refused after the watchdog latched the link: the trip
    finally:
        planning.shutdown(wait=True)
        if watchdog is not None:
            watchdog.stop()
    if watchdog is not None and watchdog.tripped.is_set():
        summary.watchdog = {
            "stall": watchdog.stall,
            "limit": watchdog.timeout,
            "reaction_time": watchdog.reacted_after,
        }
        raise WatchdogTripped(
            f"no control step for {watchdog.stall:.3f} s (limit {watchdog.timeout:g} s): "
            "neutral setpoint, offboard stopped"
            + (", disarmed" if armed["by_us"] and config.service.disarm_at_end else "")
        )
    if stop.is_set():
        mission.reason = mission.reason or "stopped (signal)"
        run_log.event("stopped")
        log.info("stopped by signal")


async def _first(*events: asyncio.Event) -> None:
    """Wait until any of ``events`` is set."""
    waiters = [asyncio.ensure_future(e.wait()) for e in events]
    try:
        await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for w in waiters:
            w.cancel()


async def _make_safe(
    link: MavsdkLink, mission: RingCatchingMission, run_log: RunLog, disarm: bool
) -> None:
    """Neutral setpoint, offboard stop, disarm; each step tried even if an earlier one fails.

    After a watchdog trip the link is latched (the neutral setpoint is already set): only what
    the watchdog could not do is tried again.
    """
    steps: list[tuple[str, Any]] = []
    if not link.latched:
        try:
            estimate = link.latest_estimate()
            steps.append(
                ("neutral_setpoint", link.send(mission.controller.neutral(estimate.quaternion)))
            )
        except (LinkLost, LinkError):
            pass
    if link.offboard_started:
        steps.append(("offboard_stopped", link.stop_offboard()))
    if disarm and link.armed:
        steps.append(("disarmed", link.disarm()))
    for name, awaitable in steps:
        try:
            await asyncio.wait_for(awaitable, 5.0)
            run_log.event(name)
            log.info("safe state: %s", name.replace("_", " "))
        except Exception as exc:  # keep going: the next step may still work
            run_log.event(f"{name}_failed", message=repr(exc))
            log.warning("safe state: %s failed: %r", name.replace("_", " "), exc)
