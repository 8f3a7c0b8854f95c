"""``hippo bench replan``: planning time per control step of the lock-step mission.

Runs the companion's mission against the simulator in lock step (``sitl.simulation.lockstep``,
simulated time, no sockets) on the shipped scenarios — ``blocked`` among them, whose straight
line from the start to the ring a post cuts half way, so that only two-segment candidates
through a via beside it reach the ring — once with the default sampling (5,760 candidates a
step) and once with about 50,000 (three times the tip points and approach directions), and
reports per scenario and per sampling size the wall time the planner took a step — all
planner calls of the step together, as the service's control loop sees it — as
p50/p95/p99/max in ms (each scenario runs ``--repeat`` times, 3 by default: the lock step plans
the same steps every time, so a step's fastest run is its own time, without what other
processes or tenants of a shared machine took meanwhile; :func:`step_minimum`), the
candidates generated and checked a step, the two-segment (detour)
candidates among them (p50/max/mean a step, the share of steps with any, the steps whose plan
goes through a via) and each scenario's outcome (caught, contacts), which must not depend on
the number of threads or the backend's speed; then the same figures over all scenarios
together, the garbage collection between the steps (p99, max: the automatic collections
are moved there, :class:`companion.runtime.collector.StepCollector`, as in the service), and
the machine (CPU model as ``lscpu`` names it). The planning budget is off (lock
step is deterministic); ``--backend numpy`` measures the reference on the same runs,
``--rate-check`` another way of checking the body rate (default: the configuration's, the
bound ‖Ḟ‖ ≤ ω‖F‖; ``exact``: the roll-free rate itself).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from companion.planning.feasibility import RATE_CHECKS, FeasibilityConfig
from companion.planning.goal_sampler import GoalSamplingParams
from companion.tools.bench.timing import machine_info, reference_ms

SCENARIOS = ("default", "static", "obstacles", "blocked")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), help="scenarios to run")
    parser.add_argument(
        "--backend", choices=("fused", "numpy"), default="fused", help="planner backend"
    )
    parser.add_argument("--max-time", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--no-large", action="store_true", help="skip the ~50,000-candidate runs")
    parser.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="runs of each scenario; a step's time is its fastest run (default 3, see above)",
    )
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


def step_figures(plan_times: list[float], records: list[dict[str, Any]]) -> dict[str, Any]:
    """Plan time, candidates and two-segment candidates a planning step, from a run's plan
    times [s] and the mission's step records (those with a ``plan``: the step's last planner
    call)."""
    plans = [(r["plan"], int(r.get("planner_calls", 1))) for r in records if r.get("plan")]
    candidates = [int(plan["candidates"]) for plan, _ in plans]
    evaluated = [int(plan["evaluated"]) for plan, _ in plans]
    calls = [n for _, n in plans]
    detours = np.array([int(plan.get("detour_candidates", 0)) for plan, _ in plans])
    p = _percentiles(plan_times)
    return {
        "plan_p50_ms": p["p50"],
        "plan_p95_ms": p["p95"],
        "plan_p99_ms": p["p99"],
        "plan_max_ms": p["max"],
        "planning_steps": len(plan_times),
        "candidates_per_step": float(np.mean(candidates)) if candidates else 0.0,
        "evaluated_per_step": float(np.mean(evaluated)) if evaluated else 0.0,
        "planner_calls_per_step": float(np.mean(calls)) if calls else 0.0,
        "detour_candidates_p50": float(np.percentile(detours, 50)) if detours.size else 0.0,
        "detour_candidates_max": int(detours.max()) if detours.size else 0,
        "detour_candidates_per_step": float(detours.mean()) if detours.size else 0.0,
        "detour_step_share": float(np.mean(detours > 0)) if detours.size else 0.0,
        "detour_plans": sum(plan.get("detour") is not None for plan, _ in plans),
    }


def step_minimum(runs: list[Any]) -> list[float]:
    """Each planning step's fastest time [s] over ``runs`` of the same lock-step mission.

    The lock step is deterministic — every run plans the same steps to the same plans — so a
    step's runs differ only by what else the machine did meanwhile (other processes, other
    tenants of a shared machine); the fastest is the step's own time. Raises ValueError if
    the runs did not plan the same steps."""
    first = runs[0]
    for other in runs[1:]:
        same = (
            len(other.plan_times) == len(first.plan_times)
            and len(other.records) == len(first.records)
            and all(
                repr((a.get("plan") or {}).get("cost")) == repr((b.get("plan") or {}).get("cost"))
                for a, b in zip(first.records, other.records, strict=True)
            )
        )
        if not same:
            raise ValueError("the repeated lock-step runs planned different steps")
    return [float(t) for t in np.min([r.plan_times for r in runs], axis=0)]


def measure(
    sampling: GoalSamplingParams,
    backend: str,
    scenarios: list[str],
    max_time: float,
    rate_check: str | None = None,
    repeat: int = 1,
) -> dict[str, Any]:
    """Lock-step runs of ``scenarios``, each ``repeat`` times (a step's time is its fastest:
    :func:`step_minimum`): the figures over all of them (top level), per scenario
    (``scenarios``: the figures and the outcome) and the outcomes alone."""
    from companion.planning.fused import warm_up
    from sitl.simulation.lockstep import companion_config_for, run_closed_loop
    from sitl.simulation.scenario import load_scenario

    compile_s = warm_up()
    times: list[float] = []
    collects: list[float] = []
    records: list[dict[str, Any]] = []
    per_scenario: dict[str, Any] = {}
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
        runs = [run_closed_loop(scen, cfg, max_time=max_time) for _ in range(max(repeat, 1))]
        result = runs[0]
        plan_times = step_minimum(runs)
        times += plan_times
        collects += [t for r in runs for t in r.collect_times]
        records += result.records
        outcomes[name] = {
            "caught": result.caught,
            "phase": result.phase,
            "contacts": result.wall_collisions + result.obstacle_collisions + result.ring_contacts,
            "steps": result.steps,
        }
        per_scenario[name] = {
            **step_figures(plan_times, result.records),
            "outcome": result.verdict,
            **outcomes[name],
        }
    collect = _percentiles(collects)
    return {
        "repeat": max(repeat, 1),
        "sampled_candidates": sampling.candidate_count,
        **step_figures(times, records),
        # the garbage collection after each step, between the steps as in the service
        "collect_p99_ms": collect["p99"],
        "collect_max_ms": collect["max"],
        "warm_up_s": compile_s,
        "scenarios": per_scenario,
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
    if args.repeat < 1:
        raise ValueError(f"--repeat must be >= 1, got {args.repeat}")
    before = reference_ms()
    default = measure(base, args.backend, args.scenarios, args.max_time, rate_check, args.repeat)
    figures.update(default)
    if not args.no_large:
        large = measure(
            large_sampling(base), args.backend, args.scenarios, args.max_time, rate_check,
            args.repeat,
        )  # fmt: skip
        figures["large"] = large
    figures.update(machine_info())
    # the machine's speed before and after the runs (timing.reference_ms): what makes runs on
    # a shared machine comparable
    figures["reference_ms"] = {"before": before, "after": reference_ms()}
    return figures


_COLUMNS = (
    # header, key, format (None: an int)
    ("steps", "planning_steps", None),
    ("p50", "plan_p50_ms", ".2f"),
    ("p95", "plan_p95_ms", ".2f"),
    ("p99", "plan_p99_ms", ".2f"),
    ("max", "plan_max_ms", ".1f"),
    ("cand.", "candidates_per_step", ",.0f"),
    ("eval.", "evaluated_per_step", ",.0f"),
    ("calls", "planner_calls_per_step", ".2f"),
    ("2-seg p50", "detour_candidates_p50", ",.0f"),
    ("2-seg max", "detour_candidates_max", ","),
    ("2-seg mean", "detour_candidates_per_step", ",.0f"),
    ("2-seg any", "detour_step_share", ".0%"),
    ("via flown", "detour_plans", None),
)


def _cell(value: Any, fmt: str | None) -> str:
    if value is None:
        return "–"
    return str(value) if fmt is None else format(value, fmt)


def render_text(figures: dict[str, Any]) -> str:
    """The printed table: one row per sampling size and scenario, then all scenarios."""
    head = ["sampling", "scenario", "outcome", *(c[0] for c in _COLUMNS)]
    rows = []
    for sizes in (figures, figures.get("large")):
        if sizes is None:
            continue
        label = f"{sizes['sampled_candidates']:,}"
        for name, fig in sizes["scenarios"].items():
            outcome = fig["outcome"] + (f", {fig['contacts']} contacts" if fig["contacts"] else "")
            rows.append([label, name, outcome, *(_cell(fig[k], f) for _, k, f in _COLUMNS)])
        rows.append([label, "all", "", *(_cell(sizes[k], f) for _, k, f in _COLUMNS)])
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(cells: list[str]) -> str:
        left = "  ".join(c.ljust(w) for c, w in zip(cells[:3], widths[:3], strict=True))
        right = "  ".join(c.rjust(w) for c, w in zip(cells[3:], widths[3:], strict=True))
        return f"{left}  {right}"

    warm = f"{figures['warm_up_s']:.1f} s"
    ref = figures["reference_ms"]
    text = [
        f"hippo bench replan: backend {figures['backend']}, rate check {figures['rate_check']}, "
        "lock step (no planning budget)",
        f"CPU {figures['cpu_model']} ({figures['machine']}), numpy {figures['numpy']}, "
        f"python {figures['python']}; kernels compiled or loaded in {warm}; machine "
        f"reference (argsort of 51,840 doubles) {ref['before']:.2f} ms before, "
        f"{ref['after']:.2f} ms after",
        f"plan time a step [ms], all planner calls of the step, the fastest of "
        f"{figures['repeat']} runs; candidates a step: generated",
        "(cand.), checked (eval.), two-segment among them (2-seg p50/max/mean, the share of",
        "steps with any); via flown: steps whose plan goes through a via",
        "",
        line(head),
        *(line(r) for r in rows),
        "",
        *(
            f"garbage collection between the steps ({sizes['sampled_candidates']:,}): "
            f"p99 {sizes['collect_p99_ms']:.2f} ms, max {sizes['collect_max_ms']:.2f} ms"
            for sizes in (figures, figures.get("large"))
            if sizes is not None and sizes.get("collect_p99_ms") is not None
        ),
    ]
    return "\n".join(text)
