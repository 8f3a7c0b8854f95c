"""The marker layout: the shipped file, corners in OpenCV ArUco's order, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.params import ConfigError
from companion.vision.markers import MarkerLayout, MarkerPlacement, load_layout


def test_the_shipped_layout_has_large_markers_outside_and_small_ones_on_the_rim():
    layout = load_layout()
    assert layout.dictionary == "apriltag_36h11" and layout.cells == 8
    assert layout.ids == tuple(range(8))
    radii = [math.hypot(*m.center) for m in layout.markers]
    assert all(r - m.size / 2 * math.sqrt(2) > 0.25 for r, m in zip(radii[:4], layout.markers))
    assert all(
        0.2 < r - m.size / 2 and r + m.size / 2 < 0.25
        for r, m in zip(radii[4:], layout.markers[4:])
    )
    assert layout.detector.min_markers == 2


def test_corners_run_top_left_clockwise_as_seen_from_the_front_and_turn_with_the_marker():
    m = MarkerPlacement(id=3, size=0.1, center=(0.3, -0.2))
    np.testing.assert_allclose(
        m.corners(), [[0.25, -0.25, 0], [0.35, -0.25, 0], [0.35, -0.15, 0], [0.25, -0.15, 0]]
    )
    turned = MarkerPlacement(id=3, size=0.1, center=(0.0, 0.0), rotation=math.pi / 2)
    # a quarter turn about z (into the face): the top-left corner goes to the top right
    np.testing.assert_allclose(turned.corners()[0], [0.05, -0.05, 0.0], atol=1e-15)
    layout = load_layout()
    assert layout.object_points([1, 0]).shape == (8, 3)


@pytest.mark.parametrize(
    ("document", "message"),
    [
        ({"markers": []}, "at least one marker"),
        ({"dictionary": "qr", "markers": [{"id": 0, "size": 0.1, "center": [0, 0]}]}, "dictionary"),
        ({"markers": [{"id": 600, "size": 0.1, "center": [0, 0]}]}, "ids 0..586"),
        ({"markers": [{"id": 1, "size": 0.1, "center": [0, 0]}] * 2}, "appears twice"),
        (
            {
                "markers": [
                    {"id": 1, "size": 0.1, "center": [0, 0]},
                    {"id": 2, "size": 0.1, "center": [0.05, 0]},
                ]
            },
            "overlap",
        ),
        ({"markers": [{"id": 1, "size": -0.1, "center": [0, 0]}]}, r"markers\[0\]\.size"),
        ({"markers": [{"id": 1, "size": 0.1, "centre": [0, 0]}]}, "did you mean 'center'"),
        (
            {"markers": [{"id": 1, "size": 0.1, "center": [0, 0]}], "detector": {"min_markers": 0}},
            "detector.min_markers",
        ),
        (
            {
                "markers": [{"id": 1, "size": 0.1, "center": [0, 0]}],
                "detector": {"corner_refinement": "x"},
            },
            "corner_refinement",
        ),
    ],
)
def test_bad_layouts_name_the_key(document, message):
    with pytest.raises(ConfigError, match=message):
        MarkerLayout.from_mapping(document)


def test_a_layout_file_error_names_the_file(tmp_path):
    path = tmp_path / "ring.toml"
    path.write_text("[[markers]]\nid = 0\nsize = 0.1\n")
    with pytest.raises(ConfigError, match=f"{path}.*markers"):
        load_layout(path)
    with pytest.raises(ConfigError, match="not found"):
        load_layout(tmp_path / "none.toml")
