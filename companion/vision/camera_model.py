"""Camera intrinsics and lens distortion, read from and written to calibration YAML.

Two layouts of the same numbers are read (both are what calibration tools write):

* OpenCV's ``FileStorage`` YAML (``%YAML:1.0``, ``camera_matrix: !!opencv-matrix`` with
  ``rows``, ``cols``, ``dt``, ``data``; ``distortion_coefficients`` likewise;
  ``image_width``, ``image_height``), as ``cv2.FileStorage`` and OpenCV's calibration sample
  write it;
* ROS ``camera_info`` YAML (``image_width``, ``image_height``, ``camera_name``,
  ``camera_matrix: {rows, cols, data}``, ``distortion_model: plumb_bob``,
  ``distortion_coefficients: {rows, cols, data}``, ``rectification_matrix``,
  ``projection_matrix``), as ``camera_calibration`` (``cameracalibrator.py``) writes it.

The camera matrix K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] maps OpenCV's optical frame
(x right, y down, z forward) to pixels with the pixel centres at integer coordinates (OpenCV's
convention); the distortion coefficients are OpenCV's (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1,
s2, s3, s4[, τx, τy]]]]), ``plumb_bob`` / ``rational_polynomial`` in ROS terms. The YAML is
parsed with OpenCV's own ``FileStorage`` (no YAML package needed).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion.vision import import_cv2

FloatArray = NDArray[np.float64]

DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)
"""How many distortion coefficients OpenCV accepts."""


SIMULATED_CAMERA = "camera_sim_640x480.yaml"
"""The stand-in's camera, shipped in ``companion/deploy/`` (``hippo deploy camera``)."""


def simulated_camera_file() -> Traversable:
    """The calibration file of the stand-in's simulated camera (an example for the vehicle's)."""
    return files("companion") / "deploy" / SIMULATED_CAMERA


class CalibrationFileError(ValueError):
    """A calibration file that cannot be read or holds no valid intrinsics (names the file)."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """A calibrated camera: image size [px], camera matrix, distortion (OpenCV conventions)."""

    width: int
    height: int
    camera_matrix: FloatArray
    """(3, 3) K [px]."""
    distortion: FloatArray
    """(n,) OpenCV distortion coefficients, n in :data:`DISTORTION_LENGTHS`."""
    name: str = "camera"

    def __post_init__(self) -> None:
        K = np.array(self.camera_matrix, dtype=np.float64).reshape(3, 3)
        d = np.array(self.distortion, dtype=np.float64).reshape(-1)
        if not (isinstance(self.width, int) and isinstance(self.height, int)):
            raise ValueError("image width and height must be integers")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(d))):
            raise ValueError("camera matrix and distortion must be finite")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise ValueError(f"focal lengths must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise ValueError("camera matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        if not (0 <= K[0, 2] <= self.width and 0 <= K[1, 2] <= self.height):
            raise ValueError(f"principal point ({K[0, 2]}, {K[1, 2]}) outside the image")
        if d.size not in DISTORTION_LENGTHS:
            raise ValueError(
                f"{d.size} distortion coefficients; OpenCV takes {DISTORTION_LENGTHS[1:]}"
            )
        K.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "distortion", d)

    @property
    def fov(self) -> tuple[float, float]:
        """(horizontal, vertical) full field of view [rad] of the pinhole (distortion left out)."""
        K = self.camera_matrix
        return (
            math.atan2(K[0, 2] + 0.5, K[0, 0]) + math.atan2(self.width - K[0, 2] - 0.5, K[0, 0]),
            math.atan2(K[1, 2] + 0.5, K[1, 1]) + math.atan2(self.height - K[1, 2] - 0.5, K[1, 1]),
        )

    @classmethod
    def from_fov(
        cls,
        width: int,
        height: int,
        horizontal_fov: float,
        distortion: tuple[float, ...] = (),
        name: str = "camera",
    ) -> CameraIntrinsics:
        """Square pixels, the principal point at the image centre, ``horizontal_fov`` [rad]."""
        f = (width / 2) / math.tan(horizontal_fov / 2)
        K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
        return cls(width, height, K, np.array(distortion, dtype=np.float64), name)


def _matrix(node: object, key: str, path: Path) -> FloatArray | None:
    """The matrix under ``key`` in either layout; None if absent."""
    child = node.getNode(key)  # type: ignore[attr-defined]
    if child.empty() or child.isNone():
        return None
    if child.isMap():
        if child.getNode("dt").empty():  # ROS: {rows, cols, data}
            rows, cols = int(child.getNode("rows").real()), int(child.getNode("cols").real())
            data = child.getNode("data")
            values = [data.at(i).real() for i in range(data.size())]
            if len(values) != rows * cols:
                raise CalibrationFileError(
                    f"{path}: {key} has {len(values)} values for {rows}x{cols}"
                )
            return np.array(values, dtype=np.float64).reshape(rows, cols)
        matrix = child.mat()  # OpenCV's !!opencv-matrix
        return None if matrix is None else np.asarray(matrix, dtype=np.float64)
    if child.isSeq():
        return np.array([child.at(i).real() for i in range(child.size())], dtype=np.float64)
    raise CalibrationFileError(f"{path}: {key} is neither a matrix nor a list")


def load_camera_info(path: str | Path | Traversable) -> CameraIntrinsics:
    """The intrinsics in an OpenCV or ROS calibration YAML; CalibrationFileError names the file."""
    if not isinstance(path, str | Path):  # package data: OpenCV reads files by name
        with as_file(path) as real:
            return load_camera_info(real)
    cv2 = import_cv2()
    source = Path(path)
    if not source.is_file():
        raise CalibrationFileError(f"camera calibration file not found: {source}")
    try:
        storage = cv2.FileStorage(str(source), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the Python binding wraps parse errors
        message = str(exc.__cause__ or exc).strip().splitlines()[-1]
        raise CalibrationFileError(f"{source}: not a calibration YAML ({message})") from None
    try:
        if not storage.isOpened():
            raise CalibrationFileError(f"{source}: cannot be read as YAML")
        root = storage.root()
        try:
            K = _matrix(root, "camera_matrix", source)
            d = _matrix(root, "distortion_coefficients", source)
            width = root.getNode("image_width")
            height = root.getNode("image_height")
            model = root.getNode("distortion_model")
        except cv2.error as exc:
            message = str(exc).strip().splitlines()[-1]
            raise CalibrationFileError(f"{source}: malformed ({message})") from None
        if K is None or K.size != 9:
            raise CalibrationFileError(f"{source}: no 3x3 camera_matrix")
        if width.empty() or height.empty():
            raise CalibrationFileError(f"{source}: image_width and image_height are required")
        if not model.empty() and model.string() not in ("plumb_bob", "rational_polynomial", ""):
            raise CalibrationFileError(
                f"{source}: distortion_model {model.string()!r} is not OpenCV's pinhole model "
                "(plumb_bob or rational_polynomial)"
            )
        name_node = root.getNode("camera_name")
        name = name_node.string() if not name_node.empty() else source.stem
        try:
            return CameraIntrinsics(
                int(width.real()),
                int(height.real()),
                K.reshape(3, 3),
                np.zeros(0) if d is None else d.reshape(-1),
                name or source.stem,
            )
        except ValueError as exc:
            raise CalibrationFileError(f"{source}: {exc}") from None
    finally:
        storage.release()


def _ros_matrix(name: str, rows: int, cols: int, values: FloatArray) -> str:
    data = ", ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).reshape(-1))
    return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]\n"


def camera_info_yaml(intrinsics: CameraIntrinsics) -> str:
    """ROS ``camera_info`` YAML of ``intrinsics`` (what :func:`load_camera_info` reads back)."""
    K = intrinsics.camera_matrix
    d = intrinsics.distortion if intrinsics.distortion.size else np.zeros(5)
    projection = np.hstack([K, np.zeros((3, 1))])
    return (
        f"image_width: {intrinsics.width}\n"
        f"image_height: {intrinsics.height}\n"
        f"camera_name: {json.dumps(intrinsics.name)}\n"
        + _ros_matrix("camera_matrix", 3, 3, K)
        + f"distortion_model: {'plumb_bob' if d.size <= 5 else 'rational_polynomial'}\n"
        + _ros_matrix("distortion_coefficients", 1, d.size, d)
        + _ros_matrix("rectification_matrix", 3, 3, np.eye(3))
        + _ros_matrix("projection_matrix", 3, 4, projection)
    )
