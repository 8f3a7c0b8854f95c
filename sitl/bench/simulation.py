"""``hippo bench sitl [--json]``: speed of the SITL simulation and its attitude response.

Speed: a closed-loop-like run of the default scenario (a fresh attitude setpoint every 20 ms,
as the MAVLink endpoint feeds one per control step; physics 1 ms, attitude control 250 Hz) —
wall time, real-time factor and cost per physics step. Response: step responses of the PX4
attitude law on the hippo3 model (90° pitch step into a vertical dive, 170° yaw flip), with
the time to 1/e of the initial error ("time constant"), to 10 %, and the residual after 4 s.

The module exposes ``add_arguments(parser)`` and ``run(args) -> dict`` like the companion's
benchmarks; ``hippo bench`` imports it only when it runs (the companion never imports ``sitl``).
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from companion.model import rotations
from companion.tools.bench.timing import machine_info
from sitl.analysis.body_rates import step_response
from sitl.simulation.scenario import Scenario, load_scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (60)")
    parser.add_argument("--scenario", default="default", help="scenario name or file")
    parser.add_argument("--no-response", action="store_true", help="skip the step responses")


def _speed(scenario: Scenario, duration: float) -> dict[str, Any]:
    sim = Simulation(scenario)
    base = sim.state.quaternion
    control_dt = 0.02
    steps = round(duration / control_dt)
    events = 0
    start = time.perf_counter()
    for k in range(steps):
        # a gently weaving swim with reversals, so motors, walls and controller all work
        yaw = 0.6 * math.sin(0.25 * k * control_dt)
        pitch = 0.4 * math.sin(0.17 * k * control_dt)
        turn = rotations.multiply(
            rotations.from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw),
            rotations.from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch),
        )
        thrust = 0.35 * math.sin(0.1 * k * control_dt)
        sp = AttitudeSetpoint(rotations.multiply(base, turn), np.array([thrust, 0.0, 0.0]))
        events += len(sim.step(sp, control_dt).events)
    wall = time.perf_counter() - start
    physics_steps = round(sim.time / sim.physics_dt)
    return {
        "simulated_s": sim.time,
        "wall_s": wall,
        "real_time_factor": sim.time / wall,
        "physics_step_us": wall / physics_steps * 1e6,
        "physics_steps": physics_steps,
        "events": events,
    }


def _response(q_sp: np.ndarray, thrust: float, duration: float = 4.0) -> dict[str, float]:
    r = step_response(q_sp, thrust, duration)
    return {
        "time_constant_s": r.time_constant,
        "time_to_10pct_s": r.time_to_fraction(0.1),
        "residual_deg": math.degrees(float(r.error[-1])),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Measure the speed (and, unless ``--no-response``, the attitude step responses)."""
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError("--duration must be > 0")
    figures: dict[str, Any] = {"benchmark": "sitl", "scenario": str(args.scenario)}
    figures.update(_speed(load_scenario(args.scenario), args.duration))
    if not args.no_response:
        dive = rotations.from_axis_angle(np.array([0.0, 1.0, 0.0]), -math.pi / 2)
        flip = rotations.from_axis_angle(np.array([0.0, 0.0, 1.0]), math.radians(170.0))
        cases = {
            "pitch90_thrust0": (dive, 0.0),
            "pitch90_thrust0.3": (dive, 0.3),
            "yaw170_thrust0": (flip, 0.0),
            "yaw170_thrust0.3": (flip, 0.3),
        }
        for name, (q, thrust) in cases.items():
            for key, value in _response(q, thrust).items():
                figures[f"{name}_{key}"] = value
    figures.update(machine_info())
    return figures
