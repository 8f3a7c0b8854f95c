"""The companion's mission closed around the 6-DOF simulator in simulated time."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.model.environment import Environment
from companion.planning.feasibility import PRE_VERDICTS
from sitl.simulation.lockstep import companion_config_for, run_closed_loop
from sitl.simulation.scenario import InitialState, load_scenario
from sitl.vehicle.world import RingMotion, RingParams
from tests.companion.clocks import TickingClock


@pytest.mark.parametrize("scenario", ["default", "obstacles"])
def test_the_ring_is_truly_caught_without_any_contact(scenario):
    result = run_closed_loop(scenario, seed=3)
    assert result.phase == "CAUGHT", result.summary()
    assert result.caught and result.true_catch_time is not None  # simulator's ground truth
    assert result.wall_collisions == 0 and result.obstacle_collisions == 0
    assert len(result.time) == len(result.position) == result.steps
    assert result.plan_times and all(t > 0 for t in result.plan_times)


def test_obstacles_are_kept_clear_of_by_the_margin():
    scenario = load_scenario("obstacles")
    config = companion_config_for(scenario)
    result = run_closed_loop(scenario, config, seed=5)
    assert result.caught
    limits = config.feasibility.resolve(config.vehicle)
    path = np.array(result.position)
    for sphere in scenario.environment.spheres:
        centres = np.array([sphere.at(t).center for t in result.time])
        clearance = np.linalg.norm(path - centres, axis=1) - sphere.radius
        # the hull's bounding sphere never touches the obstacle (ground truth, 6-DOF model)
        assert clearance.min() > limits.vehicle_radius


def test_the_companion_is_told_the_tank_and_ring_size_not_the_motion():
    scenario = load_scenario("obstacles")
    config = companion_config_for(scenario)
    assert config.environment == scenario.environment
    assert config.ring.inner_radius == scenario.ring.inner_radius
    default = companion_config_for(load_scenario("default")).environment
    assert default.spheres == () and default.cylinders == ()
    assert default.tank == Environment().tank


def test_level_start_ring_0_6_m_deeper_is_caught():
    """The easiest depth change: a static ring 0.6 m below a level vehicle (regression)."""
    base = load_scenario("static")
    scenario = dataclasses.replace(
        base,
        name="deeper",
        ring=RingParams(0.2, 0.25, RingMotion(center=(1.0, 2.5, 1.1), normal=(0.0, 1.0, 0.0))),
        start=InitialState(position=(1.0, 0.5, 0.5), quaternion=base.start.quaternion),
    )
    result = run_closed_loop(scenario, keep_records=False)
    assert result.caught and result.phase == "CAUGHT", result.summary()
    assert result.wall_collisions == result.obstacle_collisions == 0
    # the hull still grazes the rim on this pass (the campaign counts it as a contact)


def test_a_much_slower_computer_still_catches_within_the_planning_budget():
    """8 ms a bucket against the 10 ms budget: a step checks the committed goal (and its via)
    and the 256 cheapest candidates, no more — the ring is still caught without contact."""
    result = run_closed_loop("obstacles", planner_clock=TickingClock(0.008), max_time=25.0)
    assert result.caught and result.phase == "CAUGHT", result.reason
    contacts = result.wall_collisions + result.obstacle_collisions + result.ring_contacts
    assert contacts == 0
    plans = [r["plan"] for r in result.records if "plan" in r]
    cut = [p for p in plans if p["budget_exhausted"]]
    assert cut, "the budget really ended searches"
    for plan in cut:  # the verdicts given before the search (stop check, rate jump at a via,
        # rate at the end) are not checks; the committed goal, and with its via, come first
        before = sum(plan["counts"][o.name] for o in PRE_VERDICTS)
        assert plan["evaluated"] - before <= 256 + 2


def test_the_detector_on_rendered_frames_catches_the_default_scenario():
    pytest.importorskip("cv2")  # the vision extra (CI installs it)
    result = run_closed_loop("default", vision=True, keep_records=False)
    assert result.verdict == "caught", result.summary()
    assert result.wall_collisions == result.obstacle_collisions == 0
    # the ring was seen on most frames before the catch, and no detection fell outside the
    # pose history (the placement's refusals are counted by reason beside the outcomes)
    assert result.frames["ok"] >= 30
    assert not {"before_pose_history", "after_pose_history", "pose_gap", "no_pose"} & set(
        result.frames
    )


def test_a_post_on_the_straight_line_is_passed_through_a_via():
    """The `blocked` scenario: the catch rests on two-segment plans round the post; without
    them the mission finds no plan and stops (a safe abort, no contact either way)."""
    result = run_closed_loop("blocked", max_time=15.0, keep_records=False)
    assert result.verdict == "caught", result.summary()
    assert result.detour_steps > 0
    assert result.wall_collisions == result.obstacle_collisions == 0
    scenario = load_scenario("blocked")
    config = companion_config_for(scenario)
    off = dataclasses.replace(config, detours=dataclasses.replace(config.detours, enabled=False))
    direct = run_closed_loop(scenario, off, max_time=15.0, keep_records=False)
    assert not direct.caught and direct.detour_steps == 0
    assert "no feasible plan" in direct.reason
    assert direct.wall_collisions == direct.obstacle_collisions == 0
