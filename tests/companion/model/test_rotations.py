"""Quaternion / rotation-matrix helpers (w, x, y, z; body → world)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.model import rotations


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    return rotations.normalize(np.random.default_rng(seed).normal(size=(n, 4)))


def test_matrix_round_trip_and_orthonormality() -> None:
    q = _random_quats(200)
    r = rotations.to_rotation_matrix(q)  # (200, 3, 3)
    # products of size-1 matrices through BLAS (kernel-dependent rounding): 1e-12, not ulps
    np.testing.assert_allclose(
        r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    back = rotations.from_rotation_matrix(r)
    same_sign = np.where(q[:, :1] < 0, -q, q)
    np.testing.assert_allclose(back, same_sign, atol=1e-12)
    # near-180° rotations take the other branches of Shepperd's method
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1]):
        qf = rotations.from_axis_angle(axis, math.pi - 1e-9)
        assert (
            float(
                rotations.angle_between(
                    rotations.from_rotation_matrix(rotations.to_rotation_matrix(qf)), qf
                )
            )
            < 1e-8
        )


def test_multiply_composes_rotations() -> None:
    p, q = _random_quats(50, 1), _random_quats(50, 2)
    np.testing.assert_allclose(
        rotations.to_rotation_matrix(rotations.multiply(p, q)),
        rotations.to_rotation_matrix(p) @ rotations.to_rotation_matrix(q),
        atol=1e-12,  # the reference product goes through BLAS
    )
    np.testing.assert_allclose(
        rotations.multiply(q, rotations.conjugate(q)), np.tile([1.0, 0, 0, 0], (50, 1)), atol=1e-15
    )


def test_axis_angle_and_angles() -> None:
    q = rotations.from_axis_angle([0.0, 0.0, 2.0], math.pi / 2)
    np.testing.assert_allclose(rotations.rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    assert float(rotations.rotation_angle(q)) == pytest.approx(math.pi / 2)
    assert float(rotations.rotation_angle(-q)) == pytest.approx(math.pi / 2)  # sign invariant
    a = rotations.from_axis_angle([1.0, 2.0, 3.0], 0.3)
    b = rotations.from_axis_angle([1.0, 2.0, 3.0], 1.0)
    assert float(rotations.angle_between(a, b)) == pytest.approx(0.7)
    with pytest.raises(ValueError):
        rotations.from_axis_angle([0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError):
        rotations.normalize([0.0, 0.0, 0.0, 0.0])


def test_euler_edge_helper_including_vertical_pitch() -> None:
    # nose straight down: pitch −90° (the Euler singularity is only in the helper's inputs)
    q = rotations.quat_from_euler(0.0, -math.pi / 2, 0.0)
    np.testing.assert_allclose(rotations.rotate(q, [1.0, 0.0, 0.0]), [0.0, 0.0, 1.0], atol=1e-15)
    q = rotations.quat_from_euler(0.1, 0.2, 0.3)
    expected = rotations.multiply(
        rotations.from_axis_angle([0, 0, 1], 0.3),
        rotations.multiply(
            rotations.from_axis_angle([0, 1, 0], 0.2), rotations.from_axis_angle([1, 0, 0], 0.1)
        ),
    )
    np.testing.assert_allclose(q, expected, atol=1e-15)


@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 0, 0), (0, 1, 0), (0.6, 0.0, 0.8), (1e-9, 1, 0)])
def test_orthonormal_basis_has_no_singular_direction(normal):
    n = np.array([normal], dtype=float)
    n /= np.linalg.norm(n)
    e1, e2 = rotations.orthonormal_basis(n)
    basis = np.stack([e1[0], e2[0], n[0]])
    np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-12)
    # right-handed, and the same for a single (3,) vector as for a batch row
    np.testing.assert_allclose(np.cross(e1[0], e2[0]), n[0], atol=1e-12)
    single = rotations.orthonormal_basis(n[0])
    np.testing.assert_allclose(single[0], e1[0])


def test_cross_is_numpys_cross_bit_for_bit_with_broadcasting():
    rng = np.random.default_rng(3)
    for shape_a, shape_b in [((3,), (3,)), ((7, 3), (7, 3)), ((7, 3), (3,)), ((2, 5, 3), (5, 3))]:
        a = rng.normal(size=shape_a) * 10.0 ** rng.integers(-8, 8)
        b = rng.normal(size=shape_b)
        np.testing.assert_array_equal(rotations.cross(a, b), np.cross(a, b))
    assert rotations.cross([1, 0, 0], [0, 1, 0]).tolist() == [0.0, 0.0, 1.0]
