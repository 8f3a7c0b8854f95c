"""The randomized campaign: ring catching over N generated scenarios, in parallel with Dask.

``hippo analyse campaign [--n 200] [--seed S] [--scheduler ADDRESS] [--workers W]
[--planner-slowdown K]`` draws N
cases from :mod:`sitl.simulation.campaign` (moving rings, tilt, depth difference, obstacles, camera
latency/dropouts/outliers, model mismatch), runs each in lock step (:mod:`sitl.simulation.lockstep`:
the companion's own mission code against the 6-DOF simulator, ground truth from the simulator) on a
``dask.distributed`` cluster — a local one of W single-threaded worker processes by default, or
the existing scheduler at ``--scheduler`` so that a 10,000-run sweep goes to a cluster — and
writes the usual table/summary/figure:

* ``table.md``/``table.csv``: the catch rate with its Wilson 95 % interval and the contacts,
  overall and broken down by motion kind, ring speed, obstacles, model mismatch and depth
  difference;
* ``runs.csv``: one row per run (the drawn factors, outcome, failure class, contacts, times);
* ``summary.json``: the overall figures, failure classes, planning time p50/p99 [ms], the
  planner slowdown and budget the runs had and the CPU model they ran on;
* ``figure.png``: every run's path in equal-aspect top and side views of the tank, coloured
  by outcome, with time to catch and planning time against the control period
  (:func:`sitl.analysis.figures.draw_closed_loop`).

Every run is classified as exactly one of ``caught`` (the nose truly passed through the opening
within the approach angle — the simulator's CAUGHT — and the hull touched no wall or obstacle at
any time, stops and aborts included), ``contact`` (a wall or obstacle contact at any time, until
the vehicle is at rest and watched 3 s more), ``false catch`` (the companion declared a catch
the simulator did not see), ``missed pass`` (the nose crossed the ring plane outside the
opening, backwards or at a wrong angle), ``no feasible plan``, ``stopped short`` (terminal
guidance gave up where the brake would no longer stop inside the walls), ``lost track`` or
``timeout``.
Table, summary and figure count ``caught`` by this one definition
(:func:`sitl.simulation.lockstep.LockstepResult.verdict`). Contacts of the hull with the ring's rim
are no failure: they are counted apart, and the **clean-pass rate** is the share of the catches the
companion carried through (where there was water behind the ring) without touching the rim.
Wall and obstacle contacts are broken down by the mission's phase (approach, pass, stop, abort,
after), and the runs by whether the straight line to the ring was blocked by an obstacle.

Lock step turns the mission's planning budget off, so that a campaign is the same on any
machine. ``--planner-slowdown K`` models a vehicle computer K times slower instead: each run
keeps the budget (``mission.planning_budget``, 10 ms) and the planner measures its time on a
clock that counts K × the real time elapsed (:class:`sitl.simulation.lockstep.ScaledClock`),
so searches end where they would on that computer and the plan times are its. Such a campaign
depends on the machine it runs on and on its load: the summary records K, the budget, the
steps the budget cut short and the workers' CPU model.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from sitl.analysis.report import Report
from sitl.simulation.campaign import CampaignParams, generate_case

FAILURE_CLASSES = (
    "caught",
    "contact",
    "false catch",
    "missed pass",
    "no feasible plan",
    "stopped short",
    "lost track",
    "timeout",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=200, help="number of scenarios (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of a running Dask scheduler (default: a local cluster)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes of the local cluster (default 2; with --planner-slowdown, as "
        "many as the cores give each run's planner its threads: cores // planner.threads)",
    )
    parser.add_argument(
        "--max-time", type=float, default=25.0, help="simulated seconds per run (default 25)"
    )
    parser.add_argument(
        "--planner-slowdown",
        type=_slowdown,
        default=None,
        metavar="K",
        help="plan with the planning budget on and a planner clock that counts K × the real "
        "elapsed time, as on a K× slower vehicle computer (default: lock step without budget, "
        "the same on any machine)",
    )


def _slowdown(text: str) -> float:
    """``--planner-slowdown``: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def default_workers(planner_slowdown: float | None, cores: int | None = None) -> int:
    """Worker processes of a local cluster: 2 in lock step (the outcome does not depend on
    time); with a planner slowdown, ``cores // planner.threads`` (at least 1), so that every
    run's planner threads have a core each as on the vehicle — threads that wait for a core
    count as planning time on the scaled clock and would model a slower computer than K×."""
    if planner_slowdown is None:
        return 2
    from companion.planning.planner import PlannerParams, usable_cpus

    if cores is None:
        cores = usable_cpus()
    return max(1, cores // PlannerParams().threads)


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval (lower, upper) of a binomial proportion (95 % by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def classify(result: dict[str, Any]) -> str:
    """The failure class of one run summary (see the module docstring)."""
    if result["wall_contacts"] + result["obstacle_contacts"]:
        return "contact"
    if result["caught"]:
        return "caught"
    if result["companion_phase"] == "CAUGHT":
        return "false catch"
    if result["passes"]:
        return "missed pass"
    reason = result["reason"]
    if "no feasible plan" in reason:
        return "no feasible plan"
    if "no room to stop" in reason:
        return "stopped short"
    if "track" in reason or result["companion_phase"] == "WAITING":
        return "lost track"
    return "timeout"


CONTACT_PHASES = ("approach", "pass", "stop", "abort", "after")
"""The mission's phases in the contact breakdown
(:attr:`sitl.simulation.lockstep.LockstepResult.contacts`)."""


def run_case(
    index: int,
    seed: int,
    max_time: float,
    params: CampaignParams | None = None,
    planner_slowdown: float | None = None,
) -> dict:
    """Run campaign case ``index`` of ``seed`` in lock step; a plain dict (cheap to ship):
    ``row`` (the runs table's), ``result`` (the run), ``planning_budget`` [s] (0: off) and
    ``cpu_model`` (of the process that ran it). ``planner_slowdown`` K: the planning budget
    on, against a :class:`~sitl.simulation.lockstep.ScaledClock` of K."""
    from threadpoolctl import threadpool_limits

    from companion.tools.bench.timing import cpu_model
    from sitl.simulation.lockstep import ScaledClock, companion_config_for, run_closed_loop

    threadpool_limits(limits=1, user_api="blas")  # one BLAS thread per worker process
    case = generate_case(index, seed, params)
    config = companion_config_for(case.scenario)
    clock = None if planner_slowdown is None else ScaledClock(planner_slowdown)
    budget = 0.0 if clock is None else config.mission.planning_budget
    t0 = time.perf_counter()
    result = run_closed_loop(
        case.scenario,
        config,
        sim_vehicle=case.sim_vehicle,
        camera=case.camera,
        seed=case.camera.seed,
        max_time=max_time,
        keep_records=False,
        planner_clock=clock,
    )
    wall = time.perf_counter() - t0
    catch_time = result.true_catch_time
    after = sum(1 for t in result.contact_times if catch_time is not None and t >= catch_time)
    hard = [phase for kind, phase in result.contacts if kind != "rim"]
    row: dict[str, Any] = {
        "index": index,
        "seed": seed,
        **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in case.factors.items()},
        "caught": result.caught,
        "catch_time_s": catch_time,
        "companion_phase": result.phase,
        "reason": result.reason,
        "wall_contacts": result.wall_collisions,
        "obstacle_contacts": result.obstacle_collisions,
        "ring_contacts": result.ring_contacts,
        "contacts_after_catch": after,
        **{f"contacts_{phase}": hard.count(phase) for phase in CONTACT_PHASES},
        "carried_through": result.carried_through,
        "rest_speed": round(result.rest_speed, 4) if result.rest_speed is not None else None,
        "passes": "+".join(result.passes),
        "steps": result.steps,
        "planning_steps": len(result.plan_times),
        "budget_exhausted_steps": result.budget_exhausted,
        "detour_steps": result.detour_steps,
        "wall_time_s": round(wall, 3),
    }
    row["class"] = classify(row)
    assert row["class"] == result.verdict, (row["class"], result.verdict)
    return {"row": row, "result": result, "planning_budget": budget, "cpu_model": cpu_model()}


def run_cases(
    n: int,
    seed: int,
    max_time: float,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    planner_slowdown: float | None = None,
) -> list[dict[str, Any]]:
    """Run cases 0..n-1 on a Dask cluster; results in case order (``planner_slowdown``: see
    :func:`run_case`)."""
    from dask.distributed import Client, LocalCluster, as_completed

    if n < 1:
        raise ValueError(f"--n must be >= 1, got {n}")
    if planner_slowdown is not None and not (
        math.isfinite(planner_slowdown) and planner_slowdown > 0.0
    ):
        raise ValueError(f"--planner-slowdown must be a finite number > 0, got {planner_slowdown}")
    if workers is None:
        workers = default_workers(planner_slowdown)
    if scheduler is None and workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=40,
        )
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = client.map(
            run_case,
            range(n),
            seed=seed,
            max_time=max_time,
            planner_slowdown=planner_slowdown,
            pure=False,
            key=None,
        )
        results: dict[int, dict[str, Any]] = {}
        for done, future in enumerate(as_completed(futures), start=1):
            out = future.result()
            results[out["row"]["index"]] = out
            if progress is not None:
                progress(done, n, out["row"])
        return [results[i] for i in range(n)]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _progress_line(done: int, n: int, row: dict[str, Any], caught: list[int]) -> None:
    caught[0] += row["class"] == "caught"
    print(
        f"[{done}/{n}] case {row['index']}: {row['class']} "
        f"({row['motion']}, {row['ring_speed']:.2f} m/s) — caught {caught[0]}/{done}",
        file=sys.stderr,
        flush=True,
    )


def _bins(rows: list[dict[str, Any]]) -> Iterable[tuple[str, str, list[dict[str, Any]]]]:
    yield "all", "all", rows
    for blocked in (False, True):
        label = "blocked" if blocked else "free"
        yield "straight line", label, [r for r in rows if bool(r["line_blocked"]) is blocked]
    for kind in ("static", "bouncing", "circular"):
        yield "motion", kind, [r for r in rows if r["motion"] == kind]
    for lo, hi in ((0.0, 0.1), (0.1, 0.2), (0.2, 0.31)):
        label = f"{lo:.1f}–{min(hi, 0.3):.1f} m/s"
        yield "ring speed", label, [r for r in rows if lo <= r["ring_speed"] < hi]
    for k in (0, 1, 2):
        yield "obstacles", str(k), [r for r in rows if r["obstacles"] == k]
    for lo, hi in ((0.7, 0.9), (0.9, 1.1), (1.1, 1.31)):
        label = f"damping ×{lo:.1f}–{min(hi, 1.3):.1f}"
        yield "mismatch", label, [r for r in rows if lo <= r["damping_factor"] < hi]
    for lo, hi in ((0.8, 0.95), (0.95, 1.05), (1.05, 1.21)):
        label = f"mass ×{lo:.2f}–{min(hi, 1.2):.2f}"
        yield "mismatch", label, [r for r in rows if lo <= r["mass_factor"] < hi]
    for lo, hi in ((0.0, 0.2), (0.2, 0.5), (0.5, 2.0)):
        label = f"abs Δz {lo:.1f}–{hi:.1f} m" if hi < 2 else f"abs Δz > {lo:.1f} m"
        yield "depth difference", label, [r for r in rows if lo <= abs(r["depth_difference"]) < hi]


def breakdown(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Catch rate (Wilson 95 %), contacts and failure classes per factor bin."""
    table = []
    for group, label, subset in _bins(rows):
        n = len(subset)
        ok = sum(r["class"] == "caught" for r in subset)
        lo, hi = wilson_interval(ok, n)
        classes = Counter(r["class"] for r in subset)
        table.append(
            {
                "factor": group,
                "bin": label,
                "runs": n,
                "caught": ok,
                "rate": ok / n if n else float("nan"),
                "wilson_low": lo,
                "wilson_high": hi,
                "contact_runs": classes.get("contact", 0),
                "failures": ", ".join(
                    f"{c} {classes[c]}" for c in FAILURE_CLASSES[1:] if classes.get(c)
                ),
            }
        )
    return table


def report(
    results: list[dict[str, Any]],
    seed: int,
    elapsed: float,
    planner_slowdown: float | None = None,
    workers: int | None = None,
) -> Report:
    """The campaign's tables, summary and figure from the per-run results (of
    :func:`run_cases` with ``planner_slowdown``, on ``workers`` local worker processes;
    None: an existing cluster)."""
    from companion.tools.bench.timing import machine_info

    rows = [r["row"] for r in results]
    plan_ms = np.concatenate([np.asarray(r["result"].plan_times, float) for r in results]) * 1e3
    n = len(rows)
    ok = sum(r["class"] == "caught" for r in rows)
    true_catches = sum(bool(r["caught"]) for r in rows)
    lo, hi = wilson_interval(ok, n)
    classes = Counter(r["class"] for r in rows)
    carried = [r for r in rows if r["caught"] and r["carried_through"]]
    clean = [r for r in carried if not r["ring_contacts"]]
    summary = {
        "runs": n,
        "seed": seed,
        "caught_without_contact": ok,
        "success_rate": ok / n,
        "caught_line_free": _rate([r for r in rows if not r["line_blocked"]]),
        "caught_line_blocked": _rate([r for r in rows if r["line_blocked"]]),
        "carried_through": len(carried),
        "clean_passes": len(clean),
        "clean_pass_rate": len(clean) / len(carried) if carried else None,
        "stopped_in_ring": sum(bool(r["caught"]) and r["carried_through"] is False for r in rows),
        "contacts_by_phase": {
            phase: sum(r[f"contacts_{phase}"] for r in rows) for phase in CONTACT_PHASES
        },
        "wilson_low": lo,
        "wilson_high": hi,
        "true_catches": true_catches,
        "contact_runs": classes.get("contact", 0),
        "wall_contacts": sum(r["wall_contacts"] for r in rows),
        "obstacle_contacts": sum(r["obstacle_contacts"] for r in rows),
        "ring_contacts": sum(r["ring_contacts"] for r in rows),
        "contacts_after_catch": sum(r["contacts_after_catch"] for r in rows),
        "false_catches": classes.get("false catch", 0),
        # of the catches (class caught), how many the companion claimed (ended CAUGHT); the
        # rest it flew through but left unconfirmed (its estimate too uncertain at the crossing)
        "claimed_catches": sum(
            r["class"] == "caught" and r["companion_phase"] == "CAUGHT" for r in rows
        ),
        # of the catches, those that flew through a via (two segments round an obstacle) at
        # least one step
        "caught_with_detour": sum(
            r["class"] == "caught" and r.get("detour_steps", 0) > 0 for r in rows
        ),
        "runs_with_detour": sum(r.get("detour_steps", 0) > 0 for r in rows),
        "classes": {c: classes.get(c, 0) for c in FAILURE_CLASSES},
        "catch_time_median_s": _median([r["catch_time_s"] for r in rows if r["caught"]]),
        "plan_p50_ms": float(np.percentile(plan_ms, 50)) if plan_ms.size else None,
        "plan_p99_ms": float(np.percentile(plan_ms, 99)) if plan_ms.size else None,
        "plan_max_ms": float(plan_ms.max()) if plan_ms.size else None,
        # lock step (no budget, None) or the modelled slower computer; plan times are its
        "planner_slowdown": planner_slowdown,
        "planning_budget_ms": 1e3 * max([r.get("planning_budget", 0.0) for r in results] + [0.0]),
        "planning_steps": sum(r["planning_steps"] for r in rows),
        "budget_exhausted_steps": sum(r["budget_exhausted_steps"] for r in rows),
        "elapsed_s": elapsed,
        "workers": workers,
        # what the campaign ran on: the host's software and the workers' CPU model(s)
        **machine_info(),
        "cpu_model": ", ".join(sorted({str(r.get("cpu_model")) for r in results})),
    }
    steps = summary["planning_steps"]
    summary["budget_exhausted_share"] = summary["budget_exhausted_steps"] / steps if steps else 0.0
    slower = "" if planner_slowdown is None else f", planner {planner_slowdown:g}× slower"

    def draw(fig: Any) -> None:
        from sitl.analysis.figures import draw_closed_loop

        scenarios = [generate_case(r["row"]["index"], seed).scenario for r in results]
        draw_closed_loop(fig, [r["result"] for r in results], scenarios, max_views=1)

    return Report(
        title=f"Randomized ring-catching campaign ({n} runs, seed {seed}{slower})",
        rows=breakdown(rows),
        summary=summary,
        figure=draw,
        tables={"runs": rows},
        figsize=(11.0, 5.8),  # one pair of tank views (all runs share them) + the panels
    )


def _rate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """{"runs", "caught", "rate"} of a subset of the runs."""
    ok = sum(r["class"] == "caught" for r in rows)
    return {"runs": len(rows), "caught": ok, "rate": ok / len(rows) if rows else None}


def _median(values: list[float | None]) -> float | None:
    finite = [v for v in values if v is not None]
    return float(np.median(finite)) if finite else None


def run(args: argparse.Namespace) -> Report:
    """The campaign as ``hippo analyse campaign`` runs it."""
    n = min(args.n, 12) if args.quick else args.n
    caught = [0]
    workers = args.workers
    if workers is None and args.scheduler is None:
        workers = default_workers(args.planner_slowdown)
    t0 = time.perf_counter()
    results = run_cases(
        n,
        args.seed,
        args.max_time,
        scheduler=args.scheduler,
        workers=workers,
        progress=lambda done, total, row: _progress_line(done, total, row, caught),
        planner_slowdown=args.planner_slowdown,
    )
    elapsed = time.perf_counter() - t0
    return report(results, args.seed, elapsed, args.planner_slowdown, workers)
