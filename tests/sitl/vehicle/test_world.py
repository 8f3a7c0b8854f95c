"""World: catch test, ring motions, wall and obstacle contacts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model import rotations
from companion.model.environment import CylinderObstacle, Environment, SphereObstacle
from companion.model.vehicle import HIPPO3
from companion.params import ConfigError
from sitl.simulation.scenario import InitialState, Scenario, load_scenario
from sitl.simulation.sim import AttitudeSetpoint, Simulation
from sitl.vehicle.dynamics import VehicleState
from sitl.vehicle.world import (
    CatchParams,
    Event,
    ObstacleCollision,
    PassOutcome,
    RingMotion,
    RingParams,
    RingPass,
    WallCollision,
    World,
    classify_pass,
)

C = (1.0, 2.5, 0.75)
N = (0.0, 1.0, 0.0)
MAX_ANGLE = math.radians(45.0)
Quat = tuple[float, float, float, float]


def _yaw(angle: float) -> Quat:
    w, x, y, z = rotations.from_axis_angle([0, 0, 1], angle).tolist()
    return (w, x, y, z)


EAST = _yaw(math.pi / 2)
WEST = _yaw(-math.pi / 2)


def _cross(tip0, tip1, c0=C, c1=C, max_angle=MAX_ANGLE):
    return classify_pass(tip0, tip1, c0, c1, N, 0.2, 0.25, max_angle, 10.0, 10.001)


# ---- catch test, geometry only ----
def test_tip_through_the_centre_is_caught() -> None:
    p = _cross((1.0, 2.49, 0.75), (1.0, 2.51, 0.75))
    assert p is not None and p.outcome is PassOutcome.CAUGHT and p.caught
    assert p.radial_distance == pytest.approx(0.0, abs=1e-12)
    assert p.time == pytest.approx(10.0005)
    assert p.point == pytest.approx((1.0, 2.5, 0.75))


@pytest.mark.parametrize(
    ("offset", "outcome"),
    [
        ((0.15, 0.0), PassOutcome.CAUGHT),
        ((0.0, -0.19), PassOutcome.CAUGHT),
        ((0.21, 0.0), PassOutcome.RIM),
        ((0.0, 0.245), PassOutcome.RIM),
        ((0.17, 0.17), PassOutcome.RIM),  # ρ = 0.240
        ((0.3, 0.0), PassOutcome.OUTSIDE),
        ((1.0, 0.3), PassOutcome.OUTSIDE),
    ],
)
def test_rim_and_outside_do_not_count(offset: tuple[float, float], outcome: PassOutcome) -> None:
    dx, dz = offset
    p = _cross((1.0 + dx, 2.45, 0.75 + dz), (1.0 + dx, 2.55, 0.75 + dz))
    assert p is not None and p.outcome is outcome
    assert p.radial_distance == pytest.approx(math.hypot(dx, dz))


def test_backwards_does_not_count() -> None:
    p = _cross((1.0, 2.55, 0.75), (1.0, 2.45, 0.75))
    assert p is not None and p.outcome is PassOutcome.BACKWARDS and not p.caught


def test_approach_angle_limit() -> None:
    def through(angle_deg: float):
        a = math.radians(angle_deg)
        d = (0.05 * math.sin(a), 0.05 * math.cos(a), 0.0)
        return _cross((1.0 - d[0], 2.5 - d[1], 0.75), (1.0 + d[0], 2.5 + d[1], 0.75))

    assert through(30.0).outcome is PassOutcome.CAUGHT
    wrong = through(60.0)
    assert wrong.outcome is PassOutcome.WRONG_ANGLE
    assert wrong.approach_angle == pytest.approx(math.radians(60.0))


def test_no_crossing_no_pass() -> None:
    assert _cross((1.0, 2.3, 0.75), (1.0, 2.4, 0.75)) is None
    assert _cross((1.0, 2.6, 0.75), (1.0, 2.7, 0.75)) is None


def test_a_ring_moving_over_a_still_tip_is_relative_motion() -> None:
    # the ring moves against its normal over a tip that stands still: a forward pass
    p = _cross((1.0, 2.5, 0.75), (1.0, 2.5, 0.75), c0=(1.0, 2.51, 0.75), c1=(1.0, 2.49, 0.75))
    assert p is not None and p.outcome is PassOutcome.CAUGHT
    # and a tip keeping pace with the ring never crosses it
    assert _cross((1.0, 2.4, 0.75), (1.0, 2.45, 0.75), (1.0, 2.5, 0.75), (1.0, 2.55, 0.75)) is None


# ---- catch test in the simulator ----
def _swim(start: tuple[float, float, float], q: Quat, seconds: float = 5.0):
    base = load_scenario("static")
    scenario = Scenario(
        name="t",
        environment=base.environment,
        ring=base.ring,
        catch=base.catch,
        start=InitialState(position=start, quaternion=q),
    )
    sim = Simulation(scenario)
    sp = AttitudeSetpoint(np.asarray(q), np.array([0.3, 0.0, 0.0]))
    passes: list[RingPass] = []
    for _ in range(round(seconds / 0.02)):
        passes.extend(sim.step(sp, 0.02).ring_passes)
    return sim, passes


def test_simulated_vehicle_catches_a_static_ring() -> None:
    sim, passes = _swim((1.0, 0.5, 0.75), EAST)
    caught = [p for p in passes if p.caught]
    assert len(caught) == 1 and sim.catches == 1
    assert caught[0].radial_distance < 0.05
    assert caught[0].approach_angle < math.radians(5.0)


@pytest.mark.parametrize(("dx", "outcome"), [(0.22, PassOutcome.RIM), (0.5, PassOutcome.OUTSIDE)])
def test_simulated_vehicle_through_rim_or_beside_is_not_caught(
    dx: float, outcome: PassOutcome
) -> None:
    sim, passes = _swim((1.0 + dx, 0.5, 0.75), EAST)
    assert [p.outcome for p in passes] == [outcome]
    assert sim.catches == 0


def test_simulated_vehicle_backwards_is_not_caught() -> None:
    sim, passes = _swim((1.0, 3.6, 0.75), WEST)
    assert [p.outcome for p in passes] == [PassOutcome.BACKWARDS]
    assert sim.catches == 0


# ---- ring motions ----
def test_ring_motions() -> None:
    lin = RingMotion(kind="linear", center=(1.0, 2.0, 0.5), velocity=(0.1, 0.0, -0.05))
    assert lin.center_at(2.0) == pytest.approx((1.2, 2.0, 0.4))
    assert lin.velocity_at(7.0) == (0.1, 0.0, -0.05)
    static = RingMotion(center=(1.0, 2.0, 0.5))
    assert static.center_at(100.0) == (1.0, 2.0, 0.5) and static.velocity_at(1.0) == (0, 0, 0)

    circ = RingMotion(kind="circular", center=(1.0, 2.8, 0.75), axis=(0, 2, 0), radius=0.2,
                      angular_speed=0.5, phase=0.3)  # fmt: skip
    for t in np.linspace(0.0, 20.0, 41):
        c = np.array(circ.center_at(t))
        assert np.linalg.norm(c - (1.0, 2.8, 0.75)) == pytest.approx(0.2)
        assert c[1] == pytest.approx(2.8)  # in the plane normal to the axis
        fd = (np.array(circ.center_at(t + 1e-6)) - np.array(circ.center_at(t - 1e-6))) / 2e-6
        np.testing.assert_allclose(circ.velocity_at(t), fd, atol=1e-7)

    script = RingMotion(kind="scripted", waypoints=((0.0, 0.0, 0.0, 0.0), (2.0, 2.0, 0.0, 1.0),
                                                    (4.0, 2.0, 2.0, 1.0)))  # fmt: skip
    assert script.center_at(-1.0) == (0.0, 0.0, 0.0)
    assert script.center_at(1.0) == pytest.approx((1.0, 0.0, 0.5))
    assert script.velocity_at(1.0) == pytest.approx((1.0, 0.0, 0.5))
    assert script.center_at(3.0) == pytest.approx((2.0, 1.0, 1.0))
    assert script.center_at(9.0) == (2.0, 2.0, 1.0) and script.velocity_at(9.0) == (0, 0, 0)
    looped = RingMotion(kind="scripted", loop=True, waypoints=script.waypoints)
    assert looped.center_at(5.0) == pytest.approx(script.center_at(1.0))


def test_bad_ring_configuration_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="waypoints"):
        RingMotion(kind="scripted")
    with pytest.raises(ConfigError, match="increase"):
        RingMotion(kind="scripted", waypoints=((1.0, 0, 0, 0), (0.5, 0, 0, 0)))
    with pytest.raises(ConfigError, match="normal"):
        RingMotion(normal=(0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="outer_radius"):
        RingParams(inner_radius=0.3, outer_radius=0.2)
    with pytest.raises(ConfigError, match=r"ring\.motion\.kind"):
        RingParams.from_mapping({"motion": {"kind": "wobbly"}})
    with pytest.raises(ConfigError, match=r"ring\.motion\.radius"):
        RingParams.from_mapping({"motion": {"kind": "circular", "radius": -1.0}})
    with pytest.raises(ConfigError, match="max_approach_angle"):
        CatchParams(max_approach_angle=2.0)


def test_world_ring_pose() -> None:
    world = World(ring=RingParams(motion=RingMotion(kind="linear", velocity=(0.1, 0, 0))))
    pose = world.ring(3.0)
    assert pose is not None
    np.testing.assert_allclose(pose.center, (1.3, 2.5, 0.75))
    np.testing.assert_allclose(pose.normal, (0.0, 1.0, 0.0))
    np.testing.assert_allclose(pose.velocity, (0.1, 0.0, 0.0))
    assert (pose.inner_radius, pose.outer_radius) == (0.2, 0.25)
    assert World().ring(0.0) is None


# ---- walls ----
def _run(sim: Simulation, sp: AttitudeSetpoint | None, seconds: float):
    events: list[Event] = []
    states: list[VehicleState] = []
    for _ in range(round(seconds / 0.01)):
        events.extend(sim.step(sp, 0.01).events)
        states.append(sim.state)
    return events, states


def _hull_ends(state) -> tuple[np.ndarray, np.ndarray]:
    ex = state.rotation[:, 0]
    return (
        state.position + HIPPO3.tip_length * ex,
        state.position - (HIPPO3.length - HIPPO3.tip_length) * ex,
    )


def test_vehicle_is_stopped_at_the_wall_and_the_collision_reported_once() -> None:
    sim = Simulation(Scenario(start=InitialState(position=(1.0, 2.5, 0.75), quaternion=EAST)))
    sp = AttitudeSetpoint(np.asarray(EAST), np.array([0.6, 0.0, 0.0]))
    events, states = _run(sim, sp, 4.0)
    walls = [e for e in events if isinstance(e, WallCollision)]
    assert len(walls) == 1
    hit = walls[0]
    assert hit.wall == "y_max" and hit.normal_speed > 0.8
    assert hit.point[1] == pytest.approx(4.0, abs=1e-9)
    limit = 4.0 - HIPPO3.hull_radius
    for s in states:
        assert max(end[1] for end in _hull_ends(s)) <= limit + 1e-9
    assert abs(states[-1].velocity[1]) < 1e-6  # pressed against the wall, not moving into it
    # back off and hit again: a new collision
    back = AttitudeSetpoint(np.asarray(EAST), np.array([-0.6, 0.0, 0.0]))
    again, _ = _run(sim, back, 1.0)
    again2, _ = _run(sim, sp, 3.0)
    assert [e.wall for e in again + again2 if isinstance(e, WallCollision)] == ["y_max"]


def test_buoyant_vehicle_stops_at_the_surface() -> None:
    sim = Simulation(Scenario(start=InitialState(position=(1.0, 2.0, 0.1))))
    events, states = _run(sim, None, 6.0)
    assert [e.wall for e in events if isinstance(e, WallCollision)] == ["surface"]
    for s in states:
        assert min(end[2] for end in _hull_ends(s)) >= HIPPO3.hull_radius - 1e-9


def test_diving_vehicle_stops_at_the_floor() -> None:
    down = rotations.from_axis_angle([0, 1, 0], -math.pi / 2)
    sim = Simulation(Scenario(start=InitialState(position=(1.0, 2.0, 0.9), quaternion=tuple(down))))
    events, states = _run(sim, AttitudeSetpoint(down, np.array([0.5, 0.0, 0.0])), 3.0)
    assert "floor" in [e.wall for e in events if isinstance(e, WallCollision)]
    for s in states:
        assert max(end[2] for end in _hull_ends(s)) <= 1.5 - HIPPO3.hull_radius + 1e-9


# ---- obstacles ----
def _segment_distance(state, point: np.ndarray) -> float:
    a, b = _hull_ends(state)
    ab = a - b
    s = np.clip(np.dot(point - b, ab) / np.dot(ab, ab), 0.0, 1.0)
    return float(np.linalg.norm(b + s * ab - point))


def test_sphere_obstacle_stops_the_vehicle() -> None:
    env = Environment(spheres=(SphereObstacle(center=(1.0, 2.0, 0.75), radius=0.1),))
    sim = Simulation(
        Scenario(environment=env, start=InitialState(position=(1.0, 1.0, 0.75), quaternion=EAST))
    )
    events, states = _run(sim, AttitudeSetpoint(np.asarray(EAST), np.array([0.5, 0, 0])), 3.0)
    hits = [e for e in events if isinstance(e, ObstacleCollision)]
    assert [h.obstacle for h in hits] == ["sphere[0]"] and hits[0].normal_speed > 0.5
    assert np.linalg.norm(np.array(hits[0].point) - (1.0, 2.0, 0.75)) == pytest.approx(0.1)
    for s in states:
        assert _segment_distance(s, np.array([1.0, 2.0, 0.75])) >= 0.1 + HIPPO3.hull_radius - 1e-9


def test_cylinder_obstacle_stops_the_vehicle() -> None:
    env = Environment(cylinders=(CylinderObstacle(center=(1.0, 2.0), radius=0.08, name="post"),))
    sim = Simulation(
        Scenario(environment=env, start=InitialState(position=(1.0, 1.0, 0.75), quaternion=EAST))
    )
    events, states = _run(sim, AttitudeSetpoint(np.asarray(EAST), np.array([0.5, 0, 0])), 3.0)
    assert [e.obstacle for e in events if isinstance(e, ObstacleCollision)] == ["post[0]"]
    for s in states:
        a, b = _hull_ends(s)
        axis = b[None, :2] + np.linspace(0.0, 1.0, 401)[:, None] * (a - b)[None, :2]  # (401, 2)
        clearance = np.linalg.norm(axis - np.array([1.0, 2.0]), axis=1).min()
        assert clearance >= 0.08 + HIPPO3.hull_radius - 1e-6


def test_moving_sphere_pushes_a_vehicle_at_rest() -> None:
    env = Environment(
        spheres=(SphereObstacle(center=(1.0, 2.6, 0.75), radius=0.1, velocity=(0.0, -0.2, 0.0)),)
    )
    sim = Simulation(
        Scenario(environment=env, start=InitialState(position=(1.0, 2.0, 0.75), quaternion=EAST))
    )
    events, states = _run(sim, None, 2.0)
    hits = [e for e in events if isinstance(e, ObstacleCollision)]
    assert len(hits) == 1 and hits[0].normal_speed == pytest.approx(0.2, abs=0.05)
    assert sim.state.position[1] < 1.95  # pushed back towards y_min
    for s, t in zip(states, np.arange(1, len(states) + 1) * 0.01):
        centre = np.array([1.0, 2.6 - 0.2 * t, 0.75])
        assert _segment_distance(s, centre) >= 0.1 + HIPPO3.hull_radius - 1e-6
