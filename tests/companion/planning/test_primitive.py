"""Correctness of the batched closed-form minimum-jerk primitive (companion.planning.primitive)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, optimize

from companion.planning.primitive import Primitive, generate

RNG = np.random.default_rng(20261212)
ALL_MASKS = list(itertools.product([True, False], repeat=3))  # (p fixed, v fixed, a fixed)


def random_case(rng: np.random.Generator, n: int, scale: float = 1.0):
    p0, v0, a0, pf, vf, af = (scale * rng.normal(size=(n, 3)) for _ in range(6))
    T = rng.uniform(0.2, 5.0, size=n)
    return p0, v0, a0, pf, vf, af, T


def free_where(x: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[~fixed] = np.nan
    return out


def state_scale(p0, v0, a0, pf, vf, af, T):
    """A magnitude per (candidate, axis) against which 'relative' errors are measured."""
    Tc = T[:, None]
    terms = [
        p0,
        np.nan_to_num(pf),
        v0 * Tc,
        a0 * Tc**2,
        np.nan_to_num(vf) * Tc,
        np.nan_to_num(af) * Tc**2,
    ]
    return np.maximum(1.0, np.max(np.abs(np.stack(terms)), axis=0))


def check_boundary_conditions(prim: Primitive, pf, vf, af, scale):
    """Fixed end components are reached; free ones meet the natural boundary conditions."""
    T = prim.duration
    Tc = T[:, None]
    p, v, a = prim.end_state()
    j = prim.jerk(T)
    jdot = prim.snap(T)
    tol = 1e-9
    fixed_p, fixed_v, fixed_a = ~np.isnan(pf), ~np.isnan(vf), ~np.isnan(af)
    np.testing.assert_array_less(np.abs(p - pf)[fixed_p], (tol * scale)[fixed_p])
    np.testing.assert_array_less(
        np.abs(v - vf)[fixed_v] * Tc.repeat(3, 1)[fixed_v], (tol * scale)[fixed_v]
    )
    np.testing.assert_array_less(
        np.abs(a - af)[fixed_a] * (Tc**2).repeat(3, 1)[fixed_a], (tol * scale)[fixed_a]
    )
    # natural boundary conditions (costates at T vanish): free p -> α = 0,
    # free v -> j̇(T) = 0, free a -> j(T) = 0; compare in the units of position
    jerk_scale = scale / Tc**3
    assert np.all(
        np.abs(prim.alpha[~fixed_p]) * Tc.repeat(3, 1)[~fixed_p] ** 2 <= tol * jerk_scale[~fixed_p]
    )
    assert np.all(np.abs(jdot[~fixed_v]) * Tc.repeat(3, 1)[~fixed_v] <= tol * jerk_scale[~fixed_v])
    assert np.all(np.abs(j[~fixed_a]) <= tol * jerk_scale[~fixed_a])


@pytest.mark.parametrize(
    "mask", ALL_MASKS, ids=lambda m: "".join("pva"[i] if f else "-" for i, f in enumerate(m))
)
def test_boundary_conditions_every_variant(mask):
    n = 200
    p0, v0, a0, pf, vf, af, T = random_case(RNG, n)
    fixed = [np.full((n, 3), f) for f in mask]
    pf, vf, af = (free_where(x, f) for x, f in zip((pf, vf, af), fixed))
    prim = generate(p0, v0, a0, pf, vf, af, T)
    np.testing.assert_array_equal(prim.position(np.zeros(n)), p0)
    np.testing.assert_array_equal(prim.velocity(np.zeros(n)), v0)
    np.testing.assert_array_equal(prim.acceleration(np.zeros(n)), a0)
    check_boundary_conditions(prim, pf, vf, af, state_scale(p0, v0, a0, pf, vf, af, T))


def test_mixed_variants_within_one_batch():
    """Every candidate/axis picks its own variant: a batch mixing all 8 equals 8 single runs."""
    n = 400
    p0, v0, a0, pf, vf, af, T = random_case(RNG, n)
    fixed = RNG.random(size=(3, n, 3)) < 0.5
    pf, vf, af = (free_where(x, f) for x, f in zip((pf, vf, af), fixed))
    prim = generate(p0, v0, a0, pf, vf, af, T)
    check_boundary_conditions(prim, pf, vf, af, state_scale(p0, v0, a0, pf, vf, af, T))
    for i in range(0, n, 37):
        one = generate(p0[i], v0[i], a0[i], pf[i], vf[i], af[i], T[i : i + 1])
        np.testing.assert_allclose(one.alpha[0], prim.alpha[i], rtol=1e-12, atol=0)
        np.testing.assert_allclose(one.cost[0], prim.cost[i], rtol=1e-12)


def test_all_free_is_the_zero_jerk_extrapolation():
    n = 10
    p0, v0, a0, *_, T = random_case(RNG, n)
    nan = np.full((n, 3), np.nan)
    prim = generate(p0, v0, a0, nan, nan, nan, T)
    np.testing.assert_array_equal(prim.cost, np.zeros(n))
    t = T * 0.7
    expected = p0 + v0 * t[:, None] + 0.5 * a0 * t[:, None] ** 2
    np.testing.assert_allclose(prim.position(t), expected, rtol=1e-12, atol=1e-12)


def test_cost_equals_numerical_integral_of_squared_jerk():
    p0, v0, a0, pf, vf, af, T = random_case(RNG, 12)
    vf[::3] = np.nan
    af[1::3] = np.nan
    pf[2::4, 1] = np.nan
    prim = generate(p0, v0, a0, pf, vf, af, T)
    for i in range(len(prim)):
        one = prim.take([i])

        def jerk_sq(t, one=one):
            return float(np.sum(one.jerk(np.array([t])) ** 2))

        integral, _ = integrate.quad(jerk_sq, 0.0, float(T[i]), epsabs=0, epsrel=1e-12)
        assert prim.cost[i] == pytest.approx(integral / T[i], rel=1e-9)


def discrete_min_jerk_cost(p0, v0, a0, pf, vf, af, T, m=120):
    """min (1/T)∫ j² over piecewise-constant jerk on m steps, same boundary conditions (scipy).

    The piecewise-constant jerks are a subset of all admissible controls, so this can never be
    below the true optimum; it approaches it as m grows.
    """
    h = T / m
    # exact end state of the triple integrator under piecewise-constant jerk u_i on step i
    k = np.arange(m)
    rem = T - (k + 1) * h  # time left after step i
    dp_du = h**3 / 6 + h**2 / 2 * rem + h / 2 * rem**2
    dv_du = h**2 / 2 + h * rem
    da_du = np.full(m, h)
    rows, rhs = [], []
    for target, row, free_value in (
        (pf, dp_du, p0 + v0 * T + a0 * T**2 / 2),
        (vf, dv_du, v0 + a0 * T),
        (af, da_du, a0),
    ):
        if not np.isnan(target):
            rows.append(row)
            rhs.append(target - free_value)
    A = np.array(rows).reshape(len(rows), m)
    b = np.array(rhs)

    def cost(u):
        return float(np.sum(u**2) * h / T)

    def grad(u):
        return 2 * u * h / T

    res = optimize.minimize(
        cost,
        np.zeros(m),
        jac=grad,
        method="SLSQP",
        constraints=[{"type": "eq", "fun": lambda u: A @ u - b, "jac": lambda u: A}]
        if len(rows)
        else [],
        options={"maxiter": 500, "ftol": 1e-14},
    )
    assert res.success, res.message
    assert np.allclose(A @ res.x, b, atol=1e-8 * max(1.0, np.max(np.abs(b), initial=0.0)))
    return res.fun


@pytest.mark.parametrize(
    "mask", ALL_MASKS[:-1], ids=lambda m: "".join("pva"[i] if f else "-" for i, f in enumerate(m))
)
def test_closed_form_is_optimal_against_numerical_minimisation(mask):
    rng = np.random.default_rng(7)
    for _ in range(3):
        p0, v0, a0, pf, vf, af = rng.normal(size=6)
        T = float(rng.uniform(0.5, 3.0))
        pf, vf, af = (x if f else np.nan for x, f in zip((pf, vf, af), mask))
        prim = generate(
            [[p0, 0, 0]],
            [[v0, 0, 0]],
            [[a0, 0, 0]],
            [[pf, 0, 0]],
            [[vf, 0, 0]],
            [[af, 0, 0]],
            np.array([T]),
        )
        analytic = prim.cost[0]
        numeric = discrete_min_jerk_cost(p0, v0, a0, pf, vf, af, T)
        # a lower cost than the closed form would disprove optimality
        assert numeric >= analytic * (1 - 1e-6) - 1e-10
        # and the discretisation converges to it (piecewise-constant jerk, 120 steps)
        assert numeric == pytest.approx(analytic, rel=2e-3, abs=1e-9)


def test_batch_equals_one_at_a_time():
    n = 50
    p0, v0, a0, pf, vf, af, T = random_case(RNG, n)
    batch = generate(p0, v0, a0, pf, vf, af, T)
    t = RNG.uniform(0, 1, size=(n, 4)) * T[:, None]
    pos = batch.position(t)
    for i in range(n):
        one = generate(p0[i], v0[i], a0[i], pf[i], vf[i], af[i], T[i])
        assert len(one) == 1
        np.testing.assert_allclose(one.gamma[0], batch.gamma[i], rtol=1e-13)
        np.testing.assert_allclose(one.position(t[i : i + 1])[0], pos[i], rtol=1e-12, atol=1e-12)


def test_shapes_n1_n0_and_broadcasting():
    # start state shared by all candidates, (3,), end states (N, 3)
    n = 7
    _, _, _, pf, vf, af, T = random_case(RNG, n)
    prim = generate(np.zeros(3), [0.1, 0, 0], np.zeros(3), pf, vf, af, T)
    assert prim.alpha.shape == (n, 3) and prim.cost.shape == (n,) and prim.duration.shape == (n,)
    np.testing.assert_array_equal(prim.v0, np.tile([0.1, 0, 0], (n, 1)))
    assert prim.position(T).shape == (n, 3)
    assert prim.jerk(np.tile(T[:, None], (1, 5))).shape == (n, 5, 3)
    # scalar T, (1, 3) rows broadcast against (N, 3)
    prim2 = generate(np.zeros((1, 3)), np.zeros(3), np.zeros(3), pf, vf, af, 2.0)
    assert len(prim2) == n and np.all(prim2.duration == 2.0)
    # N = 1 from all-(3,) inputs
    one = generate(np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3), np.zeros(3), np.zeros(3), 1.0)
    assert one.alpha.shape == (1, 3)
    # N = 0
    empty = generate(
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros(0),
    )
    assert len(empty) == 0 and empty.cost.shape == (0,) and empty.alpha.shape == (0, 3)
    assert empty.position(np.zeros(0)).shape == (0, 3)
    assert empty.position(np.zeros((0, 4))).shape == (0, 4, 3)


def test_outputs_are_read_only_and_inputs_untouched():
    p0, v0, a0, pf, vf, af, T = random_case(RNG, 3)
    before = p0.copy()
    prim = generate(p0, v0, a0, pf, vf, af, T)
    with pytest.raises(ValueError):
        prim.alpha[0, 0] = 1.0
    p0[0, 0] += 1.0  # the caller's array stays writable and independent
    assert prim.p0[0, 0] == before[0, 0]


def test_sample_times_and_take():
    p0, v0, a0, pf, vf, af, T = random_case(RNG, 5)
    prim = generate(p0, v0, a0, pf, vf, af, T)
    ts = prim.sample_times(11)
    assert ts.shape == (5, 11)
    np.testing.assert_allclose(ts[:, -1], T)
    sub = prim.take(prim.cost > np.median(prim.cost))
    assert len(sub) == 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"T": np.array([1.0, 0.0])}, "T must be finite and > 0"),
        ({"T": np.array([1.0, -2.0])}, "candidate 1"),
        ({"T": np.array([np.nan, 1.0])}, "T must be finite"),
        ({"T": np.array([[1.0, 1.0]])}, "T must be a scalar"),
        ({"p0": np.array([[np.nan, 0, 0], [0, 0, 0]])}, "p0 has non-finite"),
        ({"v0": np.array([[0, np.inf, 0], [0, 0, 0]])}, "v0 has non-finite"),
        ({"a0": np.zeros((2, 2))}, "a0 must have shape"),
        ({"pf": np.array([[np.inf, 0, 0], [0, 0, 0]])}, "pf has infinite"),
        ({"vf": np.zeros((3, 3))}, "vf has 3 rows but the batch has N = 2"),
        ({"af": np.zeros((2, 3, 1))}, "af must have shape"),
    ],
)
def test_invalid_inputs_name_the_input(kwargs, message):
    args = {
        "p0": np.zeros((2, 3)),
        "v0": np.zeros((2, 3)),
        "a0": np.zeros((2, 3)),
        "pf": np.ones((2, 3)),
        "vf": np.zeros((2, 3)),
        "af": np.zeros((2, 3)),
        "T": np.ones(2),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        generate(**args)


def test_evaluation_rejects_wrong_time_shapes():
    prim = generate(
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
        np.ones((2, 3)),
        np.zeros((2, 3)),
        np.zeros((2, 3)),
        np.ones(2),
    )
    with pytest.raises(ValueError, match="t must have shape"):
        prim.position(0.5)
    with pytest.raises(ValueError, match="t must have shape"):
        prim.position(np.ones(3))
    with pytest.raises(ValueError, match="derivative"):
        prim.coefficients(6)


finite = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
STATES = {name: vec3 for name in ("p0", "v0", "a0", "pf", "vf", "af")}


@settings(max_examples=300, deadline=None)
@given(
    **STATES,
    T=st.floats(min_value=0.05, max_value=10.0),
    free=st.lists(st.booleans(), min_size=9, max_size=9),
)
def test_property_boundary_conditions_and_cost(p0, v0, a0, pf, vf, af, T, free):
    arr = [np.array([x], dtype=float) for x in (p0, v0, a0, pf, vf, af)]
    fixed = ~np.array(free).reshape(3, 1, 3)
    ends = [free_where(x, f) for x, f in zip(arr[3:], fixed)]
    Ta = np.array([T])
    prim = generate(*arr[:3], *ends, Ta)
    check_boundary_conditions(prim, *ends, state_scale(*arr[:3], *ends, Ta))
    assert prim.cost[0] >= 0.0
    # cost equals the mean squared jerk (Gauss-Legendre, exact for the degree-4 integrand)
    nodes, weights = np.polynomial.legendre.leggauss(4)
    t = (nodes + 1) * T / 2
    j = prim.jerk(t[None, :])[0]
    mean_sq = float(np.sum(weights[:, None] * j**2) / 2)
    assert prim.cost[0] == pytest.approx(mean_sq, rel=1e-9, abs=1e-12 * max(1.0, mean_sq))


@settings(max_examples=100, deadline=None)
@given(
    **STATES,
    T=st.floats(min_value=0.05, max_value=10.0),
    t_frac=st.floats(min_value=0.0, max_value=1.0),
)
def test_property_derivatives_are_consistent(p0, v0, a0, pf, vf, af, T, t_frac):
    """velocity/acceleration/jerk are the derivatives of position (central differences)."""
    arr = [np.array([x], dtype=float) for x in (p0, v0, a0, pf, vf, af)]
    prim = generate(*arr, np.array([T]))
    t = np.array([t_frac * T])
    h = 1e-4 * T

    def alpha(tt):  # fifth derivative of position: the constant α
        return np.broadcast_to(prim.alpha, (1, 3))

    chain = [prim.position, prim.velocity, prim.acceleration, prim.jerk, prim.snap, alpha]
    for k in range(3):
        lower, upper, third = chain[k], chain[k + 1], chain[k + 3]
        numeric = (lower(t + h) - lower(t - h)) / (2 * h)
        # central-difference truncation error <= h²/6 · max |third derivative| near t
        third_max = np.max(np.abs(np.concatenate([third(t - h), third(t), third(t + h)])))
        truncation = 2 * h**2 / 6 * third_max
        roundoff = 1e-13 * np.max(np.abs(np.concatenate([lower(t - h), lower(t + h)]))) / h
        np.testing.assert_allclose(numeric, upper(t), atol=truncation + roundoff + 1e-12, rtol=1e-7)
