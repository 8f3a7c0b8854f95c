"""Ring estimator: prediction accuracy, gating, re-acquisition, latency, the normal on S².

Scenarios use 15 Hz detections with 2 cm (per axis) position noise and 80 ms latency unless
stated; the ring's speed is 0.3 m/s. Accuracy figures are means over 30 seeds and were
measured on this code (numbers in each test's docstring).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from companion.estimation.detection_format import RingDetection
from companion.estimation.ring_estimator import (
    DetectionOutcome,
    NoTrackError,
    RingEstimator,
    RingEstimatorParams,
    TrackState,
    circular_flow,
    normal_flow,
    sphere_log,
    tangent_basis,
)
from companion.params import ConfigError

RATE = 15.0
NOISE = 0.02
LATENCY = 0.08
SPEED = 0.3
T0 = 1000.0
NORMAL_X = np.array([1.0, 0.0, 0.0])

Trajectory = Callable[[float], np.ndarray]


def line(t: float) -> np.ndarray:
    direction = np.array([0.6, 0.8, 0.0])
    return np.array([0.5, 1.0, 0.7]) + SPEED * (t - T0) * direction


CIRCLE_RADIUS = 0.5


def circle(t: float) -> np.ndarray:
    """Horizontal circle of radius 0.5 m about (1, 2, 0.7) at 0.3 m/s (0.6 rad/s)."""
    a = SPEED / CIRCLE_RADIUS * (t - T0)
    return np.array([1.0, 2.0, 0.7]) + CIRCLE_RADIUS * np.array([math.cos(a), math.sin(a), 0.0])


def det(stamp: float, position: np.ndarray, normal: np.ndarray = NORMAL_X, **kw) -> RingDetection:
    return RingDetection(stamp=stamp, position=position, normal=normal, **kw)


def noisy_detections(
    traj: Trajectory, duration: float, rng: np.random.Generator, start: float = T0
) -> list[RingDetection]:
    stamps = start + np.arange(0.0, duration + 1e-9, 1.0 / RATE)
    return [
        det(float(s), traj(float(s)) + rng.normal(0.0, NOISE, 3), seq=i)
        for i, s in enumerate(stamps)
    ]


def one_second_ahead(
    traj: Trajectory, params: RingEstimatorParams, seed: int, observe: float = 1.0
) -> tuple[float, float, float]:
    """(filter error, last-detection baseline error, NEES) of the 1-s-ahead prediction.

    Detections arrive LATENCY after their stamp; at ``now`` = first stamp + ``observe`` the
    estimator has what has arrived by then and predicts the ring at ``now`` + 1 s.
    """
    rng = np.random.default_rng(seed)
    start = T0 + rng.uniform(0.0, 1.0 / RATE)
    now = start + observe
    est = RingEstimator(params)
    last = None
    for d in noisy_detections(traj, observe, rng, start):
        if d.stamp + LATENCY > now:
            break
        est.add(d, now=d.stamp + LATENCY)
        last = d
    assert last is not None and est.state(now) is TrackState.CONFIRMED
    truth = traj(now + 1.0)
    pred = est.predict([now + 1.0])
    err = pred.positions[0] - truth
    nees = float(err @ np.linalg.solve(pred.covariances[0], err))
    return float(np.linalg.norm(err)), float(np.linalg.norm(last.position - truth)), nees


def errors(traj: Trajectory, params: RingEstimatorParams, observe: float = 1.0) -> np.ndarray:
    return np.array([one_second_ahead(traj, params, seed, observe) for seed in range(30)])


# ---------------------------------------------------------------------------- parameters

CV = RingEstimatorParams(motion_model="constant_velocity")


def test_params_defaults_and_toml_table() -> None:
    p = RingEstimatorParams.from_mapping({"motion_model": "circular", "position_std": 0.01})
    assert p.motion_model == "circular" and p.position_std == 0.01 and p.state_dim == 9
    assert RingEstimatorParams().motion_model == "circular"  # contains the line (Ω = 0)
    assert RingEstimatorParams().state_dim == 9
    assert CV.state_dim == 6
    assert 20.0 < RingEstimatorParams().gate_threshold < 21.0  # chi²(5) at 0.999


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"position_std": 0.0}, "ring_estimator.position_std"),
        ({"lost_timeout": -1.0}, "ring_estimator.lost_timeout"),
        ({"gate_probability": 1.0}, "ring_estimator.gate_probability"),
        ({"confirm_after_hits": 0}, "ring_estimator.confirm_after_hits"),
        ({"motion_model": "spline"}, "ring_estimator.motion_model"),
        ({"max_latncy": 0.2}, "ring_estimator.max_latncy"),
        ({"normal_std": float("nan")}, "ring_estimator.normal_std"),
    ],
)
def test_params_reject_bad_values_naming_the_key(table: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        RingEstimatorParams.from_mapping(table)


# ---------------------------------------------------------------------------- model maths


def test_circular_flow_matches_numerical_integration() -> None:
    rng = np.random.default_rng(1)
    states = rng.normal(size=(4, 9))
    states[0, 6:9] = 1e-5 * rng.normal(size=3)  # nearly straight: series branch
    dts = np.array([0.05, 0.7, 2.0])

    def rhs(_t: float, s: np.ndarray) -> np.ndarray:
        return np.concatenate([s[3:6], np.cross(s[6:9], s[3:6]), np.zeros(3)])

    flow = circular_flow(states, dts)  # (3, 4, 9)
    for m, s in enumerate(states):
        sol = solve_ivp(rhs, (0.0, dts[-1]), s, t_eval=dts, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(flow[:, m, :], sol.y.T, atol=1e-8)
    # no turn: exactly constant velocity
    straight = states[:1].copy()
    straight[0, 6:9] = 0.0
    out = circular_flow(straight, dts)[:, 0]
    np.testing.assert_allclose(out[:, 0:3], straight[0, 0:3] + dts[:, None] * straight[0, 3:6])


def _exp(n: np.ndarray, w: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(w)
    return n if a == 0 else math.cos(a) * n + math.sin(a) * w / a


def test_normal_flow_is_exact_and_its_transition_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    basis = tangent_basis(n)
    u = basis @ np.array([0.4, -0.3])  # 0.5 rad/s
    dt = np.array([0.0, 0.3, 1.5])
    normals, rates, bases, f = normal_flow(n, u, basis, dt)
    # great circle at constant rate, unit norm, tangent rate, orthonormal tangent bases
    angle = np.array([np.linalg.norm(sphere_log(n, m)) for m in normals])
    np.testing.assert_allclose(angle, 0.5 * dt, atol=1e-12)
    # (u and its norm come through BLAS, whose rounding is the CPU kernel's: 1e-12, not ulps)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ki,ki->k", normals, rates), 0.0, atol=1e-12)
    for k in range(3):
        np.testing.assert_allclose(bases[k].T @ bases[k], np.eye(2), atol=1e-12)
        np.testing.assert_allclose(normals[k] @ bases[k], 0.0, atol=1e-12)
    # linearised error transition against perturbed exact flows
    eps = 1e-6
    for i in range(4):
        delta = np.zeros(4)
        delta[i] = eps
        n_p = _exp(n, basis @ delta[0:2])
        u_p = u + basis @ delta[2:4]
        # move the perturbed rate to the perturbed point (parallel transport, first order)
        u_p = u_p - (u_p @ n_p) * n_p
        b_p = np.linalg.qr(basis - np.outer(n_p, n_p @ basis))[0]
        b_p *= np.sign(np.diag(b_p.T @ basis))
        np_k, up_k, _, _ = normal_flow(n_p, u_p, b_p, dt)
        for k in (1, 2):
            d_theta = bases[k].T @ sphere_log(normals[k], np_k[k])
            d_rate = bases[k].T @ (up_k[k] - rates[k])
            np.testing.assert_allclose(
                np.concatenate([d_theta, d_rate]) / eps, f[k][:, i], atol=2e-4
            )


# ---------------------------------------------------------------------------- prediction


def test_line_one_second_ahead_after_one_second() -> None:
    """Line, CV model, after 1 s: measured mean 0.064 m, p95 0.099 m, max 0.11 m.

    Last detection + no motion: mean 0.34 m (the ring moves 0.3 m/s × 1.08 s meanwhile).
    NEES mean 0.49 (the default process noise is sized for turning rings: conservative here).
    """
    e = errors(line, CV)
    assert e[:, 0].mean() < 0.09
    assert np.percentile(e[:, 0], 95) < 0.14
    assert e[:, 1].mean() > 0.3
    assert e[:, 0].mean() < 0.3 * e[:, 1].mean()
    assert e[:, 2].mean() < 3.0  # predicted covariance not overconfident (NEES, 3 dof)


def test_circle_one_second_ahead_after_one_second() -> None:
    """Circle r = 0.5 m (0.6 rad/s), CV model, after 1 s: measured mean 0.192 m, p95 0.24 m.

    Baseline 0.335 m. One second of data hardly resolves the curvature (the centripetal
    0.18 m/s² moves the ring 6 cm in 0.8 s against 2 cm noise): the CV error is mostly the
    tangent extrapolation's; the circular model gets 0.154 m mean (p95 0.25 m) after 1 s.
    """
    e = errors(circle, CV)
    assert e[:, 0].mean() < 0.23
    assert np.percentile(e[:, 0], 95) < 0.28
    assert e[:, 0].mean() < 0.7 * e[:, 1].mean()


CIRCULAR = RingEstimatorParams(motion_model="circular", acceleration_noise=0.03)


def test_circular_model_pays_off_on_the_circle_after_three_seconds() -> None:
    """After 3 s on the circle: circular model mean 0.066 m (p95 0.12 m) vs CV 0.184 m
    (CA 0.175 m).

    This is why the non-linear (unscented) circular model exists; on the line it is as good
    as CV (0.050 m; CV 0.06 m).
    """
    circ = errors(circle, CIRCULAR, observe=3.0)
    cv = errors(circle, CV, observe=3.0)
    assert circ[:, 0].mean() < 0.09
    assert cv[:, 0].mean() > 0.15
    assert circ[:, 0].mean() < 0.5 * cv[:, 0].mean()
    assert circ[:, 2].mean() < 3.0
    straight = errors(line, CIRCULAR, observe=3.0)
    assert straight[:, 0].mean() < 0.06


@pytest.mark.parametrize("model", ["constant_velocity", "constant_acceleration", "circular"])
def test_predict_is_batched_and_does_not_mutate(model: str) -> None:
    est = RingEstimator(RingEstimatorParams(motion_model=model))  # type: ignore[arg-type]
    twin = RingEstimator(RingEstimatorParams(motion_model=model))  # type: ignore[arg-type]
    rng = np.random.default_rng(3)
    dets = noisy_detections(circle, 1.5, rng)
    for d in dets[:-1]:
        est.add(d)
        twin.add(d)
    times = est.time + np.linspace(0.0, 2.0, 41)  # type: ignore[operator]
    first = est.predict(times)
    second = est.predict(times)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    assert first.positions.shape == (41, 3) and first.covariances.shape == (41, 3, 3)
    assert first.normals.shape == (41, 3) and first.normal_covariances.shape == (41, 3, 3)
    # batched equals one at a time
    single = est.predict(times[17:18])
    np.testing.assert_allclose(single.positions[0], first.positions[17], atol=1e-12)
    np.testing.assert_allclose(single.covariances[0], first.covariances[17], atol=1e-12)
    # covariances are symmetric PSD and grow with the horizon
    eig = np.linalg.eigvalsh(first.covariances)
    assert np.all(eig > 0)
    assert np.all(np.diff(np.trace(first.covariances, axis1=1, axis2=2)) > 0)
    # predicting did not change the filter: the next update is identical to the twin's
    est.add(dets[-1])
    twin.add(dets[-1])
    for a, b in zip(est.predict(times), twin.predict(times)):
        np.testing.assert_array_equal(a, b)


def test_predict_at_the_filter_time_is_the_posterior_and_times_are_validated() -> None:
    est = RingEstimator()
    with pytest.raises(NoTrackError):
        est.predict([T0])
    est.add(det(T0, np.array([1.0, 2.0, 0.5])))
    pred = est.predict(T0)  # a scalar is one time
    np.testing.assert_allclose(pred.positions[0], [1.0, 2.0, 0.5])
    np.testing.assert_allclose(pred.covariances[0], NOISE**2 * np.eye(3), atol=1e-12 * NOISE**2)
    np.testing.assert_allclose(pred.normals[0], NORMAL_X)
    with pytest.raises(ValueError, match="finite"):
        est.predict([T0, math.nan])
    with pytest.raises(ValueError, match="1-D"):
        est.predict([[T0]])
    with pytest.raises(TypeError, match="RingDetection"):
        est.add((T0, [0, 0, 0]))  # type: ignore[arg-type]


def test_detection_covariance_is_used_when_given() -> None:
    base = [det(T0 + i / RATE, np.zeros(3)) for i in range(5)]
    moved = np.array([0.1, 0.0, 0.0])
    results = []
    for var in (1e-4, 1e-2):
        est = RingEstimator()
        for d in base:
            est.add(d)
        est.add(det(T0 + 5 / RATE, moved, covariance=var * np.eye(3)))
        results.append(est.predict(T0 + 5 / RATE).positions[0, 0])
    assert results[0] > 3 * results[1] > 0  # the precise detection pulls harder


# ---------------------------------------------------------------------------- gating


def _run(
    dets: list[RingDetection], params: RingEstimatorParams | None = None
) -> tuple[RingEstimator, list[DetectionOutcome]]:
    est = RingEstimator(params)
    return est, [est.add(d, now=d.stamp + LATENCY) for d in dets]


def test_outliers_do_not_pull_the_estimate() -> None:
    """10 % of detections 0.5 m off (random direction) over 6 s on the line.

    Measured (5 seeds): all outliers gated, no good detection rejected, final error 1.6–2.3 cm,
    at most 2.3 mm from the run that got the true detections instead of the outliers.
    """
    worst_shift = 0.0
    for seed in range(5):
        rng = np.random.default_rng(100 + seed)
        clean = noisy_detections(line, 6.0, rng)
        dirty = list(clean)
        bad = rng.choice(np.arange(10, len(clean)), size=len(clean) // 10, replace=False)
        for i in bad:
            off = rng.normal(size=3)
            d = clean[i]
            dirty[i] = det(d.stamp, d.position + 0.5 * off / np.linalg.norm(off), seq=d.seq)
        est_c, _ = _run(clean)
        est_d, outcomes = _run(dirty)
        assert est_d.track_id == 1
        rejected = {i for i, o in enumerate(outcomes) if o is DetectionOutcome.OUTLIER}
        assert rejected == set(bad.tolist())
        t = dirty[-1].stamp
        p_d, p_c = est_d.predict(t).positions[0], est_c.predict(t).positions[0]
        assert np.linalg.norm(p_d - line(t)) < 0.03
        worst_shift = max(worst_shift, float(np.linalg.norm(p_d - p_c)))
        assert est_d.counts["outlier"] == len(bad)
        assert est_d.state(t + LATENCY) is TrackState.CONFIRMED
    assert worst_shift < 0.005


def test_moved_ring_is_reacquired_within_one_second() -> None:
    """Static ring at A for 2 s, then at B 0.6 m away (moving on at 0.3 m/s).

    Measured (20 seeds): re-initialised after 5 rejections, CONFIRMED and within 5 cm of the
    truth 0.48–0.61 s after the move (by receive time).
    """
    rng = np.random.default_rng(7)
    a = np.array([1.0, 1.0, 0.6])
    b = a + np.array([0.0, 0.6, 0.0])
    move = T0 + 2.0

    def truth(t: float) -> np.ndarray:
        return a if t < move else b + SPEED * (t - move) * np.array([1.0, 0.0, 0.0])

    est = RingEstimator()
    reacquired = None
    for d in noisy_detections(truth, 4.0, rng):
        now = d.stamp + LATENCY
        est.add(d, now=now)
        if d.stamp < move:
            assert est.track_id == 1
            continue
        good = np.linalg.norm(est.predict(now).positions[0] - truth(now)) < 0.05
        if reacquired is None and good and est.state(now) is TrackState.CONFIRMED:
            reacquired = now - move
    assert est.track_id == 2
    assert est.counts["reinitialised"] == 1
    assert reacquired is not None and reacquired < 1.0


def test_track_states_none_tentative_confirmed_lost() -> None:
    est = RingEstimator(RingEstimatorParams(confirm_after_hits=3, lost_timeout=1.0))
    assert est.state(T0) is TrackState.NONE and est.track_id == 0 and est.time is None
    p = np.array([1.0, 1.0, 1.0])
    assert est.add(det(T0, p)) is DetectionOutcome.INITIALISED
    assert est.state(T0) is TrackState.TENTATIVE
    assert est.add(det(T0 + 0.1, p)) is DetectionOutcome.ACCEPTED
    assert est.state(T0 + 0.1) is TrackState.TENTATIVE
    est.add(det(T0 + 0.2, p))
    assert est.state(T0 + 0.2) is TrackState.CONFIRMED
    assert est.state(T0 + 1.1) is TrackState.CONFIRMED
    assert est.state(T0 + 1.3) is TrackState.LOST
    assert est.predict(T0 + 1.3).positions.shape == (1, 3)  # still predicts when lost
    # the next detection after the timeout starts a fresh track
    assert est.add(det(T0 + 2.0, p + 1.0)) is DetectionOutcome.INITIALISED
    assert est.track_id == 2 and est.state(T0 + 2.0) is TrackState.TENTATIVE
    est.reset()
    assert est.state(T0 + 2.0) is TrackState.NONE


# ---------------------------------------------------------------------------- latency


def test_out_of_order_detections_equal_in_order() -> None:
    """Latencies uniform in 30–250 ms reorder arrivals; 10 % outliers exercise re-gating."""
    for params in (RingEstimatorParams(), CIRCULAR):
        rng = np.random.default_rng(11)
        dets = noisy_detections(circle, 4.0, rng)
        for i in rng.choice(np.arange(5, len(dets)), size=6, replace=False):
            off = np.array([0.5, 0.0, 0.0])
            dets[i] = det(dets[i].stamp, dets[i].position + off, seq=dets[i].seq)
        arrival = np.array([d.stamp for d in dets]) + rng.uniform(0.03, 0.25, len(dets))
        in_order = RingEstimator(params)
        shuffled = RingEstimator(params)
        for d, t in zip(dets, arrival):
            in_order.add(d, now=t)
        for i in np.argsort(arrival):
            shuffled.add(dets[i], now=arrival[i])
        assert shuffled.counts["out_of_order"] > 10
        assert shuffled.counts["replayed"] > 10
        times = dets[-1].stamp + np.array([0.0, 0.5, 1.0])
        for a, b in zip(in_order.predict(times), shuffled.predict(times)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
        for key in ("accepted", "outlier", "initialised", "reinitialised", "stale"):
            assert in_order.counts[key] == shuffled.counts[key], key
        assert in_order.counts["outlier"] == 6


def test_stale_and_duplicate_detections_are_dropped_and_counted() -> None:
    est = RingEstimator(RingEstimatorParams(max_latency=0.5))
    p = np.array([1.0, 1.0, 1.0])
    for i in range(10):
        est.add(det(T0 + 0.1 * i, p, seq=i), now=T0 + 0.1 * i + 0.05)
    before = est.predict(T0 + 1.0)
    # older than max_latency against the receive time
    assert est.add(det(T0 + 0.85, p + 0.01, seq=99), now=T0 + 1.4) is DetectionOutcome.STALE
    # older than max_latency before the newest detection
    assert est.add(det(T0 + 0.3, p + 0.01, seq=98)) is DetectionOutcome.STALE
    assert est.add(det(T0 + 0.9, p, seq=9)) is DetectionOutcome.DUPLICATE
    after = est.predict(T0 + 1.0)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)
    assert est.counts["stale"] == 2 and est.counts["duplicate"] == 1
    # inside the window an out-of-sequence detection is still fused
    assert est.add(det(T0 + 0.55, p, seq=97), now=T0 + 0.95) is DetectionOutcome.ACCEPTED
    assert est.counts["out_of_order"] == 1


# ---------------------------------------------------------------------------- the normal


def _rotating_normal(rate_deg: float, axis: np.ndarray, n0: np.ndarray) -> Trajectory:
    axis = axis / np.linalg.norm(axis)

    def normal(t: float) -> np.ndarray:
        a = math.radians(rate_deg) * (t - T0)
        return (
            n0 * math.cos(a)
            + np.cross(axis, n0) * math.sin(a)
            + axis * (axis @ n0) * (1 - math.cos(a))
        )

    return normal


@pytest.mark.parametrize(
    ("axis", "n0"),
    [
        (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])),  # yawing ring, horizontal normal
        (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.6, 0.8])),  # rolling through the vertical
    ],
)
def test_normal_stays_unit_and_follows_30_deg_per_s(axis: np.ndarray, n0: np.ndarray) -> None:
    """Normal noise 0.05 rad per tangent axis; detections flip the normal's sign at random.

    Measured over 20 seeds after 2 s (default normal_acceleration_noise 0.1): error at now
    mean 1.2–1.3° (max 3.4°), 0.5 s ahead mean 2.0–2.4° (max 5.1°).
    """
    truth = _rotating_normal(30.0, axis, n0)
    errs_now: list[float] = []
    errs_ahead: list[float] = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        est = RingEstimator()
        stamps = T0 + np.arange(0.0, 2.0, 1.0 / RATE)
        for i, s in enumerate(stamps):
            n = truth(s)
            noisy = n + rng.normal(0.0, 0.05, 3)
            noisy -= (noisy - n) @ n * n  # tangent noise
            normal = rng.choice([-1.0, 1.0]) * noisy / np.linalg.norm(noisy)
            d = det(float(s), np.array([1.0, 2.0, 0.7]), normal, seq=i)
            now = s + LATENCY
            assert est.add(d, now=now) is not DetectionOutcome.OUTLIER
            pred = est.predict(now + np.array([0.0, 0.5, 1.0]))
            np.testing.assert_allclose(np.linalg.norm(pred.normals, axis=1), 1.0, atol=1e-12)
            assert pred.normals[0] @ d.normal > 0  # the reported side is the latest detection's
            # the normal's covariance lives in the tangent plane
            tangent = pred.normal_covariances @ pred.normals[..., None]
            np.testing.assert_allclose(tangent, 0.0, atol=1e-12)
        for ahead, errs in ((0.0, errs_now), (0.5, errs_ahead)):
            c = abs(float(pred.normals[int(ahead * 2)] @ truth(now + ahead)))
            errs.append(math.degrees(math.acos(min(1.0, c))))
        assert est.track_id == 1 and est.counts["outlier"] == 0
    assert np.mean(errs_now) < 2.0 and max(errs_now) < 4.0
    assert np.mean(errs_ahead) < 3.5 and max(errs_ahead) < 6.0


# ---------------------------------------------------------------------------- robustness

unit_vectors = (
    st.tuples(*(st.floats(-1.0, 1.0),) * 3)
    .filter(lambda v: 0.1 < math.hypot(*v))
    .map(lambda v: np.array(v) / np.linalg.norm(v))
)
detections = st.builds(
    lambda dt, p, n, var, std, seq: det(
        T0 + dt,
        np.array(p),
        n,
        covariance=None if var is None else var * np.eye(3),
        normal_std=std,
        seq=seq,
    ),
    st.floats(0.0, 3.0),
    st.tuples(*(st.floats(-5.0, 5.0),) * 3),
    unit_vectors,
    st.none() | st.floats(0.0, 1.0),
    st.none() | st.floats(1e-3, math.pi),
    st.integers(0, 5),
)


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(["constant_velocity", "constant_acceleration", "circular"]),
    st.lists(detections, min_size=1, max_size=25),
)
def test_any_detection_sequence_keeps_the_state_sane(model: str, dets: list) -> None:
    est = RingEstimator(RingEstimatorParams(motion_model=model))  # type: ignore[arg-type]
    for d in dets:
        outcome = est.add(d)
        assert isinstance(outcome, DetectionOutcome)
    assert est.time is not None
    pred = est.predict(est.time + np.array([-0.2, 0.0, 0.5, 2.0]))
    for arr in pred:
        assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(np.linalg.norm(pred.normals, axis=1), 1.0, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(pred.covariances) > 0)
    assert np.all(np.linalg.eigvalsh(pred.normal_covariances) > -1e-12)
    total = sum(v for k, v in est.counts.items() if k not in ("out_of_order", "replayed"))
    assert total == len(dets)
