"""The detection datagram: version 1 (world NED) as before, version 2 adds the camera frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.estimation.detection_format import (
    FRAME_CAMERA,
    FRAME_NED,
    DetectionFormatError,
    RejectReason,
    RingDetection,
    decode,
    encode,
)
from companion.estimation.ring_estimator import RingEstimator


def camera_detection() -> RingDetection:
    return RingDetection(
        stamp=100.25,
        position=np.array([1.2, -0.1, 0.05]),
        normal=np.array([1.0, 0.0, 0.0]),
        covariance=np.diag([4e-4, 1e-4, 1e-4]),
        normal_std=0.02,
        seq=7,
        frame=FRAME_CAMERA,
    )


def test_a_camera_frame_detection_goes_out_as_version_2_and_comes_back_equal():
    d = camera_detection()
    obj = json.loads(encode(d))
    assert obj["v"] == 2 and obj["frame"] == "camera"
    back = decode(encode(d))
    assert back.frame == FRAME_CAMERA and back.seq == 7 and back.stamp == d.stamp
    np.testing.assert_array_equal(back.position, d.position)
    np.testing.assert_array_equal(back.covariance, d.covariance)
    assert back.normal_std == d.normal_std


def test_world_frame_detections_stay_version_1_and_version_1_and_2_ned_are_read():
    d = RingDetection(5.0, np.array([1.0, 2.0, 0.7]), np.array([0.0, 1.0, 0.0]), seq=3)
    obj = json.loads(encode(d))
    assert obj["v"] == 1 and obj["frame"] == "ned"  # what receivers before version 2 read
    for version in (1, 2):
        back = decode(json.dumps(obj | {"v": version}).encode())
        assert back.frame == FRAME_NED
    del obj["frame"]  # optional in version 1
    assert decode(json.dumps(obj).encode()).frame == FRAME_NED


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"frame": "camera", "v": 1}, RejectReason.BAD_FRAME),
        ({"frame": "body"}, RejectReason.BAD_FRAME),
        ({"frame": ["camera"]}, RejectReason.BAD_FRAME),
        ({"position": [0.0, 0.1, 0.2]}, RejectReason.OUT_OF_RANGE),  # not in front
        ({"position": [1.0, 0.1]}, RejectReason.BAD_TYPE),
        ({"normal": [0.0, 0.0, 0.9]}, RejectReason.NOT_UNIT_NORMAL),
        ({"covariance": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}, RejectReason.BAD_COVARIANCE),
        ({"normal_std": 0.0}, RejectReason.OUT_OF_RANGE),
        ({"lens": "fisheye"}, RejectReason.UNKNOWN_FIELD),
        ({"v": 3}, RejectReason.WRONG_VERSION),
    ],
)
def test_malformed_camera_frame_datagrams_get_the_same_clear_reasons(changes, reason):
    obj = json.loads(encode(camera_detection())) | changes
    with pytest.raises(DetectionFormatError) as info:
        decode(json.dumps(obj).encode())
    assert info.value.reason is reason
    assert str(info.value).startswith(reason.value)


def test_version_2_must_name_its_frame():
    obj = json.loads(encode(camera_detection()))
    del obj["frame"]
    with pytest.raises(DetectionFormatError, match="missing_field: frame"):
        decode(json.dumps(obj).encode())


def test_the_estimator_refuses_a_camera_frame_detection():
    with pytest.raises(ValueError, match="world NED detections only"):
        RingEstimator().add(camera_detection(), now=100.3)
    with pytest.raises(ValueError, match="frame must be one of"):
        RingDetection(0.0, np.ones(3), np.array([1.0, 0, 0]), frame="enu")
