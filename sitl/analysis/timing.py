"""Thesis 4.2 — computation times of the planner, stage by stage, on realistic planning steps.

The planning steps are those of a lock-step ring-catching run (default: the ``obstacles``
scenario): for every recorded control step the planner's inputs are rebuilt (the measured
start state, the ring where it was) and each stage is timed on the whole candidate batch:
goal sampling, primitive generation, wall check, thrust + body-rate check, obstacle check
(the numpy reference), the same generation and every check on every candidate in the compiled
kernels (``fused``), and the whole planner on both backends: ``numpy`` checks every candidate,
``fused`` (what the vehicle runs) checks the cheapest first and stops at the first feasible one.
Reported per stage: median, 95th percentile and maximum per planning step [ms] and the median
cost per candidate [ns]. The figure is a box plot per stage. Timings are wall time on this
machine, with one BLAS thread (as the service runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from companion.control.controller import start_acceleration
from companion.planning import fused
from companion.planning.collision import check_obstacles, check_walls, wall_planes
from companion.planning.feasibility import check_inputs
from companion.planning.goal_sampler import sample_goals
from companion.planning.planner import Planner, StartState
from companion.planning.primitive import generate
from companion.runtime.service import build_mission
from sitl.analysis.report import Report, progress_for
from sitl.simulation.lockstep import companion_config_for, run_closed_loop
from sitl.simulation.scenario import load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="obstacles", help="scenario of the recorded run")
    parser.add_argument("--seed", type=int, default=0)


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[float, Any]:
    """(wall time [s], result) of ``fn(*args)``."""
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


def run(args: argparse.Namespace) -> Report:
    """Time every stage on the planning steps of one recorded closed-loop run."""
    threadpool_limits(limits=1, user_api="blas")  # the figures are meant for one core
    scenario = load_scenario(args.scenario)
    config = companion_config_for(scenario)
    recorded = run_closed_loop(scenario, config, seed=args.seed, max_time=20.0)
    planner = build_mission(config).planner
    planner.warm_up()
    reference = Planner(
        planner.vehicle,
        planner.limits,
        planner.environment,
        planner.sampling,
        planner.ring,
        dataclasses.replace(planner.params, backend="numpy"),
    )
    limits = planner.limits
    normals, offsets = wall_planes(planner.environment, limits.wall_distance)
    horizons = planner.sampling.horizons()
    steps = [r for r in recorded.records if "plan" in r and r.get("ring_position") is not None]
    if args.quick:
        steps = steps[:: max(1, len(steps) // 25)]
    stages: dict[str, list[float]] = {
        k: []
        for k in (
            "sample",
            "generate",
            "walls",
            "inputs",
            "obstacles",
            "generate (fused)",
            "all checks (fused)",
            "planner (numpy)",
            "planner (fused)",
        )
    }
    candidates = 0
    progress = progress_for("timing", len(steps), args)
    for k, record in enumerate(steps):
        q = np.asarray(record["quaternion"])
        velocity = np.asarray(record["velocity"])
        start = StartState(
            np.asarray(record["position"]),
            velocity,
            start_acceleration(velocity, q, float(record["command_thrust"]), config.vehicle),
        )
        ring_p = np.tile(np.asarray(record["ring_position"]), (len(horizons), 1))
        ring_n = np.tile(np.asarray(record["ring_normal"]), (len(horizons), 1))
        dt, goals = _timed(
            sample_goals,
            ring_p,
            ring_n,
            horizons,
            start.position,
            planner.sampling,
            planner.ring,
            config.vehicle,
            0.3 * k,
        )
        stages["sample"].append(dt)
        dt, prim = _timed(
            generate,
            start.position,
            start.velocity,
            start.acceleration,
            goals.position,
            goals.velocity,
            goals.acceleration,
            goals.duration,
        )
        stages["generate"].append(dt)
        candidates = len(prim)
        env = planner.environment
        stages["walls"].append(
            _timed(check_walls, prim, normals, offsets, limits.min_section_time)[0]
        )
        stages["inputs"].append(_timed(check_inputs, prim, limits)[0])
        stages["obstacles"].append(
            _timed(check_obstacles, prim, env.spheres, env.cylinders, limits)[0]
        )
        stages["generate (fused)"].append(
            _timed(
                fused.generate_arrays,
                start.position.reshape(1, 3),
                start.velocity.reshape(1, 3),
                start.acceleration.reshape(1, 3),
                goals.position,
                goals.velocity,
                goals.acceleration,
                goals.duration,
            )[0]
        )
        stages["all checks (fused)"].append(_timed(fused.check_primitive, prim, env, limits)[0])
        plan_args = (start, ring_p, ring_n, horizons, 0.3 * k)
        stages["planner (numpy)"].append(_timed(reference.plan, *plan_args)[0])
        stages["planner (fused)"].append(_timed(planner.plan, *plan_args)[0])
        progress.case(
            f"planning step {k + 1}", f"planner {stages['planner (fused)'][-1] * 1e3:.1f} ms"
        )
    rows = []
    for name, times in stages.items():
        t = np.asarray(times)
        rows.append(
            {
                "stage": name,
                "steps": len(times),
                "median_ms": float(np.median(t) * 1e3) if t.size else math.nan,
                "p95_ms": float(np.percentile(t, 95) * 1e3) if t.size else math.nan,
                "max_ms": float(t.max() * 1e3) if t.size else math.nan,
                "per_candidate_ns": float(np.median(t) / max(candidates, 1) * 1e9)
                if t.size
                else math.nan,
            }
        )

    def draw(fig: Any) -> None:
        ax = fig.add_subplot(1, 1, 1)
        ax.boxplot([np.asarray(stages[s]) * 1e3 for s in stages], tick_labels=list(stages))
        ax.axhline(1e3 / config.mission.rate, color="r", linestyle="--", label="control period")
        ax.set(ylabel="time per planning step [ms]", yscale="log")
        ax.legend()
        ax.grid(True, which="both", axis="y")

    return Report(
        title=f"Planner computation times ({candidates} candidates, scenario {scenario.name})",
        rows=rows,
        summary={
            "candidates": candidates,
            "planning_steps": len(steps),
            "control_period_ms": 1e3 / config.mission.rate,
            "planner_p95_ms": rows[-1]["p95_ms"],
        },
        figure=draw,
    )
