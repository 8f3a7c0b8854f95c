"""The ring's pose from the fiducial markers in one image, with its covariance.

One pass per frame (:meth:`RingPoseEstimator.process`):

1. the markers: OpenCV ArUco's detector on the grey image (adaptive thresholds, quads,
   decoded bits, corners refined as the layout's ``[detector]`` says); markers the layout
   does not name are ignored (counted);
2. the pose from **all** visible corners at once: the face-frame corners of every seen
   marker against their image corners, ``solvePnPGeneric`` with IPPE (all markers lie in
   the face plane; it returns both planar solutions with their reprojection errors), the
   better one refined by Levenberg–Marquardt (``solvePnPRefineLM``) on the reprojection
   error through the full distortion model;
3. the detector's edge bias: blur and the corner window put a quad's corners inside the
   printed square (0.3 px at 1 m here, more on small, foreshortened markers), which biases the
   range and inflates the residuals with errors that do not move the pose. So a Gauss–Newton
   pass refines (rvec, tvec) together with, per marker, how far inside the true edges the
   detector sees its top/bottom and its left/right edges (2 M parameters, each with the prior
   N(0, ``edge_bias_std``²); a corner moves as its two lines do);
4. the covariance from the reprojection residuals: with J = ∂(image corners)/∂(rvec, tvec,
   biases) at the solution (``projectPoints``' Jacobian and the edges' geometry), N corners
   and ν = 2N − 6 − 2M degrees of freedom (2N − 6 for a lone marker, whose biases the priors
   hold), σ² = ‖residuals‖²/ν (at least ``min_pixel_std``²) and

       Σ = c σ² (JᵀJ)⁻¹ (its pose block),   c = ν/(ν − 2) (at most 3),

   c makes the estimate's *inverse* unbiased (E[σ²/σ̂²] = ν/(ν − 2) for Gaussian corner
   noise), so that the normalised error's mean is the number of dimensions however few
   corners a frame has. The ring centre is the face frame's origin, so its position
   covariance is Σ's tvec block; the normal is the face's z axis R(rvec) e_z, its covariance
   J_n Σ_rvec J_nᵀ (J_n from ``Rodrigues``' Jacobian), reported as one angle std. dev.;
5. refusals, each with a reason (:class:`FrameResult`): no marker of the layout, fewer than
   ``min_markers``, one marker whose two planar solutions fit alike (ambiguous), an RMS
   reprojection error above ``max_reprojection_error``, the face seen from behind, farther
   than ``max_range``.

The pose is OpenCV's (face frame → optical frame: x right, y down, z forward); it leaves this
module in the camera's FRD frame (x forward, y right, z down: ``v_frd = OPTICAL_TO_FRD v``),
as a version-2 camera-frame detection (:meth:`RingPose.detection`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.estimation.detection_format import FRAME_CAMERA, RingDetection
from companion.vision import import_cv2
from companion.vision.camera_model import CameraIntrinsics
from companion.vision.markers import DICTIONARIES, MarkerLayout

FloatArray = NDArray[np.float64]

OPTICAL_TO_FRD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Rotation OpenCV optical frame (x right, y down, z forward) → camera FRD (x forward, y right,
z down)."""

MAX_SMALL_SAMPLE_FACTOR = 3.0
RELATIVE_WINDOW = 0.6
"""cornerSubPix's half window as a share of the marker's cell in the image (OpenCV's default
0.3 leaves 1–2 px on small markers; 0.6 halved the corners' scatter on rendered frames and
stays inside the black border and the white margin)."""

OK = "ok"
NO_MARKERS = "no_markers"
TOO_FEW_MARKERS = "too_few_markers"
AMBIGUOUS = "ambiguous"
REPROJECTION = "reprojection_error"
BACK_SIDE = "back_side"
TOO_FAR = "too_far"
PNP_FAILED = "pnp_failed"
OUTCOMES = (
    OK,
    NO_MARKERS,
    TOO_FEW_MARKERS,
    AMBIGUOUS,
    REPROJECTION,
    BACK_SIDE,
    TOO_FAR,
    PNP_FAILED,
)
"""Every outcome of one frame."""


@dataclass(frozen=True)
class RingPose:
    """The ring's pose in one frame (OpenCV's face → optical transform) with its uncertainty."""

    rvec: FloatArray
    """(3,) Rodrigues vector of R (face frame → optical frame)."""
    tvec: FloatArray
    """(3,) the ring centre in the optical frame [m]."""
    covariance: FloatArray
    """(6, 6) covariance of (rvec, tvec) [rad², m²]."""
    markers: tuple[int, ...]
    """The ids whose corners were used."""
    rms: float
    """RMS reprojection error [px]."""
    pixel_std: float
    """Corner noise std. dev. [px] estimated from the residuals (at least the floor)."""
    edge_bias: float = 0.0
    """How far inside the true edges the detector saw the markers' edges [px], the mean over
    the markers (estimated with the pose)."""

    @property
    def rotation(self) -> FloatArray:
        """(3, 3) face frame → optical frame."""
        cv2 = import_cv2()
        return np.asarray(cv2.Rodrigues(self.rvec)[0], dtype=np.float64)

    @property
    def position(self) -> FloatArray:
        """(3,) ring centre in camera FRD [m]."""
        return OPTICAL_TO_FRD @ self.tvec

    @property
    def position_covariance(self) -> FloatArray:
        """(3, 3) covariance of :attr:`position` in camera FRD [m²]."""
        return OPTICAL_TO_FRD @ self.covariance[3:, 3:] @ OPTICAL_TO_FRD.T

    @property
    def normal(self) -> FloatArray:
        """(3,) unit ring axis in camera FRD, pointing away from the camera (passage direction)."""
        return OPTICAL_TO_FRD @ self.rotation[:, 2]

    @property
    def normal_std(self) -> float:
        """Std. dev. [rad] of the normal's direction (RMS over the two tangent axes)."""
        cv2 = import_cv2()
        _, jacobian = cv2.Rodrigues(self.rvec)  # (3, 9): d vec(R) / d rvec, R row-major
        j_n = np.asarray(jacobian)[:, [2, 5, 8]].T  # d R[:, 2] / d rvec  (3, 3)
        cov_n = j_n @ self.covariance[:3, :3] @ j_n.T
        return math.sqrt(max(float(np.trace(cov_n)) / 2.0, 1e-12))

    def detection(self, stamp: float, seq: int = 0) -> RingDetection:
        """The version-2 camera-frame detection of this pose, captured at ``stamp`` [s]."""
        cov = self.position_covariance
        return RingDetection(
            stamp=stamp,
            position=self.position,
            normal=self.normal,
            covariance=0.5 * (cov + cov.T),
            normal_std=min(self.normal_std, math.pi),
            seq=seq,
            frame=FRAME_CAMERA,
        )


@dataclass
class FrameResult:
    """What one frame gave: the pose (or None) and why."""

    outcome: str
    pose: RingPose | None = None
    marker_ids: tuple[int, ...] = ()
    """Markers of the layout found in the image."""
    unknown_markers: int = 0
    """Markers of the family found that the layout does not name."""
    corners: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 2)))
    """(M, 4, 2) image corners [px] of ``marker_ids`` (OpenCV's pixel convention)."""
    detect_seconds: float = 0.0
    """Wall time of the marker detection [s]."""
    pose_seconds: float = 0.0
    """Wall time of the pose and its covariance [s]."""


def _edge_shifts(projected: FloatArray, markers: int) -> FloatArray:
    """(4 M, 2, 2): how each quad corner moves per pixel that the quad's edges move inwards.

    ``[..., 0]`` for the top and bottom edges (0–1, 2–3), ``[..., 1]`` for the right and left
    ones (1–2, 3–0): a corner on lines with inward normals n₁, n₂ moved by e₁, e₂ moves by
    Δ with n₁·Δ = e₁, n₂·Δ = e₂.
    """
    quads = projected.reshape(markers, 4, 2)
    edges = np.roll(quads, -1, axis=1) - quads  # edge k from corner k to k + 1
    edges /= np.maximum(np.linalg.norm(edges, axis=2, keepdims=True), 1e-9)
    centre = quads.mean(axis=1, keepdims=True)
    normals = np.stack([-edges[..., 1], edges[..., 0]], axis=2)  # one of the two normals
    inward_sign = np.sign(np.sum(normals * (centre - quads), axis=2, keepdims=True))
    normals *= np.where(inward_sign == 0, 1.0, inward_sign)
    # corner k lies on edge k - 1 (from the previous corner) and edge k
    before, after = np.roll(normals, 1, axis=1), normals
    A = np.stack([before, after], axis=2)  # (M, 4, 2 lines, 2 coords): rows n₁, n₂
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    det = np.where(np.abs(det) < 1e-9, 1e-9, det)
    inverse = (
        np.stack(
            [
                np.stack([A[..., 1, 1], -A[..., 0, 1]], axis=-1),
                np.stack([-A[..., 1, 0], A[..., 0, 0]], axis=-1),
            ],
            axis=-2,
        )
        / det[..., None, None]
    )  # (M, 4, 2, 2): Δ = inverse @ (e_before, e_after)
    # which pair each edge belongs to: edges 0 and 2 (top, bottom) pair 0, edges 1 and 3 pair 1
    pair_before = np.array([1, 0, 1, 0])  # edge k - 1 for corners 0..3: 3, 0, 1, 2
    pair_after = np.array([0, 1, 0, 1])  # edge k: 0, 1, 2, 3
    out = np.zeros((markers, 4, 2, 2))
    for k in range(4):
        out[:, k, :, pair_before[k]] += inverse[:, k, :, 0]
        out[:, k, :, pair_after[k]] += inverse[:, k, :, 1]
    return out.reshape(-1, 2, 2)


class RingPoseEstimator:
    """Marker detection and ring pose for one calibrated camera and one marker layout."""

    def __init__(self, intrinsics: CameraIntrinsics, layout: MarkerLayout) -> None:
        cv2 = import_cv2()
        self._cv2 = cv2
        self.intrinsics = intrinsics
        self.layout = layout
        aruco = cv2.aruco
        dictionary = aruco.getPredefinedDictionary(
            getattr(aruco, DICTIONARIES[layout.dictionary][0])
        )
        params = aruco.DetectorParameters()
        params.cornerRefinementMethod = {
            "none": aruco.CORNER_REFINE_NONE,
            "subpix": aruco.CORNER_REFINE_SUBPIX,
            "contour": aruco.CORNER_REFINE_CONTOUR,
            "apriltag": aruco.CORNER_REFINE_APRILTAG,
        }[layout.detector.corner_refinement]
        params.cornerRefinementMinAccuracy = 0.01
        if hasattr(params, "relativeCornerRefinmentWinSize"):  # OpenCV >= 4.9
            params.relativeCornerRefinmentWinSize = RELATIVE_WINDOW
        params.cornerRefinementMaxIterations = 50
        self._detector = aruco.ArucoDetector(dictionary, params)
        self._K = np.asarray(intrinsics.camera_matrix, dtype=np.float64)
        self._dist = np.asarray(intrinsics.distortion, dtype=np.float64)
        self._known = set(layout.ids)

    # ---- step 1 ----
    def find_markers(self, image: NDArray[np.uint8]) -> tuple[tuple[int, ...], FloatArray, int]:
        """(layout ids found, their corners (M, 4, 2), markers of unknown id) in ``image``
        (grey (H, W) or BGR (H, W, 3), the calibrated size)."""
        cv2 = self._cv2
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if grey.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(
                f"frame is {grey.shape[1]}x{grey.shape[0]}, the calibration "
                f"{self.intrinsics.width}x{self.intrinsics.height}"
            )
        corners, ids, _ = self._detector.detectMarkers(grey)
        if ids is None or len(ids) == 0:
            return (), np.zeros((0, 4, 2)), 0
        flat = [int(i) for i in np.asarray(ids).reshape(-1)]
        keep = [k for k, i in enumerate(flat) if i in self._known]
        # a marker decoded twice (a reflection) is ambiguous: use neither copy
        counts = {i: flat.count(i) for i in flat}
        keep = [k for k in keep if counts[flat[k]] == 1]
        found = tuple(flat[k] for k in keep)
        pts = np.array([np.asarray(corners[k], dtype=np.float64).reshape(4, 2) for k in keep])
        return found, pts.reshape(-1, 4, 2), len(flat) - sum(1 for i in flat if i in self._known)

    # ---- steps 2-4 ----
    def estimate(self, ids: tuple[int, ...], corners: FloatArray) -> tuple[str, RingPose | None]:
        """The pose from the markers ``ids`` seen at ``corners`` (M, 4, 2) [px]."""
        cv2 = self._cv2
        rules = self.layout.detector
        if not ids:
            return NO_MARKERS, None
        if len(ids) < rules.min_markers:
            return TOO_FEW_MARKERS, None
        obj = self.layout.object_points(ids)  # (4M, 3)
        img = np.ascontiguousarray(corners.reshape(-1, 2))
        try:
            count, rvecs, tvecs, errors = cv2.solvePnPGeneric(
                obj, img, self._K, self._dist, flags=cv2.SOLVEPNP_IPPE
            )
        except cv2.error:
            return PNP_FAILED, None
        if not count:
            return PNP_FAILED, None
        errs = np.asarray(errors, dtype=np.float64).reshape(-1)
        order = np.argsort(errs)
        best = int(order[0])
        if len(ids) == 1 and count > 1:
            second = float(errs[order[1]])
            if second <= 0 or float(errs[best]) > rules.ambiguity_ratio * second:
                return AMBIGUOUS, None
        rvec = np.asarray(rvecs[best], dtype=np.float64).reshape(3, 1)
        tvec = np.asarray(tvecs[best], dtype=np.float64).reshape(3, 1)
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, self._K, self._dist, rvec, tvec)
        fit = self._refine_with_edge_bias(obj, img, len(ids), rvec.reshape(3), tvec.reshape(3))
        if fit is None:
            return PNP_FAILED, None
        theta, _, J, rms, sigma2 = fit
        if rms > rules.max_reprojection_error:
            return REPROJECTION, None
        # degrees of freedom: 2N corner coordinates − 6 pose − 2M edge biases (a lone marker's
        # biases are held by their priors)
        corners_n = 4 * len(ids)
        nu = 2 * corners_n - 6 - (2 * len(ids) if len(ids) > 1 else 0)
        factor = min(nu / (nu - 2), MAX_SMALL_SAMPLE_FACTOR) if nu > 2 else MAX_SMALL_SAMPLE_FACTOR
        try:
            covariance = factor * sigma2 * np.linalg.inv(J.T @ J)[:6, :6]
        except np.linalg.LinAlgError:
            return PNP_FAILED, None
        rvec, tvec = theta[:3], theta[3:6]
        covariance = 0.5 * (covariance + covariance.T)
        pose = RingPose(
            rvec=rvec.copy(),
            tvec=tvec.copy(),
            covariance=covariance,
            markers=ids,
            rms=rms,
            pixel_std=math.sqrt(sigma2),
            edge_bias=float(np.mean(theta[6:])),
        )
        if not np.all(np.isfinite(covariance)) or not np.all(np.isfinite(pose.tvec)):
            return PNP_FAILED, None
        if float(pose.rotation[:, 2] @ pose.tvec) <= 0.0 or pose.tvec[2] <= 0.0:
            return BACK_SIDE, None
        if float(np.linalg.norm(pose.tvec)) > rules.max_range:
            return TOO_FAR, None
        return OK, pose

    def _refine_with_edge_bias(
        self, obj: FloatArray, img: FloatArray, markers: int, rvec: FloatArray, tvec: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, float, float] | None:
        """Gauss–Newton on (rvec, tvec, e), e (2 M,) [px] how far inside their true place the
        detector sees each marker's top/bottom and right/left edges (each corner then moves
        as its two lines do), with the priors e ~ N(0, ``edge_bias_std``²).

        Returns (θ (6 + 2M,), the weighted residuals (2N + 2M,), their Jacobian, the RMS
        corner residual [px], σ² [px²]), or None if the normal equations are singular.
        """
        cv2 = self._cv2
        rules = self.layout.detector
        n = img.shape[0]
        extra = 2 * markers
        theta = np.concatenate([rvec, tvec, np.zeros(extra)])
        sigma2 = max(rules.min_pixel_std, 0.1) ** 2
        owner = np.repeat(np.arange(markers), 4)
        columns = 6 + 2 * owner[:, None] + np.arange(2)[None, :]  # (N, 2) bias columns

        def linearise(theta: FloatArray, sigma2: float) -> tuple[FloatArray, FloatArray, float]:
            projected, jacobian = cv2.projectPoints(obj, theta[:3], theta[3:6], self._K, self._dist)
            projected = projected.reshape(-1, 2)
            shifts = _edge_shifts(projected, markers)  # (N, 2 coords, 2 pairs)
            e = theta[6:].reshape(markers, 2)[owner]  # (N, 2)
            moved = projected + np.einsum("nij,nj->ni", shifts, e)
            residuals = (img - moved).reshape(-1)
            # each prior as one more (weighted) observation e = 0, in the corners' units
            weight = math.sqrt(sigma2) / rules.edge_bias_std
            J = np.zeros((2 * n + extra, 6 + extra))
            J[: 2 * n, :6] = np.asarray(jacobian, dtype=np.float64)[:, :6]
            rows = np.arange(2 * n).reshape(n, 2)
            for coord in range(2):
                for pair in range(2):
                    J[rows[:, coord], columns[:, pair]] = shifts[:, coord, pair]
            J[2 * n + np.arange(extra), 6 + np.arange(extra)] = weight
            r = np.concatenate([residuals, -weight * theta[6:]])
            return r, J, float(residuals @ residuals)

        dof = max(2 * n - 6 - extra, 1) if markers > 1 else max(2 * n - 6, 1)
        for _ in range(8):
            r, J, _ = linearise(theta, sigma2)
            try:
                step = np.linalg.solve(J.T @ J, J.T @ r)
            except np.linalg.LinAlgError:
                return None
            theta = theta + step
            _, _, chi = linearise(theta, sigma2)
            sigma2 = max(chi / dof, rules.min_pixel_std**2)
            if float(np.abs(step).max()) < 1e-9:
                break
        r, J, chi = linearise(theta, sigma2)
        return theta, r, J, math.sqrt(chi / n), sigma2

    def process(self, image: NDArray[np.uint8]) -> FrameResult:
        """Markers, pose and covariance of one frame."""
        started = time.perf_counter()
        ids, corners, unknown = self.find_markers(image)
        found = time.perf_counter()
        outcome, pose = self.estimate(ids, corners)
        return FrameResult(
            outcome=outcome,
            pose=pose,
            marker_ids=ids,
            unknown_markers=unknown,
            corners=corners,
            detect_seconds=found - started,
            pose_seconds=time.perf_counter() - found,
        )
