"""Thesis 4.4 — implicit feedback: ring catching with re-planning every control step.

The companion's mission (estimator, planner, controller; the code that runs on the vehicle)
against the 6-DOF simulator in lock step (:mod:`sitl.simulation.lockstep`), over scenarios (moving
ring, static ring, obstacles), camera seeds and simulated vehicles (nominal and the model mismatches
of the open-loop analysis). Whether the ring was caught is the simulator's ground truth.
Reported per run: caught, time to catch, wall/obstacle contacts, planning time (median, p95);
summarised as the success rate. The figure (:mod:`sitl.analysis.figures`) draws every run.
"""

from __future__ import annotations

import argparse
from typing import Any

from companion.mission import MissionParams
from sitl.analysis.figures import draw_closed_loop, figure_size
from sitl.analysis.open_loop import vehicle_variants
from sitl.analysis.report import Report, progress_for
from sitl.simulation.lockstep import LockstepResult, run_closed_loop
from sitl.simulation.scenario import Scenario, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenarios", default="default,static,obstacles", help="comma-separated scenario names"
    )
    parser.add_argument("--seeds", type=int, default=3, help="camera/disturbance seeds per case")


def run(args: argparse.Namespace) -> Report:
    """One lock-step run per scenario × vehicle × seed."""
    scenarios = [s for s in args.scenarios.split(",") if s]
    seeds = 1 if args.quick else args.seeds
    if seeds < 1:
        raise ValueError("--seeds must be >= 1")
    variants = vehicle_variants(quick=True)
    if args.quick:
        variants = {k: variants[k] for k in ("nominal", "damping x1.3")}
    rows: list[dict[str, Any]] = []
    runs: list[LockstepResult] = []
    run_scenarios: list[Scenario] = []
    period = 1.0 / MissionParams().rate
    progress = progress_for("closed-loop", len(scenarios) * len(variants) * seeds, args)
    for scenario_name in scenarios:
        scenario = load_scenario(scenario_name)
        for name, vehicle in variants.items():
            for seed in range(seeds):
                result = run_closed_loop(
                    scenario, sim_vehicle=vehicle, seed=seed, keep_records=False
                )
                runs.append(result)
                run_scenarios.append(scenario)
                s = result.summary()
                rows.append(
                    {
                        "scenario": scenario_name,
                        "simulated vehicle": name,
                        "seed": seed,
                        "caught": s["caught"],
                        "catch_time_s": s["catch_time"],
                        "companion_phase": s["phase"],
                        "wall_contacts": s["wall_collisions"],
                        "obstacle_contacts": s["obstacle_collisions"],
                        "plan_median_ms": s["plan_time_median_ms"],
                        "plan_p95_ms": s["plan_time_p95_ms"],
                    }
                )
                verdict = f"caught after {s['catch_time']:.1f} s" if s["caught"] else "missed"
                progress.case(f"{scenario_name}, {name}, seed {seed}", verdict)

    def draw(fig: Any) -> None:
        draw_closed_loop(fig, runs, run_scenarios, control_period=period)

    caught = sum(bool(r["caught"]) for r in rows)
    return Report(
        title="Closed-loop ring catching (re-planning every step, lock step with the simulator)",
        rows=rows,
        summary={
            "runs": len(rows),
            "caught": caught,
            "success_rate": caught / len(rows) if rows else 0.0,
            "contacts": sum(r["wall_contacts"] + r["obstacle_contacts"] for r in rows),
            "plan_p95_ms_max": max(r["plan_p95_ms"] for r in rows) if rows else None,
        },
        figure=draw,
        figsize=figure_size(runs, run_scenarios),
    )
