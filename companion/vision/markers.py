"""Where the fiducial markers are on the ring, and how ``hippo detect`` finds them.

A TOML layout file (the shipped one: ``hippo deploy markers``)::

    dictionary = "apriltag_36h11"     # OpenCV ArUco's AprilTag 36h11 family
    [[markers]]
    id = 0
    size = 0.12                       # edge of the marker's black square [m]
    center = [-0.30, -0.30]           # on the ring's face [m]
    rotation = 0.0                    # the printed marker turned about the face normal [rad]
    ...
    [detector]                        # optional: DetectorParams

The ring's **face frame**: origin at the ring's centre, x to the right and y down as seen
from the approach side (the side the markers are printed on), z = x × y through the ring
along the direction of a correct passage, i.e. away from a camera that sees the markers. All
markers lie flat in the face plane (z = 0). A marker's corners are taken in OpenCV ArUco's
order: top-left, top-right, bottom-right, bottom-left of the upright printed marker as seen
from the front, at ``center ± size/2`` before its ``rotation``.

AprilTag 36h11 (through ``cv2.aruco``): 587 codes at Hamming distance ≥ 11, so a wrongly
decoded marker is practically impossible, and it is the family the robotics community prints
(AprilTag 3, ROS ``apriltag_ros``); OpenCV's ArUco module detects it without another library.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from companion.params import (
    ConfigError,
    load_toml,
    require_finite,
    require_nonnegative,
    require_positive,
    require_range,
    section_from_mapping,
)

FloatArray = NDArray[np.float64]

# name -> (cv2.aruco constant, codes in the family, cells per side including the black border)
DICTIONARIES: dict[str, tuple[str, int, int]] = {
    "apriltag_36h11": ("DICT_APRILTAG_36h11", 587, 8),
    "apriltag_25h9": ("DICT_APRILTAG_25h9", 35, 7),
    "apriltag_16h5": ("DICT_APRILTAG_16h5", 30, 6),
    "aruco_4x4_50": ("DICT_4X4_50", 50, 6),
    "aruco_5x5_100": ("DICT_5X5_100", 100, 7),
    "aruco_6x6_250": ("DICT_6X6_250", 250, 8),
}
"""The marker families a layout may name."""

CORNER_REFINEMENT = ("none", "subpix", "contour", "apriltag")


@dataclass(frozen=True)
class MarkerPlacement:
    """One marker on the ring's face (face frame, SI, radians)."""

    id: int
    size: float
    """Edge of the black square [m]."""
    center: tuple[float, float]
    """Centre (x right, y down) on the face [m]."""
    rotation: float = 0.0
    """In-plane rotation of the printed marker about the face's z axis [rad]."""

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, int) or self.id < 0:
            raise ConfigError(f"markers.id must be an integer >= 0, got {self.id!r}")
        require_positive("markers.size", self.size)
        require_finite("markers.center", self.center)
        require_finite("markers.rotation", self.rotation)

    def corners(self) -> FloatArray:
        """(4, 3) corners in the face frame [m], OpenCV ArUco's order (TL, TR, BR, BL)."""
        h = self.size / 2
        local = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])  # x right, y down
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        turned = local @ np.array([[c, s], [-s, c]])  # rotate each row by +rotation about z
        out = np.zeros((4, 3))
        out[:, :2] = turned + np.asarray(self.center, dtype=np.float64)
        return out


@dataclass(frozen=True)
class DetectorParams:
    """The ``[detector]`` table of a layout file: marker detection and pose acceptance."""

    corner_refinement: Literal["none", "subpix", "contour", "apriltag"] = "subpix"
    """OpenCV ArUco's corner refinement (``subpix``: cornerSubPix on the quad's corners)."""
    min_markers: int = 1
    """Markers of the layout that must be seen for a pose."""
    max_reprojection_error: float = 1.5
    """A pose whose RMS reprojection error exceeds this [px] is refused (a bad decode or a
    corner on a glint)."""
    min_pixel_std: float = 0.05
    """Floor of the corner noise std. dev. [px] estimated from the residuals (few corners can
    fit by chance better than they are)."""
    edge_bias_std: float = 1.0
    """Prior std. dev. [px] of the corners' common offset towards their marker's centre (the
    detector's edge bias, estimated with every pose; with one marker it is confounded with
    the range, and this prior bounds it)."""
    ambiguity_ratio: float = 0.7
    """With one marker, the pose is refused unless its reprojection error is below this share
    of the other planar solution's (the two are mirror images when the marker is small)."""
    max_range: float = 6.0
    """A pose farther than this [m] is refused (implausible for the tank)."""

    def __post_init__(self) -> None:
        if self.corner_refinement not in CORNER_REFINEMENT:
            raise ConfigError(
                f"detector.corner_refinement must be one of {CORNER_REFINEMENT}, got "
                f"{self.corner_refinement!r}"
            )
        if isinstance(self.min_markers, bool) or not isinstance(self.min_markers, int):
            raise ConfigError(f"detector.min_markers must be an integer, got {self.min_markers!r}")
        if self.min_markers < 1:
            raise ConfigError(f"detector.min_markers must be >= 1, got {self.min_markers}")
        require_positive("detector.max_reprojection_error", self.max_reprojection_error)
        require_nonnegative("detector.min_pixel_std", self.min_pixel_std)
        require_positive("detector.edge_bias_std", self.edge_bias_std)
        require_range("detector.ambiguity_ratio", self.ambiguity_ratio, 0.0, 1.0)
        require_positive("detector.max_range", self.max_range)


@dataclass(frozen=True)
class MarkerLayout:
    """The markers on the ring (a layout file), with the detector's parameters."""

    dictionary: str = "apriltag_36h11"
    markers: tuple[MarkerPlacement, ...] = ()
    detector: DetectorParams = field(default_factory=DetectorParams)

    def __post_init__(self) -> None:
        if self.dictionary not in DICTIONARIES:
            raise ConfigError(
                f"dictionary must be one of {sorted(DICTIONARIES)}, got {self.dictionary!r}"
            )
        if not self.markers:
            raise ConfigError("markers: the layout needs at least one marker")
        _, codes, _ = DICTIONARIES[self.dictionary]
        seen: set[int] = set()
        for m in self.markers:
            if m.id >= codes:
                raise ConfigError(f"markers.id {m.id}: {self.dictionary} has ids 0..{codes - 1}")
            if m.id in seen:
                raise ConfigError(f"markers.id {m.id} appears twice")
            seen.add(m.id)
        for i, a in enumerate(self.markers):
            for b in self.markers[i + 1 :]:
                gap = math.dist(a.center, b.center)
                if gap < (a.size + b.size) / 2:
                    raise ConfigError(f"markers {a.id} and {b.id} overlap on the face")

    @property
    def ids(self) -> tuple[int, ...]:
        """The markers' ids in layout order."""
        return tuple(m.id for m in self.markers)

    @property
    def cells(self) -> int:
        """Cells per marker side, the black border included (8 for AprilTag 36h11)."""
        return DICTIONARIES[self.dictionary][2]

    def marker(self, marker_id: int) -> MarkerPlacement:
        """The placement of ``marker_id`` (KeyError if the layout has no such marker)."""
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(marker_id)

    def object_points(self, ids: Sequence[int]) -> FloatArray:
        """(4 N, 3) face-frame corners of the markers ``ids`` (each in ArUco's corner order)."""
        by_id = {m.id: m for m in self.markers}
        return np.concatenate([by_id[i].corners() for i in ids]) if ids else np.zeros((0, 3))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], where: str = "") -> MarkerLayout:
        """Build from a parsed TOML document; ConfigError names the key."""
        return section_from_mapping(cls, mapping, where)


SHIPPED_LAYOUT = "ring_markers.toml"


def shipped_layout_file() -> Traversable:
    """The layout file shipped with the package (``companion/deploy/ring_markers.toml``)."""
    return files("companion") / "deploy" / SHIPPED_LAYOUT


def load_layout(path: str | Path | None = None) -> MarkerLayout:
    """The layout in ``path`` (the shipped one when None); ConfigError names the file."""
    source: Path | Traversable = shipped_layout_file() if path is None else Path(path)
    document = load_toml(source, "marker layout file")
    try:
        return MarkerLayout.from_mapping(document)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
