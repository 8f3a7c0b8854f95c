"""Thesis 4.3 — single-trajectory tracking without re-planning, and model mismatch.

The companion plans *once* — from the measured state after a short spin-up (the vehicle holds
its attitude with the mission's start thrust so that the thrust direction at t = 0 is defined)
towards a static ring whose pose it is given exactly — and then only tracks that one primitive
with the trajectory controller (attitude + thrust, PX4 attitude control, no feedback on
position). Each flight runs twice: with the attitude compensation (the controller inverts PX4's
attitude law and projects the thrust on the measured body axis, docs/design.md §7.1) and without
it (the planned attitude and ‖F‖ sent as such: the planning model's x_B = F/‖F‖ at once). The
simulated vehicle is the nominal hippo3 and variants of it whose damping or added mass differ
from what the planner assumes, and the older Duecker vehicle. The tracking error, and the
arrival error (CoG against the plan at its end), show what the attitude lag and the model errors
cost open loop — the motivation for the compensation and for re-planning every step.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import start_acceleration
from companion.model.rotations import to_rotation_matrix
from companion.model.vehicle import DUECKER_HIPPOCAMPUS, HIPPO3, VehicleParams
from companion.planning.planner import PlanStatus, StartState
from companion.planning.primitive import Primitive
from companion.runtime.service import build_mission
from sitl.analysis.report import Report, progress_for
from sitl.simulation.lockstep import companion_config_for
from sitl.simulation.scenario import load_scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation

FloatArray = NDArray[np.float64]


def _scaled(v: tuple[float, float, float], k: float) -> tuple[float, float, float]:
    return (v[0] * k, v[1] * k, v[2] * k)


def vehicle_variants(quick: bool) -> dict[str, VehicleParams]:
    """The simulated vehicles: nominal, then deliberate mismatches of the planning model."""
    variants = {
        "nominal": HIPPO3,
        "damping x1.3": HIPPO3.replace(linear_damping=_scaled(HIPPO3.linear_damping, 1.3)),
        "damping x0.7": HIPPO3.replace(linear_damping=_scaled(HIPPO3.linear_damping, 0.7)),
    }
    if not quick:
        variants["added mass x1.5"] = HIPPO3.replace(added_mass=_scaled(HIPPO3.added_mass, 1.5))
        variants["added mass x0.5"] = HIPPO3.replace(added_mass=_scaled(HIPPO3.added_mass, 0.5))
        variants["Duecker vehicle"] = DUECKER_HIPPOCAMPUS
    return variants


@dataclass(frozen=True)
class Tracking:
    """Planned and flown CoG positions over the primitive's duration."""

    time: FloatArray  # (K,) [s] since the plan
    planned: FloatArray  # (K, 3) [m]
    actual: FloatArray  # (K, 3) [m]
    caught: bool
    attitude_error: FloatArray  # (K,) [rad] body x against the planned thrust direction

    @property
    def error(self) -> FloatArray:
        """‖actual − planned‖ (K,) [m]."""
        return np.linalg.norm(self.actual - self.planned, axis=1)


def fly_open_loop(
    scenario_name: str,
    sim_vehicle: VehicleParams,
    spin_up: float = 0.5,
    compensation: bool = True,
) -> tuple[Primitive, Tracking]:
    """Plan once with the nominal model, then track the plan on ``sim_vehicle`` (with or
    without the attitude compensation)."""
    scenario = load_scenario(scenario_name)
    if scenario.ring is None:
        raise ValueError(f"scenario {scenario_name!r} has no ring")
    config = companion_config_for(scenario)
    config = dataclasses.replace(
        config,
        controller=dataclasses.replace(config.controller, attitude_compensation=compensation),
    )
    mission = build_mission(config)  # its planner and controller (no estimator needed)
    controller, planner = mission.controller, mission.planner
    sim = Simulation(scenario, vehicle=sim_vehicle)
    period = 1.0 / config.mission.rate
    idle = controller.thrust_setpoint(config.mission.start_thrust, sim.state.quaternion)
    hold = AttitudeSetpoint(idle.quaternion, np.array([idle.thrust_command, 0.0, 0.0]))
    while sim.time < spin_up - 1e-9:
        sim.step(hold, period)
    state = sim.state
    start = StartState(
        state.position,
        state.velocity,
        start_acceleration(state.velocity, state.quaternion, idle.thrust, config.vehicle),
    )
    horizons = planner.sampling.horizons()
    ring = [scenario.ring.motion.center_at(sim.time + T) for T in horizons]
    normals = np.tile(np.asarray(scenario.ring.motion.normal, dtype=float), (len(horizons), 1))
    plan = planner.plan(start, np.array(ring), normals, horizons)
    if plan.status is not PlanStatus.OK or plan.primitive is None:
        raise RuntimeError(f"no feasible plan from the start of {scenario_name!r}: {plan.counts}")
    prim = plan.primitive
    t0, catches0 = sim.time, sim.catches
    times, planned, actual, attitude = [], [], [], []
    while sim.time - t0 <= float(prim.duration[0]) + 1e-9:
        t = sim.time - t0
        times.append(t)
        planned.append(prim.position(np.array([t]))[0])
        actual.append(sim.state.position)
        command = controller.command(prim, sim.state.quaternion, at=t, velocity=sim.state.velocity)
        x_body = to_rotation_matrix(sim.state.quaternion)[:, 0]
        direction = command.force / max(float(np.linalg.norm(command.force)), 1e-12)
        attitude.append(float(np.arccos(np.clip(x_body @ direction, -1.0, 1.0))))
        sim.step(
            AttitudeSetpoint(command.quaternion, np.array([command.thrust_command, 0.0, 0.0])),
            period,
        )
    coast = controller.neutral(sim.state.quaternion)
    for _ in range(round(0.5 / period)):  # let the nose reach (or miss) the ring
        sim.step(AttitudeSetpoint(coast.quaternion, np.zeros(3)), period)
    tracking = Tracking(
        np.array(times),
        np.array(planned),
        np.array(actual),
        caught=sim.catches > catches0,
        attitude_error=np.array(attitude),
    )
    return prim, tracking


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="static", help="scenario with a (static) ring")


def run(args: argparse.Namespace) -> Report:
    """Track one plan on every vehicle variant."""
    rows: list[dict[str, Any]] = []
    flights: list[tuple[str, Tracking]] = []
    variants = vehicle_variants(args.quick)
    progress = progress_for("open-loop", len(variants), args)
    for name, vehicle in variants.items():
        for compensation in (True, False):
            prim, tracking = fly_open_loop(args.scenario, vehicle, compensation=compensation)
            err = tracking.error
            label = f"{name}, {'compensated' if compensation else 'uncompensated'}"
            rows.append(
                {
                    "simulated vehicle": name,
                    "compensation": compensation,
                    "horizon_s": float(prim.duration[0]),
                    "rms_error_m": float(np.sqrt(np.mean(err**2))),
                    "max_error_m": float(err.max()),
                    "arrival_error_m": float(err[-1]),
                    "attitude_error_mean_deg": float(np.degrees(tracking.attitude_error.mean())),
                    "attitude_error_max_deg": float(np.degrees(tracking.attitude_error.max())),
                    "caught": tracking.caught,
                }
            )
            flights.append((label, tracking))
        progress.case(
            name,
            f"arrival error {rows[-2]['arrival_error_m'] * 100:.1f} cm compensated, "
            f"{rows[-1]['arrival_error_m'] * 100:.1f} cm without",
        )

    def draw(fig: Any) -> None:
        ax1 = fig.add_subplot(1, 2, 1)
        ax2 = fig.add_subplot(1, 2, 2)
        ax1.plot(flights[0][1].planned[:, 1], flights[0][1].planned[:, 2], "k--", label="planned")
        for name, tr in flights:
            ax1.plot(tr.actual[:, 1], tr.actual[:, 2], label=name)
            ax2.plot(tr.time, tr.error, label=name)
        ax1.invert_yaxis()  # z down
        ax1.set(xlabel="y (east) [m]", ylabel="z (down) [m]", title="CoG path (side view)")
        ax2.set(xlabel="time since plan [s]", ylabel="‖p − p_plan‖ [m]", title="tracking error")
        for ax in (ax1, ax2):
            ax.grid(True)
            ax.legend(fontsize=7)

    nominal, plain = rows[0], rows[1]
    compensated = [r for r in rows if r["compensation"]]
    return Report(
        title=f"Open-loop tracking of one plan (scenario {args.scenario})",
        rows=rows,
        summary={
            "nominal_rms_error_m": nominal["rms_error_m"],
            "nominal_arrival_error_m": nominal["arrival_error_m"],
            "nominal_uncompensated_rms_error_m": plain["rms_error_m"],
            "nominal_uncompensated_arrival_error_m": plain["arrival_error_m"],
            "worst_rms_error_m": max(r["rms_error_m"] for r in compensated),
            "nominal_caught": nominal["caught"],
        },
        figure=draw,
    )
