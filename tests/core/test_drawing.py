"""epose.core.drawing: cubes, boxes and labels drawn where they belong."""

import numpy as np
import pytest

from epose.core import drawing, geometry

COLOR = (0, 255, 0)
# A front-facing cube: side 100 mm at 1000 mm depth, f = 500 px, centre (100, 100).
K = np.array([[500.0, 0.0, 100.0], [0.0, 500.0, 100.0], [0.0, 0.0, 1.0]])
CUBE = geometry.cube_corners([100.0, 100.0, 100.0], order="canonical")
T = np.array([0.0, 0.0, 1000.0])


def _blank(size=200):
    return np.zeros((size, size, 3), dtype=np.uint8)


def _corners_2d():
    return geometry.project_points(geometry.transform_points(CUBE, np.eye(3), T), K)


def test_draw_cube_colours_the_12_edge_midpoints_only():
    image = _blank()
    corners = _corners_2d()
    out = drawing.draw_cube(image, corners, COLOR)
    assert out is image and out.shape == (200, 200, 3) and out.dtype == np.uint8
    for a, b in geometry.CUBE_EDGES:
        u, v = np.round((corners[a] + corners[b]) / 2).astype(int)
        assert image[v, u, 1] > 0, (a, b)
    # The cube's centre projects to the principal point: inside both faces, no edge there.
    assert not image[100, 100].any()
    # Between the centre and the edges (near face from 73.7 px, far face from 76.2 px).
    assert not image[85, 100].any() and not image[100, 85].any()
    assert np.count_nonzero(image.any(axis=2)) < 0.2 * 200 * 200


def test_draw_cube_corner_coordinates_hand_computed():
    corners = _corners_2d()
    # Corner 0 (-50, -50, 950): 100 - 500 * 50 / 950; corner 6 (50, 50, 1050): 100 + 500 * 50 / 1050.
    np.testing.assert_allclose(corners[0], [100 - 25000 / 950] * 2)
    np.testing.assert_allclose(corners[6], [100 + 25000 / 1050] * 2)


def test_draw_posed_cube_matches_draw_cube_and_scales():
    direct = drawing.draw_cube(_blank(), _corners_2d(), COLOR)
    posed = drawing.draw_posed_cube(_blank(), CUBE, np.eye(3), T, K, COLOR)
    np.testing.assert_array_equal(posed, direct)
    half = drawing.draw_posed_cube(_blank(100), CUBE, np.eye(3), T, K, COLOR, scale=0.5)
    np.testing.assert_array_equal(half, drawing.draw_cube(_blank(100), _corners_2d() * 0.5, COLOR))


def test_draw_posed_cube_behind_the_camera_draws_nothing():
    image = drawing.draw_posed_cube(_blank(), CUBE, np.eye(3), -T, K, COLOR)
    assert not image.any()


def test_draw_cube_rejects_wrong_shape_and_skips_non_finite():
    with pytest.raises(ValueError, match=r"\(8, 2\)"):
        drawing.draw_cube(_blank(), np.zeros((4, 2)), COLOR)
    corners = _corners_2d()
    corners[3] = np.nan
    assert not drawing.draw_cube(_blank(), corners, COLOR).any()


def test_draw_box_outline_only():
    image = drawing.draw_box(_blank(), [20, 30, 80, 90], COLOR)
    assert image[30, 50, 1] == 255 and image[90, 50, 1] == 255
    assert image[60, 20, 1] == 255 and image[60, 80, 1] == 255
    assert not image[60, 50].any()


def test_draw_label_writes_text_near_origin_inside_the_image():
    image = drawing.draw_label(_blank(), "ape 0.93", (10, 0), COLOR)
    rows = np.flatnonzero(image[..., 1].any(axis=1))
    assert rows.size and rows.min() >= 0 and rows.max() < 30
    assert np.flatnonzero(image[..., 1].any(axis=0)).min() >= 10
