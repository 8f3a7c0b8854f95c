"""Camera calibration from a checkerboard video (``hippo detect --calibrate VIDEO``).

Film a printed checkerboard (flat, its squares measured) from many angles and distances,
filling the corners of the image too, with the camera and resolution the vehicle uses. Every
``every``-th frame is searched for the board's inner corners (``findChessboardCorners``,
refined by ``cornerSubPix``); up to ``max_views`` views spread over the video are given to
``calibrateCamera`` (Zhang's method: intrinsics and OpenCV's five distortion coefficients by
minimising the reprojection error). The result is written as ROS ``camera_info`` YAML, which
``hippo detect --intrinsics`` reads. The RMS reprojection error should come out well below a
pixel; a larger one means blurred frames or a bent board. The same file can be produced with
OpenCV's calibration sample (``opencv/samples/cpp/calibration.cpp``) or ROS
``camera_calibration``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion.params import ConfigError
from companion.vision import import_cv2
from companion.vision.camera_model import CameraIntrinsics, camera_info_yaml

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Calibration:
    """The result of a calibration."""

    intrinsics: CameraIntrinsics
    rms: float
    """RMS reprojection error over the views used [px]."""
    views: int
    """Frames with the whole board found and used."""
    frames: int
    """Frames read."""


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6) inner corners per row and per column; ConfigError otherwise."""
    cols, sep, rows = text.lower().partition("x")
    if not sep or not cols.isdigit() or not rows.isdigit() or int(cols) < 2 or int(rows) < 2:
        raise ConfigError(f"--board must be COLSxROWS inner corners (e.g. 9x6), got {text!r}")
    return int(cols), int(rows)


def calibrate_video(
    path: str | Path,
    board: tuple[int, int],
    square: float,
    every: int = 3,
    max_views: int = 40,
    name: str = "camera",
) -> Calibration:
    """Calibrate from the checkerboard views in the video ``path``; ValueError if too few."""
    cv2 = import_cv2()
    if not square > 0:
        raise ConfigError(f"--square must be > 0, got {square}")
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not capture.isOpened():
        raise OSError(f"cannot open the calibration video {path}")
    cols, rows = board
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    found_points: list[NDArray[np.float32]] = []
    size: tuple[int, int] | None = None
    frames = 0
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frames += 1
            if (frames - 1) % every:
                continue
            grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            size = (grey.shape[1], grey.shape[0])
            found, corners = cv2.findChessboardCorners(grey, (cols, rows), flags=flags)
            if not found:
                continue
            corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)
            found_points.append(corners.astype(np.float32))
    finally:
        capture.release()
    if size is None or len(found_points) < 5:
        raise ValueError(
            f"{path}: the {cols}x{rows} board was found in {len(found_points)} of {frames} "
            "frames; at least 5 views are needed"
        )
    chosen = np.linspace(0, len(found_points) - 1, min(max_views, len(found_points)))
    image_points = [found_points[round(float(i))] for i in chosen]
    rms, K, dist, _, _ = cv2.calibrateCamera(
        [grid] * len(image_points), image_points, size, None, None
    )
    intrinsics = CameraIntrinsics(
        size[0], size[1], np.asarray(K), np.asarray(dist, dtype=np.float64).reshape(-1)[:5], name
    )
    return Calibration(intrinsics, float(rms), len(image_points), frames)


def calibrate_command(args: argparse.Namespace) -> int:
    """``hippo detect --calibrate VIDEO [--board 9x6] [--square 0.025] [--out FILE]``."""
    board = parse_board(args.board)
    result = calibrate_video(args.calibrate, board, args.square, name=Path(args.calibrate).stem)
    text = camera_info_yaml(result.intrinsics)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    K = result.intrinsics.camera_matrix
    print(
        f"hippo detect: calibrated from {result.views} views of {result.frames} frames: "
        f"RMS reprojection error {result.rms:.3f} px, fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} "
        f"cx {K[0, 2]:.1f} cy {K[1, 2]:.1f}" + (f"; wrote {args.out}" if args.out else ""),
        file=sys.stderr,
    )
    if not args.out:
        print(text, end="")
    return 0
