"""Environment geometry and its configuration tables."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from companion.model.environment import (
    CylinderObstacle,
    Environment,
    HalfSpace,
    SphereObstacle,
    Tank,
)
from companion.params import ConfigError, dumps_toml, section_to_mapping


def test_tank_walls_as_half_spaces_with_margin():
    tank = Tank()
    planes = tank.half_spaces(margin=0.1)
    assert len(planes) == 6
    inside = np.array([1.0, 2.0, 0.75])
    for plane in planes:
        assert np.dot(plane.normal, inside) <= plane.offset
    # a point 5 cm from the floor (z = 1.45) violates only the floor plane with a 10 cm margin
    near_floor = np.array([1.0, 2.0, 1.45])
    violated = [i for i, pl in enumerate(planes) if np.dot(pl.normal, near_floor) > pl.offset]
    assert violated == [5]
    assert tank.contains((1.0, 2.0, 1.45)) and not tank.contains((1.0, 2.0, 1.45), margin=0.1)


def test_half_space_is_normalised():
    hs = HalfSpace(normal=(0.0, 0.0, 2.0), offset=3.0)
    assert hs.normal == (0.0, 0.0, 1.0) and hs.offset == 1.5
    with pytest.raises(ConfigError, match="non-zero"):
        HalfSpace(normal=(0.0, 0.0, 0.0))


def test_moving_obstacles_advance_at_constant_velocity():
    s = SphereObstacle(center=(1.0, 1.0, 1.0), radius=0.2, velocity=(0.1, -0.2, 0.0))
    assert s.at(2.0).center == pytest.approx((1.2, 0.6, 1.0))
    c = CylinderObstacle(center=(0.5, 0.5), z_range=(0.2, 1.0), velocity=(0.0, 0.1, 0.05))
    moved = c.at(2.0)
    assert moved.center == pytest.approx((0.5, 0.7)) and moved.z_range == pytest.approx((0.3, 1.1))
    env = Environment(spheres=(s,), cylinders=(c,))
    assert env.at(2.0).spheres[0] == s.at(2.0)


def test_environment_round_trips_through_toml():
    env = Environment(
        half_spaces=(HalfSpace(normal=(0.0, 1.0, 0.0), offset=3.5),),
        spheres=(SphereObstacle(center=(1.0, 2.0, 0.5), radius=0.15, name="ball"),),
        cylinders=(CylinderObstacle(center=(1.5, 1.0), radius=0.05, z_range=(0.0, 1.5)),),
    )
    text = dumps_toml({"environment": section_to_mapping(env)})
    assert Environment.from_mapping(tomllib.loads(text)["environment"]) == env


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"tank": {"lower": [0, 0, 2], "upper": [2, 4, 1.5]}}, "must be below"),
        (
            {"spheres": [{"radius": -0.1}]},
            r"environment\.spheres\[0\]\.radius must be finite and > 0",
        ),
        ({"spheres": [{"centre": [0, 0, 0]}]}, r"unknown key 'environment\.spheres\[0\]\.centre'"),
        ({"cylinders": [{"z_range": [1.0, 0.5]}]}, "top < bottom"),
        ({"spheres": {"radius": 0.1}}, r"environment\.spheres must be an array"),
    ],
)
def test_bad_environment_tables(table, message):
    with pytest.raises(ConfigError, match=message):
        Environment.from_mapping(table)
