"""``hippo analyse detection``: the ring's pose from rendered frames against the truth.

Frames of the stand-in's camera (:class:`~sitl.sensors.rendering.RingRenderer`, the shipped
calibration ``camera_sim_640x480.yaml`` and marker layout ``ring_markers.toml``) are rendered
at known poses and given to ``hippo detect``'s estimator
(:class:`~companion.vision.ring_pose.RingPoseEstimator`). Each view: the ring ``distance``
ahead of the camera (its centre up to ±8 % of the distance off the optical axis), its face
turned ``off_axis`` about a random axis in the face plane (the angle between its normal and
the camera's axis), the camera rolled and tilted by up to 5°, blur and noise as the renderer's
defaults. Reported per (distance, off-axis) cell: the share of frames with a pose, the
position error (median, 95th percentile, max) and the normal's angle error, the position's
NEES (normalised error ‖e‖²_Σ⁻¹, mean 3 for a consistent covariance), the markers used; and
over all frames with a pose the NEES mean with its 95 % band (χ²₃ₙ/n).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from companion.model.rotations import from_axis_angle, to_rotation_matrix
from companion.vision.camera_model import CameraIntrinsics, load_camera_info, simulated_camera_file
from companion.vision.markers import MarkerLayout, load_layout
from companion.vision.ring_pose import RingPoseEstimator
from sitl.analysis.report import Report, progress_for
from sitl.sensors.rendering import RenderParams, RingRenderer

FloatArray = NDArray[np.float64]

LOOKING_EAST = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Camera FRD → NED of a camera looking east (level, upright)."""


@dataclass(frozen=True)
class Trial:
    """One rendered view and what the estimator made of it."""

    outcome: str
    markers: int
    position_error: float = math.nan
    """‖estimated − true ring centre‖ [m]."""
    angle_error: float = math.nan
    """Angle between the estimated and the true normal [rad]."""
    nees: float = math.nan
    """Position error normalised by the reported covariance (3 DoF)."""
    seconds: float = 0.0
    """Wall time of the estimator on the frame [s]."""


def view(
    distance: float, off_axis: float, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(camera position, camera FRD → NED, ring centre, ring normal) of one random view."""
    tilt = to_rotation_matrix(
        from_axis_angle(rng.standard_normal(3), math.radians(5) * rng.random())
    )
    camera_rotation = tilt @ LOOKING_EAST
    camera = np.array([1.0, 0.5, 0.75])
    lateral = rng.uniform(-0.08, 0.08, 2) * distance
    ring = camera + camera_rotation @ np.array([distance, lateral[0], lateral[1]])
    azimuth = rng.uniform(0.0, 2 * math.pi)
    axis = camera_rotation @ np.array([0.0, math.cos(azimuth), math.sin(azimuth)])
    normal = to_rotation_matrix(from_axis_angle(axis, off_axis)) @ camera_rotation[:, 0]
    return camera, camera_rotation, ring, normal


def trial(
    renderer: RingRenderer,
    estimator: RingPoseEstimator,
    distance: float,
    off_axis: float,
    rng: np.random.Generator,
) -> Trial:
    """Render one random view at ``distance`` [m], ``off_axis`` [rad] and estimate the pose."""
    camera, rotation, ring, normal = view(distance, off_axis, rng)
    frame = renderer.render(camera, rotation, ring, normal, rng)
    result = estimator.process(frame)
    seconds = result.detect_seconds + result.pose_seconds
    if result.pose is None:
        return Trial(result.outcome, len(result.marker_ids), seconds=seconds)
    pose = result.pose
    error = pose.position - rotation.T @ (ring - camera)
    true_normal = rotation.T @ normal
    return Trial(
        outcome=result.outcome,
        markers=len(pose.markers),
        position_error=float(np.linalg.norm(error)),
        angle_error=math.acos(min(1.0, float(pose.normal @ true_normal))),
        nees=float(error @ np.linalg.solve(pose.position_covariance, error)),
        seconds=seconds,
    )


def simulated_setup(
    layout: MarkerLayout | None = None,
    intrinsics: CameraIntrinsics | None = None,
    render: RenderParams | None = None,
) -> tuple[RingRenderer, RingPoseEstimator]:
    """Renderer and estimator of the stand-in's camera, the shipped layout, the default ring."""
    intrinsics = intrinsics or load_camera_info(simulated_camera_file())
    layout = layout or load_layout()
    return (
        RingRenderer(intrinsics, layout, 0.2, 0.25, render),
        RingPoseEstimator(intrinsics, layout),
    )


def nees_band(frames: int, dof: int = 3, level: float = 0.95) -> tuple[float, float]:
    """The two-sided ``level`` band of the mean NEES over ``frames`` consistent frames."""
    tail = (1.0 - level) / 2
    return (
        float(chi2.ppf(tail, dof * frames)) / frames,
        float(chi2.ppf(1.0 - tail, dof * frames)) / frames,
    )


def summarise(trials: list[Trial]) -> dict[str, Any]:
    """Decode share, error and NEES figures of a set of trials."""
    ok = [t for t in trials if math.isfinite(t.position_error)]
    out: dict[str, Any] = {"frames": len(trials), "with_pose": len(ok)}
    out["decoded_share"] = len(ok) / len(trials) if trials else math.nan
    if ok:
        err = np.array([t.position_error for t in ok])
        ang = np.degrees([t.angle_error for t in ok])
        nees = np.array([t.nees for t in ok])
        out.update(
            position_error_median_mm=float(np.median(err) * 1e3),
            position_error_p95_mm=float(np.percentile(err, 95) * 1e3),
            position_error_max_mm=float(err.max() * 1e3),
            angle_error_median_deg=float(np.median(ang)),
            angle_error_max_deg=float(ang.max()),
            nees_mean=float(nees.mean()),
            nees_inside_95=float(np.mean(nees <= chi2.ppf(0.95, 3))),
            markers_mean=float(np.mean([t.markers for t in ok])),
        )
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=40, help="frames per (distance, angle)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the views and the noise")


def run(args: argparse.Namespace) -> Report:
    """The accuracy grid over 0.5–3 m and 0–60° off axis."""
    import cv2

    cv2.setNumThreads(1)
    if args.frames < 1:
        raise ValueError("--frames must be >= 1")
    distances = [0.5, 1.0, 2.0, 3.0] if args.quick else [0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0]
    angles = [0.0, 45.0] if args.quick else [0.0, 30.0, 45.0, 60.0]
    renderer, estimator = simulated_setup()
    layout = estimator.layout
    K = renderer.intrinsics.camera_matrix
    rng = np.random.default_rng(args.seed)
    rows: list[dict[str, Any]] = []
    every: list[Trial] = []
    progress = progress_for("detection", len(distances) * len(angles), args)
    for distance in distances:
        for degrees in angles:
            trials = [
                trial(renderer, estimator, distance, math.radians(degrees), rng)
                for _ in range(args.frames)
            ]
            every += [t for t in trials if distance <= 2.5]
            figures = summarise(trials)
            rows.append({"distance_m": distance, "off_axis_deg": degrees, **figures})
            progress.case(
                f"{distance:g} m, {degrees:g}°",
                f"{figures['with_pose']}/{figures['frames']} with a pose",
            )
    overall = summarise(every)
    low, high = nees_band(max(overall["with_pose"], 1))
    summary = {
        "layout": ", ".join(
            f"{m.id}: {m.size:g} m at ({m.center[0]:g}, {m.center[1]:g})" for m in layout.markers
        ),
        "dictionary": layout.dictionary,
        "camera": f"{renderer.intrinsics.width}x{renderer.intrinsics.height}, fx {K[0, 0]:g} "
        f"fy {K[1, 1]:g} px, distortion {list(renderer.intrinsics.distortion)}",
        "envelope": "0.5-2.5 m, 0-60 deg off axis",
        **{f"envelope_{k}": v for k, v in overall.items()},
        "envelope_nees_band_95": [low, high],
        "envelope_nees_consistent": bool(low <= overall.get("nees_mean", math.nan) <= high),
    }
    nees = np.array([t.nees for t in every if math.isfinite(t.nees)])

    def draw(fig: Any) -> None:
        ax1 = fig.add_subplot(1, 2, 1)
        for degrees in angles:
            cells = [r for r in rows if r["off_axis_deg"] == degrees and r["with_pose"]]
            ax1.semilogy(
                [r["distance_m"] for r in cells],
                [max(r["position_error_median_mm"], 1e-3) for r in cells],
                "o-",
                label=f"{degrees:g}° off axis",
            )
        ax1.set(xlabel="distance [m]", ylabel="position error, median [mm]", title="accuracy")
        ax1.grid(True, which="both")
        ax1.legend(fontsize=8)
        ax2 = fig.add_subplot(1, 2, 2)
        if nees.size:
            ax2.hist(np.minimum(nees, 30.0), bins=40, density=True, label="frames")
            x = np.linspace(0.0, 30.0, 200)
            ax2.plot(x, chi2.pdf(x, 3), label="χ²₃")
        ax2.set(xlabel="position NEES", title="covariance consistency (0.5–2.5 m)")
        ax2.legend(fontsize=8)

    return Report(
        title="Ring pose from rendered frames (hippo detect's estimator)",
        rows=rows,
        summary=summary,
        figure=draw,
    )
