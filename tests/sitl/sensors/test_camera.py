"""Simulated camera: visibility geometry, noise statistics, scheduling, UDP datagrams."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from companion.estimation.detection_format import decode
from companion.model import rotations
from companion.params import ConfigError, section_from_mapping
from sitl.sensors.camera import (
    CameraParams,
    SimulatedCamera,
    Visibility,
    observe,
    parse_detection_url,
)
from sitl.simulation.scenario import load_scenario
from sitl.vehicle.dynamics import VehicleState
from sitl.vehicle.world import World

EXACT = CameraParams(
    position_noise_std=0.0,
    range_noise_slope=0.0,
    normal_noise_std=0.0,
    dropout_probability=0.0,
    outlier_probability=0.0,
)
EYE = np.eye(3)


def _yaw(angle: float) -> np.ndarray:
    return rotations.to_rotation_matrix([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _obs(params, ring, normal=(1.0, 0.0, 0.0), rotation=EYE, seed=0):
    return observe(
        params,
        np.zeros(3),
        rotation,
        np.array(ring, dtype=float),
        np.array(normal, dtype=float),
        np.random.default_rng(seed),
    )


def test_ring_ahead_is_seen_exactly_and_normal_points_away():
    for normal in ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)):
        obs = _obs(EXACT, (1.5, 0.1, -0.1), normal)
        assert obs.visibility is Visibility.DETECTED
        np.testing.assert_allclose(obs.position, [1.5, 0.1, -0.1])
        np.testing.assert_allclose(obs.normal, [1.0, 0.0, 0.0])
        assert obs.covariance is not None and np.all(np.linalg.eigvalsh(obs.covariance) > 0)


@pytest.mark.parametrize(
    ("ring", "normal", "expected"),
    [
        ((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0), Visibility.OUT_OF_FOV),  # behind
        ((4.0, 0.0, 0.0), (1.0, 0.0, 0.0), Visibility.OUT_OF_RANGE),  # too far
        ((0.05, 0.0, 0.0), (1.0, 0.0, 0.0), Visibility.OUT_OF_RANGE),  # too close
        ((1.0, math.tan(math.radians(45)), 0.0), (1.0, 0.0, 0.0), Visibility.OUT_OF_FOV),
        ((1.0, math.tan(math.radians(35)), 0.0), (1.0, 0.0, 0.0), Visibility.DETECTED),
        ((1.0, 0.0, math.tan(math.radians(35))), (1.0, 0.0, 0.0), Visibility.OUT_OF_FOV),
        ((1.0, 0.0, math.tan(math.radians(25))), (1.0, 0.0, 0.0), Visibility.DETECTED),
        ((1.5, 0.0, 0.0), (0.0, 1.0, 0.0), Visibility.EDGE_ON),
        ((1.5, 0.0, 0.0), (math.cos(1.3), math.sin(1.3), 0.0), Visibility.DETECTED),
    ],
)
def test_field_of_view_range_and_edge_on(ring, normal, expected):
    assert _obs(EXACT, ring, normal).visibility is expected


def test_view_follows_the_vehicle_attitude_through_vertical():
    # nose straight down (pitch -90 deg about y maps body x to world +z)
    q_down = [math.cos(-math.pi / 4), 0.0, math.sin(-math.pi / 4), 0.0]
    down = rotations.to_rotation_matrix(q_down)
    assert _obs(EXACT, (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), down).visibility is Visibility.DETECTED
    assert _obs(EXACT, (1.0, 0.0, 0.0), (1.0, 0.0, 0.0), down).visibility is Visibility.OUT_OF_FOV
    yawed = _yaw(math.pi / 2)  # facing east
    assert _obs(EXACT, (0.0, 1.5, 0.0), (0.0, 1.0, 0.0), yawed).visibility is Visibility.DETECTED
    assert _obs(EXACT, (1.5, 0.0, 0.0), (1.0, 0.0, 0.0), yawed).visibility is Visibility.OUT_OF_FOV


def test_noise_statistics_match_the_parameters():
    params = CameraParams(
        position_noise_std=0.02,
        range_noise_slope=0.01,
        normal_noise_std=0.05,
        dropout_probability=0.0,
        outlier_probability=0.0,
    )
    rng = np.random.default_rng(1)
    ring = np.array([2.0, 0.0, 0.0])
    samples = [
        observe(params, np.zeros(3), EYE, ring, np.array([1.0, 0, 0]), rng) for _ in range(3000)
    ]
    pos = np.array([s.position for s in samples])  # (N, 3)
    sigma = 0.02 + 0.01 * 2.0
    np.testing.assert_allclose(pos.mean(axis=0), ring, atol=4 * sigma / math.sqrt(3000))
    np.testing.assert_allclose(pos.std(axis=0), sigma, rtol=0.06)
    np.testing.assert_allclose(samples[0].covariance, np.eye(3) * sigma**2)
    tilt = np.array([math.acos(min(1.0, s.normal[0])) for s in samples])
    # the tilt magnitude of a 2-D Gaussian with std s is Rayleigh: mean s * sqrt(pi/2)
    assert abs(tilt.mean() - 0.05 * math.sqrt(math.pi / 2)) < 0.004
    assert np.allclose(np.linalg.norm([s.normal for s in samples], axis=1), 1.0)


def test_dropouts_and_outliers_happen_at_their_rates():
    params = CameraParams(dropout_probability=0.2, outlier_probability=0.1, outlier_std=1.0)
    rng = np.random.default_rng(2)
    n = 4000
    kinds = [
        observe(params, np.zeros(3), EYE, np.array([1.5, 0, 0]), np.array([1.0, 0, 0]), rng)
        for _ in range(n)
    ]
    dropped = sum(k.visibility is Visibility.DROPPED for k in kinds) / n
    outliers = sum(k.visibility is Visibility.OUTLIER for k in kinds) / n
    assert abs(dropped - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    assert abs(outliers - 0.8 * 0.1) < 4 * math.sqrt(0.08 * 0.92 / n)
    far = [k for k in kinds if k.visibility is Visibility.OUTLIER]
    assert np.median([np.linalg.norm(k.position - [1.5, 0, 0]) for k in far]) > 0.5


def test_params_validate_and_load_from_toml_table():
    with pytest.raises(ConfigError, match=r"sitl\.camera\.rate"):
        CameraParams(rate=0.0)
    with pytest.raises(ConfigError, match="dropout_probability"):
        CameraParams(dropout_probability=1.5)
    with pytest.raises(ConfigError, match="min_range"):
        CameraParams(min_range=3.0, max_range=2.0)
    p = section_from_mapping(CameraParams, {"rate": 30, "latency": 0.1}, "sitl.camera")
    assert p.rate == 30.0 and p.latency == 0.1
    with pytest.raises(ConfigError, match="did you mean"):
        section_from_mapping(CameraParams, {"rat": 30}, "sitl.camera")


def test_detection_url():
    assert parse_detection_url("udp://127.0.0.1:5005") == ("127.0.0.1", 5005)
    for bad in ("udpout://127.0.0.1:5", "udp://127.0.0.1", "127.0.0.1:5", "udp://h:0"):
        with pytest.raises(ValueError, match="detection URL"):
            parse_detection_url(bad)


@pytest.fixture
def receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    yield sock
    sock.close()


def _drain(sock: socket.socket) -> list[bytes]:
    sock.settimeout(0.05)
    out = []
    while True:
        try:
            out.append(sock.recv(4096))
        except TimeoutError:
            return out


def test_camera_sends_decodable_datagrams_at_rate_with_latency(receiver):
    scenario = load_scenario("static")
    world = World(scenario.environment, scenario.ring, scenario.catch)
    state = VehicleState.at_rest(scenario.start.position, scenario.start.quaternion)
    params = CameraParams(rate=15.0, latency=0.1, dropout_probability=0.0, outlier_probability=0.0)
    origin = 1_700_000_000.0
    with SimulatedCamera(params, receiver.getsockname(), origin) as camera:
        t = 0.0
        for _ in range(2000):  # 2 s of vehicle time in 1 ms steps
            t += 0.001
            camera.update(t, state, world)
        datagrams = _drain(receiver)
        assert camera.counters.frames == 30
        assert camera.counters.by_visibility == {"detected": 30}
    detections = [decode(d) for d in datagrams]
    # frames captured in the last 0.1 s are still in the latency queue
    assert len(detections) == 29
    stamps = np.array([d.stamp for d in detections]) - origin
    np.testing.assert_allclose(np.diff(stamps), 1 / 15, atol=1.5e-3)
    assert stamps.max() <= t - params.latency + 1e-9
    assert [d.seq for d in detections] == list(range(29))
    ring = np.array([1.0, 2.5, 0.75])
    for d in detections:
        assert np.linalg.norm(d.position - ring) < 0.2
        assert d.normal @ np.array([0.0, 1.0, 0.0]) > 0.95  # approach direction: away from us


def test_camera_without_a_visible_ring_sends_nothing(receiver):
    scenario = load_scenario("static")
    world = World(scenario.environment, scenario.ring, scenario.catch)
    facing_away = VehicleState.at_rest(scenario.start.position, [0.7071, 0.0, 0.0, -0.7071])
    with SimulatedCamera(CameraParams(latency=0.0), receiver.getsockname(), 0.0) as camera:
        for k in range(1000):
            camera.update(k * 0.001, facing_away, world)
        assert camera.counters.frames == 15
        assert camera.counters.by_visibility == {"out_of_fov": 15}
        no_ring = World(scenario.environment, None, scenario.catch)
        camera.update(1.5, facing_away, no_ring)
        assert camera.counters.by_visibility["no_ring"] == 1
    assert _drain(receiver) == []


def test_deliver_callback_gets_the_detections_after_the_latency_without_a_socket():
    scenario = load_scenario("static")
    world = World(scenario.environment, scenario.ring, scenario.catch)
    state = VehicleState.at_rest(scenario.start.position, scenario.start.quaternion)
    got: list[tuple[float, object]] = []
    now = [0.0]
    params = CameraParams(latency=0.08, dropout_probability=0.0, outlier_probability=0.0)
    camera = SimulatedCamera(params, None, 100.0, deliver=lambda d: got.append((now[0], d)))
    for k in range(1000):
        now[0] = k * 0.001
        camera.update(now[0], state, world)
    camera.close()
    assert camera.counters.frames == 15 and len(got) == camera.counters.sent > 0
    for received, detection in got:
        assert received - (detection.stamp - 100.0) == pytest.approx(0.08, abs=1.5e-3)
    with pytest.raises(ValueError, match="exactly one of destination and deliver"):
        SimulatedCamera(params, None, 0.0)
