"""benchmark.py probe: the ridge readout of the rotation and its scores, on made-up features."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from benchmarks.bench_probe import (anchor_levels, depth_bands, depth_levels, head_errors, main_level,
                                    nearest_rotations, pose_limits, readout_errors, ridge_readout,
                                    rotation_distribution, size_reading, translation_errors)


def test_nearest_rotations_are_rotations_and_keep_a_rotation():
    rng = np.random.default_rng(0)
    rotations = Rotation.random(5, random_state=1).as_matrix()
    np.testing.assert_allclose(nearest_rotations(rotations), rotations, atol=1e-9)
    projected = nearest_rotations(rng.normal(size=(20, 9)))
    np.testing.assert_allclose(projected @ np.swapaxes(projected, 1, 2), np.broadcast_to(np.eye(3), (20, 3, 3)),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(projected), 1.0, atol=1e-9)  # no reflection


def test_ridge_readout_recovers_a_linear_map_and_leaves_the_bias_unpenalised():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(200, 6))
    y = x @ rng.normal(size=(6, 3)) + 5.0
    np.testing.assert_allclose(ridge_readout(x, y, x[:10], ridge=1e-6), y[:10], atol=1e-4)
    # A huge penalty leaves only the bias: the mean of the targets.
    np.testing.assert_allclose(ridge_readout(x, y, x[:3], ridge=1e9), np.repeat(y.mean(0, keepdims=True), 3, 0),
                               atol=1e-3)


@pytest.mark.parametrize("informative", [True, False])
def test_the_readout_finds_rotations_that_the_features_hold_and_not_others(informative):
    rng = np.random.default_rng(3)
    rotations = Rotation.random(600, random_state=4).as_matrix()
    # Features: a fixed linear mix of the rotation's entries plus noise, or noise alone.
    signal = rotations.reshape(600, 9) @ rng.normal(size=(9, 32)) if informative else 0.0
    features = signal + 0.05 * rng.normal(size=(600, 32))
    errors = readout_errors(features[:500], rotations[:500], features[500:], rotations[500:], ridge=1.0)
    assert 100.0 < errors["constant_test"] < 140.0  # uniform rotations: no constant is good
    if informative:
        assert errors["readout_test"] < 5.0 and errors["readout_train"] < 5.0
    else:
        assert errors["readout_test"] > 90.0


def test_a_head_that_gives_one_rotation_has_no_spread_and_images_without_anchors_are_left_out():
    truth = Rotation.random(50, random_state=5).as_matrix()
    constant = np.repeat(Rotation.from_euler("z", 30, degrees=True).as_matrix()[None], 50, 0)
    constant[7] = np.nan  # an image without a positive anchor
    error, spread = head_errors(constant, truth)
    assert spread == pytest.approx(0.0, abs=1e-5)
    kept = np.ones(50, bool)
    kept[7] = False
    expected = np.degrees(np.arccos(np.clip((np.trace(np.swapaxes(constant[kept], 1, 2) @ truth[kept], axis1=1,
                                                      axis2=2) - 1) / 2, -1, 1)))
    assert error == pytest.approx(expected.mean(), rel=1e-6)
    # A head that is right everywhere: no error, and the spread of the true rotations themselves.
    error, spread = head_errors(truth, truth)
    assert error == pytest.approx(0.0, abs=1e-5) and spread > 60.0


def test_translation_errors_per_axis_the_depth_bias_and_slope():
    rng = np.random.default_rng(3)
    truth = np.column_stack([rng.uniform(-100, 100, 50), rng.uniform(-80, 80, 50), rng.uniform(500, 1100, 50)])
    # A head that shrinks the depth half way to 800 mm and sits 5 mm off in x.
    head = np.column_stack([truth[:, 0] + 5.0, truth[:, 1], 800.0 + 0.5 * (truth[:, 2] - 800.0)])
    head = np.vstack([head, np.full((1, 3), np.nan)])  # an image without a positive anchor
    errors = translation_errors(np.vstack([truth, np.zeros((1, 3))]), head)
    assert errors["x"] == pytest.approx(5.0) and errors["y"] == pytest.approx(0.0)
    assert errors["depth_slope"] == pytest.approx(0.5)
    assert errors["z"] == pytest.approx(np.mean(np.abs(0.5 * (truth[:, 2] - 800.0))))
    assert errors["z_bias"] == pytest.approx(np.mean(0.5 * (800.0 - truth[:, 2])))
    assert translation_errors(truth, truth)["depth_slope"] == pytest.approx(1.0)
    assert translation_errors(truth, np.column_stack([truth[:, :2], np.full(50, 800.0)]))["depth_slope"] == 0.0


def test_the_rotation_distribution_gives_the_median_and_the_shares_within_each_mark():
    truth = Rotation.random(6, random_state=6).as_matrix()
    # Each image off by a known angle about its own x axis.
    angles = np.array([5.0, 9.0, 14.0, 20.0, 40.0, 170.0])
    head = truth @ Rotation.from_euler("x", angles[:, None], degrees=True).as_matrix()
    head = np.concatenate([head, np.full((1, 3, 3), np.nan)])  # an image without a positive anchor
    spread = rotation_distribution(head, np.concatenate([truth, truth[:1]]))
    assert spread["median"] == pytest.approx(17.0, abs=1e-4)
    assert spread["within_10"] == pytest.approx(2 / 6) and spread["within_15"] == pytest.approx(3 / 6)
    assert spread["within_30"] == pytest.approx(4 / 6)


def test_depth_bands_split_the_images_in_thirds_by_true_depth_and_show_a_growing_bias():
    rng = np.random.default_rng(7)
    depth = rng.permutation(np.linspace(400.0, 1200.0, 30))
    truth = np.column_stack([np.zeros(30), np.zeros(30), depth])
    # A head that shrinks every depth towards 600 mm: no bias there, more the farther the object.
    head = np.column_stack([np.zeros(30), np.zeros(30), 600.0 + 0.8 * (depth - 600.0)])
    head = np.vstack([head, np.full((1, 3), np.nan)])
    anchors = np.round(40.0 * (400.0 / depth) ** 2).astype(int)  # as an object's area in the image
    bands = depth_bands(np.vstack([truth, np.full((1, 3), 800.0)]), head, np.append(anchors, 0))
    assert [bands[name]["images"] for name in ("near", "middle", "far")] == [10, 10, 10]
    near_range, middle_range, far_range = (bands[name]["range"] for name in ("near", "middle", "far"))
    assert near_range[1] < middle_range[0] <= middle_range[1] < far_range[0]
    near = np.sort(depth)[:10]
    assert bands["near"]["z_bias"] == pytest.approx(np.mean(-0.2 * (near - 600.0)))
    assert bands["near"]["z"] == pytest.approx(np.mean(np.abs(0.2 * (near - 600.0))))
    assert bands["near"]["z_bias"] > bands["middle"]["z_bias"] > bands["far"]["z_bias"]
    assert bands["near"]["anchors"] == np.median(anchors[np.argsort(depth)[:10]])
    assert bands["near"]["anchors"] > 3 * bands["far"]["anchors"]
    # Fewer images than bands: the empty band says so rather than failing.
    assert depth_bands(truth[:2], head[:2], anchors[:2])["far"] == {"range": None, "images": 0, "z": None,
                                                                     "z_bias": None, "anchors": None}


def test_anchors_are_told_to_their_level_and_the_depth_error_is_split_by_level():
    # A 32 px input cut to strides 8 and 16: 4x4 and 2x2 cells of 9 anchors, P3 holds anchors 0-143, P4 144-179.
    from epose.core.anchors import anchors_for_shape

    _, translation_anchors = anchors_for_shape((32, 32), pyramid_levels=(3, 4))
    levels = anchor_levels(translation_anchors)
    assert levels.tolist() == [0] * 144 + [1] * 36
    assert main_level(np.array([143, 144, 145]), levels) == 1 and main_level(np.array([0, 179]), levels) == 0
    assert main_level(np.array([], np.int64), levels) == -1
    truth = np.column_stack([np.zeros(5), np.zeros(5), [500.0, 900.0, 1100.0, 450.0, 700.0]])
    head = truth + np.array([[0, 0, -50.0], [0, 0, -90.0], [0, 0, -110.0], [0, 0, 10.0], [np.nan] * 3])
    by_level = depth_levels(truth, head, np.array([0, 0, 0, 1, 1]))
    assert set(by_level) == {"P3", "P4"}  # the image without a prediction is left out
    assert by_level["P3"] == {"images": 3, "range": [500.0, 1100.0], "z": pytest.approx(250 / 3),
                              "z_bias": pytest.approx(-250 / 3)}
    assert by_level["P4"] == {"images": 1, "range": [450.0, 450.0], "z": 10.0, "z_bias": 10.0}
    assert depth_levels(truth, head, np.full(5, -1)) == {}


def test_pose_limits_tell_which_head_keeps_a_pose_from_add():
    from epose.core import geometry

    cube = geometry.CUBE_SIGNS * 50.0  # a 100 mm cube: a quarter turn about z is one of its symmetries
    quarter = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    eye = np.eye(3)
    truth_r = np.stack([eye] * 5)
    truth_t = np.array([[0.0, 0.0, depth] for depth in (1000.0, 900.0, 1100.0, 500.0, 700.0)])
    head_r = np.stack([eye, quarter, eye, np.full((3, 3), np.nan), quarter])
    head_t = truth_t + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 50.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    labels = np.array([0, 0, 0, 0, 1])  # class 1 is symmetric: its quarter turn passes ADD-S
    limits = pose_limits(truth_r, head_r, truth_t, head_t, labels, {0: cube, 1: cube}, {0: 10.0, 1: 10.0},
                         {0: False, 1: True})
    # exact; only the rotation off; only the translation off; no prediction (left out); a symmetry
    bands = limits.pop("depth_bands")
    assert limits == {"images": 4, "heads": 0.5, "true_rotation": 0.75, "true_translation": 0.75}
    # By true depth, the four kept images are 700 (the symmetry), 900 (the rotation off), 1000 (exact)
    # and 1100 mm (the translation off): thirds of 2, 1 and 1 images.
    assert bands == {"near": {"images": 2, "heads": 0.5, "true_rotation": 1.0, "true_translation": 0.5},
                     "middle": {"images": 1, "heads": 1.0, "true_rotation": 1.0, "true_translation": 1.0},
                     "far": {"images": 1, "heads": 0.0, "true_rotation": 0.0, "true_translation": 1.0}}
    empty = pose_limits(truth_r[3:4], head_r[3:4], truth_t[3:4], head_t[3:4], labels[3:4], {0: cube}, {0: 10.0},
                        {0: False})
    empty_shares = {"images": 0, "heads": None, "true_rotation": None, "true_translation": None}
    assert empty == dict(empty_shares, depth_bands={band: empty_shares for band in ("near", "middle", "far")})


def test_size_reading_compares_the_box_sides_with_the_sizes_that_the_depths_imply():
    depth = np.array([400.0, 500.0, 800.0, 900.0, 1100.0, 1200.0, 700.0])
    truth = np.column_stack([np.zeros(7), np.zeros(7), depth])
    side = 30000.0 / depth  # px: the object's box shrinks as 1 / depth
    # The depth 10 % too far everywhere (the object would look 1 / 1.1 as large); the box 2 px too large.
    head = truth * [1.0, 1.0, 1.1]
    head[6] = np.nan  # no prediction: left out
    sides = np.column_stack([side, side + 2.0])
    reading = size_reading(truth, head, sides)
    assert [reading[band]["images"] for band in ("all", "near", "middle", "far")] == [6, 2, 2, 2]
    near = side[:2]
    assert reading["near"]["side"] == pytest.approx(near.mean())
    assert reading["near"]["box_px"] == pytest.approx(2.0)
    assert reading["near"]["box_relative"] == pytest.approx(np.mean(2.0 / near))
    assert reading["near"]["depth_px"] == pytest.approx(np.mean(near - near / 1.1))
    assert reading["all"]["depth_relative"] == pytest.approx(0.1)
    # The same relative depth error is fewer pixels on a farther, smaller object.
    assert reading["near"]["depth_px"] > reading["far"]["depth_px"]
    # A depth at or behind the camera tells no size: left out, not a division by zero.
    head[0, 2] = 0.0
    assert size_reading(truth, head, sides)["all"]["images"] == 5
    empty = size_reading(truth[:1], head[:1], sides[:1])["far"]
    assert empty == {"images": 0, "side": None, "box_px": None, "box_relative": None, "depth_px": None,
                     "depth_relative": None}
