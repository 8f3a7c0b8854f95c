"""The ring's pose from markers in rendered frames: accuracy, covariance, refusals.

The frames come from the stand-in's renderer (``sitl.sensors.rendering``) through the
shipped camera and layout; ``hippo analyse detection`` measures the same over the whole
envelope with more frames (docs/design.md §14).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cv2")  # the vision extra (CI installs it)

from companion.estimation.detection_format import FRAME_CAMERA, decode, encode
from companion.vision.ring_pose import (
    NO_MARKERS,
    OK,
    OPTICAL_TO_FRD,
    TOO_FEW_MARKERS,
)
from sitl.analysis.detection import (
    LOOKING_EAST,
    nees_band,
    simulated_setup,
    summarise,
    trial,
)


@pytest.fixture(scope="module")
def setup():
    import cv2

    cv2.setNumThreads(1)
    return simulated_setup()


def test_at_one_metre_the_pose_is_within_a_centimetre_and_two_degrees_up_to_60_degrees(setup):
    renderer, estimator = setup
    rng = np.random.default_rng(11)
    trials = [
        trial(renderer, estimator, 1.0, math.radians(angle), rng)
        for angle in (0.0, 20.0, 40.0, 60.0)
        for _ in range(8)
    ]
    figures = summarise(trials)
    assert figures["with_pose"] == len(trials)
    assert figures["position_error_max_mm"] <= 10.0
    assert figures["angle_error_max_deg"] <= 2.0
    assert figures["position_error_median_mm"] <= 2.0


def test_the_position_covariance_is_consistent_over_the_envelope(setup):
    renderer, estimator = setup
    rng = np.random.default_rng(5)
    trials = [
        trial(renderer, estimator, distance, math.radians(angle), rng)
        for distance in (0.5, 1.0, 1.5, 2.0, 2.5)
        for angle in (0.0, 30.0, 60.0)
        for _ in range(6)
    ]
    figures = summarise(trials)
    assert figures["decoded_share"] >= 0.9
    low, high = nees_band(figures["with_pose"], level=0.999)  # 90 frames: a wide band
    assert low <= figures["nees_mean"] <= high, figures
    assert 0.85 <= figures["nees_inside_95"] <= 1.0


def test_the_detection_is_in_camera_frd_and_survives_the_datagram(setup):
    renderer, estimator = setup
    rng = np.random.default_rng(2)
    camera = np.array([1.0, 0.5, 0.75])
    ring = camera + np.array([0.1, 1.2, -0.05])  # 1.2 m east, a little south and up
    normal = np.array([0.0, 1.0, 0.0])
    result = estimator.process(renderer.render(camera, LOOKING_EAST, ring, normal, rng))
    assert result.outcome == OK and result.pose is not None
    detection = result.pose.detection(stamp=123.5, seq=9)
    assert detection.frame == FRAME_CAMERA
    # FRD: 1.2 m forward, 0.1 m north = to the left (y < 0), 0.05 m up (z < 0)
    np.testing.assert_allclose(detection.position, [1.2, -0.1, -0.05], atol=3e-3)
    np.testing.assert_allclose(detection.normal, [1.0, 0.0, 0.0], atol=0.02)
    back = decode(encode(detection))
    assert back.frame == FRAME_CAMERA and back.stamp == 123.5 and back.seq == 9
    assert back.normal_std is not None and 0 < back.normal_std < 0.05
    assert np.all(np.linalg.eigvalsh(back.covariance) > 0)
    np.testing.assert_allclose(OPTICAL_TO_FRD @ [0, 0, 1], [1, 0, 0])  # optical z = forward


def test_frames_without_enough_markers_are_refused_with_the_reason(setup):
    renderer, estimator = setup
    rng = np.random.default_rng(3)
    camera = np.array([1.0, 0.5, 0.75])
    water = renderer.render(camera, LOOKING_EAST, None, None, rng)
    assert estimator.process(water).outcome == NO_MARKERS
    # close up and turned away: only part of the layout in view
    ring = camera + np.array([-0.45, 0.45, 0.3])
    result = estimator.process(renderer.render(camera, LOOKING_EAST, ring, [0, 1.0, 0], rng))
    assert result.outcome in (TOO_FEW_MARKERS, NO_MARKERS) and len(result.marker_ids) <= 1
    with pytest.raises(ValueError, match="calibration 640x480"):
        estimator.process(water[:240])
