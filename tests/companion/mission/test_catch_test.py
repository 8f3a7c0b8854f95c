"""The companion's catch test: the simulator's test seen through the estimate, with margins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mission.catch_test import (
    NoseOffset,
    RingUncertainty,
    crossing_depth,
    crossing_verdict,
    nose_offset,
)
from companion.model.rotations import from_axis_angle

NORMAL = np.array([0.0, 1.0, 0.0])
INNER = 0.2
MAX_ANGLE = math.radians(45.0)


def certain(centre_std=0.0, normal_std=0.0, velocity_std=0.0):
    """Isotropic uncertainties (the normal's in its tangent plane) [m, rad, m/s]."""
    tangent = np.eye(3) - np.outer(NORMAL, NORMAL)
    return RingUncertainty(
        centre=centre_std**2 * np.eye(3),
        normal=normal_std**2 * tangent / 2.0,  # trace = normal_std²
        velocity=velocity_std**2 * np.eye(3),
    )


def verdict(offset, tip_velocity, uncertainty, ring_velocity=(0.0, 0.0, 0.0)):
    return crossing_verdict(
        offset,
        np.asarray(tip_velocity, float),
        np.asarray(ring_velocity, float),
        NORMAL,
        uncertainty,
        INNER,
        2.0,
        MAX_ANGLE,
    )


def at_angle(degrees, speed=0.4):
    """A tip velocity at ``degrees`` from the normal (in the x-y plane)."""
    a = math.radians(degrees)
    return speed * np.array([math.sin(a), math.cos(a), 0.0])


def test_nose_offset_splits_the_tip_into_depth_and_radial_distance():
    q = from_axis_angle([0.0, 0.0, 1.0], math.pi / 2)  # nose along +y (east)
    offset = nose_offset(np.array([1.1, 2.0, 0.7]), q, 0.25, np.array([1.0, 2.3, 0.7]), NORMAL)
    assert offset.side == pytest.approx(-0.05, abs=1e-12)
    assert offset.radial == pytest.approx(0.1, abs=1e-12)


def test_crossing_depth_is_k_sigma_along_the_normal_only():
    cov = np.diag([0.04**2, 0.03**2, 0.05**2])
    assert crossing_depth(NORMAL, cov, 2.0) == pytest.approx(0.06, abs=1e-12)
    assert crossing_depth(NORMAL, np.zeros((3, 3)), 2.0) == 0.0


def test_a_centred_straight_crossing_is_a_catch():
    ok, why = verdict(NoseOffset(0.0, 0.05), at_angle(0.0), certain(0.01, 0.02, 0.02))
    assert ok and why == ""


def test_the_opening_keeps_k_sigma_of_the_centre_in_the_ring_plane():
    assert verdict(NoseOffset(0.0, 0.15), at_angle(0.0), certain())[0]
    ok, why = verdict(NoseOffset(0.0, 0.15), at_angle(0.0), certain(centre_std=0.03))
    assert not ok and "from the centre" in why  # 0.15 + 2·0.03·√2 > 0.2


def test_moving_against_the_normal_is_no_catch():
    ok, why = verdict(NoseOffset(0.0, 0.0), -at_angle(0.0), certain())
    assert not ok and "not moving through" in why


@pytest.mark.parametrize(
    ("angle", "normal_std_deg", "caught"),
    [(40.0, 0.0, True), (40.0, 2.0, True), (40.0, 3.0, False), (46.0, 0.0, False)],
)
def test_the_approach_angle_keeps_k_sigma_of_the_normal(angle, normal_std_deg, caught):
    """40° + 2·2° ≤ 45° passes, 40° + 2·3° does not; 46° never."""
    u = certain(normal_std=math.radians(normal_std_deg))
    ok, why = verdict(NoseOffset(0.0, 0.0), at_angle(angle), u)
    assert ok is caught
    if not caught:
        assert "approach angle" in why


def test_the_ring_velocitys_uncertainty_weighs_against_a_slow_crossing():
    """The same 0.05 m/s of ring-velocity uncertainty is ±7° at 0.6 m/s relative speed but
    ±20° at 0.2 m/s: a 30° crossing is a catch when fast, not when slow."""
    u = certain(velocity_std=0.05)
    assert verdict(NoseOffset(0.0, 0.0), at_angle(30.0, speed=0.6), u)[0]
    ok, why = verdict(NoseOffset(0.0, 0.0), at_angle(30.0, speed=0.2), u)
    assert not ok and "approach angle" in why
    # only the part across the relative velocity turns it: along it, the angle stays
    along = RingUncertainty(np.zeros((3, 3)), np.zeros((3, 3)), 0.05**2 * np.outer(NORMAL, NORMAL))
    assert verdict(NoseOffset(0.0, 0.0), at_angle(0.0, speed=0.2), along)[0]


def test_the_angle_is_taken_relative_to_the_moving_ring():
    ring_velocity = np.array([0.3, 0.0, 0.0])
    tip = np.array([0.3, 0.4, 0.0])  # 37° in the world, straight along the normal to the ring
    assert verdict(NoseOffset(0.0, 0.0), tip, certain(), ring_velocity)[0]
    assert not verdict(NoseOffset(0.0, 0.0), [0.0, 0.25, 0.0], certain(), ring_velocity)[0]
