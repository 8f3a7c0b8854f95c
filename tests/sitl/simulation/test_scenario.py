"""Scenario files: the shipped ones load, bad ones are clear errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.params import ConfigError
from sitl.simulation.scenario import (
    SCENARIO_DIR,
    Disturbance,
    InitialState,
    Scenario,
    available_scenarios,
    load_scenario,
)


def test_every_shipped_scenario_loads_and_starts_inside_the_tank() -> None:
    names = available_scenarios()
    assert {"default", "static", "obstacles", "blocked"} <= set(names)
    for name in names:
        scenario = load_scenario(name)
        assert scenario.name == name
        assert scenario.environment.tank.contains(scenario.start.position, margin=0.2)
        assert scenario.ring is not None


def _straight_line_blocked(scenario: Scenario) -> bool:
    """The campaign's test: start → 0.5 m in front of the ring at t = 0, the obstacles
    inflated by the planner's CoG clearance."""
    from sitl.simulation.campaign import APPROACH_OFFSET, BLOCKING_CLEARANCE, line_blocked

    assert scenario.ring is not None
    motion = scenario.ring.motion
    end = np.asarray(motion.center_at(0.0)) - APPROACH_OFFSET * np.asarray(motion.normal)
    return line_blocked(
        np.asarray(scenario.start.position), end, scenario.environment, BLOCKING_CLEARANCE
    )


def test_the_blocked_scenario_has_a_post_right_on_the_straight_line_half_way() -> None:
    s = load_scenario("blocked")
    assert _straight_line_blocked(s)
    assert s.ring is not None and s.ring.motion.kind == "static"
    start, ring = np.asarray(s.start.position), np.asarray(s.ring.motion.center_at(0.0))
    (post,) = s.environment.cylinders
    assert post.z_range == (s.environment.tank.lower[2], s.environment.tank.upper[2])
    # on the line itself (not just within the clearance), 40–60 % of the way to the ring
    d = (ring - start)[:2]
    rel = np.asarray(post.center) - start[:2]
    along = float(rel @ d) / float(d @ d)
    assert 0.4 <= along <= 0.6
    assert abs(rel[0] * d[1] - rel[1] * d[0]) / np.linalg.norm(d) < post.radius
    # the same post 0.4 m to the side leaves the line free (the clearance is 0.26 m)
    aside = dataclasses.replace(post, center=(post.center[0] + 0.4, post.center[1]))
    moved = dataclasses.replace(s.environment, cylinders=(aside,))
    assert not _straight_line_blocked(dataclasses.replace(s, environment=moved))


def test_default_scenario_is_a_slowly_moving_ring_and_a_vehicle_near_one_end() -> None:
    s = load_scenario("default")
    assert s.ring is not None and s.ring.motion.kind != "static"
    speed = s.ring.motion.radius * abs(s.ring.motion.angular_speed)
    assert 0.0 < speed < 0.1  # slow: a few cm/s
    tank = s.environment.tank
    assert s.start.position[1] - tank.lower[1] < 0.25 * (tank.upper[1] - tank.lower[1])
    assert not s.disturbance.active
    assert load_scenario() == s


def test_load_by_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        '[ring.motion]\nkind = "linear"\nvelocity = [0.0, 0.0, 0.01]\n'
        "[start]\nposition = [0.5, 0.5, 0.5]\n"
    )
    s = load_scenario(path)
    assert s.name == "mine" and s.ring is not None and s.ring.motion.kind == "linear"
    assert load_scenario(str(path)) == s
    assert load_scenario(SCENARIO_DIR / "static.toml") == load_scenario("static")


def test_unknown_name_lists_the_available_ones() -> None:
    with pytest.raises(ConfigError, match=r"available: .*default"):
        load_scenario("no_such_scenario")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[ring]\ninner_radius = -0.1\n", "ring.inner_radius"),
        ("[ring]\ninnr_radius = 0.1\n", "did you mean 'inner_radius'"),
        ("[start]\nposition = [5.0, 0.5, 0.5]\n", "outside the tank"),
        ("[start]\nquaternion = [0, 0, 0, 0]\n", "start.quaternion"),
        ('[ring.motion]\nkind = "scripted"\n', "waypoints"),
        ("[disturbance]\nforce_std = -1.0\n", "disturbance.force_std"),
        ("[environment.tank]\nupper = [0.0, 1.0, 1.0]\n", "tank.lower"),
        ("ring = 3\n", "ring"),
        ("[ring\n", "invalid TOML"),
    ],
)
def test_bad_scenario_files_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_scenario(path)
    assert "bad.toml" in str(info.value)


def test_initial_state_quaternion_is_normalised() -> None:
    assert InitialState(quaternion=(2.0, 0.0, 0.0, 0.0)).quaternion == (1.0, 0.0, 0.0, 0.0)
    assert Disturbance(force_std=0.1).active and not Disturbance().active
    assert Scenario().ring is None
