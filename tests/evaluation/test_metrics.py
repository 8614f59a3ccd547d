"""Pose errors: hand-computed values, the KD-tree against brute force, bad inputs."""

import cv2
import numpy as np
import pytest

from epose.core.geometry import axis_angle_to_matrix, matrix_to_axis_angle, transform_points
from eval import metrics
from eval.metrics import add, add_s, add_s_brute_force, projection_error_2d, rotation_error, translation_error

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def cube_corners(half=10.0):
    return np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])


def random_rotations(rng, count):
    vectors = rng.normal(size=(count, 3))
    vectors *= rng.uniform(0.0, np.pi, size=(count, 1)) / np.linalg.norm(vectors, axis=1, keepdims=True)
    return axis_angle_to_matrix(vectors)


def rot_z(degrees):
    return axis_angle_to_matrix([0.0, 0.0, np.radians(degrees)])


def test_identity_pose_gives_zero_errors():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3)) * 30.0
    R, t = random_rotations(rng, 1)[0], np.array([10.0, -20.0, 800.0])
    assert add(R, t, R, t, points) == 0.0
    assert add_s(R, t, R, t, points) == pytest.approx(0.0, abs=1e-9)
    assert rotation_error(R, R) == 0.0
    assert translation_error(t, t) == 0.0
    assert projection_error_2d(R, t, R, t, points, K) == 0.0


def test_known_translation_offset_gives_exact_add_and_projection():
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 25.0, 0.0]])
    t_gt = np.array([0.0, 0.0, 1000.0])
    # 3-4-5 offset: every point moves by exactly 5 mm.
    assert add(np.eye(3), t_gt + [3.0, 4.0, 0.0], np.eye(3), t_gt, points) == pytest.approx(5.0, abs=1e-12)
    assert translation_error(t_gt + [3.0, 4.0, 0.0], t_gt) == pytest.approx(5.0, abs=1e-12)
    # All points at depth 1000: a 10 mm shift in x is fx * 10 / 1000 pixels.
    err = projection_error_2d(np.eye(3), t_gt + [10.0, 0.0, 0.0], np.eye(3), t_gt, points, K)
    assert err == pytest.approx(K[0, 0] * 10.0 / 1000.0, abs=1e-9)
    cv_pred = cv2.projectPoints(points + t_gt + [10, 0, 0], np.zeros(3), np.zeros(3), K, None)[0].reshape(-1, 2)
    cv_gt = cv2.projectPoints(points + t_gt, np.zeros(3), np.zeros(3), K, None)[0].reshape(-1, 2)
    assert err == pytest.approx(np.linalg.norm(cv_pred - cv_gt, axis=1).mean(), abs=1e-6)


def test_known_rotation_gives_exact_add_and_angle():
    # Points on a circle of radius 20 about z: a rotation by theta moves each by 2 r sin(theta / 2).
    angles = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    points = np.stack([20 * np.cos(angles), 20 * np.sin(angles), np.zeros(7)], axis=1)
    t = np.array([0.0, 0.0, 500.0])
    assert add(rot_z(60), t, np.eye(3), t, points) == pytest.approx(2 * 20 * np.sin(np.radians(30)))
    assert rotation_error(rot_z(60), np.eye(3)) == pytest.approx(60.0)
    assert rotation_error(axis_angle_to_matrix([np.pi, 0, 0]), np.eye(3)) == pytest.approx(180.0)
    # Agrees with the arccos definition.
    rng = np.random.default_rng(1)
    A, B = random_rotations(rng, 20), random_rotations(rng, 20)
    reference = np.degrees(np.arccos(np.clip((np.einsum("mij,mij->m", A, B) - 1) / 2, -1, 1)))
    np.testing.assert_allclose(rotation_error(A, B), reference, atol=1e-6)


def test_symmetric_cube_rotated_by_a_symmetry_has_zero_add_s_but_not_add():
    corners = cube_corners(10.0)
    t = np.array([5.0, 5.0, 600.0])
    # (x, y, z) -> (-y, x, z): each corner moves by 2 * 10 to a neighbouring corner.
    assert add_s(rot_z(90), t, np.eye(3), t, corners) == pytest.approx(0.0, abs=1e-9)
    assert add(rot_z(90), t, np.eye(3), t, corners) == pytest.approx(20.0)


def test_cylinder_rotated_about_its_axis_has_zero_add_s():
    angles = np.radians(np.arange(0, 360, 30))
    ring = np.stack([30 * np.cos(angles), 30 * np.sin(angles)], axis=1)
    points = np.concatenate([np.column_stack([ring, np.full(12, z)]) for z in (-20.0, 0.0, 20.0)])
    R_gt = axis_angle_to_matrix([0.3, -0.2, 0.1])
    t = np.array([0.0, 0.0, 700.0])
    R_pred = R_gt @ rot_z(30)
    assert add_s(R_pred, t, R_gt, t, points) == pytest.approx(0.0, abs=1e-9)
    assert add(R_pred, t, R_gt, t, points) == pytest.approx(2 * 30 * np.sin(np.radians(15)))


def test_kdtree_add_s_equals_brute_force():
    rng = np.random.default_rng(2)
    points = rng.normal(size=(700, 3)) * [40.0, 25.0, 10.0]
    count = 12
    R_pred, R_gt = random_rotations(rng, count), random_rotations(rng, count)
    t_pred = rng.normal(size=(count, 3)) * 20 + [0, 0, 900]
    t_gt = rng.normal(size=(count, 3)) * 20 + [0, 0, 900]
    scale = rng.uniform(0.5, 1.5, size=(count, 3))
    scale_gt = rng.uniform(0.5, 1.5, size=(count, 3))
    for kwargs in ({}, {"scale": scale}, {"scale": scale, "scale_gt": scale_gt}):
        fast = add_s(R_pred, t_pred, R_gt, t_gt, points, **kwargs)
        slow = add_s_brute_force(R_pred, t_pred, R_gt, t_gt, points, **kwargs)
        assert fast.shape == (count,)
        np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-9)
    # Straight from the definition, for one pose.
    pred = points @ R_pred[0].T + t_pred[0]
    gt = points @ R_gt[0].T + t_gt[0]
    definition = np.linalg.norm(gt[:, None] - pred[None], axis=-1).min(axis=1).mean()
    assert add_s(R_pred[0], t_pred[0], R_gt[0], t_gt[0], points) == pytest.approx(definition, rel=1e-10)


def test_batched_errors_equal_single_ones():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(50, 3)) * 20
    R_pred, R_gt = random_rotations(rng, 4), random_rotations(rng, 4)
    t_pred = rng.normal(size=(4, 3)) + [0, 0, 500]
    t_gt = rng.normal(size=(4, 3)) + [0, 0, 500]
    cams = np.stack([K * [[1 + k / 10], [1], [1]] for k in range(4)])
    batch = {
        "add": add(R_pred, t_pred, R_gt, t_gt, points),
        "add_s": add_s(R_pred, t_pred, R_gt, t_gt, points),
        "proj": projection_error_2d(R_pred, t_pred, R_gt, t_gt, points, cams),
        "rot": rotation_error(R_pred, R_gt),
        "trans": translation_error(t_pred, t_gt),
    }
    for k in range(4):
        assert batch["add"][k] == pytest.approx(add(R_pred[k], t_pred[k], R_gt[k], t_gt[k], points))
        assert batch["add_s"][k] == pytest.approx(add_s(R_pred[k], t_pred[k], R_gt[k], t_gt[k], points))
        assert batch["proj"][k] == pytest.approx(
            projection_error_2d(R_pred[k], t_pred[k], R_gt[k], t_gt[k], points, cams[k]))
        assert batch["rot"][k] == pytest.approx(rotation_error(R_pred[k], R_gt[k]))
        assert batch["trans"][k] == pytest.approx(translation_error(t_pred[k], t_gt[k]))


def test_scale_multiplies_predicted_points_before_rotation():
    points = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    t = np.array([0.0, 0.0, 100.0])
    # Scale (3, 1, 1) then a 90 degree turn: (1,0,0) -> (3,0,0) -> (0,3,0).
    moved = transform_points(points, rot_z(90), t, scale=[3.0, 1.0, 1.0])
    np.testing.assert_allclose(moved, [[0.0, 3.0, 100.0], [-2.0, 0.0, 100.0]], atol=1e-12)
    # Identity pose: only the scale differs; (1,0,0) moves by 2, (0,2,0) not at all.
    assert add(np.eye(3), t, np.eye(3), t, points, scale=[3.0, 1.0, 1.0]) == pytest.approx(1.0)
    # The same scale on both sides cancels.
    assert add(np.eye(3), t, np.eye(3), t, points, scale=[3, 1, 1], scale_gt=[3, 1, 1]) == 0.0
    # Nearest predicted point of (1,0,0) is (3,0,0) at 2 (not (0,2,0) at sqrt 5); of (0,2,0) itself.
    assert add_s(np.eye(3), t, np.eye(3), t, points, scale=[3.0, 1.0, 1.0]) == pytest.approx(1.0)
    assert projection_error_2d(np.eye(3), t, np.eye(3), t, points, K, scale=[3, 1, 1]) == pytest.approx(
        K[0, 0] * 2.0 / 100.0 / 2)


def test_a_predicted_scale_of_zero_or_below_is_scored_and_a_true_one_refused():
    # A scale subnet with a linear output can predict a negative size: the object mirrored
    # along that axis, a poor pose that an evaluation during training must score, not refuse.
    points = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    t = np.array([0.0, 0.0, 100.0])
    # (1,0,0) -> (-1,0,0) moves by 2; (0,2,0) stays: mean 1.
    assert add(np.eye(3), t, np.eye(3), t, points, scale=[-1.0, 1.0, 1.0]) == pytest.approx(1.0)
    # Flattened along x: (1,0,0) -> (0,0,0) moves by 1; mean 0.5.
    assert add(np.eye(3), t, np.eye(3), t, points, scale=[0.0, 1.0, 1.0]) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="scale_gt must be positive"):
        add(np.eye(3), t, np.eye(3), t, points, scale_gt=[-1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="scale must be finite"):
        add(np.eye(3), t, np.eye(3), t, points, scale=[np.nan, 1.0, 1.0])


def test_axis_angle_round_trip_and_cv2_agreement():
    rng = np.random.default_rng(4)
    vectors = rng.normal(size=(10, 3))
    vectors *= rng.uniform(0.01, 3.0, size=(10, 1)) / np.linalg.norm(vectors, axis=1, keepdims=True)
    R = axis_angle_to_matrix(vectors)
    for v, m in zip(vectors, R):
        np.testing.assert_allclose(m, cv2.Rodrigues(v)[0], atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(R), vectors, atol=1e-9)
    np.testing.assert_allclose(axis_angle_to_matrix(np.zeros(3)), np.eye(3))


def test_bad_inputs_raise_with_what_was_expected():
    R, t = np.eye(3), np.array([0.0, 0.0, 100.0])
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        add(R, t, R, t, np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        add_s(R, t, R, t, np.zeros((0, 3)))
    reflection = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="rotation matri.*det"):
        add(reflection, t, R, t, cube_corners())
    with pytest.raises(ValueError, match="R_gt must hold rotation"):
        rotation_error(R, 2.0 * np.eye(3))
    with pytest.raises(ValueError, match=r"R_pred must be a rotation matrix of shape \(3, 3\)"):
        rotation_error(np.eye(4), R)
    with pytest.raises(ValueError, match="t_pred must be a translation of shape"):
        add(R, [1.0, 2.0], R, t, cube_corners())
    with pytest.raises(ValueError, match="same shape"):
        add(np.stack([R, R]), np.stack([t, t]), R, t, cube_corners())
    with pytest.raises(ValueError, match="positive"):
        add(R, t, R, t, cube_corners(), scale_gt=[1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="camera_matrix"):
        projection_error_2d(R, t, R, t, cube_corners(), np.eye(2))
    with pytest.raises(ValueError, match="axis_angle"):
        axis_angle_to_matrix([1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        add(R, [np.nan, 0, 0], R, t, cube_corners())


def test_large_batches_are_chunked(monkeypatch):
    rng = np.random.default_rng(5)
    points = rng.normal(size=(30, 3)) * 10
    R_pred, R_gt = random_rotations(rng, 9), random_rotations(rng, 9)
    t_pred, t_gt = rng.normal(size=(9, 3)), rng.normal(size=(9, 3))
    whole = (add(R_pred, t_pred, R_gt, t_gt, points), add_s(R_pred, t_pred, R_gt, t_gt, points))
    monkeypatch.setattr(metrics, "CHUNK_POINTS", 60)  # two poses per chunk
    np.testing.assert_allclose(add(R_pred, t_pred, R_gt, t_gt, points), whole[0])
    np.testing.assert_allclose(add_s(R_pred, t_pred, R_gt, t_gt, points), whole[1])
