"""Thesis 4.4 — implicit feedback: ring catching with re-planning every control step.

The companion's mission (estimator, planner, controller; the code that runs on the vehicle)
against the 6-DOF simulator in lock step (:mod:`sitl.lockstep`), over scenarios (moving ring,
static ring, obstacles), camera seeds and simulated vehicles (nominal and the model mismatches
of the open-loop analysis). Whether the ring was caught is the simulator's ground truth.
Reported per run: caught, time to catch, wall/obstacle contacts, planning time (median, p95);
summarised as the success rate.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from sitl.analysis.open_loop import vehicle_variants
from sitl.analysis.report import Report
from sitl.lockstep import LockstepResult, run_closed_loop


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
    shown: dict[str, LockstepResult] = {}
    for scenario in scenarios:
        for name, vehicle in variants.items():
            for seed in range(seeds):
                result = run_closed_loop(
                    scenario, sim_vehicle=vehicle, seed=seed, keep_records=False
                )
                s = result.summary()
                rows.append(
                    {
                        "scenario": scenario,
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
                if name == "nominal" and seed == 0:
                    shown[scenario] = result

    def draw(fig: Any) -> None:
        top = fig.add_subplot(1, 2, 1)
        side = fig.add_subplot(1, 2, 2)
        for scenario, r in shown.items():
            p = np.array(r.position)
            (line,) = top.plot(p[:, 1], p[:, 0], label=f"{scenario}: vehicle")
            side.plot(p[:, 1], p[:, 2], color=line.get_color(), label=f"{scenario}: vehicle")
            rings = np.array([c for c in r.ring_position if c is not None])
            if rings.size:
                top.plot(
                    rings[:, 1], rings[:, 0], ":", color=line.get_color(), label=f"{scenario}: ring"
                )
                side.plot(rings[:, 1], rings[:, 2], ":", color=line.get_color())
        top.set(
            xlabel="y (east) [m]",
            ylabel="x (north) [m]",
            title="top view",
            xlim=(0, 4),
            ylim=(0, 2),
        )
        side.set(
            xlabel="y (east) [m]",
            ylabel="z (down) [m]",
            title="side view",
            xlim=(0, 4),
            ylim=(1.5, 0),
        )
        for ax in (top, side):
            ax.grid(True)
            ax.legend(fontsize=7)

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
    )
