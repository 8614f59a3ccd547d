"""The project's one geometry module: corner orders, rotations, projection, boxes, diameters."""

import math

import numpy as np
import pytest

from epose.core import geometry
from epose.core.geometry import (
    CORNER_PERMUTATIONS,
    CUBE_EDGES,
    CUBE_SIGNS,
    axis_angle_to_matrix,
    bbox_from_mask,
    box_corners,
    box_iou,
    cube_corners,
    fold_scale_signs,
    matrix_to_axis_angle,
    object_diameter,
    project_points,
    project_posed_points,
    transform_points,
    xyxy_to_xywh,
)

K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])


# === Corner order ===


def test_each_cube_edge_joins_corners_differing_in_one_sign():
    assert len(set(map(frozenset, CUBE_EDGES))) == 12
    for a, b in CUBE_EDGES:
        assert np.count_nonzero(CUBE_SIGNS[a] != CUBE_SIGNS[b]) == 1
    # Every corner has exactly three edges; corner i + 4 lies above corner i.
    assert sorted(np.bincount(np.ravel(CUBE_EDGES))) == [3] * 8
    np.testing.assert_array_equal(CUBE_SIGNS[4:, :2], CUBE_SIGNS[:4, :2])
    assert np.all(CUBE_SIGNS[:4, 2] == -1) and np.all(CUBE_SIGNS[4:, 2] == 1)


def test_permutations_map_canonical_corners_onto_the_devkits_order():
    # nuScenes Box.corners with (l, w, h) = (4, 2, 1.5): front face x = +2 first,
    # (left, top), (right, top), (right, bottom), (left, bottom).
    l, w, h = 4.0, 2.0, 1.5
    nuscenes = np.array([[l, w, h], [l, -w, h], [l, -w, -h], [l, w, -h],
                         [-l, w, h], [-l, -w, h], [-l, -w, -h], [-l, w, -h]]) / 2
    canonical = cube_corners([l, w, h], order="canonical")
    np.testing.assert_array_equal(canonical[list(CORNER_PERMUTATIONS["nuscenes"])], nuscenes)
    np.testing.assert_array_equal(cube_corners([l, w, h], order="nuscenes"), nuscenes)
    # KITTI computeBox3D (centred) with extents (l, h, w): bottom face y = +h/2 first.
    l, h, w = 4.0, 1.5, 2.0
    x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    y = np.array([h, h, h, h, -h, -h, -h, -h]) / 2
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    kitti = np.stack([x, y, z], axis=1)
    canonical = cube_corners([l, h, w], order="canonical")
    np.testing.assert_array_equal(canonical[list(CORNER_PERMUTATIONS["kitti"])], kitti)
    np.testing.assert_array_equal(cube_corners([l, h, w], order="kitti"), kitti)
    for permutation in CORNER_PERMUTATIONS.values():
        assert sorted(permutation) == list(range(8))
    with pytest.raises(ValueError, match="order must be one of"):
        cube_corners([1, 1, 1], order="waymo")


def test_box_corners_of_a_models_info_box_are_in_canonical_order():
    corners = box_corners([-1.0, -2.0, -3.0], [2.0, 4.0, 6.0])
    np.testing.assert_array_equal(corners[0], [-1, -2, -3])
    np.testing.assert_array_equal(corners[1], [1, -2, -3])
    np.testing.assert_array_equal(corners[2], [1, 2, -3])
    np.testing.assert_array_equal(corners[6], [1, 2, 3])
    np.testing.assert_array_equal(corners, cube_corners([2.0, 4.0, 6.0], order="canonical"))


# === Rotations ===


def test_quarter_turn_about_z_maps_x_to_y():
    R = axis_angle_to_matrix([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(matrix_to_axis_angle(R), [0, 0, math.pi / 2], atol=1e-12)


def test_half_turn_and_zero_angle_are_exact():
    R = axis_angle_to_matrix([0.0, math.pi, 0.0])
    np.testing.assert_allclose(R, np.diag([-1.0, 1.0, -1.0]), atol=1e-15)
    vector = matrix_to_axis_angle(R)
    # At pi the axis is +y or -y; both give the same rotation.
    np.testing.assert_allclose(np.abs(vector), [0, math.pi, 0], atol=1e-9)
    np.testing.assert_allclose(axis_angle_to_matrix(vector), R, atol=1e-12)
    np.testing.assert_array_equal(axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    np.testing.assert_allclose(matrix_to_axis_angle(np.eye(3)), np.zeros(3), atol=1e-15)
    # A tiny angle: R = I + [v]x to first order.
    np.testing.assert_allclose(axis_angle_to_matrix([1e-9, 0, 0])[2, 1], 1e-9, rtol=1e-6)


def test_rotations_are_batched_over_any_leading_shape():
    rng = np.random.default_rng(0)
    vectors = rng.normal(size=(2, 5, 3))
    vectors *= rng.uniform(0.01, 3.0, size=(2, 5, 1)) / np.linalg.norm(vectors, axis=-1, keepdims=True)
    R = axis_angle_to_matrix(vectors)
    assert R.shape == (2, 5, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(R), vectors, atol=1e-9)
    np.testing.assert_allclose(R[1, 3], axis_angle_to_matrix(vectors[1, 3]), atol=0)


def test_bad_rotations_say_what_was_expected():
    with pytest.raises(ValueError, match=r"axis_angle must have shape \(\.\.\., 3\)"):
        axis_angle_to_matrix([1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        axis_angle_to_matrix([np.nan, 0, 0])
    with pytest.raises(ValueError, match="must hold rotation matrices.*det -1"):
        matrix_to_axis_angle(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        matrix_to_axis_angle(np.eye(4))
    # float32 round-off passes the tolerance.
    matrix_to_axis_angle(axis_angle_to_matrix([0.3, -0.2, 0.1]).astype(np.float32))


# === Points and projection ===


def test_transform_points_scales_then_rotates_then_translates():
    points = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    R = axis_angle_to_matrix([0.0, 0.0, math.pi / 2])
    moved = transform_points(points, R, [0.0, 0.0, 100.0], scale=[3.0, 1.0, 1.0])
    np.testing.assert_allclose(moved, [[0.0, 3.0, 100.0], [-2.0, 0.0, 100.0]], atol=1e-12)
    # (P, 3) points with M poses -> (M, P, 3).
    batch = transform_points(points, np.stack([np.eye(3), R]), [[0, 0, 0], [1, 1, 1]])
    assert batch.shape == (2, 2, 3)
    np.testing.assert_allclose(batch[1], points @ R.T + 1.0)
    with pytest.raises(ValueError, match="transform_points needs"):
        transform_points(np.zeros((4, 2)), np.eye(3), np.zeros(3))



@pytest.mark.parametrize("signs", [(1, 1, 1), (-1, 1, 1), (-1, -1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, -1)])
def test_folding_the_scale_signs_keeps_every_posed_point_and_the_magnitudes(signs):
    rng = np.random.default_rng(sum(signs) + 7)
    R = axis_angle_to_matrix(rng.normal(size=(5, 3)))
    scale = np.asarray(signs) * rng.uniform(0.2, 2.0, size=(5, 3))
    points = rng.normal(size=(9, 3))
    R2, scale2 = fold_scale_signs(R, scale)
    np.testing.assert_allclose(transform_points(points, R2, np.zeros(3), scale2),
                               transform_points(points, R, np.zeros(3), scale), atol=1e-12)
    np.testing.assert_allclose(np.abs(scale2), np.abs(scale))
    matrix_to_axis_angle(R2)  # still rotations (it checks them)
    negative = np.count_nonzero(scale2 < 0, axis=-1)
    # Pairs fold into a half turn; a single negative factor (a mirror) stays where it was.
    assert negative.tolist() == [np.count_nonzero(np.asarray(signs) < 0) % 2] * 5
    if negative[0] == 1 and sum(s < 0 for s in signs) == 1:
        np.testing.assert_array_equal(R2, R)


def test_folding_two_negative_factors_is_a_half_turn_and_of_three_the_smallest_stays_negative():
    R, scale = fold_scale_signs(np.eye(3), [-1.0, -2.0, 3.0])
    np.testing.assert_allclose(R, axis_angle_to_matrix([0.0, 0.0, math.pi]), atol=1e-12)
    np.testing.assert_allclose(scale, [1.0, 2.0, 3.0])
    R, scale = fold_scale_signs(np.eye(3), [-1.0, -0.5, -3.0])
    np.testing.assert_allclose(scale, [1.0, -0.5, 3.0])
    np.testing.assert_allclose(R, np.diag([-1.0, 1.0, -1.0]))  # a half turn about y
    with pytest.raises(ValueError, match="fold_scale_signs needs"):
        fold_scale_signs(np.eye(3)[None], [1.0, 1.0, 1.0])

def test_projection_by_hand():
    # (1, -0.5, 10) m: u = 500 * 1 / 10 + 320 = 370, v = 400 * -0.5 / 10 + 240 = 220.
    np.testing.assert_allclose(project_points([[1.0, -0.5, 10.0]], K), [[370.0, 220.0]])
    # The object origin at t, turned a quarter about z: (10, 0, 0) goes to (0, 10, 0) + t.
    R = axis_angle_to_matrix([0.0, 0.0, math.pi / 2])
    uv = project_posed_points([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]], R, [0.0, 0.0, 1000.0], K)
    np.testing.assert_allclose(uv, [[320.0, 240.0], [320.0, 244.0]], atol=1e-9)
    # Batched corners: (N, 8, 3) -> (N, 8, 2).
    corners = cube_corners(np.ones((4, 3)), order="canonical") + [0, 0, 5]
    assert project_points(corners, K).shape == (4, 8, 2)
    with pytest.raises(ValueError, match="camera_matrix of shape"):
        project_points([[0, 0, 1]], np.eye(2))


# === Image boxes ===


def test_box_iou_with_and_without_pixel_offset():
    # Continuous: [0, 10] x [0, 10] and [5, 15] x [0, 10] share 50 of 150.
    assert box_iou([[0, 0, 10, 10]], [[5, 0, 15, 10]])[0, 0] == pytest.approx(1 / 3)
    # Inclusive pixels: 10 x 10-pixel boxes [0..9] and [5..14] share 5 x 10 of 150.
    assert box_iou([[0, 0, 9, 9]], [[5, 0, 14, 9]], pixel_offset=1.0)[0, 0] == pytest.approx(50 / 150)
    # Without the offset the same boxes share 4 x 9 of 81 + 81 - 36.
    assert box_iou([[0, 0, 9, 9]], [[5, 0, 14, 9]])[0, 0] == pytest.approx(36 / 126)
    # Corners touching: 0 without the offset, one shared pixel column with it.
    assert box_iou([[0, 0, 10, 10]], [[10, 0, 20, 10]])[0, 0] == 0.0
    assert box_iou([[0, 0, 10, 10]], [[10, 0, 20, 10]], pixel_offset=1.0)[0, 0] == pytest.approx(11 / 231)
    iou = box_iou([[0, 0, 10, 10], [100, 100, 110, 110]], [[0, 0, 10, 10], [0, 0, 5, 10], [50, 50, 60, 60]])
    np.testing.assert_allclose(iou, [[1.0, 0.5, 0.0], [0.0, 0.0, 0.0]])
    assert box_iou(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)
    with pytest.raises(ValueError, match=r"boxes_b must be an array of shape \(N, 4\)"):
        box_iou([[0, 0, 1, 1]], [[0, 0, 1]])


def test_bbox_from_mask_gives_inclusive_pixel_corners():
    mask = np.zeros((20, 30), np.uint8)
    mask[5:9, 10:16] = 3
    mask[0, 0] = 7
    np.testing.assert_array_equal(bbox_from_mask(mask, 3), [10, 5, 15, 8])
    np.testing.assert_array_equal(bbox_from_mask(mask), [0, 0, 15, 8])
    np.testing.assert_array_equal(bbox_from_mask(mask == 3), [10, 5, 15, 8])
    assert bbox_from_mask(mask, 9) is None
    # Linemod's obj_bb form: 6 columns and 4 rows of pixels.
    assert xyxy_to_xywh(bbox_from_mask(mask, 3)) == [10, 5, 6, 4]
    assert xyxy_to_xywh(None) == [0, 0, 0, 0]


# === Diameters ===


def test_object_diameter_of_known_shapes(monkeypatch):
    assert object_diameter(box_corners([0, 0, 0], [1, 1, 1])) == pytest.approx(math.sqrt(3), abs=1e-15)
    assert object_diameter(box_corners([-20, -30, -50], [40, 60, 100])) == pytest.approx(math.sqrt(40**2 + 60**2 + 100**2))
    # Flat and tiny sets fall back to all pairs.
    assert object_diameter([[0, 0, 0], [3, 4, 0], [1, 1, 0]]) == pytest.approx(5.0)
    assert object_diameter([[1, 2, 3]]) == 0.0
    rng = np.random.default_rng(1)
    points = rng.normal(size=(300, 3))
    brute = np.sqrt(((points[:, None] - points[None]) ** 2).sum(-1).max())
    assert object_diameter(points) == pytest.approx(brute, rel=1e-12)
    # Hull vertices are compared in blocks of rows.
    monkeypatch.setattr(geometry, "_DIAMETER_BLOCK", 7)
    assert object_diameter(points) == pytest.approx(brute, rel=1e-12)
