"""Figures of closed-loop runs for a paper: the tank to scale, every run, the timing budget.

:func:`draw_closed_loop` draws any list of lock-step runs
(:class:`sitl.simulation.lockstep.LockstepResult`) with the scenario each ran in — the closed-loop
analysis and a randomised campaign alike:

* per scenario a top view (x–y) and a side view (y–z) of the tank with **equal axes** (a metre
  is a metre in both directions): the walls, the obstacles (spheres and posts at t = 0, a moving
  sphere with its path), the ring's path, and for every run its vehicle path, a start marker
  and a catch marker (or a cross where a missed run ended), coloured by outcome;
* the time to catch of every run per scenario (missed runs at the right edge);
* the planning time of every step per scenario against the control period.

With more scenarios than ``max_views`` (a random campaign) all runs share one pair of views.
World frame NED: x north, y east, z down (drawn downwards).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.simulation.lockstep import LockstepResult
from sitl.simulation.scenario import Scenario

OUTCOME_COLOURS = {
    "caught": "#1b9e77",
    "caught, with contact": "#d95f02",
    "missed": "#d62728",
}
"""Colour of each run outcome (colour-blind safe pair plus red)."""


def outcome(run: LockstepResult) -> str:
    """``caught``, ``caught, with contact`` or ``missed`` (the simulator's ground truth; a
    ``caught`` here is a ``caught`` of :attr:`~sitl.simulation.lockstep.LockstepResult.verdict`)."""
    if not run.caught:
        return "missed"
    return "caught" if run.verdict == "caught" else "caught, with contact"


@dataclass(frozen=True)
class _Group:
    name: str
    scenarios: list[Scenario]
    """The scenarios drawn in this pair of views (one, or all of a campaign)."""
    runs: list[LockstepResult]


def _groups(
    runs: Sequence[LockstepResult], scenarios: Sequence[Scenario], max_views: int
) -> list[_Group]:
    if len(runs) != len(scenarios):
        raise ValueError(f"{len(runs)} runs but {len(scenarios)} scenarios (one per run)")
    by_name: dict[str, _Group] = {}
    for run, scenario in zip(runs, scenarios):
        group = by_name.setdefault(scenario.name, _Group(scenario.name, [scenario], []))
        group.runs.append(run)
    groups = list(by_name.values())
    if len(groups) > max_views:  # a campaign: one pair of views for everything
        every = [g.scenarios[0] for g in groups]
        return [_Group(f"{len(groups)} scenarios", every, list(runs))]
    return groups


def _catch_index(run: LockstepResult) -> int | None:
    if run.true_catch_time is None or not run.time:
        return None
    index = int(np.searchsorted(np.asarray(run.time), run.true_catch_time))
    return min(index, len(run.time) - 1)


def _draw_environment(top: Any, side: Any, scenarios: Sequence[Scenario], duration: float) -> None:
    from matplotlib.patches import Circle, Rectangle

    tank = scenarios[0].environment.tank
    (x0, y0, z0), (x1, y1, z1) = tank.lower, tank.upper
    wall: dict[str, Any] = {"fill": False, "edgecolor": "black", "linewidth": 1.5, "zorder": 1}
    top.add_patch(Rectangle((y0, x0), y1 - y0, x1 - x0, **wall))
    side.add_patch(Rectangle((y0, z0), y1 - y0, z1 - z0, **wall))
    solid: dict[str, Any] = {"facecolor": "0.75", "edgecolor": "0.35", "zorder": 2}
    spheres = {s for scenario in scenarios for s in scenario.environment.spheres}
    posts = {c for scenario in scenarios for c in scenario.environment.cylinders}
    for sphere in spheres:
        cx, cy, cz = sphere.center
        top.add_patch(Circle((cy, cx), sphere.radius, **solid))
        side.add_patch(Circle((cy, cz), sphere.radius, **solid))
        if any(sphere.velocity):
            end = sphere.at(duration).center
            top.plot([cy, end[1]], [cx, end[0]], color="0.35", linestyle="--", linewidth=0.8)
            side.plot([cy, end[1]], [cz, end[2]], color="0.35", linestyle="--", linewidth=0.8)
            top.add_patch(Circle((end[1], end[0]), sphere.radius, fill=False, edgecolor="0.35"))
    for post in posts:
        cx, cy = post.center
        top.add_patch(Circle((cy, cx), post.radius, **solid))
        z_top, z_bottom = post.z_range
        side.add_patch(
            Rectangle((cy - post.radius, z_top), 2 * post.radius, z_bottom - z_top, **solid)
        )


def _draw_ring_paths(top: Any, side: Any, runs: Sequence[LockstepResult]) -> None:
    drawn: set[tuple[float, ...]] = set()
    for run in runs:
        rings = np.array([c for c in run.ring_position if c is not None])
        if not rings.size:
            continue
        key = tuple(np.round(rings[[0, -1]].ravel(), 3))
        if key in drawn:  # the same ring motion (same scenario): draw it once
            continue
        drawn.add(key)
        style = {"color": "0.45", "linewidth": 2.5, "alpha": 0.5, "zorder": 3}
        if np.ptp(rings, axis=0).max() < 1e-3:  # a static ring
            top.plot(rings[0, 1], rings[0, 0], "o", mfc="none", ms=12, mew=2, **style)
            side.plot(rings[0, 1], rings[0, 2], "o", mfc="none", ms=12, mew=2, **style)
        else:
            top.plot(rings[:, 1], rings[:, 0], **style)
            side.plot(rings[:, 1], rings[:, 2], **style)


def _draw_runs(top: Any, side: Any, runs: Sequence[LockstepResult]) -> None:
    for run in runs:
        if not run.position:
            continue
        colour = OUTCOME_COLOURS[outcome(run)]
        p = np.asarray(run.position)
        catch = _catch_index(run)
        for ax, (a, b) in ((top, (1, 0)), (side, (1, 2))):
            ax.plot(p[:, a], p[:, b], color=colour, linewidth=0.9, alpha=0.8, zorder=4)
            ax.plot(p[0, a], p[0, b], "o", color="black", ms=4, zorder=5)
            if catch is not None:
                ax.plot(p[catch, a], p[catch, b], "*", color=colour, mec="black", ms=11, zorder=6)
            else:
                ax.plot(p[-1, a], p[-1, b], "x", color=colour, ms=8, mew=2, zorder=6)


def _tank_view(ax: Any, scenario: Scenario, view: str, title: str) -> None:
    tank = scenario.environment.tank
    (x0, y0, z0), (x1, y1, z1) = tank.lower, tank.upper
    margin = 0.05
    ax.set_xlim(y0 - margin, y1 + margin)
    if view == "top":
        ax.set_ylim(x0 - margin, x1 + margin)
        ax.set_ylabel("x (north) [m]")
    else:
        ax.set_ylim(z1 + margin, z0 - margin)  # z down: the surface at the top
        ax.set_ylabel("z (down) [m]")
    ax.set_xlabel("y (east) [m]")
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(title, fontsize=9)
    ax.grid(True, linewidth=0.3)


def _legend(ax: Any) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, label=name) for name, c in OUTCOME_COLOURS.items()]
    handles += [
        Line2D([], [], color="0.45", linewidth=2.5, alpha=0.5, label="ring path"),
        Line2D([], [], marker="o", color="black", linestyle="none", ms=4, label="start"),
        Line2D(
            [], [], marker="*", color="0.5", mec="black", linestyle="none", ms=11, label="catch"
        ),
        Line2D(
            [], [], marker="x", color="0.5", linestyle="none", ms=8, mew=2, label="end (missed)"
        ),
    ]
    ax.legend(handles=handles, fontsize=7, loc="upper left", framealpha=0.9)


def _catch_panel(ax: Any, groups: Sequence[_Group]) -> None:
    times = [r.true_catch_time for g in groups for r in g.runs if r.true_catch_time is not None]
    right = 1.1 * max(times) if times else 1.0
    for k, group in enumerate(groups):
        for j, run in enumerate(group.runs):
            jitter = 0.25 * (j / max(1, len(group.runs) - 1) - 0.5) if len(group.runs) > 1 else 0
            colour = OUTCOME_COLOURS[outcome(run)]
            if run.true_catch_time is None:
                ax.plot(right, k + jitter, "x", color=colour, ms=8, mew=2)
            else:
                ax.plot(run.true_catch_time, k + jitter, "o", color=colour, ms=5, alpha=0.8)
    ax.set_yticks(range(len(groups)), [g.name for g in groups])
    ax.set_ylim(-0.6, len(groups) - 0.4)
    ax.set_xlim(0, right * 1.05)
    ax.set_xlabel("time to catch [s] (× at the edge: missed)")
    ax.set_title("time to catch (simulator ground truth)", fontsize=9)
    ax.grid(True, axis="x", linewidth=0.3)


def _planning_panel(ax: Any, groups: Sequence[_Group], control_period: float) -> None:
    data = [np.asarray([t for r in g.runs for t in r.plan_times]) * 1e3 for g in groups]
    shown = [d if d.size else np.zeros(1) for d in data]
    ax.boxplot(shown, orientation="horizontal", whis=(5, 95), flierprops={"markersize": 2})
    ax.set_yticks(range(1, len(groups) + 1), [g.name for g in groups])
    ax.axvline(control_period * 1e3, color="#d62728", linestyle="--", linewidth=1.2)
    ax.text(
        control_period * 1e3,
        len(groups) + 0.45,
        f" control period {control_period * 1e3:g} ms",
        color="#d62728",
        fontsize=8,
        va="top",
    )
    longest = max([d.max() for d in data if d.size] + [control_period * 1e3])
    ax.set_xlim(0, 1.1 * longest)
    ax.set_xlabel("planning time per control step [ms] (box: quartiles, whiskers: 5–95 %)")
    ax.set_title("planning time against the control period", fontsize=9)
    ax.grid(True, axis="x", linewidth=0.3)


def figure_size(
    runs: Sequence[LockstepResult], scenarios: Sequence[Scenario], max_views: int = 3
) -> tuple[float, float]:
    """(width, height) [in] that fits :func:`draw_closed_loop` for these runs."""
    views = len(_groups(runs, scenarios, max_views))
    return (11.0, 2.6 * views + 3.2)


def draw_closed_loop(
    fig: Any,
    runs: Sequence[LockstepResult],
    scenarios: Sequence[Scenario],
    *,
    control_period: float = 0.02,
    max_views: int = 3,
) -> dict[str, Any]:
    """Draw ``runs`` (``scenarios[i]`` is the scenario of ``runs[i]``) onto ``fig``.

    ``control_period`` [s] is the line of the planning panel (the companion's 1 / rate).
    Returns the axes by role: ``top``/``side`` (lists, one per view pair), ``catch``,
    ``planning``.
    """
    groups = _groups(runs, scenarios, max_views)
    grid = fig.add_gridspec(len(groups) + 1, 2, height_ratios=[2.6] * len(groups) + [3.0])
    axes: dict[str, Any] = {"top": [], "side": []}
    duration = max((r.time[-1] for r in runs if r.time), default=0.0)
    for k, group in enumerate(groups):
        top, side = fig.add_subplot(grid[k, 0]), fig.add_subplot(grid[k, 1])
        _draw_environment(top, side, group.scenarios, duration)
        _draw_ring_paths(top, side, group.runs)
        _draw_runs(top, side, group.runs)
        caught = sum(r.verdict == "caught" for r in group.runs)
        label = f"{group.name}: {caught} of {len(group.runs)} caught"
        _tank_view(top, group.scenarios[0], "top", f"top view — {label}")
        _tank_view(side, group.scenarios[0], "side", f"side view — {label}")
        axes["top"].append(top)
        axes["side"].append(side)
    axes["catch"] = fig.add_subplot(grid[len(groups), 0])
    _catch_panel(axes["catch"], groups)
    _legend(axes["catch"])  # the tank views stay unobstructed
    axes["planning"] = fig.add_subplot(grid[len(groups), 1])
    _planning_panel(axes["planning"], groups, control_period)
    return axes
