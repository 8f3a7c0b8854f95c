"""Randomized campaign: the scenario generator, the new ring motion and rim contact, the report."""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mission.phases import MissionParams
from companion.model.rotations import from_axis_angle, to_rotation_matrix
from companion.model.vehicle import HIPPO3
from companion.params import ConfigError
from companion.planning.planner import PlannerParams
from companion.tools.bench.timing import cpu_model
from sitl.analysis import campaign as analysis_campaign
from sitl.analysis.campaign import (
    FAILURE_CLASSES,
    add_arguments,
    breakdown,
    classify,
    default_workers,
    run_case,
    run_cases,
    wilson_interval,
)
from sitl.simulation import lockstep
from sitl.simulation.campaign import CampaignParams, generate_case, generate_cases
from sitl.simulation.lockstep import LockstepResult, ScaledClock
from sitl.vehicle.world import RingMotion, RingParams, World


def test_cases_are_reproducible_one_by_one_and_differ_between_seeds():
    batch = generate_cases(6, seed=3)
    assert [c.scenario for c in batch] == [generate_case(i, 3).scenario for i in range(6)]
    assert batch[4].factors == generate_case(4, 3).factors
    assert batch[0].scenario != generate_case(0, 4).scenario


@settings(max_examples=60, deadline=None)
@given(index=st.integers(0, 10_000), seed=st.integers(0, 1000))
def test_every_case_respects_the_campaign_bounds(index, seed):
    p = CampaignParams()
    case = generate_case(index, seed, p)
    scen, f = case.scenario, case.factors
    motion = scen.ring.motion
    lo, hi = np.array(p.tank.lower), np.array(p.tank.upper)
    for t in np.linspace(0.0, 30.0, 121):  # the ring keeps its margins over the whole run
        c = np.array(motion.center_at(float(t)))
        assert np.all(c >= lo + p.ring_margin - 1e-9) and np.all(c <= hi - p.ring_margin + 1e-9)
        assert c[1] <= hi[1] - p.behind_margin + 1e-9
        assert np.linalg.norm(motion.velocity_at(float(t))) <= p.max_ring_speed + 1e-9
    assert f["motion"] in ("static", "bouncing", "circular")
    tilt = math.degrees(math.acos(np.clip(np.dot(motion.normal, (0.0, 1.0, 0.0)), -1, 1)))
    assert tilt == pytest.approx(f["tilt_deg"], abs=1e-6) and tilt <= 30.0 + 1e-9
    start = np.array(scen.start.position)
    assert p.start_y[0] <= start[1] <= p.start_y[1] and scen.start.velocity == (0.0, 0.0, 0.0)
    to_ring = np.array(motion.center_at(0.0)) - start
    nose = to_rotation_matrix(np.array(scen.start.quaternion))[:, 0]
    heading = math.degrees(math.atan2(nose[1], nose[0]) - math.atan2(to_ring[1], to_ring[0]))
    heading = (heading + 180.0) % 360.0 - 180.0
    assert abs(heading) <= 30.0 + 1e-6 and abs(nose[2]) < 1e-9  # level, facing the ring
    assert float(np.dot(motion.normal, to_ring)) > 0.0  # starts on the approach side
    assert 0.8 <= case.sim_vehicle.mass / HIPPO3.mass <= 1.2
    assert 0.7 <= case.sim_vehicle.linear_damping[0] / HIPPO3.linear_damping[0] <= 1.3
    env = scen.environment
    assert len(env.spheres) + len(env.cylinders) == f["obstacles"] <= p.max_obstacles
    direction = to_ring / np.linalg.norm(to_ring)
    for s in env.spheres:  # a free corridor along the start–ring line remains
        rel = np.array(s.center) - start
        gap = np.linalg.norm(rel - (rel @ direction) * direction) - s.radius
        assert gap >= p.corridor_width - 1e-9
    for c in env.cylinders:
        d2 = direction[:2] / np.linalg.norm(direction[:2])
        rel = np.array(c.center) - start[:2]
        assert abs(rel[0] * d2[1] - rel[1] * d2[0]) - c.radius >= p.corridor_width * 0.99


def test_bouncing_ring_reflects_at_the_box():
    m = RingMotion(
        kind="bouncing",
        center=(1.0, 2.5, 0.75),
        velocity=(0.2, 0.0, -0.1),
        bounds_lower=(0.5, 2.0, 0.5),
        bounds_upper=(1.5, 3.0, 1.0),
    )
    assert m.center_at(0.0) == pytest.approx((1.0, 2.5, 0.75))
    assert m.center_at(2.5) == pytest.approx((1.5, 2.5, 0.5))  # both faces reached at once
    assert m.center_at(3.5) == pytest.approx((1.3, 2.5, 0.6))  # reflected: moving back
    assert m.velocity_at(3.5) == pytest.approx((-0.2, 0.0, 0.1))
    for t in np.linspace(0.1, 40.0, 200):  # velocity is the derivative of the position
        h = 1e-6
        fd = (np.array(m.center_at(t + h)) - np.array(m.center_at(t - h))) / (2 * h)
        if np.all(np.abs(np.array(m.center_at(t)) - (0.5, 2.0, 0.5)) > 1e-4) and np.all(
            np.abs(np.array(m.center_at(t)) - (1.5, 3.0, 1.0)) > 1e-4
        ):
            np.testing.assert_allclose(fd, m.velocity_at(t), atol=1e-6)
    with pytest.raises(ConfigError, match="bounce box"):
        RingMotion(kind="bouncing", center=(0.0, 2.5, 0.75), bounds_lower=(0.5, 2, 0.5))


def _x(position, nose):
    yaw = math.atan2(nose[1], nose[0])
    q = from_axis_angle((0.0, 0.0, 1.0), yaw)
    return [*position, *q.tolist(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("lateral", "touching"), [(0.0, False), (0.12, False), (0.16, True), (0.22, True), (0.4, False)]
)
def test_the_hull_touches_the_rim_only_where_it_passes_near_it(lateral, touching):
    ring = RingParams(0.2, 0.25, RingMotion(center=(1.0, 2.5, 0.75), normal=(0.0, 1.0, 0.0)))
    world = World(ring=ring, vehicle=HIPPO3)  # hull radius 0.06 m
    x = _x((1.0 + lateral, 2.5, 0.75), (0.0, 1.0, 0.0))  # CoG in the ring plane
    contact = world.rim_contact(x, 0.0)
    assert (contact is not None) == touching
    if touching:
        assert contact.radial_distance == pytest.approx(lateral)
        assert world.rim_contact(x, 0.01) is None  # reported once per contact
    far = _x((1.0 + lateral, 1.5, 0.75), (0.0, 1.0, 0.0))  # hull not in the ring plane
    assert world.rim_contact(far, 0.02) is None


def test_wilson_interval_and_classes():
    lo, hi = wilson_interval(190, 200)
    assert lo == pytest.approx(0.9102, abs=1e-3) and hi == pytest.approx(0.9726, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    base = {
        "wall_contacts": 0,
        "obstacle_contacts": 0,
        "ring_contacts": 0,
        "caught": False,
        "companion_phase": "ABORTED",
        "passes": "",
        "reason": "no feasible plan for 1.6 s",
    }
    assert classify({**base, "caught": True, "companion_phase": "CAUGHT"}) == "caught"
    # rim contacts are counted apart, never a failure; walls and obstacles are
    assert classify({**base, "caught": True, "ring_contacts": 1}) == "caught"
    assert classify({**base, "caught": True, "wall_contacts": 1}) == "contact"
    assert classify({**base, "caught": True, "obstacle_contacts": 2}) == "contact"
    assert classify({**base, "companion_phase": "CAUGHT"}) == "false catch"
    assert classify({**base, "passes": "RIM"}) == "missed pass"
    assert classify(base) == "no feasible plan"
    assert classify({**base, "companion_phase": "WAITING", "reason": "x"}) == "lost track"


def test_a_small_campaign_on_a_local_dask_cluster():
    """Twelve lock-step runs of seed 0 on two worker processes (the campaign is deterministic:
    11 of 12 caught at this commit, one without a feasible plan). Asserts 10 of 12 and no false
    catch or contact, so that a change of the mission that costs catches shows here before the
    200-run campaign (README) is repeated."""
    seen = []
    results = run_cases(12, seed=0, max_time=20.0, workers=2, progress=lambda *a: seen.append(a))
    assert [r["row"]["index"] for r in results] == list(range(12)) and len(seen) == 12
    rows = [r["row"] for r in results]
    assert all(r["class"] in FAILURE_CLASSES for r in rows)
    assert [r["motion"] for r in rows] == [generate_case(i, 0).factors["motion"] for i in range(12)]
    table = breakdown(rows)
    caught = sum(r["class"] == "caught" for r in rows)
    assert table[0]["runs"] == 12 and table[0]["caught"] == caught
    assert caught >= 10
    assert not [r for r in rows if r["class"] in ("false catch", "contact")]


def test_the_scaled_clock_counts_k_times_the_real_elapsed_time():
    readings = iter([10.0, 10.5, 10.5, 12.0])
    clock = ScaledClock(3.0, base=lambda: next(readings))
    assert clock.t0 == 10.0
    assert clock() == pytest.approx(11.5)  # 10 + 3 × 0.5: the origin is kept, not scaled
    assert clock() == pytest.approx(11.5)
    assert clock() == pytest.approx(16.0)
    real = ScaledClock(3.0)  # on perf_counter: monotonic, 3 × what passed between readings
    before = time.perf_counter()
    values = [real() for _ in range(1000)]
    after = time.perf_counter()
    assert np.all(np.diff(values) >= 0.0)
    assert 3.0 * (before - real.t0) <= values[0] - real.t0
    assert values[-1] - real.t0 <= 3.0 * (after - real.t0)
    for bad in (0.0, -2.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="slowdown"):
            ScaledClock(bad)


def test_the_planner_slowdown_option_parses_and_is_checked():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args([]).planner_slowdown is None  # lock step, no budget
    assert parser.parse_args(["--planner-slowdown", "3"]).planner_slowdown == 3.0
    for bad in ("0", "-1", "nan", "inf", "three"):
        with pytest.raises(SystemExit):
            parser.parse_args(["--planner-slowdown", bad])
    with pytest.raises(ValueError, match="--planner-slowdown"):
        run_cases(1, seed=0, max_time=1.0, planner_slowdown=0.0)


def test_a_slowdown_campaign_gives_each_run_s_planner_threads_their_cores():
    """Lock step: 2 workers (time does not matter); with a slowdown, cores // planner.threads
    workers (at least one), so the planner's threads do not wait for each other's cores."""
    threads = PlannerParams().threads
    assert default_workers(None) == 2
    assert default_workers(None, cores=64) == 2
    assert default_workers(3.0, cores=2 * threads) == 2
    assert default_workers(3.0, cores=8 * threads + 1) == 8
    assert default_workers(3.0, cores=1) == 1
    assert default_workers(3.0) >= 1


def _stub_result(**_: object) -> LockstepResult:
    return LockstepResult("stub", "TIMEOUT", "no result", None, 0, None, 0, 0, steps=1)


def test_the_slowdown_reaches_the_lock_step_with_the_budget_on(monkeypatch):
    seen: list[dict] = []

    def fake(scenario, config, **kwargs):
        seen.append({"budget": config.mission.planning_budget, **kwargs})
        return _stub_result()

    monkeypatch.setattr(lockstep, "run_closed_loop", fake)
    out = run_case(3, seed=0, max_time=1.0, planner_slowdown=3.0)
    clock = seen[-1]["planner_clock"]
    assert isinstance(clock, ScaledClock) and clock.slowdown == 3.0
    assert seen[-1]["budget"] == out["planning_budget"] == MissionParams().planning_budget > 0
    assert out["cpu_model"] == cpu_model() and out["row"]["budget_exhausted_steps"] == 0
    out = run_case(3, seed=0, max_time=1.0)  # default: lock step, the budget off
    assert seen[-1]["planner_clock"] is None and out["planning_budget"] == 0.0

    # the CLI's run passes it to the cases and the report records it with the machine
    calls: list[dict] = []

    def fake_cases(n, seed, max_time, **kwargs):
        calls.append(kwargs)
        return [
            run_case(i, seed, max_time, planner_slowdown=kwargs["planner_slowdown"])
            for i in range(n)
        ]

    monkeypatch.setattr(analysis_campaign, "run_cases", fake_cases)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--n", "2", "--planner-slowdown", "3"])
    args.quick = False
    result = analysis_campaign.run(args)
    summary = result.summary
    assert calls[-1]["planner_slowdown"] == 3.0
    assert calls[-1]["workers"] == summary["workers"] == default_workers(3.0)
    assert summary["planner_slowdown"] == 3.0 and summary["runs"] == 2
    assert summary["planning_budget_ms"] == pytest.approx(1e3 * MissionParams().planning_budget)
    assert summary["cpu_model"] == cpu_model() and summary["python"]
    assert "3× slower" in result.title


def test_a_slower_planner_clock_runs_out_of_budget_where_lock_step_never_does():
    """Campaign case 2 of seed 0, its first 2.5 s: in lock step the budget is off (never cut);
    on a clock 1000× the real time the 10 ms budget is 10 µs of real time, gone before the
    first cost bucket is checked, so every step that needs a second bucket is cut."""
    lock = run_case(2, seed=0, max_time=2.5)["row"]
    slow = run_case(2, seed=0, max_time=2.5, planner_slowdown=1000.0)["row"]
    assert lock["planning_steps"] > 0 and lock["budget_exhausted_steps"] == 0
    assert slow["budget_exhausted_steps"] > 0
