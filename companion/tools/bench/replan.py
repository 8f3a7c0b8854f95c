"""``hippo bench replan``: planning time per control step of the lock-step mission.

Runs the companion's mission against the simulator in lock step (``sitl.simulation.lockstep``,
simulated time, no sockets) on the shipped scenarios, once with the default sampling (5,760
candidates a step) and once with about 50,000 (three times the tip points and approach directions),
and reports per step the wall time the planner took — all planner calls of the step together, as
the service's control loop sees it — as p50/p95/p99/max in ms, with the candidates generated
and checked per step and each scenario's outcome (caught, contacts), which must not depend on
the number of threads or the backend's speed. The planning budget is off (lock step is
deterministic); ``--backend numpy`` measures the reference on the same runs, ``--rate-check``
another way of checking the body rate (default: the configuration's, the bound ‖Ḟ‖ ≤ ω‖F‖;
``exact``: the roll-free rate itself).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from companion.planning.feasibility import RATE_CHECKS, FeasibilityConfig
from companion.planning.goal_sampler import GoalSamplingParams
from companion.tools.bench.timing import machine_info

SCENARIOS = ("default", "static", "obstacles")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), help="scenarios to run")
    parser.add_argument(
        "--backend", choices=("fused", "numpy"), default="fused", help="planner backend"
    )
    parser.add_argument("--max-time", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--no-large", action="store_true", help="skip the ~50,000-candidate runs")
    parser.add_argument(
        "--rate-check",
        choices=RATE_CHECKS,
        default=None,
        help="how the body rate is checked (default: the configuration's)",
    )


def large_sampling(base: GoalSamplingParams) -> GoalSamplingParams:
    """About 50,000 candidates a step: 3× the tip points and 3× the approach directions."""
    return dataclasses.replace(
        base, disc_count=3 * base.disc_count, direction_count=3 * base.direction_count
    )


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(values) * 1e3
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def measure(
    sampling: GoalSamplingParams,
    backend: str,
    scenarios: list[str],
    max_time: float,
    rate_check: str | None = None,
) -> dict[str, Any]:
    """Lock-step runs of ``scenarios``; plan time per step and outcomes."""
    from companion.planning.fused import warm_up
    from sitl.simulation.lockstep import companion_config_for, run_closed_loop
    from sitl.simulation.scenario import load_scenario

    compile_s = warm_up()
    times: list[float] = []
    candidates: list[int] = []
    evaluated: list[int] = []
    calls: list[int] = []
    outcomes = {}
    for name in scenarios:
        scen = load_scenario(name)
        cfg = companion_config_for(scen)
        cfg = dataclasses.replace(
            cfg, sampling=sampling, planner=dataclasses.replace(cfg.planner, backend=backend)
        )
        if rate_check is not None:
            feasibility = dataclasses.replace(cfg.feasibility, rate_check=rate_check)
            cfg = dataclasses.replace(cfg, feasibility=feasibility)
        result = run_closed_loop(scen, cfg, max_time=max_time)
        times += result.plan_times
        for record in result.records:
            plan = record.get("plan")
            if plan is not None:
                candidates.append(int(plan["candidates"]))
                evaluated.append(int(plan["evaluated"]))
                calls.append(int(record.get("planner_calls", 1)))
        outcomes[name] = {
            "caught": result.caught,
            "phase": result.phase,
            "contacts": result.wall_collisions + result.obstacle_collisions + result.ring_contacts,
            "steps": result.steps,
        }
    p = _percentiles(times)
    return {
        "plan_p50_ms": p["p50"],
        "plan_p95_ms": p["p95"],
        "plan_p99_ms": p["p99"],
        "plan_max_ms": p["max"],
        "planning_steps": len(times),
        "candidates_per_step": float(np.mean(candidates)) if candidates else 0.0,
        "evaluated_per_step": float(np.mean(evaluated)) if evaluated else 0.0,
        "planner_calls_per_step": float(np.mean(calls)) if calls else 0.0,
        "warm_up_s": compile_s,
        "outcomes": outcomes,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Both sampling sizes on the chosen scenarios, one BLAS thread."""
    threadpool_limits(limits=1, user_api="blas")
    base = GoalSamplingParams()
    rate_check = args.rate_check
    figures: dict[str, Any] = {
        "benchmark": "replan",
        "backend": args.backend,
        "rate_check": rate_check or FeasibilityConfig().rate_check,
    }
    default = measure(base, args.backend, args.scenarios, args.max_time, rate_check)
    figures.update(default)
    if not args.no_large:
        large = measure(
            large_sampling(base), args.backend, args.scenarios, args.max_time, rate_check
        )
        figures["large"] = large
    figures.update(machine_info())
    return figures
