"""The camera side: ring pose from fiducial markers (``hippo detect``), with OpenCV.

* :mod:`~companion.vision.camera_model` — intrinsics and distortion from the usual OpenCV or
  ROS ``camera_info`` YAML (and back);
* :mod:`~companion.vision.markers` — where the markers are on the ring (a TOML layout) and
  how they are detected;
* :mod:`~companion.vision.ring_pose` — the ring's pose from all visible marker corners at
  once (``solvePnP`` + Levenberg–Marquardt refinement) with its covariance from the
  reprojection residuals, as a camera-frame detection;
* :mod:`~companion.vision.calibration` — intrinsics from a checkerboard video.

OpenCV (the ``vision`` extra, ``opencv-python-headless``) is imported lazily, inside the
functions that need it: the vehicle's base install imports every companion module without it.
OpenCV's optical frame (x right, y down, z forward) appears only inside these modules; what
leaves them is in the camera's FRD frame (x forward along the optical axis, y right, z down).
"""

from __future__ import annotations

from typing import Any


def import_cv2() -> Any:
    """OpenCV, or ModuleNotFoundError naming the extra that brings it."""
    try:
        import cv2
    except ImportError as exc:
        raise ModuleNotFoundError(
            "OpenCV is not installed: pip install 'hippo-agile[vision]'", name="cv2"
        ) from exc
    return cv2
