"""A recorded run (``hippo run`` on the vehicle, ``hippo demo``, or a test) as a table + figure.

Reads the run directory's ``steps.jsonl`` and ``events.jsonl`` (:mod:`companion.runtime.step_log`) —
nothing else, no simulator — so logs copied off the vehicle can be looked at on a laptop:
the path and the estimated ring (top and side view), speed and commanded thrust, planning
time and the number of feasible candidates per step, and the figures of the run.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from companion.runtime.step_log import read_jsonl
from sitl.analysis.report import Report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log", required=True, help="run directory (holds steps.jsonl)")


def _column(steps: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([s[key] if s.get(key) is not None else np.full(3, np.nan) for s in steps])


def run(args: argparse.Namespace) -> Report:
    """Summarise and plot one run directory."""
    directory = Path(args.log)
    if not (directory / "steps.jsonl").is_file():
        raise ValueError(f"{directory} holds no steps.jsonl (not a run directory)")
    steps = read_jsonl(directory / "steps.jsonl")
    events = (
        read_jsonl(directory / "events.jsonl") if (directory / "events.jsonl").is_file() else []
    )
    if not steps:
        raise ValueError(f"{directory}/steps.jsonl is empty: the run ended before its first step")
    t = np.array([s["time"] for s in steps]) - steps[0]["time"]
    position = _column(steps, "position")
    velocity = _column(steps, "velocity")
    ring = np.array([s["ring_position"] if s.get("ring_position") else [np.nan] * 3 for s in steps])
    plans = [(k, s["plan"]) for k, s in enumerate(steps) if "plan" in s]
    plan_t = np.array([t[k] for k, _ in plans])
    plan_ms = np.array([p["calculation_duration"] * 1e3 for _, p in plans])
    feasible = np.array([p["feasible"] for _, p in plans])
    sources = Counter(s.get("source") or "none" for s in steps)
    finished: dict[str, Any] = next(
        (e for e in reversed(events) if e.get("event") == "finished"), {}
    )
    rows: list[dict[str, Any]] = [
        {"figure": "steps", "value": len(steps)},
        {"figure": "duration_s", "value": float(t[-1])},
        {"figure": "final_phase", "value": steps[-1].get("phase")},
        {"figure": "reason", "value": steps[-1].get("reason") or finished.get("reason")},
        {"figure": "catch_time_s", "value": finished.get("catch_time")},
        {"figure": "overruns", "value": finished.get("overruns")},
        {"figure": "planning_steps", "value": len(plans)},
        {"figure": "plan_median_ms", "value": float(np.median(plan_ms)) if plans else None},
        {"figure": "plan_p95_ms", "value": float(np.percentile(plan_ms, 95)) if plans else None},
        {"figure": "plan_max_ms", "value": float(plan_ms.max()) if plans else None},
        {"figure": "max_speed_m_s", "value": float(np.nanmax(np.linalg.norm(velocity, axis=1)))},
    ]
    rows += [{"figure": f"setpoints_from_{k}", "value": v} for k, v in sorted(sources.items())]

    def draw(fig: Any) -> None:
        top, side = fig.add_subplot(2, 2, 1), fig.add_subplot(2, 2, 2)
        motion, planning = fig.add_subplot(2, 2, 3), fig.add_subplot(2, 2, 4)
        top.plot(position[:, 1], position[:, 0], label="vehicle")
        top.plot(ring[:, 1], ring[:, 0], ":", label="ring (estimate)")
        side.plot(position[:, 1], position[:, 2], label="vehicle")
        side.plot(ring[:, 1], ring[:, 2], ":", label="ring (estimate)")
        side.invert_yaxis()
        top.set(xlabel="y (east) [m]", ylabel="x (north) [m]", title="top view")
        side.set(xlabel="y (east) [m]", ylabel="z (down) [m]", title="side view")
        motion.plot(t, np.linalg.norm(velocity, axis=1), label="speed [m/s]")
        motion.plot(t, [s["command_thrust"] for s in steps], label="thrust command [N]")
        motion.set(xlabel="time [s]", title="speed and thrust")
        planning.plot(plan_t, plan_ms, ".", markersize=3, label="planning time [ms]")
        twin = planning.twinx()
        twin.plot(plan_t, feasible, "g-", linewidth=0.8, label="feasible candidates")
        twin.set(ylabel="feasible candidates")
        planning.set(xlabel="time [s]", ylabel="[ms]", title="planning")
        for ax in (top, side, motion, planning):
            ax.grid(True)
            ax.legend(fontsize=7)

    return Report(
        title=f"Run {directory.name}",
        rows=rows,
        summary={r["figure"]: r["value"] for r in rows},
        figure=draw,
    )
