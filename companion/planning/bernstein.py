"""Bernstein-basis bounds of batched polynomials and the vectorised bisection engine.

A polynomial ``q(s) = Σ_j b_j B_{j,n}(s)`` on the unit interval ``s ∈ [0, 1]`` lies inside the
convex hull of its Bernstein coefficients: ``min_j b_j ≤ q(s) ≤ max_j b_j``, and the end
coefficients are exact values, ``b_0 = q(0)``, ``b_n = q(1)``. Halving a section (de Casteljau
at s = 1/2) gives the coefficients of both halves and tightens the hull quadratically in the
section length. The feasibility and collision checks map each section ``t ∈ [t0, t0 + h]`` of a
primitive to ``s = (t − t0)/h`` and use these facts: a bound proven on every section is proven
on [0, T] (sound), a value at a point that violates a bound is a witness (a real violation).

Everything works on batches: coefficient arrays are ``(..., n + 1, M)`` with the ``M``
sections last (contiguous, so the reductions over the coefficient axis and the selection of
sections stay fast); the matrices here are small cached constants that act from the left.
Coefficients are made from exact values at Chebyshev–Lobatto nodes
(:func:`values_to_bernstein`), which also serve as witnesses of violations.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from math import comb

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
CodeArray = NDArray[np.int8]

# Verdicts a classifier gives a section.
SECTION_OK = 0
"""The constraint is proven on the whole section."""
SECTION_VIOLATED = 1
"""A point of the section (an end or a node) violates the constraint: a witness."""
SECTION_UNDECIDED = 2
"""Neither: split the section (or give up below the minimum section time)."""


SECTION_BUDGET = 64
"""Live sections allowed per candidate: a candidate that would need more on the next level is
given up as undecided. Bounds time and memory on pathological candidates (e.g. a thrust that
equals its limit for the whole horizon) without touching the others, and is the same rule in
the compiled kernels (:mod:`companion.planning.fused`), which keep their sections per
candidate."""


def over_budget(cand: IntArray, split: IntArray, n: int) -> NDArray[np.bool_]:
    """Mask over ``split`` (section indices) of sections whose candidate would exceed the budget.

    ``cand`` maps sections to candidates (0..n−1); a candidate is over budget when twice its
    number of sections to split exceeds :data:`SECTION_BUDGET`.
    """
    owners = cand[split]
    per_candidate = np.bincount(owners, minlength=n)
    return np.asarray(2 * per_candidate[owners] > SECTION_BUDGET)


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


@cache
def monomial_to_bernstein(degree: int) -> FloatArray:
    """(n+1, n+1) matrix ``M``: ``b = a @ M`` for ascending monomial coefficients a on [0, 1].

    ``b_j = Σ_{i ≤ j} C(j, i) / C(n, i) · a_i``.
    """
    n = degree
    m = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for i in range(j + 1):
            m[i, j] = comb(j, i) / comb(n, i)
    return _frozen(m)


@cache
def halving_matrices(degree: int) -> tuple[FloatArray, FloatArray]:
    """(left, right) (n+1, n+1) matrices: ``b @ left`` / ``b @ right`` are the halves' coefficients.

    Left half s ∈ [0, ½]: ``bL_j = 2^{-j} Σ_{i ≤ j} C(j, i) b_i``; right half s ∈ [½, 1]:
    ``bR_j = 2^{-(n−j)} Σ_{i ≥ j} C(n − j, i − j) b_i`` (de Casteljau at s = ½).
    """
    n = degree
    left = np.zeros((n + 1, n + 1))
    right = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for i in range(j + 1):
            left[i, j] = comb(j, i) / 2.0**j
        for i in range(j, n + 1):
            right[i, j] = comb(n - j, i - j) / 2.0 ** (n - j)
    return _frozen(left), _frozen(right)


@cache
def interpolation_nodes(degree: int) -> FloatArray:
    """Chebyshev–Lobatto nodes on [0, 1] (degree + 1 of them, both ends included), ascending."""
    k = np.arange(degree + 1)
    return _frozen(0.5 - 0.5 * np.cos(np.pi * k / degree))


@cache
def values_to_bernstein(degree: int) -> FloatArray:
    """(n+1, n+1) matrix ``W`` with ``b = W @ y`` for values ``y`` at :func:`interpolation_nodes`.

    Exact for every polynomial of degree ≤ n, so values of a lower-degree polynomial give its
    degree-elevated Bernstein coefficients directly.
    """
    return _frozen(np.asarray(np.linalg.inv(bernstein_at_nodes(degree)), dtype=np.float64))


def bernstein_basis(degree: int, points: FloatArray) -> FloatArray:
    """(P, n+1) matrix of the degree-n Bernstein basis at ``points`` s ∈ [0, 1]: ``y = E @ b``."""
    n = degree
    s = np.asarray(points, dtype=np.float64)[:, None]
    j = np.arange(n + 1)[None, :]
    binom = np.array([comb(n, k) for k in range(n + 1)], dtype=np.float64)[None, :]
    return np.asarray(binom * s**j * (1.0 - s) ** (n - j), dtype=np.float64)


@cache
def bernstein_at_nodes(degree: int, nodes_degree: int | None = None) -> FloatArray:
    """Values at the :func:`interpolation_nodes` of ``nodes_degree`` (default: ``degree``).

    (k+1, n+1) matrix ``E`` with ``y = E @ b`` for degree-n Bernstein coefficients b.
    """
    k = degree if nodes_degree is None else nodes_degree
    return _frozen(bernstein_basis(degree, interpolation_nodes(k)))


@cache
def monomial_at_nodes(degree: int, nodes_degree: int, derivative: int = 0) -> FloatArray:
    """(k+1, m+1) matrix: ``V @ a`` evaluates the ``derivative`` of ``Σ_i a_i s^i`` (degree m).

    The evaluation points are the :func:`interpolation_nodes` of ``nodes_degree`` (k).
    """
    s = interpolation_nodes(nodes_degree)
    v = np.zeros((nodes_degree + 1, degree + 1))
    for i in range(derivative, degree + 1):
        factor = float(np.prod(np.arange(i - derivative + 1, i + 1)))
        v[:, i] = factor * s ** (i - derivative)
    return _frozen(v)


def scaled_coefficients(coeffs: list[FloatArray], duration: FloatArray) -> FloatArray:
    """Stack (N, 3) monomial coefficients in t into (m+1, 3, N) coefficients in s = t/T.

    ``coeffs[i]`` multiplies t^i; the result multiplies s^i (i.e. ``coeffs[i] · T^i``).
    """
    out = np.empty((len(coeffs), 3, duration.shape[0]))  # (m+1, 3, N), C-contiguous
    out[0] = coeffs[0].T
    power = duration
    for i in range(1, len(coeffs)):
        np.multiply(coeffs[i].T, power, out=out[i])
        if i + 1 < len(coeffs):
            power = power * duration
    return out


# ---------------------------------------------------------------------------------------------
# Written-out arithmetic: no matrix product, so that no BLAS kernel takes part
# ---------------------------------------------------------------------------------------------
# Every sum below runs over its terms in ascending order, one rounding per operation, so that
# the compiled kernels (companion.planning.fused, which write the same loops without fused
# multiply-adds) compute the same numbers bit for bit, on any CPU.


@cache
def binomials(degree: int) -> FloatArray:
    """C(n, 0) … C(n, n) as floats (exact below 2⁵³)."""
    return _frozen(np.array([comb(degree, k) for k in range(degree + 1)], dtype=np.float64))


def apply_rows(matrix: FloatArray, x: FloatArray) -> FloatArray:
    """``y_k = Σ_j A_kj x_j`` for A (K, n+1) and x (..., n+1, M): (..., K, M), written out.

    The sum of each output starts with its j = 0 term and adds the others in ascending j
    (zero entries included).
    """
    y = matrix[:, 0, None] * x[..., 0:1, :]
    for j in range(1, matrix.shape[1]):
        y = y + matrix[:, j, None] * x[..., j : j + 1, :]
    return y


@cache
def reciprocal_binomials(degree: int) -> FloatArray:
    """1 / C(n, k) for k = 0 … n (each rounded once)."""
    return _frozen(1.0 / binomials(degree))


def bernstein_product(a: FloatArray, b: FloatArray) -> FloatArray:
    """Bernstein coefficients of the product of two polynomials on the same sections.

    ``a`` (..., m+1, M) and ``b`` (..., n+1, M) (leading axes broadcast) give (..., m+n+1, M):
    ``c_k = Σ_{i+j=k} (C(m,i) a_i)(C(n,j) b_j) · (1 / C(m+n,k))``, the sum from 0 in ascending
    i, times the rounded reciprocal (a multiplication: a division per coefficient would
    dominate the compiled kernels' time). All weights are positive, so the rounding of c_k is
    relative to Σ|a_i||b_j| (no conversion matrix to amplify it).
    """
    m = a.shape[-2] - 1
    n = b.shape[-2] - 1
    sa = a * binomials(m)[:, None]
    sb = b * binomials(n)[:, None]
    lead = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    sections = np.broadcast_shapes(a.shape[-1:], b.shape[-1:])
    out = np.zeros((*lead, m + n + 1, *sections))
    for i in range(m + 1):
        out[..., i : i + n + 1, :] += sa[..., i : i + 1, :] * sb
    out *= reciprocal_binomials(m + n)[:, None]
    return out


def elevate(a: FloatArray, by: int) -> FloatArray:
    """The same polynomial in degree n + ``by``: (..., n+by+1, M) (the product with 1)."""
    return bernstein_product(a, np.ones((by + 1, 1)))


def casteljau_halves(b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """De Casteljau's halving at s = ½ by averages: (left, right) coefficients, each like b.

    ``d⁽ʳ⁾_j = ½ (d⁽ʳ⁻¹⁾_j + d⁽ʳ⁻¹⁾_{j+1})``; the left half takes the first of each level,
    the right half the last. Each value is a convex combination of b (stable at any degree).
    """
    n = b.shape[-2] - 1
    left = np.empty_like(b)
    right = np.empty_like(b)
    left[..., 0, :] = b[..., 0, :]
    right[..., n, :] = b[..., n, :]
    d = b
    for r in range(1, n + 1):
        d = 0.5 * (d[..., :-1, :] + d[..., 1:, :])
        left[..., r, :] = d[..., 0, :]
        right[..., n - r, :] = d[..., -1, :]
    return left, right


ClassifyFn = Callable[[FloatArray, FloatArray | None], tuple[CodeArray, CodeArray, FloatArray]]
"""``classify(B, values) -> (verdict, reason, witness_s)`` for section coefficients ``B``.

``B`` is (..., n+1, M); ``values`` is None or the exact values at :func:`interpolation_nodes`
in the same layout (known on the first level, where they were used to build ``B``).

``verdict`` (M,) holds SECTION_OK / SECTION_VIOLATED / SECTION_UNDECIDED; ``reason`` (M,) the
outcome code to record for a violated or undecided section (ignored for OK); ``witness_s`` (M,)
the local time s ∈ [0, 1] of the violating point (ignored unless violated).
"""


HalveFn = Callable[[FloatArray], tuple[FloatArray, FloatArray]]
"""``halve(B) -> (left, right)``: the halves' coefficients of sections ``B`` (..., n+1, M)."""


def bisect_sections(
    coeffs: FloatArray,
    duration: FloatArray,
    min_section_time: float,
    classify: ClassifyFn,
    node_values: FloatArray | None = None,
    halve: HalveFn | None = None,
) -> tuple[CodeArray, FloatArray]:
    """Decide every candidate by recursive halving of its undecided sections.

    ``coeffs`` (..., n+1, N) are the Bernstein coefficients of each candidate's constraint
    polynomials on its whole interval [0, T] (``duration`` (N,) [s]); sections are the last
    axis. Each level classifies all live sections; violated ones mark their candidate with the
    section's reason code and a witness time, undecided ones are halved (only those, and only
    for candidates not already rejected) while the halves stay ≥ ``min_section_time`` [s],
    otherwise (or when the candidate would exceed :data:`SECTION_BUDGET` live sections) their
    reason code is recorded. Codes combine by maximum, so the numbering must
    rank rejections above indeterminable above feasible (0). ``node_values`` (same shape as
    ``coeffs``), if given, are the polynomials' values at the nodes on [0, T]. ``halve``
    splits sections (default: the :func:`halving_matrices`; :func:`casteljau_halves` needs no
    matrix product).

    Returns ``(codes (N,) int8, witness_time (N,) [s], NaN where no violation was found)``.
    """
    n = duration.shape[0]
    codes = np.zeros(n, dtype=np.int8)
    witness = np.full(n, np.nan)
    if n == 0:
        return codes, witness
    rejected = np.zeros(n, dtype=bool)
    degree = coeffs.shape[-2] - 1
    left, right = halving_matrices(degree)
    left_t, right_t = left.T, right.T
    cand: IntArray = np.arange(n)
    t0 = np.zeros(n)
    h = np.asarray(duration, dtype=np.float64)
    B = coeffs
    values = node_values
    while True:
        verdict, reason, wit_s = classify(B, values)
        values = None
        bad = verdict == SECTION_VIOLATED
        if bad.any():
            bc = cand[bad]
            np.maximum.at(codes, bc, reason[bad])
            rejected[bc] = True
            hit = reason[bad] == codes[bc]
            witness[bc[hit]] = (t0[bad] + wit_s[bad] * h[bad])[hit]
            undecided = (verdict == SECTION_UNDECIDED) & ~rejected[cand]
        else:
            undecided = verdict == SECTION_UNDECIDED
        if not undecided.any():
            break
        too_short = undecided & (0.5 * h < min_section_time)
        if too_short.any():
            np.maximum.at(codes, cand[too_short], reason[too_short])
            undecided &= ~too_short
            if not undecided.any():
                break
        split = np.flatnonzero(undecided)
        over = over_budget(cand, split, n)
        if over.any():  # pathological candidates: give up rather than run out of memory
            np.maximum.at(codes, cand[split[over]], reason[split[over]])
            split = split[~over]
            if split.size == 0:
                break
        cand = np.concatenate([cand[split], cand[split]])
        half = 0.5 * h[split]
        t0 = np.concatenate([t0[split], t0[split] + half])
        h = np.concatenate([half, half])
        Bs = np.take(B, split, axis=-1)  # (contiguous, unlike B[..., split])
        if halve is None:
            B = np.concatenate([left_t @ Bs, right_t @ Bs], axis=-1)
        else:
            B = np.concatenate(halve(Bs), axis=-1)
    return codes, witness
