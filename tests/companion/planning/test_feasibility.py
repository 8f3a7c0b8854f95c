"""Thrust and body-rate feasibility: soundness against dense sampling + analytic extrema."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from companion.model.vehicle import DUECKER_HIPPOCAMPUS, HIPPO3
from companion.params import ConfigError, load_toml
from companion.planning.feasibility import (
    RATE_CHECKS,
    CheckResult,
    FeasibilityConfig,
    FeasibilityLimits,
    Outcome,
    check_inputs,
    combine,
    count_by_reason,
    force,
    force_coefficients,
    force_rate,
    is_feasible,
    is_indeterminable,
    is_infeasible,
    tip_position,
)
from companion.planning.primitive import Primitive, generate
from companion.tools.bench.planner import realistic_candidates
from tests.companion import reference_checks as ref

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)
EXACT = dataclasses.replace(LIMITS, rate_check="exact")
REL = 1e-7  # tolerance of the reference comparisons (rounding of two different evaluations)


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------


def test_defaults_are_derived_from_the_vehicle():
    lim = FeasibilityLimits.from_vehicle(HIPPO3)
    assert lim.rate_check == "bound"  # the campaign catches more with it (docs/design.md §5.3)
    assert lim.mass == pytest.approx(2.31 + 1.11)
    assert lim.damping == pytest.approx(5.39)
    assert lim.f_max == pytest.approx(0.8 * HIPPO3.max_total_thrust)
    assert lim.f_min == pytest.approx(0.01 * HIPPO3.max_total_thrust)
    assert lim.vehicle_radius == pytest.approx(HIPPO3.bounding_radius)
    assert lim.tip_length == HIPPO3.tip_length
    assert lim.wall_distance == pytest.approx(HIPPO3.bounding_radius + lim.wall_margin)
    other = FeasibilityLimits.from_vehicle(DUECKER_HIPPOCAMPUS)
    assert other.mass == pytest.approx(1.47 + 1.11)  # never the hippo3 mass by accident


def test_config_from_mapping_overrides_and_validates():
    cfg = FeasibilityConfig.from_mapping({"f_max": 30, "omega_max": 2.5, "min_section_time": 0.05})
    lim = cfg.resolve(HIPPO3)
    assert (lim.f_max, lim.omega_max, lim.min_section_time) == (30.0, 2.5, 0.05)
    with pytest.raises(ConfigError, match=r"feasibility.omega_mx.*did you mean 'omega_max'"):
        FeasibilityConfig.from_mapping({"omega_mx": 1.0})
    with pytest.raises(ConfigError, match=r"feasibility.omega_max"):
        FeasibilityConfig.from_mapping({"omega_max": -1.0})
    with pytest.raises(ConfigError, match=r"feasibility.min_section_time"):
        FeasibilityConfig.from_mapping({"min_section_time": 0})
    with pytest.raises(ConfigError, match=r"feasibility.f_max"):
        FeasibilityConfig.from_mapping({"f_max": "big"})
    with pytest.raises(ConfigError, match=r"feasibility.f_max .* must exceed feasibility.f_min"):
        FeasibilityConfig(f_min=5.0, f_max=4.0).resolve(HIPPO3)
    assert FeasibilityConfig.from_mapping({"rate_check": "exact"}).resolve(HIPPO3).rate_check == (
        "exact"
    )
    with pytest.raises(ConfigError, match=r"feasibility.rate_check must be one of bound, exact"):
        FeasibilityConfig.from_mapping({"rate_check": "roll"})


def test_config_from_toml_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[feasibility]\nf_min = 1.0\nwall_margin = 0.1\n")
    lim = FeasibilityConfig.from_mapping(load_toml(path)["feasibility"]).resolve(HIPPO3)
    assert lim.f_min == 1.0 and lim.wall_margin == 0.1


# ---------------------------------------------------------------------------------------------
# Force model
# ---------------------------------------------------------------------------------------------


def _random_primitive(rng, n, scale=1.0):
    p0, pf = rng.uniform(0.3, 1.5, size=(2, n, 3))
    v0, vf = rng.normal(scale=0.5 * scale, size=(2, n, 3))
    a0, af = rng.normal(scale=scale, size=(2, n, 3))
    return generate(p0, v0, a0, pf, vf, af, rng.uniform(0.3, 4.0, size=n))


def test_force_polynomials_match_the_model():
    rng = np.random.default_rng(3)
    prim = _random_primitive(rng, 20)
    t = prim.sample_times(7)
    m, d = LIMITS.mass, LIMITS.damping
    F = force(prim, t, m, d)
    np.testing.assert_allclose(F, m * prim.acceleration(t) + d * prim.velocity(t))
    coeffs = force_coefficients(prim, m, d)
    from_coeffs = sum(c[:, None, :] * t[..., None] ** i for i, c in enumerate(coeffs))
    np.testing.assert_allclose(from_coeffs, F, atol=1e-9)
    # Ḟ = m̃ j + d a (not d a + j): compare with a central difference of F
    h = 1e-6
    fd = (force(prim, t + h, m, d) - force(prim, t - h, m, d)) / (2 * h)
    np.testing.assert_allclose(force_rate(prim, t, m, d), fd, rtol=1e-5, atol=1e-5)


def test_tip_position_is_along_the_force():
    rng = np.random.default_rng(4)
    prim = _random_primitive(rng, 5)
    t = prim.sample_times(3)
    m, d, L = LIMITS.mass, LIMITS.damping, LIMITS.tip_length
    tip = tip_position(prim, t, m, d, L)
    F = force(prim, t, m, d)
    offset = tip - prim.position(t)
    np.testing.assert_allclose(np.linalg.norm(offset, axis=-1), L)
    np.testing.assert_allclose(offset, L * F / np.linalg.norm(F, axis=-1, keepdims=True))
    at_rest = generate(
        np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3), np.zeros(3), np.zeros(3), 2.0
    )
    with pytest.raises(ValueError, match="force is zero at candidate 0"):
        tip_position(at_rest, np.zeros(1), m, d, L)


# ---------------------------------------------------------------------------------------------
# Known cases
# ---------------------------------------------------------------------------------------------


def _cruise(speed, T=2.0):
    v = np.array([speed, 0.0, 0.0])
    return generate([0.5, 2.0, 0.7], v, np.zeros(3), [0.5 + speed * T, 2.0, 0.7], v, np.zeros(3), T)


def test_straight_cruise_needs_constant_thrust():
    neutral = dataclasses.replace(LIMITS, force_offset=(0.0, 0.0, 0.0))  # F = d v exactly
    m, d = neutral.mass, neutral.damping
    fine = check_inputs(_cruise(0.5), neutral)  # F = d v = 2.7 N, no rotation
    assert fine.outcome.tolist() == [Outcome.FEASIBLE]
    assert np.isnan(fine.witness_time).all()
    too_fast = check_inputs(_cruise(neutral.f_max / d * 1.01), neutral)
    assert too_fast.outcome.tolist() == [Outcome.INFEASIBLE_THRUST_HIGH]
    too_slow = check_inputs(_cruise(neutral.f_min / d * 0.9), neutral)
    assert too_slow.outcome.tolist() == [Outcome.INFEASIBLE_THRUST_LOW]
    assert m > 0


def test_net_buoyancy_is_part_of_the_required_force():
    """hippo3 is 1 % positively buoyant: holding depth at rest needs f_b = (B − W) e_z down."""
    f_b = np.asarray(LIMITS.force_offset)
    assert f_b[2] == pytest.approx(0.01 * HIPPO3.mass * HIPPO3.gravity) and f_b[2] > 0
    still = generate(
        [1, 2, 0.7], np.zeros(3), np.zeros(3), [1, 2, 0.7], np.zeros(3), np.zeros(3), 2
    )
    np.testing.assert_allclose(
        force(still, [[0.0, 1.0]], LIMITS.mass, LIMITS.damping, f_b)[0], [f_b, f_b]
    )
    # ‖f_b‖ ≈ 0.23 N is below f_min: hovering still is not a plan the checks accept
    assert check_inputs(still, LIMITS).outcome.tolist() == [Outcome.INFEASIBLE_THRUST_LOW]
    # a slow cruise at d v = f_min sits on the limit without buoyancy and above it with it
    cruise = _cruise(LIMITS.f_min / LIMITS.damping * 1.001)
    assert check_inputs(cruise, LIMITS).outcome.tolist() == [Outcome.FEASIBLE]


def test_body_rate_check_is_on():
    # thrust well inside its limits, but the force direction swings fast: only the rate fails
    T = 1.0
    prim = generate(
        [1.0, 2.0, 0.7],
        [0.6, 0.0, 0.0],
        [0.0, 0.0, 0.0],
        [1.2, 2.3, 0.7],
        [0.0, 0.6, 0.0],
        [0.0, 0.0, 0.0],
        T,
    )
    ts = prim.sample_times(2001)
    F = np.linalg.norm(force(prim, ts, LIMITS.mass, LIMITS.damping), axis=-1)
    assert LIMITS.f_min < F.min() and F.max() < LIMITS.f_max
    res = check_inputs(prim, LIMITS)
    assert res.outcome.tolist() == [Outcome.INFEASIBLE_RATES]
    relaxed = FeasibilityConfig(omega_max=50.0).resolve(HIPPO3)
    assert check_inputs(prim, relaxed).outcome.tolist() == [Outcome.FEASIBLE]


def test_start_at_rest_without_thrust_is_infeasible():
    prim = generate(
        [1, 2, 0.7], np.zeros(3), np.zeros(3), [1.5, 2, 0.7], [0.3, 0, 0], np.zeros(3), 3.0
    )
    res = check_inputs(prim, LIMITS)
    assert res.outcome.tolist() == [Outcome.INFEASIBLE_THRUST_LOW]
    f_witness = np.linalg.norm(
        force(prim, res.witness_time, LIMITS.mass, LIMITS.damping, LIMITS.force_offset)
    )
    assert f_witness < LIMITS.f_min  # F(0) = 0: the planner must seed a0 with some thrust


# ---------------------------------------------------------------------------------------------
# Soundness (property tests)
# ---------------------------------------------------------------------------------------------


def _force_and_rate(prim: Primitive, i: int, lim: FeasibilityLimits):
    """F(t) and Ḟ(t) of candidate i as numpy.polynomial polynomials per axis (reference)."""
    F = ref._force_polynomials(prim, i, lim.mass, lim.damping, lim.force_offset)
    return F, [f.deriv() for f in F]


def exact_rate_reference(prim: Primitive, i: int, lim: FeasibilityLimits):
    """The roll-free rate of candidate i by dense sampling (test code, a loop per candidate):
    (max of ‖F × Ḟ‖² − ω²‖F‖⁴ [N⁴/s²] over 2,001 samples and that polynomial's critical
    points, its magnitude ω² max‖F‖⁴ + max‖F × Ḟ‖², the largest rate ‖F × Ḟ‖/‖F‖² [rad/s] over
    the samples and its stationary points (inf if F vanishes), the largest bound ‖Ḟ‖/‖F‖)."""
    T = float(prim.duration[i])
    F, dF = _force_and_rate(prim, i, lim)
    cross = (F[1] * dF[2] - F[2] * dF[1], F[2] * dF[0] - F[0] * dF[2], F[0] * dF[1] - F[1] * dF[0])
    c2 = cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2
    n2 = F[0] ** 2 + F[1] ** 2 + F[2] ** 2
    q2 = dF[0] ** 2 + dF[1] ** 2 + dF[2] ** 2
    w2 = lim.omega_max**2
    excess = c2 - w2 * n2**2
    samples = np.linspace(0.0, T, ref.SAMPLES)
    times = np.concatenate([samples, ref.critical_times(excess, T)])
    # stationary points of the rate², c2 / n2²: c2' n2 − 2 c2 n2' = 0
    stationary = c2.deriv() * n2 - 2 * c2 * n2.deriv()
    if np.any(stationary.coef != 0):
        r = stationary.roots()
        real = r[np.abs(r.imag) <= 1e-9 * (1 + np.abs(r.real))].real
        times = np.concatenate([times, real[(real >= 0.0) & (real <= T)]])
    nn = n2(times)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(nn > 0.0, np.sqrt(np.maximum(c2(times), 0.0)) / nn, np.inf)
        bound = np.where(nn > 0.0, np.sqrt(q2(times) / nn), np.inf)
    scale = w2 * float(nn.max()) ** 2 + float(c2(times).max())
    return float(excess(times).max()), scale, float(rate.max()), float(bound.max())


def _rate_at(prim: Primitive, i: int, t: float, lim: FeasibilityLimits) -> tuple[float, float]:
    """(‖F × Ḟ‖, ‖F‖²) of candidate i at time t (reference polynomials)."""
    F, dF = _force_and_rate(prim, i, lim)
    f = np.array([p(t) for p in F])
    df = np.array([p(t) for p in dF])
    return float(np.linalg.norm(np.cross(f, df))), float(f @ f)


def _assert_sound(prim: Primitive, res: CheckResult, lim: FeasibilityLimits) -> None:
    """FEASIBLE holds under dense sampling (the bound's polynomial or, with an exact rate
    check, the roll-free rate itself); every rejection has a real witness."""
    m, d, w = lim.mass, lim.damping, lim.omega_max
    exact = lim.rate_check != "bound"
    for i, code in enumerate(res.outcome):
        fmax, fmin, rate = ref.force_extrema(prim, i, m, d, w, lim.force_offset)
        scale = fmax**2 * (1 + w**2)
        if code == Outcome.FEASIBLE:
            assert fmax <= lim.f_max * (1 + REL), (i, fmax)
            assert fmin >= lim.f_min * (1 - REL), (i, fmin)
            if exact:
                excess, magnitude, roll_free, bound = exact_rate_reference(prim, i, lim)
                assert excess <= REL * magnitude, (i, excess, magnitude)
                # the sampled rate itself, to an absolute tolerance from the problem's rates
                assert roll_free <= w + 1e-9 * (w + bound), (i, roll_free, w)
            else:
                assert rate <= REL * scale, (i, rate)
        elif code >= Outcome.INFEASIBLE_RATES:
            t = float(res.witness_time[i])
            assert 0.0 <= t <= prim.duration[i]
            f, df = ref.force_values(prim, i, t, m, d, lim.force_offset)
            if code == Outcome.INFEASIBLE_THRUST_HIGH:
                assert f > lim.f_max and fmax > lim.f_max
            elif code == Outcome.INFEASIBLE_THRUST_LOW:
                assert f < lim.f_min and fmin < lim.f_min
            else:
                assert code == Outcome.INFEASIBLE_RATES
                assert df > w * f and rate > 0
                if exact:  # the roll-free rate itself exceeds ω_max there
                    cross, norm2 = _rate_at(prim, i, t, lim)
                    assert cross > w * norm2, (i, t, cross, norm2)
        else:
            assert code in (Outcome.INDETERMINABLE_THRUST, Outcome.INDETERMINABLE_RATES)


def _states(n):
    vec = lambda lo, hi: hnp.arrays(  # noqa: E731
        np.float64, (n, 3), elements=st.floats(lo, hi, allow_nan=False, width=64)
    )
    return st.tuples(
        vec(0.2, 1.8),
        vec(-1.0, 1.0),
        vec(-2.0, 2.0),
        vec(0.2, 1.8),
        vec(-1.0, 1.0),
        vec(-2.0, 2.0),
        hnp.arrays(np.float64, (n,), elements=st.floats(0.05, 5.0)),
        hnp.arrays(np.bool_, (n, 3)),
    )


@pytest.mark.parametrize("rate_check", RATE_CHECKS)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.integers(1, 6).flatmap(_states),
    omega=st.floats(0.5, 20.0),
    f_max=st.floats(3.0, 60.0),
    f_min=st.floats(0.0, 2.5),
)
def test_verdicts_agree_with_dense_sampling(rate_check, data, omega, f_max, f_min):
    """Soundness of every rate check: FEASIBLE holds under dense sampling (with the exact
    check: the roll-free rate ‖F × Ḟ‖/‖F‖² never exceeds ω_max), rejections have witnesses."""
    p0, v0, a0, pf, vf, af, T, free_af = data
    af = np.where(free_af, np.nan, af)
    prim = generate(p0, v0, a0, pf, vf, af, T)
    config = FeasibilityConfig(f_min=f_min, f_max=f_max, omega_max=omega, rate_check=rate_check)
    lim = config.resolve(HIPPO3)
    res = check_inputs(prim, lim)
    _assert_sound(prim, res, lim)


@pytest.mark.parametrize("rate_check", ["exact", "bound"])
def test_seeded_batch_is_sound_and_covers_every_outcome(rate_check):
    rng = np.random.default_rng(11)
    prim = _random_primitive(rng, 300, scale=0.7)
    lim = FeasibilityConfig(omega_max=4.0, f_max=25.0, rate_check=rate_check).resolve(HIPPO3)
    res = check_inputs(prim, lim)
    _assert_sound(prim, res, lim)
    counts = res.counts()
    for name in ("FEASIBLE", "INFEASIBLE_RATES", "INFEASIBLE_THRUST_LOW", "INFEASIBLE_THRUST_HIGH"):
        assert counts[name] > 0, counts


@pytest.mark.parametrize("limits", [LIMITS, EXACT], ids=["bound", "exact"])
def test_indeterminable_is_rare_on_realistic_candidates(limits):
    rng = np.random.default_rng(5)
    prim = generate(**realistic_candidates(rng, 4000, limits))
    res = check_inputs(prim, limits)
    assert is_indeterminable(res.outcome).mean() < 0.05
    assert is_feasible(res.outcome).sum() > 100  # the distribution is not all hopeless
    _assert_sound(
        prim.take(np.arange(300)), CheckResult(res.outcome[:300], res.witness_time[:300]), limits
    )


def _ramp(thrust0: float, thrust1: float, T: float) -> Primitive:
    """Straight along x from rest with a thrust ramp (no buoyancy in the model used with it):
    F keeps its direction, so the roll-free rate is 0 while ‖Ḟ‖/‖F‖ is the ramp's rate."""
    m, d = LIMITS.mass, LIMITS.damping
    a0 = np.array([thrust0 / m, 0.0, 0.0])
    af = np.array([np.nan, 0.0, 0.0])
    vf = np.array([(thrust1 / d), 0.0, 0.0])  # F(T) = d vf along x when the acceleration ends 0
    return generate([0.3, 2.0, 0.7], np.zeros(3), a0, [np.nan, 2.0, 0.7], vf, af, T)


def test_the_exact_rate_admits_a_thrust_ramp_the_bound_rejects():
    """A known case: along a straight line the thrust axis does not turn, whatever the thrust
    does; the bound counts the ramp as rotation and rejects it, the exact check proves it."""
    neutral = dataclasses.replace(EXACT, force_offset=(0.0, 0.0, 0.0))
    prim = _ramp(1.0, 8.0, 1.0)
    _, _, roll_free, bound = exact_rate_reference(prim, 0, neutral)
    assert roll_free < 1e-9 and bound > 2.0 * neutral.omega_max  # the ramp is fast
    old = check_inputs(prim, dataclasses.replace(neutral, rate_check="bound"))
    assert old.outcome.tolist() == [Outcome.INFEASIBLE_RATES]
    new = check_inputs(prim, neutral)
    assert new.outcome.tolist() == [Outcome.FEASIBLE]
    _assert_sound(prim, new, neutral)


@pytest.mark.parametrize("omega", [LIMITS.omega_max, 0.85 * LIMITS.omega_max])
def test_the_exact_rate_check_is_strictly_less_conservative_on_realistic_candidates(omega):
    """Every candidate the bound proves, the exact check proves; it proves more, those it adds
    are sound and the bound really exceeds ω_max on them (it does not just fail to prove)."""
    prim = generate(**realistic_candidates(np.random.default_rng(17), 3000, LIMITS))
    lim = dataclasses.replace(EXACT, omega_max=omega)
    old = is_feasible(check_inputs(prim, dataclasses.replace(lim, rate_check="bound")).outcome)
    res = check_inputs(prim, lim)
    new = is_feasible(res.outcome)
    assert np.all(new[old])
    added = np.flatnonzero(new & ~old)
    assert added.size > 0.03 * old.sum(), (added.size, old.sum())
    sub = prim.take(added[:40])
    _assert_sound(sub, CheckResult(res.outcome[added[:40]], res.witness_time[added[:40]]), lim)
    for i in range(len(sub)):
        _, _, roll_free, bound = exact_rate_reference(sub, i, lim)
        assert roll_free <= omega < bound, (i, roll_free, bound)


def test_short_sections_are_indeterminable_not_guessed():
    # a section limit longer than the horizon: an undecided candidate cannot be split
    lim = FeasibilityConfig(min_section_time=10.0, omega_max=4.0, f_max=25.0).resolve(HIPPO3)
    rng = np.random.default_rng(12)
    prim = _random_primitive(rng, 300, scale=0.7)
    res = check_inputs(prim, lim)
    assert is_indeterminable(res.outcome).any()
    _assert_sound(prim, res, lim)
    fine = check_inputs(prim, FeasibilityConfig(omega_max=4.0, f_max=25.0).resolve(HIPPO3))
    # refining can only turn indeterminable into a decision, never flip a decision
    decided = ~is_indeterminable(res.outcome)
    assert np.array_equal(is_feasible(res.outcome[decided]), is_feasible(fine.outcome[decided]))


# ---------------------------------------------------------------------------------------------
# Outcome helpers and bad input
# ---------------------------------------------------------------------------------------------


def test_outcome_order_and_helpers():
    codes = np.array([0, 1, 2, 5, 9], dtype=np.int8)
    assert is_feasible(codes).tolist() == [True, False, False, False, False]
    assert is_indeterminable(codes).tolist() == [False, True, True, False, False]
    assert is_infeasible(codes).tolist() == [False, False, False, True, True]
    merged = combine(np.array([0, 2, 6], dtype=np.int8), np.array([1, 0, 8], dtype=np.int8))
    assert merged.tolist() == [1, 2, 8]
    counts = count_by_reason(codes)
    assert set(counts) == {o.name for o in Outcome} and sum(counts.values()) == 5
    with pytest.raises(ValueError):
        combine()


def test_empty_batch_gives_empty_output():
    empty = generate(
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros(0),
    )
    res = check_inputs(empty, LIMITS)
    assert res.outcome.shape == (0,) and res.witness_time.shape == (0,)
    assert len(res) == 0


def _with(prim: Primitive, **changes) -> Primitive:
    fields = {
        k: np.array(getattr(prim, k))
        for k in ("p0", "v0", "a0", "alpha", "beta", "gamma", "duration", "cost")
    }
    fields.update(changes)
    return Primitive(**fields)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_coefficients_are_rejected(bad):
    prim = _random_primitive(np.random.default_rng(1), 3)
    alpha = np.array(prim.alpha)
    alpha[1, 2] = bad
    with pytest.raises(ValueError, match=r"primitive.alpha has non-finite values at candidate 1"):
        check_inputs(_with(prim, alpha=alpha), LIMITS)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan])
def test_bad_durations_are_rejected(bad):
    prim = _random_primitive(np.random.default_rng(1), 3)
    T = np.array(prim.duration)
    T[2] = bad
    with pytest.raises(ValueError, match=r"duration must be finite and > 0.*candidate 2"):
        check_inputs(_with(prim, duration=T), LIMITS)


def test_not_a_primitive_is_rejected():
    with pytest.raises(ValueError, match="expected a Primitive"):
        check_inputs(np.zeros((3, 3)), LIMITS)  # type: ignore[arg-type]


@pytest.mark.parametrize("rate_check", ["exact", "bound"])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.integers(1, 4).flatmap(_states), which=st.sampled_from(["f_max", "f_min", "omega_max"])
)
def test_limits_set_just_beside_the_true_extremum(rate_check, data, which):
    """A limit 0.1 % beyond the true extremum is never rejected, 0.1 % inside never accepted
    (the rate: the roll-free rate's maximum for the exact check, the bound's for the bound)."""
    p0, v0, a0, pf, vf, af, T, free_af = data
    prim = generate(p0, v0, a0, pf, vf, np.where(free_af, np.nan, af), T)
    m, d = LIMITS.mass, LIMITS.damping
    ext = [
        ref.thrust_and_rate_extrema(prim, i, m, d, LIMITS.force_offset) for i in range(len(prim))
    ]
    fmax = np.array([e[0] for e in ext])
    fmin = np.array([e[1] for e in ext])
    if rate_check == "exact":
        wmax = np.array([exact_rate_reference(prim, i, EXACT)[2] for i in range(len(prim))])
    else:
        wmax = np.array([e[2] for e in ext])
    # keep candidates the reference itself resolves well (its rounding grows with |F|)
    ok_rows = np.isfinite(wmax) & (fmin > 1e-3 * fmax) & (wmax > 1e-3) & (fmax < 1e3)
    if not ok_rows.any():
        return
    prim = prim.take(np.flatnonzero(ok_rows))
    fmax, fmin, wmax = fmax[ok_rows], fmin[ok_rows], wmax[ok_rows]
    for factor, accept in ((1.001, True), (0.999, False)):
        results = []
        for i in range(len(prim)):
            sub = prim.take([i])
            loose = {"f_min": 0.0, "f_max": 10 * fmax[i], "omega_max": 10 * wmax[i] + 1.0}
            if which == "f_max":
                loose["f_max"] = fmax[i] * factor
            elif which == "f_min":
                loose["f_min"] = fmin[i] / factor
                loose["omega_max"] = 10 * wmax[i] + 1.0
            else:
                loose["omega_max"] = wmax[i] * factor
            lim = FeasibilityConfig(**loose, rate_check=rate_check).resolve(HIPPO3)
            results.append(int(check_inputs(sub, lim).outcome[0]))
        codes = np.array(results)
        if accept:
            assert not is_infeasible(codes).any(), (which, codes)
        else:
            assert not is_feasible(codes).any(), (which, codes)


def test_a_thrust_exactly_at_its_limit_stays_indeterminable_and_bounded():
    """Pathological batch (‖F‖ = f_max for the whole horizon): undecided, within budget."""
    n = 2000
    f_b = LIMITS.force_offset[2]  # cruise along x: ‖F‖² = (d v)² + f_b²
    speed = float(np.sqrt(LIMITS.f_max**2 - f_b**2)) / LIMITS.damping
    v = np.array([speed, 0.0, 0.0])
    p0 = np.array([0.5, 2.0, 0.7])
    prim = generate(p0, v, np.zeros(3), p0 + 5.0 * v, v, np.zeros(3), np.full(n, 5.0))
    res = check_inputs(prim, LIMITS)
    assert set(res.outcome.tolist()) == {Outcome.INDETERMINABLE_THRUST}


def test_non_finite_limits_are_rejected():
    with pytest.raises(ConfigError, match=r"feasibility\.omega_max"):
        FeasibilityConfig(omega_max=math.nan)
    with pytest.raises(ConfigError, match=r"feasibility\.f_max"):
        FeasibilityConfig(f_max=math.inf)
