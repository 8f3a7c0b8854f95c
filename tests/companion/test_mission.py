"""The mission's step logic, closed around the planning model (a perfectly tracking vehicle).

The vehicle here is the planner's own point-mass model with instantaneous attitude; the real
6-DOF simulator closes the loop in the integration tests.
"""

from __future__ import annotations

import numpy as np

from companion.control.controller import TrajectoryController
from companion.estimation.detection_format import RingDetection
from companion.estimation.ring_estimator import RingEstimator
from companion.mission import MissionParams, MissionPhase, RingCatchingMission, VehicleSnapshot
from companion.model.rotations import from_axis_angle, to_rotation_matrix
from companion.model.vehicle import HIPPO3
from companion.planning.feasibility import FeasibilityLimits
from companion.planning.goal_sampler import GoalSamplingParams
from companion.planning.planner import Planner
from tests.companion.clocks import TickingClock

DT = 0.02


def make_mission(clock=None, **mission):
    """The mission on the planning model; no wall-clock budget unless asked (deterministic)."""
    sampling = GoalSamplingParams(horizon_min=0.3, horizon_max=4.0, horizon_count=10)
    limits = FeasibilityLimits.from_vehicle(HIPPO3)
    extra = {} if clock is None else {"clock": clock}
    planner = Planner(HIPPO3, limits, sampling=sampling, **extra)
    params = MissionParams(**{"planning_budget": 0.0, **mission})
    return RingCatchingMission(planner, TrajectoryController(HIPPO3), RingEstimator(), params)


def see_ring(mission, t, centre, normal=(0.0, 1.0, 0.0), seq=0):
    det = RingDetection(
        stamp=t, position=np.asarray(centre, float), normal=np.asarray(normal, float), seq=seq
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
    t = 0.0
    ring = lambda t: np.array([0.8 + 0.05 * t, 2.7, 0.7])  # noqa: E731  0.05 m/s drift north
    sources = []
    for k in range(int(20.0 / DT)):
        t = k * DT
        if k % 3 == 0:  # ~16 Hz detections
            see_ring(mission, t, ring(t), seq=k)
        result = mission.step(t, vehicle.snapshot())
        sources.append(result.record.get("source"))
        if result.phase.terminal:
            break
        vehicle.apply(result.command, DT)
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
    sources = []
    for k in range(int(20.0 / DT)):
        t = k * DT
        if k % 3 == 0:
            see_ring(mission, t, ring, seq=k)
        result = mission.step(t, vehicle.snapshot())
        sources.append(result.record.get("source"))
        if result.phase.terminal:
            break
        vehicle.apply(result.command, DT)
    assert result.phase is MissionPhase.CAUGHT, (result.phase, mission.reason)
    assert mission.carried_through is False and "passing" not in sources
    assert "no room behind" in mission.reason
    tip = vehicle.p + HIPPO3.tip_length * to_rotation_matrix(vehicle.q)[:, 0]
    assert tip[1] > ring[1]  # the nose is through the opening
    assert vehicle.p[1] + HIPPO3.bounding_radius < 4.0  # and the hull off the wall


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


def test_the_planning_budget_ends_a_long_search_and_is_recorded():
    # every clock reading is 1 s later: every search runs late
    mission = make_mission(clock=TickingClock(1.0), planning_budget=0.5)
    vehicle = PointMass([1.0, 0.7, 0.7])
    plans = []
    for k in range(60):
        t = k * DT
        if k % 3 == 0:
            see_ring(mission, t, [1.0, 2.7, 0.7], seq=k)
        result = mission.step(t, vehicle.snapshot())
        if "plan" in result.record:
            plans.append(result.record["plan"])
        vehicle.apply(result.command, DT)
    assert plans, "the ring was confirmed and planned for"
    for plan in plans:
        # past the deadline after the first cost bucket: at most that bucket (+ the
        # committed goal) is checked beyond the stop check's verdicts
        assert plan["evaluated"] - plan["counts"]["INFEASIBLE_STOP"] <= 256 + 1
        if plan["status"] == "NO_FEASIBLE":
            assert plan["budget_exhausted"]
    assert any(p["status"] == "OK" for p in plans)  # the cheapest candidates are checked first


def test_without_a_budget_the_search_is_never_cut():
    mission = make_mission()
    vehicle = PointMass([1.0, 0.7, 0.7])
    for k in range(30):
        t = k * DT
        if k % 3 == 0:
            see_ring(mission, t, [1.0, 2.7, 0.7], seq=k)
        result = mission.step(t, vehicle.snapshot())
        plan = result.record.get("plan")
        if plan is not None:
            assert not plan["budget_exhausted"]
        vehicle.apply(result.command, DT)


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
