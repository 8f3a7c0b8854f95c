"""Camera calibration files: OpenCV and ROS layouts in, ROS camera_info out, clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.vision.camera_model import (
    CalibrationFileError,
    CameraIntrinsics,
    camera_info_yaml,
    load_camera_info,
    simulated_camera_file,
)

pytest.importorskip("cv2")  # the vision extra (CI installs it)

OPENCV_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 512.5, 0., 321.25, 0., 511.0, 238.75, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.21, 0.05, 0.001, -0.002, 0. ]
"""


def test_opencv_filestorage_yaml_is_read(tmp_path):
    path = tmp_path / "camera.yaml"
    path.write_text(OPENCV_YAML)
    cam = load_camera_info(path)
    assert (cam.width, cam.height) == (640, 480)
    assert cam.camera_matrix[0, 0] == 512.5 and cam.camera_matrix[1, 2] == 238.75
    np.testing.assert_array_equal(cam.distortion, [-0.21, 0.05, 0.001, -0.002, 0.0])


def test_ros_camera_info_round_trips_and_the_shipped_file_is_the_simulated_camera(tmp_path):
    cam = load_camera_info(simulated_camera_file())
    assert cam.camera_matrix[0, 0] == 400.0 and cam.name == "hippo_sitl_camera"
    h, v = cam.fov
    assert math.degrees(h) == pytest.approx(77.3, abs=0.1)
    assert math.degrees(v) == pytest.approx(61.9, abs=0.1)
    path = tmp_path / "ros.yaml"
    path.write_text(camera_info_yaml(cam))
    back = load_camera_info(path)
    np.testing.assert_array_equal(back.camera_matrix, cam.camera_matrix)
    np.testing.assert_array_equal(back.distortion, cam.distortion)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("image_width: 640\nimage_height: 480\n", "no 3x3 camera_matrix"),
        (
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n",
            "image_width and image_height are required",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
            "  data: [1, 0, 0, 0, 1, 0]\n",
            "6 values for 3x3",
        ),
        (
            "image_width: 640\nimage_height: 480\ndistortion_model: equidistant\n"
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [400, 0, 320, 0, 400, 240, 0, 0, 1]\n",
            "not OpenCV's pinhole model",
        ),
        (
            "image_width: 640\nimage_height: 480\n"
            "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [-4, 0, 320, 0, 400, 240, 0, 0, 1]\n",
            "focal lengths must be > 0",
        ),
        ("{ this is not: yaml", "calibration"),
    ],
)
def test_bad_calibration_files_are_one_clear_error_naming_the_file(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationFileError, match=message) as info:
        load_camera_info(path)
    assert str(path) in str(info.value)
    with pytest.raises(CalibrationFileError, match="not found"):
        load_camera_info(tmp_path / "missing.yaml")


def test_intrinsics_from_a_field_of_view():
    cam = CameraIntrinsics.from_fov(640, 480, math.radians(90.0))
    assert cam.camera_matrix[0, 0] == pytest.approx(320.0)
    assert cam.camera_matrix[0, 2] == 319.5
    with pytest.raises(ValueError, match="distortion coefficients"):
        CameraIntrinsics(640, 480, cam.camera_matrix, np.zeros(3))
