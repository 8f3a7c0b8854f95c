"""Rendered frames put the markers where the camera model projects them."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cv2")  # the vision extra (CI installs it)

from companion.vision.camera_model import CameraIntrinsics
from companion.vision.markers import load_layout
from companion.vision.ring_pose import RingPoseEstimator
from sitl.analysis.detection import LOOKING_EAST, simulated_setup
from sitl.sensors.rendering import RenderParams, RingRenderer, face_rotation

CAMERA = np.array([1.0, 0.5, 0.75])
EAST = np.array([0.0, 1.0, 0.0])
SHARP = RenderParams(blur_sigma=0.0, noise_std=0.0, background_pattern=0.0, background_gradient=0.0)


@pytest.fixture(scope="module")
def pinhole():
    intrinsics = CameraIntrinsics.from_fov(640, 480, 2 * math.atan(320 / 400))
    return RingRenderer(intrinsics, load_layout(), 0.2, 0.25, SHARP)


@pytest.mark.parametrize("distance", [0.7, 1.0, 1.6])  # texture levels 0, 1 and 2
def test_a_marker_edge_lands_on_its_projected_column_to_a_twentieth_of_a_pixel(pinhole, distance):
    frame = pinhole.render(CAMERA, LOOKING_EAST, CAMERA + distance * EAST, EAST, None)
    # marker 0's black square spans face x in [-0.36, -0.24]; its left edge is at
    u_edge = 319.5 + 400 * -0.36 / distance
    v = round(239.5 + 400 * -0.3525 / distance)  # a row through its black border
    first = math.floor(u_edge) - 2
    row = frame[v, first : first + 5].astype(float)
    measured = first - 0.5 + float(np.sum((row - 25.0) / 200.0))  # white 225 left, black 25
    assert measured == pytest.approx(u_edge, abs=0.05)


def test_with_distortion_the_detected_corners_are_the_projected_ones():
    renderer, estimator = simulated_setup()
    rng = np.random.default_rng(4)
    ring = CAMERA + np.array([0.25, 1.1, 0.15])  # off centre: where the distortion shows
    frame = renderer.render(CAMERA, LOOKING_EAST, ring, EAST, rng)
    ids, corners, _ = estimator.find_markers(frame)
    assert len(ids) >= 4
    R, t = renderer.face_to_optical(CAMERA, LOOKING_EAST, ring, EAST)
    truth = renderer.project(R, t, estimator.layout.object_points(ids)).reshape(-1, 4, 2)
    error = np.linalg.norm(corners - truth, axis=2)
    assert float(np.median(error)) < 0.6 and float(error.max()) < 1.5


def test_the_markers_are_printed_on_the_approach_side_only(pinhole):
    estimator = RingPoseEstimator(pinhole.intrinsics, pinhole.layout)
    front = pinhole.render(CAMERA, LOOKING_EAST, CAMERA + 0.8 * EAST, EAST, None)
    behind = pinhole.render(CAMERA, LOOKING_EAST, CAMERA + 0.8 * EAST, -EAST, None)
    assert len(estimator.find_markers(front)[0]) == 8
    assert len(estimator.find_markers(behind)[0]) == 0


def test_frames_are_reproducible_and_a_face_reaching_behind_the_camera_is_clipped():
    renderer, _ = simulated_setup()
    a = renderer.render(CAMERA, LOOKING_EAST, CAMERA + EAST, EAST, np.random.default_rng(1))
    b = renderer.render(CAMERA, LOOKING_EAST, CAMERA + EAST, EAST, np.random.default_rng(1))
    assert np.array_equal(a, b)
    # the nose camera inside the opening, 5 cm before the ring's plane
    tilted = np.array([0.0, math.cos(0.3), math.sin(0.3)])
    close = renderer.render(
        CAMERA, LOOKING_EAST, CAMERA + 0.05 * EAST, tilted, np.random.default_rng(1)
    )
    assert close.shape == (480, 640) and close.dtype == np.uint8


def test_the_face_frame_has_y_down_and_z_along_the_normal():
    R = face_rotation(np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(R, np.column_stack([[-1, 0, 0], [0, 0, 1], [0, 1, 0]]), atol=1e-15)
    vertical = face_rotation(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(vertical.T @ vertical, np.eye(3), atol=1e-15)
