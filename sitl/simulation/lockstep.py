"""The companion's mission and the simulator in lock step: closed loop in simulated time.

No MAVLink, no sockets, no wall clock: each control period the companion's
:class:`~companion.mission.RingCatchingMission` sees the simulated vehicle (ground truth as
PX4's estimate), the simulated camera delivers its detections (with latency, noise, dropouts,
outliers, field of view) straight into the ring estimator, and the setpoint is held for one
period of the 6-DOF simulation with PX4's attitude controller. With ``vision=True`` the camera
renders frames instead (:mod:`sitl.sensors.rendered_camera`), ``hippo detect``'s estimator
finds the markers in them, and its camera-frame detections are placed in the world as the
service places them: with the camera mount and the vehicle's pose at the capture stamp from a
pose history fed each control period
(:class:`~companion.estimation.camera_frame.CameraPlacement`). Runs many times faster than real
time, so the analysis tools can repeat experiments over scenarios, seeds and vehicle
models. The same mission code runs on the vehicle (``hippo run``) and in ``hippo demo``.

Ground truth (the nose really passing through the ring, wall and obstacle contacts) comes from
the simulation, independently of what the companion believes.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.camera_frame import (
    CameraPlacement,
    ClockOffset,
    PlacementError,
    PoseHistory,
)
from companion.estimation.detection_format import RingDetection
from companion.mission import MissionPhase, RingCatchingMission, VehicleSnapshot
from companion.model.vehicle import VehicleParams
from companion.planning.goal_sampler import RingGeometry
from companion.runtime.collector import StepCollector
from companion.runtime.config import CompanionConfig
from companion.runtime.service import build_mission
from sitl.sensors.camera import CameraParams, SimulatedCamera
from sitl.sensors.rendered_camera import FrameDetector, RenderedCamera
from sitl.simulation.scenario import Scenario, load_scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation
from sitl.vehicle.world import ObstacleCollision, RingContact, RingPass, WallCollision

FloatArray = NDArray[np.float64]


def companion_config_for(
    scenario: Scenario, base: CompanionConfig | None = None
) -> CompanionConfig:
    """The companion configuration with the scenario's tank, obstacles and ring size.

    The companion is told what the operator would configure for that tank: its geometry, the
    obstacles and the ring's size — never the ring's motion, which it must estimate.
    """
    config = base or CompanionConfig()
    replace: dict[str, Any] = {"environment": scenario.environment}
    if scenario.ring is not None:
        replace["ring"] = RingGeometry(scenario.ring.inner_radius, scenario.ring.outer_radius)
    return dataclasses.replace(config, **replace)


class ScaledClock:
    """The planner clock of a computer ``slowdown`` times slower than this one [s].

    It counts ``slowdown ×`` the real time elapsed since it was made:
    ``t0 + slowdown · (base() − t0)``, ``t0`` the ``base`` clock's reading then
    (``time.perf_counter``: monotonic, so this clock is too). Planning that takes 3 ms here
    takes 9 ms on it at ``slowdown = 3``, so the mission's planning budget ends searches as it
    would on the slower computer. Only elapsed time is scaled, never the clock's origin.
    """

    def __init__(self, slowdown: float, base: Callable[[], float] = time.perf_counter) -> None:
        if not (math.isfinite(slowdown) and slowdown > 0.0):
            raise ValueError(f"the planner slowdown must be a finite number > 0, got {slowdown}")
        self.slowdown = float(slowdown)
        self._base = base
        self.t0 = base()

    def __call__(self) -> float:
        return self.t0 + self.slowdown * (self._base() - self.t0)

    def __repr__(self) -> str:
        return f"ScaledClock({self.slowdown:g})"


@dataclass
class LockstepResult:
    """One closed-loop run."""

    scenario: str
    phase: str
    """The companion's final mission phase (CAUGHT, ABORTED, ... or TIMEOUT of the run)."""
    reason: str
    catch_time: float | None
    """When the companion declared the catch [s, simulated], or None."""
    true_catches: int
    """Catches the simulator saw (ground truth)."""
    true_catch_time: float | None
    """Simulated time of the first true catch [s], or None."""
    wall_collisions: int
    obstacle_collisions: int
    steps: int
    ring_contacts: int = 0
    """Steps at which the hull began touching the ring's rim (ground truth)."""
    contact_times: list[float] = field(default_factory=list)
    """Simulated time of every contact of any kind (wall, obstacle, rim) [s]."""
    contacts: list[tuple[str, str]] = field(default_factory=list)
    """(kind, phase) of every contact: kind ``wall``, ``obstacle`` or ``rim``; phase where the
    mission was: ``approach`` (waiting, tracking), ``pass`` (carrying the hull through),
    ``stop`` (braking after a catch), ``abort`` (braking after an abort) or ``after`` (the
    mission over, the vehicle watched on)."""
    carried_through: bool | None = None
    """After the companion's catch: whether it carried the hull through (room behind)."""
    rest_speed: float | None = None
    """The vehicle's true speed [m/s] at the end of the watch after the mission."""
    passes: list[str] = field(default_factory=list)
    """Outcome name of every crossing of the ring plane by the nose (CAUGHT, RIM, ...)."""
    plan_times: list[float] = field(default_factory=list)
    """Wall time of every planning step [s] (on the planner's clock: with a
    :class:`ScaledClock`, the slower computer's time)."""
    collect_times: list[float] = field(default_factory=list)
    """Wall time of the garbage collection after every control step [s]
    (:class:`companion.runtime.collector.StepCollector`, as in the service)."""
    budget_exhausted: int = 0
    """Planning steps the planning budget ended before their search did (never without a
    ``planner_clock``: the budget is off)."""
    detour_steps: int = 0
    """Planning steps whose chosen plan went through a via (two segments round an obstacle)."""
    time: list[float] = field(default_factory=list)
    """Simulated time of every control step [s]."""
    position: list[FloatArray] = field(default_factory=list)
    """True CoG position (3,) at every control step [m], NED."""
    ring_position: list[FloatArray | None] = field(default_factory=list)
    """True ring centre (3,) at every control step [m], NED (None without a ring)."""
    records: list[dict[str, Any]] = field(default_factory=list)
    """The mission's step records (what the run log of the service holds)."""
    frames: dict[str, int] = field(default_factory=dict)
    """With ``vision``: rendered frames by the estimator's outcome (``ok``, ``no_markers``, …)
    and camera-frame detections refused by the placement (by its reason)."""

    @property
    def caught(self) -> bool:
        """Whether the nose truly passed through the ring."""
        return self.true_catches > 0

    @property
    def verdict(self) -> str:
        """The run's one class, as every report counts it: ``contact`` (the hull touched a
        wall or an obstacle, at any time), ``caught`` (the nose truly passed through the
        opening; rim contacts are counted apart), ``false catch``, ``missed pass``, ``no
        feasible plan``, ``stopped short`` (terminal guidance gave up where the brake would
        no longer have stopped inside the walls), ``lost track`` or ``timeout``."""
        if self.wall_collisions + self.obstacle_collisions:
            return "contact"
        if self.caught:
            return "caught"
        if self.phase == "CAUGHT":
            return "false catch"
        if self.passes:
            return "missed pass"
        if "no feasible plan" in self.reason:
            return "no feasible plan"
        if "no room to stop" in self.reason:
            return "stopped short"
        if "track" in self.reason or self.phase == "WAITING":
            return "lost track"
        return "timeout"

    def summary(self) -> dict[str, Any]:
        """The scalar figures of the run."""
        times = np.asarray(self.plan_times) if self.plan_times else np.zeros(1)
        return {
            "scenario": self.scenario,
            "phase": self.phase,
            "reason": self.reason,
            "caught": self.caught,
            "catch_time": self.true_catch_time,
            "companion_catch_time": self.catch_time,
            "wall_collisions": self.wall_collisions,
            "obstacle_collisions": self.obstacle_collisions,
            "ring_contacts": self.ring_contacts,
            "steps": self.steps,
            "plan_time_median_ms": float(np.median(times) * 1e3),
            "plan_time_p95_ms": float(np.percentile(times, 95) * 1e3),
            "plan_time_max_ms": float(times.max() * 1e3),
            "budget_exhausted_steps": self.budget_exhausted,
        }


def run_closed_loop(
    scenario: Scenario | str = "default",
    config: CompanionConfig | None = None,
    *,
    sim_vehicle: VehicleParams | None = None,
    camera: CameraParams | None = None,
    seed: int = 0,
    max_time: float = 30.0,
    coast_time: float = 3.0,
    keep_records: bool = True,
    planner_clock: Callable[[], float] | None = None,
    vision: bool = False,
) -> LockstepResult:
    """Run one ring-catching mission against the simulator in simulated time.

    ``config`` is the companion's (default: :func:`companion_config_for` the scenario);
    ``sim_vehicle`` is the *simulated* vehicle (default: the companion's — set it to another
    vehicle for model mismatch). After the mission ends (the vehicle at rest) it is watched on
    for ``coast_time`` seconds with the mission's neutral setpoints, so that a drift into a
    wall or the ring, and a pass the companion declared, are seen (or not) by the simulator.
    ``planner_clock``: the planner measures its time on this clock and
    the mission's planning budget stays on (default: no budget, the run is deterministic;
    :class:`ScaledClock` models a slower computer — the run then depends on this machine's
    speed and load).
    ``vision``: rendered frames through ``hippo detect``'s estimator instead of the simulated
    detections (the camera's rate, latency and mount from ``camera``; its noise, dropouts and
    outliers are the pixels').
    """
    scen = load_scenario(scenario) if isinstance(scenario, str) else scenario
    cfg = config or companion_config_for(scen)
    if planner_clock is None:
        # simulated time: no wall-clock budget, so that the outcome is the same on any machine
        cfg = dataclasses.replace(
            cfg, mission=dataclasses.replace(cfg.mission, planning_budget=0.0)
        )
        mission = build_mission(cfg)
    else:  # the budget on, against the given clock (e.g. a model of a slower computer)
        mission = build_mission(cfg, planner_clock)
    mission.planner.warm_up()  # compile/load the kernels outside the measured plan times
    sim = Simulation(scen, vehicle=sim_vehicle or cfg.vehicle, seed=seed)
    cam_params = camera or CameraParams(seed=seed)
    history = PoseHistory(cfg.link.pose_history)
    clock = ClockOffset(cfg.link.clock_window)
    frames: Counter[str] = Counter()
    detector: FrameDetector | None = None
    cam: SimulatedCamera | RenderedCamera
    if vision:
        detector = _frame_detector(scen, cfg, cam_params, mission, history, clock, sim, frames)
        cam = RenderedCamera(cam_params, detector)
    else:
        cam = SimulatedCamera(
            cam_params, None, 0.0, deliver=lambda d: mission.estimator.add(d, now=sim.time)
        )
    result = LockstepResult(
        scenario=scen.name,
        phase="",
        reason="",
        catch_time=None,
        true_catches=0,
        true_catch_time=None,
        wall_collisions=0,
        obstacle_collisions=0,
        steps=0,
    )
    period = 1.0 / cfg.mission.rate
    coast_until: float | None = None
    collector = StepCollector()  # the service's collections: between the steps
    collector.start()
    try:
        while sim.time < max_time:
            state = sim.state
            # PX4's odometry as the link keeps it (lock step: one clock, offset 0)
            history.add(
                sim.time, state.position, state.quaternion, state.velocity, state.angular_velocity
            )
            clock.add(sim.time, sim.time)
            cam.update(sim.time, state, sim.world)
            if detector is not None:
                detector.update(sim.time)
            step = mission.step(sim.time, VehicleSnapshot.of(state))
            result.collect_times.append(collector.after_step())
            if step.plan is not None:
                result.plan_times.append(step.plan.calculation_duration)
                result.budget_exhausted += step.plan.budget_exhausted
                result.detour_steps += step.plan.detour is not None
            if keep_records:
                result.records.append(step.record)
            _record_truth(result, sim, state.position)
            if step.phase.terminal and coast_until is None:
                coast_until = sim.time + coast_time
            command = step.command
            setpoint = AttitudeSetpoint(
                quaternion=command.quaternion,
                thrust_body=np.array([command.thrust_command, 0.0, 0.0]),
            )
            report = sim.step(setpoint, period)
            phase = _contact_phase(mission)
            for event in report.events:
                if isinstance(event, WallCollision):
                    result.wall_collisions += 1
                    kind = "wall"
                elif isinstance(event, ObstacleCollision):
                    result.obstacle_collisions += 1
                    kind = "obstacle"
                elif isinstance(event, RingContact):
                    result.ring_contacts += 1
                    kind = "rim"
                elif isinstance(event, RingPass):
                    result.passes.append(event.outcome.name)
                    continue
                else:
                    continue
                result.contact_times.append(event.time)
                result.contacts.append((kind, phase))
            if report.caught and result.true_catch_time is None:
                result.true_catch_time = sim.time
            if coast_until is not None and sim.time >= coast_until:
                break
    finally:
        collector.stop()
        cam.close()
    if detector is not None:
        result.frames = dict(frames + detector.outcomes)
    result.true_catches = sim.catches
    result.carried_through = mission.carried_through
    result.rest_speed = float(np.linalg.norm(sim.state.velocity))
    result.steps = mission.steps
    result.phase = mission.phase.name if mission.phase.terminal else "TIMEOUT"
    result.reason = mission.reason or f"no result within {max_time} s"
    if mission.catch_time is not None and mission.start_time is not None:
        result.catch_time = mission.catch_time
    return result


def _frame_detector(
    scenario: Scenario,
    config: CompanionConfig,
    camera: CameraParams,
    mission: RingCatchingMission,
    history: PoseHistory,
    clock: ClockOffset,
    sim: Simulation,
    refused: Counter[str],
) -> FrameDetector:
    """Rendered frames of the scenario's ring through the stand-in's camera and the shipped
    marker layout, estimated as ``hippo detect`` does and placed as the service does."""
    from companion.vision.camera_model import load_camera_info, simulated_camera_file
    from companion.vision.markers import load_layout
    from companion.vision.ring_pose import RingPoseEstimator
    from sitl.sensors.rendering import RingRenderer

    intrinsics = load_camera_info(simulated_camera_file())
    layout = load_layout()
    ring = scenario.ring
    inner, outer = (ring.inner_radius, ring.outer_radius) if ring is not None else (0.2, 0.25)
    renderer = RingRenderer(intrinsics, layout, inner, outer)
    placement = CameraPlacement(config.camera, history, clock)

    def deliver(detection: RingDetection) -> None:
        try:
            mission.estimator.add(placement(detection), now=sim.time)
        except PlacementError as exc:
            refused[exc.reason] += 1

    return FrameDetector(
        renderer, RingPoseEstimator(intrinsics, layout), camera.latency, deliver, camera.seed
    )


def _contact_phase(mission: Any) -> str:
    """Where the mission is, as the contact breakdown names it (LockstepResult.contacts)."""
    phase = mission.phase
    if phase.terminal:
        return "after"
    if phase is MissionPhase.PASSING:
        return "pass"
    if phase is MissionPhase.STOPPING:
        return "stop" if mission.catch_time is not None else "abort"
    return "approach"


def _record_truth(result: LockstepResult, sim: Simulation, position: FloatArray) -> None:
    result.time.append(sim.time)
    result.position.append(np.array(position, dtype=np.float64))
    ring = sim.world.ring(sim.time)
    result.ring_position.append(None if ring is None else np.asarray(ring.center, dtype=float))
