"""The end-rate pre-verdict: the body rate at a candidate's ends, before any check.

It may only reject what the checks could never prove (so the planner's choice is the one it
made without it), the compiled kernel must give the reference's booleans, and a rejection
must be a real violation at t = 0 or t = T.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.model.environment import Environment
from companion.model.vehicle import HIPPO3
from companion.planning import fused
from companion.planning.feasibility import (
    RATE_CHECKS,
    FeasibilityConfig,
    FeasibilityLimits,
    Outcome,
    end_rate_ok,
    force,
    force_rate,
)
from companion.planning.primitive import generate
from companion.tools.bench.planner import realistic_candidates
from tests.companion.planning.test_collision import _paths

LIMITS = FeasibilityLimits.from_vehicle(HIPPO3)


def _compiled(prim, limits, shared=False):
    n = len(prim)
    ok = np.zeros(n, dtype=bool)
    rows = (lambda a: np.ascontiguousarray(a[:1])) if shared else np.ascontiguousarray
    fused.end_rates_into(
        rows(prim.p0), rows(prim.v0), rows(prim.a0), np.ascontiguousarray(prim.alpha),
        np.ascontiguousarray(prim.beta), np.ascontiguousarray(prim.gamma),
        np.ascontiguousarray(prim.duration), fused.limit_vector(limits), 0, n, ok,
    )  # fmt: skip
    return ok


def _end_rates(prim, limits):
    """(bound ‖Ḟ‖/‖F‖, roll-free ‖F × Ḟ‖/‖F‖²) of each candidate, the larger of its two
    ends (t = 0, t = T), from the primitive's own evaluation (not the pre-verdict's
    formulas)."""
    rates = []
    for t in (np.zeros(len(prim)), prim.duration):
        f = force(prim, t, limits.mass, limits.damping, limits.force_offset)
        fd = force_rate(prim, t, limits.mass, limits.damping)
        fn = np.linalg.norm(f, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            rates.append(
                (np.linalg.norm(fd, axis=1) / fn, np.linalg.norm(np.cross(f, fd), axis=1) / fn**2)
            )
    (b0, r0), (b1, r1) = rates
    return np.fmax(b0, b1), np.fmax(r0, r1)


@pytest.mark.parametrize("rate_check", RATE_CHECKS)
@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_end_rates_are_the_reference_s_on_large_random_batches(rate_check, seed):
    limits = dataclasses.replace(LIMITS, rate_check=rate_check)
    prim = generate(**realistic_candidates(np.random.default_rng(seed), 20_000, limits))
    ok = end_rate_ok(prim, limits)
    assert 0 < ok.sum() < len(prim)  # both verdicts met
    np.testing.assert_array_equal(_compiled(prim, limits), ok)
    # a shared start state (the planner's grid) gives the same as a repeated one
    same = dataclasses.replace(
        prim,
        p0=np.repeat(prim.p0[:1], len(prim), axis=0),
        v0=np.repeat(prim.v0[:1], len(prim), axis=0),
        a0=np.repeat(prim.a0[:1], len(prim), axis=0),
    )
    np.testing.assert_array_equal(_compiled(same, limits, shared=True), end_rate_ok(same, limits))


@pytest.mark.parametrize("rate_check", RATE_CHECKS)
def test_a_rejected_candidate_is_never_proven_by_the_checks(rate_check):
    """On realistic candidates: every one the pre-verdict rejects is infeasible or
    indeterminable by the full check (so leaving it out changes no choice), and its rate at
    an end truly exceeds ω by the rate check's measure."""
    limits = dataclasses.replace(LIMITS, rate_check=rate_check)
    prim = generate(**realistic_candidates(np.random.default_rng(7), 6_000, limits))
    ok = end_rate_ok(prim, limits)
    codes, _, _ = fused.check_primitive(prim, Environment(), limits, obstacles=False)
    rejected = np.flatnonzero(~ok)
    assert rejected.size > 100
    assert not np.any(codes[rejected] == Outcome.FEASIBLE)
    bound, roll_free = _end_rates(prim.take(rejected), limits)
    rate = bound if rate_check == "bound" else roll_free
    assert np.all(rate > limits.omega_max)


@pytest.mark.parametrize("rate_check", RATE_CHECKS)
def test_a_candidate_starting_too_fast_is_rejected_though_its_end_is_within(rate_check):
    """The start, t = 0, is an end too: a candidate whose initial jerk turns the thrust axis
    faster than ω is rejected however calm its end, and the check agrees it is unprovable."""
    limits = dataclasses.replace(LIMITS, rate_check=rate_check)
    prim = generate(**realistic_candidates(np.random.default_rng(4), 20_000, limits))
    ok = end_rate_ok(prim, limits)
    rates = {}
    for name, t in (("start", np.zeros(len(prim))), ("end", prim.duration)):
        f = force(prim, t, limits.mass, limits.damping, limits.force_offset)
        fd = force_rate(prim, t, limits.mass, limits.damping)
        fn = np.linalg.norm(f, axis=1)
        exact = np.linalg.norm(np.cross(f, fd), axis=1) / fn**2
        rates[name] = np.linalg.norm(fd, axis=1) / fn if rate_check == "bound" else exact
    w = limits.omega_max
    only_start = (rates["start"] > w * (1 + 1e-6)) & (rates["end"] < w * (1 - 1e-6))
    assert only_start.sum() > 50
    assert not np.any(ok[only_start])
    codes, _, _ = fused.check_primitive(prim.take(only_start), Environment(), limits,
                                        obstacles=False)  # fmt: skip
    assert not np.any(codes == Outcome.FEASIBLE)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.integers(1, 6).flatmap(_paths),
    omega=st.floats(0.3, 20.0),
    rate_check=st.sampled_from(RATE_CHECKS),
)
def test_the_pre_verdict_holds_against_the_primitive_s_own_end_rate(data, omega, rate_check):
    """Soundness under any start and end state: rejected ⇒ the rate at an end exceeds ω (the
    check would find the violation at its first or last node); accepted ⇒ neither end above
    ω beyond the slack; and no rejected candidate is proven feasible by the check."""
    p0, v0, a0, pf, vf, T = data
    prim = generate(p0, v0, a0, pf, vf, np.full_like(pf, np.nan), T)
    limits = FeasibilityConfig(omega_max=omega, rate_check=rate_check).resolve(HIPPO3)
    ok = end_rate_ok(prim, limits)
    np.testing.assert_array_equal(_compiled(prim, limits), ok)
    bound, roll_free = _end_rates(prim, limits)
    rate = bound if rate_check == "bound" else roll_free
    finite = np.isfinite(rate)
    assert np.all(rate[finite & ~ok] > omega)
    assert np.all(rate[finite & ok] <= omega * (1.0 + 1e-6))
    codes, _, _ = fused.check_primitive(prim, Environment(), limits, obstacles=False)
    assert not np.any(codes[~ok] == Outcome.FEASIBLE)


def test_a_step_from_rest_rejects_most_candidates_before_the_checks_and_chooses_the_same():
    """From rest most end states turn too fast; the planner gives them the pre-verdict and
    still chooses what checking every candidate would: the numpy reference picks the argmin
    of the candidates the full check proves, here recomputed without any pre-verdict."""
    from companion.planning.planner import Planner
    from tests.companion.planning.test_planner import at_rest, ring_prediction

    planner = Planner(HIPPO3, LIMITS)
    positions, normals, T = ring_prediction()
    plan = planner.plan(at_rest(), positions, normals, T)
    assert plan.counts["INFEASIBLE_END_RATE"] > 0
    goals = planner.last_goals
    assert goals is not None and plan.primitive is not None
    # every candidate the grid offers, checked in full (exhaustive, fresh limits)
    from companion.planning.goal_sampler import sample_goals

    start = at_rest()
    all_goals = sample_goals(positions, normals, T, start.position, planner.sampling,
                             planner.ring, planner.vehicle)  # fmt: skip
    prim = generate(start.position, start.velocity, start.acceleration, all_goals.position,
                    all_goals.velocity, all_goals.acceleration, all_goals.duration)  # fmt: skip
    codes, _, _ = fused.check_primitive(prim, planner.environment, planner.fresh_limits)
    safe = planner.stop_safe(all_goals)
    selection = planner.selection_cost(prim.cost, all_goals)
    feasible = np.flatnonzero((codes == Outcome.FEASIBLE) & safe)
    best = feasible[np.argmin(selection[feasible])]
    assert math.isclose(plan.cost, float(selection[best]), rel_tol=0.0, abs_tol=0.0)
    np.testing.assert_array_equal(plan.tip, all_goals.tip[best])
