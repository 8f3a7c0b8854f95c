"""The on-board service: detections in, MAVSDK out, one mission step per control period.

:func:`run_service` is what the systemd unit (``hippo run``) and the SITL demo run. It

1. opens the run log (every step, every event, the effective configuration);
2. starts the detection listener feeding the ring estimator;
3. connects to PX4 through MAVSDK, waits for a vehicle estimate, arms (if configured) and
   starts offboard with a neutral setpoint;
4. runs :class:`~companion.mission.RingCatchingMission` at the control rate on absolute time
   (late steps are counted as overruns, never bunched up);
5. ends in a safe state whatever happens — catch, abort, a lost link, a refused command,
   SIGTERM/SIGINT (the ``stop`` event), an exception: a neutral setpoint, offboard stopped
   (PX4 holds), disarmed if the service armed, sockets closed, logs flushed.

The clock of the detections (wall time, ``time.time``) is the mission's clock; control periods
are scheduled on the event loop's monotonic clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.control.controller import TrajectoryController
from companion.estimation.ring_estimator import RingEstimator
from companion.mission import MissionPhase, RingCatchingMission, VehicleSnapshot
from companion.planning.planner import Planner
from companion.runtime.config import CompanionConfig
from companion.runtime.detections import DetectionListener, estimator_sink
from companion.runtime.link import LinkError, LinkLost, MavsdkLink
from companion.runtime.step_log import RunLog

log = logging.getLogger(__name__)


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

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for JSON output."""
        times = np.asarray(self.plan_times) if self.plan_times else np.zeros(0)
        return {
            "phase": self.phase,
            "reason": self.reason,
            "steps": self.steps,
            "catch_time": self.catch_time,
            "overruns": self.overruns,
            "run_directory": self.run_directory,
            "plan_time_median_ms": float(np.median(times) * 1e3) if times.size else None,
            "plan_time_max_ms": float(times.max() * 1e3) if times.size else None,
            "detections": self.detection_counts,
            "estimator": self.estimator_counts,
        }


def build_mission(config: CompanionConfig) -> RingCatchingMission:
    """The mission with planner, controller and estimator as the configuration says."""
    planner = Planner(
        config.vehicle,
        config.feasibility.resolve(config.vehicle),
        environment=config.environment,
        sampling=config.sampling,
        ring=config.ring,
        params=config.planner,
    )
    return RingCatchingMission(
        planner,
        TrajectoryController(config.vehicle, config.controller),
        RingEstimator(config.ring_estimator),
        config.mission,
    )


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
) -> ServiceSummary:
    """Run one ring-catching mission to its end; always leaves the vehicle safe."""
    stop = stop or asyncio.Event()
    directory = (
        Path(run_directory) if run_directory else new_run_directory(config.service.run_directory)
    )
    run_log = RunLog(directory, config_toml=config.to_toml())
    mission = build_mission(config)
    listener = DetectionListener(config.detections, estimator_sink(mission.estimator), clock=clock)
    link = MavsdkLink(config.link)
    summary = ServiceSummary(
        phase=MissionPhase.WAITING.name,
        reason="",
        steps=0,
        catch_time=None,
        overruns=0,
        run_directory=str(directory),
    )
    armed_by_us = False
    try:
        host, port = await listener.start()
        run_log.event("detections_listening", host=host, port=port)
        log.info("listening for ring detections on %s:%d", host, port)
        await link.connect()
        run_log.event("connected", url=config.link.url)
        log.info("connected to the autopilot on %s", config.link.url)
        estimate = await link.wait_for_estimate()
        if config.service.arm:
            await link.arm()
            armed_by_us = True
            run_log.event("armed")
            log.info("armed")
        elif not await _wait_for_operator_arming(link, run_log, stop):
            mission.reason = "stopped (signal) before the vehicle was armed"
            return summary
        estimate = link.latest_estimate()
        await link.start_offboard(mission.controller.neutral(estimate.quaternion))
        run_log.event("offboard_started")
        log.info("offboard started: mission running at %g Hz", config.mission.rate)
        await _control_loop(config, mission, link, run_log, stop, clock, summary)
    except (LinkLost, LinkError) as exc:
        summary.reason = f"link: {exc}"
        run_log.event("link_error", message=str(exc))
        log.error("link: %s", exc)
    except Exception as exc:  # anything else: log it, make the vehicle safe, re-raise
        summary.reason = f"error: {exc!r}"
        run_log.event("error", message=repr(exc))
        raise
    finally:
        summary.phase = mission.phase.name  # where it was, also when interrupted
        summary.reason = mission.reason or summary.reason
        summary.steps = mission.steps
        summary.catch_time = (
            None
            if mission.catch_time is None or mission.start_time is None
            else mission.catch_time - mission.start_time
        )
        await _make_safe(link, mission, run_log, armed_by_us and config.service.disarm_at_end)
        summary.detection_counts = listener.counts
        summary.estimator_counts = {str(k): v for k, v in mission.estimator.counts.items()}
        await listener.close()
        await link.close()
        run_log.event("finished", **summary.as_dict())
        log.info("finished: %s (%s), %d steps", summary.phase, summary.reason, summary.steps)
        run_log.close()
    return summary


async def _wait_for_operator_arming(link: MavsdkLink, run_log: RunLog, stop: asyncio.Event) -> bool:
    """Wait until someone else arms the vehicle; False if ``stop`` came first."""
    run_log.event("waiting_for_arming")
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


async def _control_loop(
    config: CompanionConfig,
    mission: RingCatchingMission,
    link: MavsdkLink,
    run_log: RunLog,
    stop: asyncio.Event,
    clock: Callable[[], float],
    summary: ServiceSummary,
) -> None:
    loop = asyncio.get_running_loop()
    period = 1.0 / config.mission.rate
    next_tick = loop.time()
    while not stop.is_set():
        estimate = link.latest_estimate()  # raises LinkLost when stale
        if link.flight_mode not in ("OFFBOARD", "UNKNOWN") and mission.steps > config.mission.rate:
            raise LinkError(f"PX4 left offboard (flight mode {link.flight_mode})")
        result = mission.step(clock(), VehicleSnapshot.of(estimate))
        await link.send(result.command)
        result.record["estimate_age"] = loop.time() - estimate.stamp
        run_log.step(result.record)
        if result.plan is not None:
            summary.plan_times.append(result.plan.calculation_duration)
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
            await asyncio.wait_for(stop.wait(), delay)
    if stop.is_set():
        mission.reason = mission.reason or "stopped (signal)"
        run_log.event("stopped")
        log.info("stopped by signal")


async def _make_safe(
    link: MavsdkLink, mission: RingCatchingMission, run_log: RunLog, disarm: bool
) -> None:
    """Neutral setpoint, offboard stop, disarm; each step tried even if an earlier one fails."""
    steps: list[tuple[str, Any]] = []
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
