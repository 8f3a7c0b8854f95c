"""Bernstein matrices and the bisection engine."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from companion.planning.bernstein import (
    SECTION_OK,
    SECTION_UNDECIDED,
    SECTION_VIOLATED,
    bernstein_at_nodes,
    bernstein_basis,
    bisect_sections,
    halving_matrices,
    interpolation_nodes,
    monomial_at_nodes,
    monomial_to_bernstein,
    scaled_coefficients,
    values_to_bernstein,
)

S = np.linspace(0.0, 1.0, 101)


@pytest.mark.parametrize("degree", [3, 5, 8, 10])
def test_bernstein_coefficients_represent_the_polynomial_and_bound_it(degree):
    rng = np.random.default_rng(degree)
    a = rng.normal(size=degree + 1)
    b = a @ monomial_to_bernstein(degree)
    np.testing.assert_allclose(bernstein_basis(degree, S) @ b, P.polyval(S, a), atol=1e-12)
    assert b.min() - 1e-12 <= P.polyval(S, a).min() and P.polyval(S, a).max() <= b.max() + 1e-12
    assert b[0] == pytest.approx(a[0]) and b[-1] == pytest.approx(a.sum())
    # from values at the nodes (exact), also for a lower-degree polynomial (elevation)
    nodes = interpolation_nodes(degree)
    assert nodes[0] == 0.0 and nodes[-1] == 1.0 and np.all(np.diff(nodes) > 0)
    np.testing.assert_allclose(values_to_bernstein(degree) @ P.polyval(nodes, a), b, atol=1e-10)
    low = a[:-2]
    b_low = values_to_bernstein(degree) @ P.polyval(nodes, low)
    np.testing.assert_allclose(bernstein_basis(degree, S) @ b_low, P.polyval(S, low), atol=1e-10)
    np.testing.assert_allclose(bernstein_at_nodes(degree) @ b, P.polyval(nodes, a), atol=1e-12)


@pytest.mark.parametrize("degree", [4, 8])
def test_halving_gives_both_halves(degree):
    rng = np.random.default_rng(1)
    a = rng.normal(size=degree + 1)
    b = a @ monomial_to_bernstein(degree)
    left, right = halving_matrices(degree)
    E = bernstein_basis(degree, S)
    np.testing.assert_allclose(E @ (b @ left), P.polyval(0.5 * S, a), atol=1e-12)
    np.testing.assert_allclose(E @ (b @ right), P.polyval(0.5 + 0.5 * S, a), atol=1e-12)


def test_monomial_at_nodes_and_scaling():
    a = np.array([1.0, -2.0, 0.5, 3.0])
    nodes = interpolation_nodes(6)
    np.testing.assert_allclose(monomial_at_nodes(3, 6) @ a, P.polyval(nodes, a))
    np.testing.assert_allclose(
        monomial_at_nodes(3, 6, derivative=1) @ a, P.polyval(nodes, P.polyder(a))
    )
    T = np.array([2.0, 0.5])
    coeffs = [np.full((2, 3), c) for c in a]
    C = scaled_coefficients(coeffs, T)  # (4, 3, 2)
    assert C.shape == (4, 3, 2) and C.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(C[:, 0, 0], a * 2.0 ** np.arange(4))
    np.testing.assert_allclose(C[:, 2, 1], a * 0.5 ** np.arange(4))


def _upper_bound_classifier(limit):
    """q ≤ limit on the section: OK by the hull, VIOLATED at an end, else UNDECIDED."""

    def classify(B, values):
        q = B[0]  # (D, M)
        verdict = np.full(q.shape[1], SECTION_UNDECIDED, dtype=np.int8)
        verdict[q.max(axis=0) <= limit] = SECTION_OK
        end_bad = np.maximum(q[0], q[-1]) > limit
        verdict[end_bad] = SECTION_VIOLATED
        reason = np.where(end_bad, 7, 3).astype(np.int8)
        wit = np.where(q[0] > limit, 0.0, 1.0)
        return verdict, reason, wit

    return classify


def test_bisection_decides_and_gives_up_below_the_minimum_section():
    # q(s) = 4 s (1 − s): maximum 1 at s = 1/2, Bernstein (0, 2, 0) on [0, 1]
    B = np.array([[[0.0], [2.0], [0.0]]])  # (1, 3, 1)
    B = np.repeat(B, 3, axis=-1)
    T = np.array([1.0, 1.0, 1.0])
    codes, wit = bisect_sections(B, T, 1e-3, _upper_bound_classifier(1.01))
    assert codes.tolist() == [0, 0, 0] and np.isnan(wit).all()
    codes, wit = bisect_sections(B, T, 1e-3, _upper_bound_classifier(0.99))
    assert codes.tolist() == [7, 7, 7]
    assert np.all(np.abs(wit - 0.5) < 0.1)  # the witness is near the true maximum
    # a section limit longer than half the horizon: cannot split, so undecided
    codes, _ = bisect_sections(B, np.array([1.0, 1.0, 10.0]), 0.6, _upper_bound_classifier(1.01))
    assert codes.tolist() == [3, 3, 0]


def test_bisection_of_an_empty_batch():
    codes, wit = bisect_sections(np.zeros((1, 3, 0)), np.zeros(0), 0.1, _upper_bound_classifier(0))
    assert codes.shape == (0,) and wit.shape == (0,)
