"""The mission's step logic, closed around the planning model (a perfectly tracking vehicle).

The vehicle here is the planner's own point-mass model with instantaneous attitude; the real
6-DOF simulator closes the loop in the integration tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.controller import TrajectoryController, direction_within_cone
from companion.estimation.detection_format import RingDetection
from companion.estimation.ring_estimator import RingEstimator
from companion.mission import MissionParams, MissionPhase, RingCatchingMission, VehicleSnapshot
from companion.mission.catch_test import crossing_depth
from companion.model.environment import CylinderObstacle, Environment
from companion.model.rotations import from_axis_angle, to_rotation_matrix
from companion.model.vehicle import HIPPO3
from companion.planning.feasibility import PRE_VERDICTS, FeasibilityLimits
from companion.planning.goal_sampler import GoalSamplingParams
from companion.planning.planner import Planner
from tests.companion.clocks import TickingClock

DT = 0.02


def make_mission(clock=None, environment=None, **mission):
    """The mission on the planning model; no wall-clock budget unless asked (deterministic)."""
    sampling = GoalSamplingParams(horizon_min=0.3, horizon_max=4.0, horizon_count=10)
    limits = FeasibilityLimits.from_vehicle(HIPPO3)
    extra = {} if clock is None else {"clock": clock}
    if environment is not None:
        extra["environment"] = environment
    planner = Planner(HIPPO3, limits, sampling=sampling, **extra)
    params = MissionParams(**{"planning_budget": 0.0, **mission})
    return RingCatchingMission(planner, TrajectoryController(HIPPO3), RingEstimator(), params)


def see_ring(mission, t, centre, normal=(0.0, 1.0, 0.0), seq=0, covariance=None):
    det = RingDetection(
        stamp=t,
        position=np.asarray(centre, float),
        normal=np.asarray(normal, float),
        covariance=covariance,
        seq=seq,
    )
    mission.estimator.add(det, now=t)


class PointMass:
    """m̃ a = f x_B − d v − f_b with the commanded attitude reached at once (the planning model)."""

    def __init__(self, position):
        self.p = np.asarray(position, dtype=float)
        self.v = np.zeros(3)
        self.q = from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)  # nose east

    def snapshot(self):
        return VehicleSnapshot(self.p.copy(), self.v.copy(), self.q.copy(), np.zeros(3))

    def apply(self, command, dt):
        # the planned attitude (the setpoint differs under attitude compensation, which
        # anticipates PX4's lag; this model has none)
        ref = command.reference_quaternion
        self.q = command.quaternion if ref is None else ref
        x_b = to_rotation_matrix(self.q)[:, 0]
        for _ in range(10):
            f_b = np.asarray(HIPPO3.planning_force_offset)
            a = (
                command.thrust * x_b - HIPPO3.planning_damping * self.v - f_b
            ) / HIPPO3.planning_mass
            self.v = self.v + a * dt / 10
            self.p = self.p + self.v * dt / 10


def fly(mission, vehicle, ring, seconds=20.0, every=3, covariance=None):
    """Close the loop: a detection of ``ring(t)`` (centre (3,); with ``covariance`` (3, 3) or
    the receiver's default) every ``every`` steps (~16 Hz), a mission step, the command
    applied; until a terminal phase or ``seconds``. Returns every step's result."""
    results = []
    for k in range(round(seconds / DT)):
        t = k * DT
        if k % every == 0:
            see_ring(mission, t, ring(t), seq=k, covariance=covariance)
        results.append(mission.step(t, vehicle.snapshot()))
        if results[-1].phase.terminal:
            break
        vehicle.apply(results[-1].command, DT)
    return results


def sources_of(results):
    return [r.record.get("source") for r in results]


def test_waits_with_neutral_setpoints_until_the_ring_is_confirmed():
    mission = make_mission()
    vehicle = PointMass([1.0, 0.8, 0.7])
    result = mission.step(0.0, vehicle.snapshot())
    assert result.phase is MissionPhase.WAITING and result.command.thrust == 0.0
    assert result.record["track"] == "NONE"
    see_ring(mission, 0.01, [1.0, 2.6, 0.7])
    assert mission.step(0.02, vehicle.snapshot()).phase is MissionPhase.WAITING  # tentative


def test_catches_a_moving_ring_in_closed_loop_with_the_planning_model():
    mission = make_mission()
    vehicle = PointMass([1.0, 0.7, 0.7])
    # 0.05 m/s drift north
    results = fly(mission, vehicle, lambda t: np.array([0.8 + 0.05 * t, 2.7, 0.7]))
    result, sources = results[-1], sources_of(results)
    assert result.phase is MissionPhase.CAUGHT, (result.phase, mission.reason)
    # the first plan commits to an arrival within the longest horizon (4 s) after confirmation
    assert mission.catch_time is not None and mission.catch_time < 5.0
    assert "plan" in sources
    # carried through (2.7 m leaves room before the far wall), then braked to rest
    assert mission.carried_through is True
    assert "passing" in sources and "brake" in sources
    assert sources.index("passing") < sources.index("brake")
    x_body = to_rotation_matrix(vehicle.q)[:, 0]
    assert abs(vehicle.v @ x_body) < mission.planner.braking.rest_speed  # at rest along x_B
    assert np.linalg.norm(vehicle.v) < 0.05  # the buoyancy's drift: ‖f_b‖/d = 4 cm/s here
    braking = len(sources) - sources.index("brake")
    assert braking * DT < 1.5  # a brake (τ_b = 0.3 s), not a coast (m̃/d = 0.63 s an e-fold)
    assert result.command.thrust == 0.0  # neutral once at rest


def test_aborts_when_no_plan_is_feasible_for_too_long():
    """Never a plan: no thrust at all (turning towards the ring in place), then an abort after
    first_plan_timeout (not sooner)."""
    mission = make_mission(max_no_plan_time=0.5, first_plan_timeout=1.2)
    vehicle = PointMass([1.0, 0.8, 0.7])
    sources, confirmed = [], None
    for k in range(200):
        t = k * DT
        see_ring(mission, t, [1.0, 3.98, 0.7], seq=k)  # against the far wall: unreachable
        result = mission.step(t, vehicle.snapshot())
        if result.phase is MissionPhase.TRACKING and confirmed is None:
            confirmed = t
        sources.append(result.record.get("source"))
        # no unchecked thrust, ever: at most a brake against the buoyancy's slow drift
        x_body = to_rotation_matrix(vehicle.q)[:, 0]
        assert result.command.thrust * float(x_body @ vehicle.v) <= 0.0
        assert abs(result.command.thrust) < 0.5
        if result.phase.terminal:
            break
        vehicle.apply(result.command, DT)
    assert result.phase is MissionPhase.ABORTED
    assert "no feasible plan" in mission.reason and "none yet" in mission.reason
    assert confirmed is not None and 1.2 < t - confirmed <= 1.2 + 2 * DT
    assert set(sources) - {None} == {"turn", "at_rest"}


def test_no_room_behind_the_ring_stops_with_the_nose_in_it():
    """A ring 0.35 m before the far wall: the catch brakes at once instead of carrying the hull
    through, and the vehicle comes to rest inside the walls."""
    mission = make_mission()
    vehicle = PointMass([1.0, 2.2, 0.7])
    ring = np.array([1.0, 3.65, 0.7])
    results = fly(mission, vehicle, lambda t: ring)
    result, sources = results[-1], sources_of(results)
    assert result.phase is MissionPhase.CAUGHT, (result.phase, mission.reason)
    assert mission.carried_through is False and "passing" not in sources
    assert "no room behind" in mission.reason
    tip = vehicle.p + HIPPO3.tip_length * to_rotation_matrix(vehicle.q)[:, 0]
    # the nose went on until it was surely through: 2 sigma of the estimate past the plane
    estimate = mission.estimator.predict(np.array([len(results) * DT]))
    depth = crossing_depth(estimate.normals[0], estimate.covariances[0], 2.0)
    assert depth > 0.005 and tip[1] > ring[1] + depth
    assert vehicle.p[1] + HIPPO3.bounding_radius < 4.0  # and the hull off the wall


def test_a_nose_stopped_within_the_estimates_uncertainty_is_not_claimed_a_catch():
    """The same ring seen with 0.8 m of noise along its normal (and 1 cm across): the nose
    crosses the estimated plane inside the opening, goes on until the brake must begin, and
    rests 25 cm past the estimated plane, less than 2 sigma: no catch is claimed."""
    mission = make_mission()
    vehicle = PointMass([1.0, 2.2, 0.7])
    ring = np.array([1.0, 3.65, 0.7])
    deep = np.diag([1e-4, 0.8**2, 1e-4])
    results = fly(mission, vehicle, lambda t: ring, covariance=deep)
    assert results[-1].phase is MissionPhase.ABORTED
    assert "not surely through" in mission.reason and mission.catch_time is None
    assert mission.carried_through is False
    tip = vehicle.p + HIPPO3.tip_length * to_rotation_matrix(vehicle.q)[:, 0]
    assert tip[1] > ring[1] + 0.1  # it did go on into the ring, as far as the wall allowed
    assert vehicle.p[1] + HIPPO3.bounding_radius < 4.0


def test_phase_changes_follow_the_transition_table():
    from companion.mission import TRANSITIONS

    mission = make_mission()
    assert MissionPhase.PASSING not in TRANSITIONS[MissionPhase.WAITING]
    mission.phase = MissionPhase.CAUGHT
    import pytest

    with pytest.raises(RuntimeError, match="CAUGHT → TRACKING"):
        mission._enter(MissionPhase.TRACKING)


def test_mission_timeout():
    mission = make_mission(timeout=0.1)
    vehicle = PointMass([1.0, 0.8, 0.7])
    mission.step(0.0, vehicle.snapshot())
    result = mission.step(0.2, vehicle.snapshot())
    assert result.phase is MissionPhase.ABORTED and mission.reason == "mission timeout"
    # terminal phases stay terminal with neutral setpoints
    again = mission.step(0.3, vehicle.snapshot())
    assert again.phase is MissionPhase.ABORTED and again.command.thrust == 0.0


def pre_verdicts(counts: dict[str, int]) -> int:
    """Candidates given a verdict before the checks (stop point, rate at the end, ...)."""
    return sum(counts[o.name] for o in PRE_VERDICTS)


def test_the_planning_budget_ends_a_long_search_and_is_recorded():
    # every clock reading is 1 s later: every search runs late
    mission = make_mission(clock=TickingClock(1.0), planning_budget=0.5)
    results = fly(mission, PointMass([1.0, 0.7, 0.7]), lambda t: [1.0, 2.7, 0.7], 60 * DT)
    plans = [r.record["plan"] for r in results if "plan" in r.record]
    assert plans, "the ring was confirmed and planned for"
    for plan in plans:
        # past the deadline after the first cost bucket: at most that bucket (+ the
        # committed goal) is checked beyond the pre-verdicts
        assert plan["evaluated"] - pre_verdicts(plan["counts"]) <= 256 + 1
        if plan["status"] == "NO_FEASIBLE":
            assert plan["budget_exhausted"]
    assert any(p["status"] == "OK" for p in plans)  # the cheapest candidates are checked first


def test_without_a_budget_the_search_is_never_cut():
    mission = make_mission()
    results = fly(mission, PointMass([1.0, 0.7, 0.7]), lambda t: [1.0, 2.7, 0.7], 30 * DT)
    plans = [r.record["plan"] for r in results if "plan" in r.record]
    assert plans and not any(plan["budget_exhausted"] for plan in plans)


def test_a_snapshot_brought_forward_moves_and_turns_at_its_rates():
    q = from_axis_angle([0.0, 0.0, 1.0], 0.3)
    snap = VehicleSnapshot(
        np.array([1.0, 2.0, 0.5]), np.array([0.4, 0.0, -0.1]), q, np.array([0.0, 0.0, 2.0])
    )
    later = snap.ahead(0.05)
    np.testing.assert_allclose(later.position, [1.02, 2.0, 0.495])
    np.testing.assert_allclose(later.quaternion, from_axis_angle([0.0, 0.0, 1.0], 0.4), atol=1e-12)
    np.testing.assert_array_equal(later.velocity, snap.velocity)
    assert snap.ahead(0.0) is snap and snap.ahead(-1.0) is snap
    still = VehicleSnapshot(snap.position, snap.velocity, q, np.zeros(3)).ahead(0.1)
    np.testing.assert_array_equal(still.quaternion, q)


def test_a_catch_the_margins_do_not_confirm_is_flown_through_but_not_claimed():
    """Detections 0.2 m uncertain across the ring's axis: the nose crosses at the estimated
    centre, a catch by the estimate, so the hull is carried through as for any catch; but
    2 sigma of the centre exceed the opening, so no catch is claimed."""
    mission = make_mission()
    vehicle = PointMass([1.0, 0.7, 0.7])
    ring = np.array([1.0, 2.7, 0.7])
    wide = np.diag([0.2**2, 1e-4, 0.2**2])
    results = fly(mission, vehicle, lambda t: ring, covariance=wide)
    assert results[-1].phase is MissionPhase.ABORTED
    assert mission.reason.startswith("through the ring, but the catch is not confirmed: nose")
    assert mission.catch_time is None and mission.carried_through is True
    assert "passing" in sources_of(results)
    assert vehicle.p[1] - HIPPO3.tip_length > ring[1]  # the whole hull went through
    assert [r.record["catch_confirmed"] for r in results if "catch_confirmed" in r.record] == [
        False
    ]


def test_terminal_guidance_points_the_hull_within_its_cone_around_the_normal():
    axis = np.array([0.0, 1.0, 0.0])
    half = np.radians(25.0)
    inside = np.array([0.3, 1.0, 0.0])
    np.testing.assert_allclose(
        direction_within_cone(inside, axis, half), inside / np.linalg.norm(inside)
    )
    for force in ([2.0, 1.0, 0.0], [1.0, -3.0, 0.5], [0.0, 0.0, -1.0]):
        d = direction_within_cone(np.array(force), axis, half)
        assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-12)
        assert np.degrees(np.arccos(d @ axis)) == pytest.approx(25.0, abs=1e-9)
        lateral = np.array(force) - (np.array(force) @ axis) * axis
        assert d @ lateral > 0.0  # towards the force's side
    np.testing.assert_array_equal(direction_within_cone(-2.0 * axis, axis, half), axis)


def test_a_post_behind_the_ring_keeps_the_hull_from_being_carried_through_into_it():
    """Water enough behind the ring for the walls, but a post 0.6 m behind it on the axis:
    the carry-through's path is not clear, so the vehicle stops with the nose in the ring."""
    post = CylinderObstacle(center=(1.0, 3.3), radius=0.1, z_range=(0.0, 1.5))
    mission = make_mission(environment=Environment(cylinders=(post,)))
    vehicle = PointMass([1.0, 0.7, 0.7])
    results = fly(mission, vehicle, lambda t: np.array([1.0, 2.7, 0.7]))
    assert results[-1].phase is MissionPhase.CAUGHT, mission.reason
    assert mission.carried_through is False and "passing" not in sources_of(results)
    gap = math.hypot(vehicle.p[0] - 1.0, vehicle.p[1] - 3.3) - 0.1 - HIPPO3.bounding_radius
    assert gap > 0.05


def test_terminal_guidance_never_starts_from_rest():
    """Close in front of the ring, where terminal guidance flew the nose in, a vehicle that
    has come to rest (e.g. braked short of the ring) gets no terminal thrust: it plans, or
    brakes and turns, like anywhere else."""
    mission = make_mission()
    vehicle = PointMass([1.0, 0.7, 0.7])
    ring = np.array([1.0, 2.7, 0.7])
    for k in range(round(20.0 / DT)):
        t = k * DT
        if k % 3 == 0:
            see_ring(mission, t, ring, seq=k)
        result = mission.step(t, vehicle.snapshot())
        if result.record.get("source") == "terminal":
            break
        vehicle.apply(result.command, DT)
    else:
        pytest.fail("terminal guidance never engaged")
    vehicle.v = np.zeros(3)  # stopped dead where terminal guidance had begun
    t += DT
    result = mission.step(t, vehicle.snapshot())
    assert result.record.get("source") != "terminal"
