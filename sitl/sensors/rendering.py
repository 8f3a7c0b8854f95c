"""Rendered camera frames: the ring's markers as the real camera would see them, in pixels.

:class:`RingRenderer` draws what a calibrated camera (``CameraIntrinsics``: the same
intrinsics and distortion ``hippo detect`` is given) sees of the ring's face: the printed
markers of a :class:`~companion.vision.markers.MarkerLayout` on their white plates and the
rim, over a water-like background (brighter towards the surface, with a fixed pattern of
slow brightness variation), then the optics' blur and the sensor's noise. Everything the
field of view of the intrinsics leaves out is cut, as the real camera would.

How a frame is made (``render``):

1. the face is a plane: a homography maps its texture (premultiplied grey and coverage, at a
   texel size that puts every marker cell edge on the texel grid) into an ideal pinhole
   image ``supersample`` times finer than the camera's, only inside the face's bounding box
   (the texture's mip level matched to the distance, so that it is not aliased);
2. the fine image is averaged down (area) to the camera's pixels and laid over the
   background by its coverage;
3. the lens distortion: each camera pixel takes the ideal image at its undistorted position
   (a map computed once from the intrinsics, ``cv2.remap``);
4. Gaussian blur (``blur_sigma`` px), Gaussian noise (``noise_std`` grey levels, from the
   caller's generator: frames are reproducible), rounding to 8 bits.

The face is seen from the approach side only (where the markers are printed); from behind it
shows plain plates. The ring's face frame in the world (:func:`face_rotation`): z along the
ring's normal (the passage direction), y the world's down projected onto the face, x = y × z.
Pixel centres are at integer coordinates (OpenCV's convention), so a projected point lands
where ``cv2.projectPoints`` puts it. OpenCV's optical frame appears only inside this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.params import ConfigError, require_nonnegative, require_range
from companion.vision import import_cv2
from companion.vision.camera_model import CameraIntrinsics
from companion.vision.markers import DICTIONARIES, MarkerLayout
from companion.vision.ring_pose import OPTICAL_TO_FRD

FloatArray = NDArray[np.float64]

BLACK, WHITE, RIM, BACK_PLATE = 25.0, 225.0, 70.0, 140.0
"""Grey levels of the marker cells, the plates, the rim and the plates' backs."""
NEAR = 0.02
"""Nearest distance [m] drawn in front of the camera."""
MIP_LEVELS = 4
"""Texture levels below the full one (each half the resolution)."""


@dataclass(frozen=True)
class RenderParams:
    """How frames are drawn (TOML ``sitl.camera.render``); grey levels 0..255."""

    supersample: int = 2
    """Samples per pixel and axis before averaging down (anti-aliasing)."""
    blur_sigma: float = 0.7
    """Optics' Gaussian blur [px]."""
    noise_std: float = 2.0
    """Sensor noise std. dev. [grey levels]."""
    max_texel: float = 0.0005
    """Largest texel of the face's texture [m] (the actual one divides every marker cell)."""
    background: float = 90.0
    """Mean grey level of the water."""
    background_gradient: float = 40.0
    """Brightening [grey levels] from looking horizontally to looking straight up."""
    background_pattern: float = 8.0
    """Amplitude [grey levels] of the fixed slow pattern (caustics, murk)."""
    pattern_seed: int = 7
    """Seed of that pattern."""

    def __post_init__(self) -> None:
        if isinstance(self.supersample, bool) or self.supersample not in (1, 2, 3, 4):
            raise ConfigError(f"render.supersample must be 1..4, got {self.supersample!r}")
        require_nonnegative("render.blur_sigma", self.blur_sigma)
        require_nonnegative("render.noise_std", self.noise_std)
        require_range("render.max_texel", self.max_texel, 1e-5, 0.01)
        require_range("render.background", self.background, 0.0, 255.0)
        require_range("render.background_gradient", self.background_gradient, -255.0, 255.0)
        require_nonnegative("render.background_pattern", self.background_pattern)


def face_rotation(normal: FloatArray) -> FloatArray:
    """(3, 3) the ring's face frame → world NED: z along ``normal`` (3,), y the world's down
    projected onto the face (world north when the normal is vertical), x = y × z."""
    z = np.asarray(normal, dtype=np.float64)
    z = z / np.linalg.norm(z)
    down = np.array([0.0, 0.0, 1.0])
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-6:
        north = np.array([1.0, 0.0, 0.0])
        y = north - (north @ z) * z
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


@dataclass(frozen=True)
class _Texture:
    levels: tuple[NDArray[np.uint8], ...]
    """(N, N, 3) premultiplied grey, coverage and an unused channel (OpenCV warps 3 channels
    twice as fast as 2), level 0 full resolution."""
    texel: float
    """Level 0 texel [m]."""
    extent: float
    """Half the texture's edge [m]: it covers [-extent, extent]² of the face."""


class RingRenderer:
    """Frames of one camera looking at one ring (its markers ``layout``, rim radii [m])."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        layout: MarkerLayout,
        inner_radius: float,
        outer_radius: float,
        params: RenderParams | None = None,
    ) -> None:
        cv2 = import_cv2()
        self._cv2 = cv2
        self.intrinsics = intrinsics
        self.layout = layout
        self.params = params or RenderParams()
        self._K = np.asarray(intrinsics.camera_matrix, dtype=np.float64)
        self._dist = np.asarray(intrinsics.distortion, dtype=np.float64)
        self._front, self._back = self._textures(inner_radius, outer_radius)
        self._prepare_lens()
        self._prepare_background()

    # ------------------------------------------------------------------ set-up
    def _textures(self, inner: float, outer: float) -> tuple[_Texture, _Texture]:
        cv2 = self._cv2
        layout = self.layout
        cells = layout.cells
        finest = min(m.size for m in layout.markers) / cells
        texel = finest / math.ceil(finest / self.params.max_texel - 1e-9)
        reach = max(
            [outer]
            + [math.hypot(*m.center) + (m.size / 2 + m.size / cells) * 1.5 for m in layout.markers]
        )
        block = texel * (1 << MIP_LEVELS)
        extent = math.ceil(reach / block) * block
        n = round(2 * extent / texel)

        def on_grid(x: float) -> int:
            k = (x + extent) / texel
            if abs(k - round(k)) > 1e-6:
                raise ValueError(
                    f"the renderer needs marker edges on a {texel * 1e3:.3g} mm grid; "
                    f"{x:.6g} m is not (choose sizes and centres on that grid)"
                )
            return round(k)

        # texel centres' distance from the ring's centre: the rim (premultiplied grey levels
        # and coverage are exact small integers: 8 bits hold them)
        c = ((np.arange(n) + 0.5) * texel - extent).astype(np.float32)
        r2 = c[None, :] ** 2 + c[:, None] ** 2
        rim = (r2 >= np.float32(inner * inner)) & (r2 <= np.float32(outer * outer))
        grey_front = np.where(rim, np.uint8(RIM), np.uint8(0))
        alpha = rim.astype(np.uint8)
        grey_back = grey_front.copy()
        aruco = cv2.aruco
        dictionary = aruco.getPredefinedDictionary(
            getattr(aruco, DICTIONARIES[layout.dictionary][0])
        )
        for m in layout.markers:
            quarter = m.rotation / (math.pi / 2)
            if abs(quarter - round(quarter)) > 1e-9:
                raise ValueError(
                    f"the renderer draws markers turned by multiples of 90 degrees only "
                    f"(marker {m.id}: {math.degrees(m.rotation):g} degrees)"
                )
            cell = m.size / cells
            k = round(cell / texel)
            bits = aruco.generateImageMarker(dictionary, m.id, cells * k, borderBits=1)
            bits = np.rot90(bits, -round(quarter))  # +rotation about z: clockwise from the front
            x0, y0 = on_grid(m.center[0] - m.size / 2), on_grid(m.center[1] - m.size / 2)
            side = cells * k
            # the white plate: one cell of margin around the black square
            px0, py0 = x0 - k, y0 - k
            grey_front[py0 : py0 + side + 2 * k, px0 : px0 + side + 2 * k] = WHITE
            grey_back[py0 : py0 + side + 2 * k, px0 : px0 + side + 2 * k] = BACK_PLATE
            alpha[py0 : py0 + side + 2 * k, px0 : px0 + side + 2 * k] = 1
            grey_front[y0 : y0 + side, x0 : x0 + side] = np.where(
                bits > 127, np.uint8(WHITE), np.uint8(BLACK)
            )

        def texture(grey: NDArray[np.uint8]) -> _Texture:
            base = np.zeros((n, n, 3), dtype=np.uint8)
            base[:, :, 0] = grey * alpha
            base[:, :, 1] = alpha * np.uint8(255)
            levels = [base]
            for _ in range(MIP_LEVELS):
                levels.append(cv2.pyrDown(levels[-1]))
            return _Texture(tuple(levels), texel, extent)

        return texture(grey_front), texture(grey_back)

    def _prepare_lens(self) -> None:
        """The ideal (pinhole) image's extent and the map from camera pixels into it."""
        cv2 = self._cv2
        w, h = self.intrinsics.width, self.intrinsics.height
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        if self._dist.size and np.any(self._dist != 0):
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
                normalised = cv2.undistortPointsIter(
                    pixels, self._K, self._dist, None, None, criteria
                )
            else:  # OpenCV 5: undistortPoints takes the criteria
                normalised = cv2.undistortPoints(
                    pixels, self._K, self._dist, None, None, criteria=criteria
                )
            ideal = normalised.reshape(-1, 2) @ self._K[:2, :2].T + self._K[:2, 2]
        else:
            ideal = pixels.reshape(-1, 2)
        low = np.floor(ideal.min(axis=0)) - 2.0
        high = np.ceil(ideal.max(axis=0)) + 2.0
        self._offset = -low  # ideal-image pixel = camera-model pixel + offset
        self._ideal_size = (int(high[0] - low[0]) + 1, int(high[1] - low[1]) + 1)  # (w, h)
        self._distorted = bool(self._dist.size and np.any(self._dist != 0))
        maps = (ideal + self._offset).astype(np.float32)
        self._map_x = maps[:, 0].reshape(h, w)
        self._map_y = maps[:, 1].reshape(h, w)

    def _prepare_background(self) -> None:
        cv2 = self._cv2
        w, h = self._ideal_size
        u = (np.arange(w) - self._offset[0] - self._K[0, 2]) / self._K[0, 0]
        v = (np.arange(h) - self._offset[1] - self._K[1, 2]) / self._K[1, 1]
        x, y = np.meshgrid(u, v)
        norm = np.sqrt(1.0 + x * x + y * y)
        self._rays = tuple((a / norm).astype(np.float32) for a in (x, y, np.ones_like(x)))
        rng = np.random.default_rng(self.params.pattern_seed)
        pattern = np.zeros((h, w), dtype=np.float32)
        coarse = (max(w // 8, 8), max(h // 8, 8))  # blurred at an eighth, then enlarged
        for scale in (60.0, 25.0):
            noise = rng.standard_normal((coarse[1], coarse[0])).astype(np.float32)
            layer = cv2.resize(
                cv2.GaussianBlur(noise, (0, 0), scale / 8), (w, h), interpolation=cv2.INTER_CUBIC
            )
            pattern += layer / max(float(np.abs(layer).max()), 1e-9)
        self._pattern = (self.params.background_pattern / 2.0) * pattern

    # ------------------------------------------------------------------ geometry
    def face_to_optical(
        self,
        camera_position: FloatArray,
        camera_rotation: FloatArray,
        ring_center: FloatArray,
        ring_normal: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """(R (3, 3), t (3,)): the ring's face frame → the camera's optical frame.

        ``camera_rotation`` (3, 3) maps camera FRD to NED; ring centre and normal in NED.
        """
        to_optical = OPTICAL_TO_FRD.T @ np.asarray(camera_rotation, dtype=np.float64).T
        R = to_optical @ face_rotation(ring_normal)
        t = to_optical @ (np.asarray(ring_center, float) - np.asarray(camera_position, float))
        return R, t

    def project(self, R: FloatArray, t: FloatArray, points: FloatArray) -> FloatArray:
        """(N, 2) pixels of face-frame ``points`` (N, 3) through the lens (OpenCV's model)."""
        cv2 = self._cv2
        rvec = cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0]
        out, _ = cv2.projectPoints(
            np.asarray(points, dtype=np.float64), rvec, np.asarray(t, float), self._K, self._dist
        )
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    # ------------------------------------------------------------------ frames
    def render(
        self,
        camera_position: FloatArray,
        camera_rotation: FloatArray,
        ring_center: FloatArray | None,
        ring_normal: FloatArray | None,
        rng: np.random.Generator,
    ) -> NDArray[np.uint8]:
        """One (H, W) grey frame; ``ring_center`` None: the water alone."""
        cv2 = self._cv2
        p = self.params
        up = OPTICAL_TO_FRD.T @ np.asarray(camera_rotation, dtype=np.float64).T @ [0, 0, -1.0]
        gx, gy, g1 = self._rays
        ideal = (float(up[0]) * gx + float(up[1]) * gy + float(up[2]) * g1) * np.float32(
            p.background_gradient
        ) + (self._pattern + np.float32(p.background))
        if ring_center is not None and ring_normal is not None:
            R, t = self.face_to_optical(camera_position, camera_rotation, ring_center, ring_normal)
            front = float(np.asarray(ring_normal) @ (ring_center - camera_position)) > 0.0
            self._draw_face(ideal, R, t, self._front if front else self._back)
        image = ideal
        if self._distorted:
            image = cv2.remap(ideal, self._map_x, self._map_y, cv2.INTER_LINEAR)
        else:
            ox, oy = (round(o) for o in self._offset)
            image = ideal[oy : oy + self.intrinsics.height, ox : ox + self.intrinsics.width]
        if p.blur_sigma > 0:
            image = cv2.GaussianBlur(image, (0, 0), p.blur_sigma)
        if p.noise_std > 0:
            image = image + rng.standard_normal(image.shape, dtype=np.float32) * np.float32(
                p.noise_std
            )
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)

    def _draw_face(
        self, ideal: NDArray[np.float32], R: FloatArray, t: FloatArray, tex: _Texture
    ) -> None:
        """Lay the face's texture over ``ideal`` (the ideal image, in place)."""
        cv2 = self._cv2
        s = self.params.supersample
        E = tex.extent
        A = np.column_stack([R[:, 0], R[:, 1], t])  # face (x, y, 1) → optical, homogeneous
        corners = np.array([[-E, -E, 1.0], [E, -E, 1.0], [E, E, 1.0], [-E, E, 1.0]])
        depth = corners @ A[2]
        if np.all(depth <= NEAR):
            return
        K = self._K
        fine = np.array(
            [
                [s * K[0, 0], s * K[0, 1], s * (K[0, 2] + self._offset[0]) + (s - 1) / 2],
                [0.0, s * K[1, 1], s * (K[1, 2] + self._offset[1]) + (s - 1) / 2],
                [0.0, 0.0, 1.0],
            ]
        )
        # the mip level for the nearest part of the face (a finer one than the rest needs)
        nearest = float(depth.min()) if np.all(depth > NEAR) else NEAR
        footprint = nearest / (s * K[0, 0])
        level = int(np.clip(math.floor(math.log2(max(footprint / tex.texel, 1.0))), 0, MIP_LEVELS))
        texel = tex.texel * (1 << level)
        # pyrDown centres level-L pixel i on level-0 pixel 2^L i, whose centre is half a
        # level-0 texel inside the face's edge
        first = -E + tex.texel / 2
        T = np.array([[texel, 0.0, first], [0.0, texel, first], [0.0, 0.0, 1.0]])
        H = fine @ A @ T  # texture pixel → fine ideal pixel
        wf, hf = self._ideal_size[0] * s, self._ideal_size[1] * s
        mask_polygon = None
        if np.all(depth > NEAR):
            pts = corners @ (fine @ A).T
            xy = pts[:, :2] / pts[:, 2:]
            x0, y0 = np.floor(xy.min(axis=0)) - 2
            x1, y1 = np.ceil(xy.max(axis=0)) + 2
        else:  # the face reaches behind the camera: draw its part in front, clipped
            polygon = _clip_near(corners, A)
            pts = polygon @ (fine @ A).T
            mask_polygon = pts[:, :2] / pts[:, 2:]
            x0, y0 = np.floor(mask_polygon.min(axis=0)) - 2
            x1, y1 = np.ceil(mask_polygon.max(axis=0)) + 2
        x0 = int(max(0, min(wf, x0)) // s * s)
        y0 = int(max(0, min(hf, y0)) // s * s)
        x1 = int(math.ceil(max(0, min(wf, x1)) / s) * s)
        y1 = int(math.ceil(max(0, min(hf, y1)) / s) * s)
        if x1 <= x0 or y1 <= y0:
            return
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(
            tex.levels[level],
            shift @ H,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0, 0),
        )
        if mask_polygon is not None:
            mask = np.zeros(warped.shape[:2], dtype=np.uint8)
            poly = np.clip(mask_polygon - [x0, y0], -1e6, 1e6)
            cv2.fillPoly(mask, [np.rint(poly * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
            warped *= mask[:, :, None]
        if s > 1:
            warped = cv2.resize(
                warped, ((x1 - x0) // s, (y1 - y0) // s), interpolation=cv2.INTER_AREA
            )
        layer = warped.astype(np.float32)
        roi = ideal[y0 // s : y1 // s, x0 // s : x1 // s]
        roi *= 1.0 - layer[:, :, 1] * np.float32(1.0 / 255.0)
        roi += layer[:, :, 0]


def _clip_near(corners: FloatArray, A: FloatArray) -> FloatArray:
    """The face square ``corners`` (4, 3) (homogeneous face points) clipped to depth ≥ NEAR."""
    depth = corners @ A[2]
    out = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        da, db = depth[i], depth[(i + 1) % 4]
        if da > NEAR:
            out.append(a)
        if (da > NEAR) != (db > NEAR):
            f = (NEAR - da) / (db - da)
            out.append(a + f * (b - a))
    return np.array(out)
