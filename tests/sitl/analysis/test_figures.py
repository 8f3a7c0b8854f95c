"""The closed-loop figure: tank to scale, every run with its outcome, the timing panels."""

from __future__ import annotations

import dataclasses

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.colors import to_hex

from sitl.analysis.figures import OUTCOME_COLOURS, draw_closed_loop, figure_size
from sitl.simulation.lockstep import LockstepResult
from sitl.simulation.scenario import load_scenario


def _run(scenario: str, caught: bool, contact: bool = False, plan_ms: float = 8.0):
    t = np.arange(0.0, 4.0, 0.02)
    position = [np.array([1.0, 0.5 + 0.6 * ti, 0.75]) for ti in t]
    ring = [np.array([1.0, 2.5, 0.75]) for _ in t]
    return LockstepResult(
        scenario=scenario,
        phase="CAUGHT" if caught else "ABORTED",
        reason="",
        catch_time=3.0 if caught else None,
        true_catches=int(caught),
        true_catch_time=3.0 if caught else None,
        wall_collisions=int(contact),
        obstacle_collisions=0,
        steps=len(t),
        plan_times=[plan_ms * 1e-3] * 50,
        time=list(t),
        position=position,
        ring_position=ring,
    )


def _markers(ax, marker: str) -> list:
    return [line for line in ax.get_lines() if line.get_marker() == marker]


@pytest.fixture
def drawn():
    static, obstacles = load_scenario("static"), load_scenario("obstacles")
    runs = [_run("static", True), _run("static", False), _run("obstacles", True, contact=True)]
    fig = plt.figure(figsize=figure_size(runs, [static, static, obstacles]))
    axes = draw_closed_loop(fig, runs, [static, static, obstacles], control_period=0.02)
    yield runs, axes
    plt.close(fig)


def test_tank_views_are_to_scale_with_walls_and_obstacles(drawn):
    _, axes = drawn
    assert len(axes["top"]) == len(axes["side"]) == 2  # one pair per scenario
    for ax in axes["top"] + axes["side"]:
        assert ax.get_aspect() == 1.0  # equal axes: a metre is a metre
        walls = [p for p in ax.patches if not p.get_fill()]
        assert walls, "no tank walls"
    top_static, top_obstacles = axes["top"]
    # static: only the walls; obstacles: the post and the ball (and the ball's end position)
    assert len([p for p in top_static.patches if p.get_fill()]) == 0
    assert len([p for p in top_obstacles.patches if p.get_fill()]) == 2
    assert axes["side"][0].get_ylim()[0] > axes["side"][0].get_ylim()[1]  # z down


def test_every_run_has_start_and_catch_or_miss_markers_coloured_by_outcome(drawn):
    _, axes = drawn
    top_static, top_obstacles = axes["top"]
    assert len(_markers(top_static, "o")) == 2 + 1  # two starts + the static ring
    (caught,) = _markers(top_static, "*")
    (missed,) = _markers(top_static, "x")
    assert to_hex(caught.get_color()) == OUTCOME_COLOURS["caught"]
    assert to_hex(missed.get_color()) == OUTCOME_COLOURS["missed"]
    (with_contact,) = _markers(top_obstacles, "*")
    assert to_hex(with_contact.get_color()) == OUTCOME_COLOURS["caught, with contact"]


def test_timing_panels_show_catch_times_and_the_control_period(drawn):
    _, axes = drawn
    catch = axes["catch"]
    points = [line for line in catch.get_lines() if line.get_marker() in ("o", "x")]
    assert len(points) == 3
    assert sorted(float(line.get_xdata()[0]) for line in points)[0] == pytest.approx(3.0)
    planning = axes["planning"]
    vertical = [line for line in planning.get_lines() if line.get_linestyle() == "--"]
    assert any(np.allclose(line.get_xdata(), 20.0) for line in vertical)
    assert planning.get_xlim()[1] > 20.0


def test_a_campaign_of_many_scenarios_shares_one_pair_of_views():
    base = load_scenario("obstacles")
    scenarios = [dataclasses.replace(base, name=f"random-{k}") for k in range(6)]
    runs = [_run(s.name, k % 2 == 0) for k, s in enumerate(scenarios)]
    fig = plt.figure(figsize=figure_size(runs, scenarios))
    try:
        axes = draw_closed_loop(fig, runs, scenarios)
        assert len(axes["top"]) == 1
        assert len(_markers(axes["top"][0], "*")) == 3 and len(_markers(axes["top"][0], "x")) == 3
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="one per run"):
        draw_closed_loop(plt.figure(), runs, scenarios[:2])
    plt.close("all")
