"""Losses against plain numpy computations, gradients, the ADD-S collapse, serialization."""

import json
import math
import os
import pathlib
import re
import subprocess
import sys
import textwrap

import keras
import numpy as np
import pytest
import tensorflow as tf
from scipy.spatial.transform import Rotation

from efficientpose import losses
from epose.core import geometry
from efficientpose.losses import (
    DEFAULT_LOSS_WEIGHTS,
    FocalLoss,
    SmoothL1Loss,
    TransformationLoss,
    axis_angle_to_matrix,
)

STATES = np.array([-1.0, 0.0, 1.0])


def cube_corners(size):
    """8 corners (8, 3) of a box of the given size (mm) centred at the origin."""
    return geometry.cube_corners(size, order="canonical")


def random_states(rng, shape):
    """Anchor states with every kind present and at least two positives."""
    states = rng.choice(STATES, size=shape)
    flat = states.reshape(-1)
    flat[:3] = [-1.0, 0.0, 1.0]
    flat[-1] = 1.0
    return states


# === numpy references ===


def focal_numpy(y_true, y_pred, alpha, gamma, cutoff=0.5):
    labels, state = y_true[..., :-1].astype(np.float64), y_true[..., -1]
    p = np.clip(y_pred.astype(np.float64), 1e-7, 1 - 1e-7)
    total = 0.0
    for b, a in zip(*np.nonzero(state != -1)):
        for c in range(labels.shape[-1]):
            y, q = labels[b, a, c], p[b, a, c]
            weight = alpha * (1 - q) ** gamma if y > cutoff else (1 - alpha) * q**gamma
            total += weight * -(y * math.log(q) + (1 - y) * math.log(1 - q))
    return total / max(1, int(np.sum(state == 1)))


def smooth_l1_numpy(y_true, y_pred, sigma):
    total = 0.0
    for b, a in zip(*np.nonzero(y_true[..., -1] == 1)):
        for x in np.abs(y_pred[b, a].astype(np.float64) - y_true[b, a, :-1]):
            total += 0.5 * (sigma * x) ** 2 if x < 1 / sigma**2 else x - 0.5 / sigma**2
    return total / max(1, int(np.sum(y_true[..., -1] == 1)))


def transformation_numpy(y_true, y_pred, points, scale_subnet, symmetric_loss="add_s", volume_weight=1.0,
                         pose_loss="joint", rotation_weight=1.0, pose_weighting="anchor", scale_loss="shared"):
    w = 9 if scale_subnet else 6
    values, instances = [], []
    for b, a in zip(*np.nonzero(y_true[..., -1] == 1)):
        instances.append((b, *y_true[b, a, w - 3 : w]))
        t, p = y_true[b, a].astype(np.float64), y_pred[b, a].astype(np.float64)
        prior = points[int(round(t[w + 1]))].astype(np.float64)
        s_true = t[3:6] if scale_subnet else np.ones(3)
        s_pred = p[3:6] if scale_subnet else np.ones(3)
        target = Rotation.from_rotvec(t[:3] * np.pi).apply(prior * s_true) + t[w - 3 : w]
        t_used = t[w - 3 : w] if pose_loss == "disentangled" else p[w - 3 : w]
        s_used = s_true if scale_loss == "apart" else s_pred
        pred = Rotation.from_rotvec(p[:3] * np.pi).apply(prior * s_used) + t_used
        # The scale's own term: the point distance at the true rotation and translation.
        own = np.linalg.norm(prior * (s_pred - s_true), axis=-1).mean() if scale_loss == "apart" else 0.0
        if t[w] == 1:
            dist = np.linalg.norm(target[:, None, :] - pred[None, :, :], axis=-1)
            value = rotation_weight * (dist.min(axis=1).mean() + own)
            if symmetric_loss == "add_s_volume":
                radius = np.linalg.norm(prior * s_true, axis=-1).mean()
                value += volume_weight * radius * np.abs(np.log(s_pred / s_true)).mean()
        else:
            value = rotation_weight * (np.linalg.norm(target - pred, axis=-1).mean() + own)
        if pose_loss == "disentangled":
            value += np.linalg.norm(p[w - 3 : w] - t[w - 3 : w])
        values.append(value)
    if pose_weighting == "instance":  # each instance's mean over its anchors, then the mean over instances
        per_instance = {}
        for key, value in zip(instances, values):
            per_instance.setdefault(key, []).append(value)
        values = [np.mean(group) for group in per_instance.values()]
    return float(np.mean(values)) if values else 0.0


# === random inputs ===


def classification_inputs(rng, batch=2, anchors=9, classes=3):
    labels = np.eye(classes)[rng.integers(0, classes, size=(batch, anchors))]
    state = random_states(rng, (batch, anchors))
    labels[state == 0] = 0.0
    y_true = np.concatenate([labels, state[..., None]], axis=-1).astype(np.float32)
    y_pred = rng.uniform(0.0, 1.0, size=(batch, anchors, classes)).astype(np.float32)
    return y_true, y_pred


def transformation_inputs(rng, scale_subnet, batch=2, anchors=7, num_classes=3, num_points=8):
    if num_points == 8:
        points = np.stack([cube_corners(rng.uniform(30, 150, size=3)) for _ in range(num_classes)])
    else:
        points = rng.normal(0.0, 40.0, size=(num_classes, num_points, 3))
    points = points.astype(np.float32)
    shape = (batch, anchors)
    rot_true = rng.normal(0.0, 0.4, size=shape + (3,))
    rot_pred = rot_true + rng.normal(0.0, 0.1, size=shape + (3,))
    t_true = np.concatenate([rng.normal(0, 100, size=shape + (2,)), rng.uniform(400, 1200, size=shape + (1,))], -1)
    t_pred = t_true + rng.normal(0, 20, size=shape + (3,))
    sym = rng.integers(0, 2, size=shape).astype(np.float64)
    sym.reshape(-1)[[0, -1]] = [0.0, 1.0]
    cls = rng.integers(0, num_classes, size=shape).astype(np.float64)
    state = random_states(rng, shape)
    true_parts, pred_parts = [rot_true], [rot_pred]
    if scale_subnet:
        true_parts.append(rng.uniform(0.6, 1.4, size=shape + (3,)))
        pred_parts.append(rng.uniform(0.5, 1.5, size=shape + (3,)))
    true_parts += [t_true, sym[..., None], cls[..., None], state[..., None]]
    pred_parts.append(t_pred)
    y_true = np.concatenate(true_parts, axis=-1).astype(np.float32)
    y_pred = np.concatenate(pred_parts, axis=-1).astype(np.float32)
    return points, y_true, y_pred


# === focal and smooth L1 ===


@pytest.mark.parametrize("gamma", [2.0, 1.5, 0.0])
def test_focal_matches_numpy(gamma):
    y_true, y_pred = classification_inputs(np.random.default_rng(0))
    value = FocalLoss(alpha=0.25, gamma=gamma)(y_true, y_pred)
    np.testing.assert_allclose(float(value), focal_numpy(y_true, y_pred, 0.25, gamma), rtol=1e-5)


def test_focal_ignores_ignored_anchors_and_normalises_by_one_without_positives():
    y_true, y_pred = classification_inputs(np.random.default_rng(1))
    changed = y_pred.copy()
    changed[y_true[..., -1] == -1] = 0.999  # ignored anchors do not count, whatever their score
    loss = FocalLoss()
    np.testing.assert_allclose(float(loss(y_true, changed)), float(loss(y_true, y_pred)), rtol=1e-6)

    no_positive = y_true.copy()
    no_positive[..., -1] = np.where(no_positive[..., -1] == 1, 0.0, no_positive[..., -1])
    no_positive[..., :-1] = 0.0
    value = float(loss(no_positive, y_pred))
    assert np.isfinite(value) and value > 0.0
    np.testing.assert_allclose(value, focal_numpy(no_positive, y_pred, 0.25, 2.0), rtol=1e-5)


def test_smooth_l1_matches_numpy_and_is_zero_without_positives():
    rng = np.random.default_rng(2)
    state = random_states(rng, (2, 11))
    y_true = np.concatenate([rng.normal(0, 0.2, size=(2, 11, 4)), state[..., None]], -1).astype(np.float32)
    y_pred = rng.normal(0, 0.2, size=(2, 11, 4)).astype(np.float32)  # both sides of 1/sigma^2
    for sigma in (3.0, 1.0):
        value = SmoothL1Loss(sigma=sigma)(y_true, y_pred)
        np.testing.assert_allclose(float(value), smooth_l1_numpy(y_true, y_pred, sigma), rtol=1e-5)
    y_true[..., -1] = np.minimum(y_true[..., -1], 0.0)
    assert float(SmoothL1Loss()(y_true, y_pred)) == 0.0


# === rotation ===


def test_axis_angle_to_matrix_matches_scipy_and_is_smooth_at_zero():
    rng = np.random.default_rng(3)
    vectors = np.concatenate([rng.normal(0, 1.5, size=(6, 3)), np.zeros((1, 3)), np.full((1, 3), 1e-5)])
    expected = Rotation.from_rotvec(vectors).as_matrix()
    np.testing.assert_allclose(axis_angle_to_matrix(tf.constant(vectors, tf.float32)).numpy(), expected, atol=1e-5)

    zero = tf.Variable(tf.zeros((1, 3)))
    with tf.GradientTape() as tape:
        matrix = axis_angle_to_matrix(zero)
    jacobian = tape.jacobian(matrix, zero).numpy().reshape(3, 3, 3)
    assert np.all(np.isfinite(jacobian))
    # dR/dv_k at 0 is the generator of rotations about axis k.
    np.testing.assert_allclose(jacobian[..., 2], [[0, -1, 0], [1, 0, 0], [0, 0, 0]], atol=1e-6)


# === transformation loss ===


@pytest.mark.parametrize(
    "scale_subnet, symmetric_loss, num_points",
    [(False, "add_s", 8), (False, "add_s", 20), (True, "add_s", 8), (True, "add_s_volume", 8), (True, "add_s_volume", 20)],
)
def test_transformation_matches_numpy(scale_subnet, symmetric_loss, num_points):
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(4), scale_subnet, num_points=num_points)
    positive = y_true[..., -1] == 1
    symmetric = y_true[..., -3] == 1
    assert np.any(positive & symmetric) and np.any(positive & ~symmetric)
    loss = TransformationLoss(points, scale_subnet=scale_subnet, symmetric_loss=symmetric_loss, volume_weight=0.7)
    expected = transformation_numpy(y_true, y_pred, points, scale_subnet, symmetric_loss, 0.7)
    np.testing.assert_allclose(float(loss(y_true, y_pred)), expected, rtol=1e-4)
    # The same under tf.function (graph mode, unknown number of positives).
    graph_value = tf.function(lambda t, p: loss(t, p))(tf.constant(y_true), tf.constant(y_pred))
    np.testing.assert_allclose(float(graph_value), expected, rtol=1e-4)


@pytest.mark.parametrize("scale_subnet, symmetric_loss", [(False, "add_s"), (True, "add_s_volume")])
def test_disentangled_pose_loss_matches_numpy_and_is_zero_at_the_true_pose(scale_subnet, symmetric_loss):
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(14), scale_subnet)
    loss = TransformationLoss(points, scale_subnet=scale_subnet, symmetric_loss=symmetric_loss,
                              pose_loss="disentangled")
    expected = transformation_numpy(y_true, y_pred, points, scale_subnet, symmetric_loss, pose_loss="disentangled")
    np.testing.assert_allclose(float(loss(y_true, y_pred)), expected, rtol=1e-4)
    width = 9 if scale_subnet else 6
    assert float(loss(y_true, y_true[..., :width].copy())) < 1e-3
    restored = TransformationLoss.from_config(json.loads(json.dumps(loss.get_config())))
    assert restored.pose_loss == "disentangled"
    np.testing.assert_allclose(float(restored(y_true, y_pred)), expected, rtol=1e-4)
    with pytest.raises(ValueError, match="pose_loss"):
        TransformationLoss(points, pose_loss="split")


@pytest.mark.parametrize("scale_subnet, symmetric_loss", [(False, "add_s"), (True, "add_s_volume")])
def test_the_rotation_weight_scales_the_rotation_term_alone(scale_subnet, symmetric_loss):
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(15), scale_subnet)
    width = 9 if scale_subnet else 6
    loss = TransformationLoss(points, scale_subnet=scale_subnet, symmetric_loss=symmetric_loss,
                              pose_loss="disentangled", rotation_weight=4.0)
    expected = transformation_numpy(y_true, y_pred, points, scale_subnet, symmetric_loss, pose_loss="disentangled",
                                    rotation_weight=4.0)
    np.testing.assert_allclose(float(loss(y_true, y_pred)), expected, rtol=1e-4)
    plain = TransformationLoss(points, scale_subnet=scale_subnet, symmetric_loss=symmetric_loss,
                               pose_loss="disentangled")
    # The translation (and the scale, whose extent term the weight leaves alone) right: only the
    # rotation's point term is left, four times the unweighted one.
    rotation_only = y_pred.copy()
    rotation_only[..., 3:width] = y_true[..., 3:width]
    np.testing.assert_allclose(float(loss(y_true, rotation_only)), 4.0 * float(plain(y_true, rotation_only)),
                               rtol=1e-5)
    # The rotation (and scale) right: only the translation term is left, which the weight does not touch.
    translation_only = y_true[..., :width].copy()
    translation_only[..., width - 3:width] = y_pred[..., width - 3:width]
    np.testing.assert_allclose(float(loss(y_true, translation_only)), float(plain(y_true, translation_only)),
                               rtol=1e-5)
    restored = TransformationLoss.from_config(json.loads(json.dumps(loss.get_config())))
    assert restored.rotation_weight == 4.0
    np.testing.assert_allclose(float(restored(y_true, y_pred)), expected, rtol=1e-4)


def grouped_instances(rng, scale_subnet, sizes):
    """Targets whose positive anchors form instances of the given numbers of anchors: each instance
    copies its first anchor's targets (pose, class, symmetry) to the next ones of its image."""
    points, y_true, y_pred = transformation_inputs(rng, scale_subnet, batch=len(sizes), anchors=12)
    y_true[..., -1] = 0.0
    for image, image_sizes in enumerate(sizes):
        anchor = 0
        for size in image_sizes:
            y_true[image, anchor:anchor + size, :-1] = y_true[image, anchor, :-1]
            y_true[image, anchor:anchor + size, -1] = 1.0
            anchor += size + 1  # a background anchor between two instances
    return points, y_true, y_pred


@pytest.mark.parametrize("scale_subnet, symmetric_loss, pose_loss",
                         [(False, "add_s", "joint"), (True, "add_s_volume", "disentangled")])
def test_instance_weighting_weighs_every_object_alike_whatever_its_anchors(scale_subnet, symmetric_loss, pose_loss):
    # Image 0: an object on 5 anchors and one on 1; image 1: one on 3.
    points, y_true, y_pred = grouped_instances(np.random.default_rng(16), scale_subnet, [[5, 1], [3]])
    kwargs = dict(scale_subnet=scale_subnet, symmetric_loss=symmetric_loss, pose_loss=pose_loss)
    by_anchor = TransformationLoss(points, **kwargs)
    by_instance = TransformationLoss(points, pose_weighting="instance", **kwargs)
    for weighting, loss in (("anchor", by_anchor), ("instance", by_instance)):
        expected = transformation_numpy(y_true, y_pred, points, scale_subnet, symmetric_loss, pose_loss=pose_loss,
                                        pose_weighting=weighting)
        np.testing.assert_allclose(float(loss(y_true, y_pred)), expected, rtol=1e-4)
    assert abs(float(by_instance(y_true, y_pred)) - float(by_anchor(y_true, y_pred))) > 1e-3
    # Only the one-anchor object wrong: a ninth of the anchor mean, a third of the instance mean.
    width = 9 if scale_subnet else 6
    one_wrong = y_true[..., :width].copy()
    one_wrong[0, 6] = y_pred[0, 6]
    np.testing.assert_allclose(3.0 * float(by_instance(y_true, one_wrong)), 9.0 * float(by_anchor(y_true, one_wrong)),
                               rtol=1e-5)
    restored = TransformationLoss.from_config(json.loads(json.dumps(by_instance.get_config())))
    assert restored.pose_weighting == "instance"
    np.testing.assert_allclose(float(restored(y_true, y_pred)), float(by_instance(y_true, y_pred)), rtol=1e-6)


def test_instance_weighting_tells_images_apart_and_each_anchor_alone_is_the_anchor_mean():
    points, y_true, y_pred = grouped_instances(np.random.default_rng(17), False, [[4], [2]])
    # The same pose in both images: still two objects, one per image.
    y_true[1, :2, :-1] = y_true[0, 0, :-1]
    loss = TransformationLoss(points, pose_weighting="instance")
    expected = transformation_numpy(y_true, y_pred, points, False, pose_weighting="instance")
    np.testing.assert_allclose(float(loss(y_true, y_pred)), expected, rtol=1e-4)
    per_image = [transformation_numpy(y_true[i:i + 1], y_pred[i:i + 1], points, False) for i in range(2)]
    np.testing.assert_allclose(expected, np.mean(per_image), rtol=1e-9)
    # Every anchor its own object (random translations): both weightings agree.
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(18), False)
    loss = TransformationLoss(points, pose_weighting="instance")
    np.testing.assert_allclose(float(loss(y_true, y_pred)), float(TransformationLoss(points)(y_true, y_pred)),
                               rtol=1e-6)
    y_true[..., -1] = 0.0  # no positive anchor: 0, with finite gradients
    prediction = tf.constant(y_pred)
    with tf.GradientTape() as tape:
        tape.watch(prediction)
        value = loss(y_true, prediction)
    assert float(value) == 0.0 and np.all(np.isfinite(tape.gradient(value, prediction).numpy()))
    with pytest.raises(ValueError, match="pose_weighting \\('object'\\)"):
        TransformationLoss(points, pose_weighting="object")


def test_far_translation_starves_the_joint_rotation_gradient_but_not_the_disentangled_one():
    """The reason for the disentangled form: 1 m off in depth, the joint loss barely sees a 60 degree error."""
    points = cube_corners(np.array([100.0, 100.0, 100.0])).astype(np.float32)[None]
    rot_true = np.zeros(3)
    rot_pred = np.array([0.0, 0.0, 60.0 / 180.0])  # axis-angle / pi
    t_true = np.array([0.0, 0.0, 800.0])

    def rotation_gradient(pose_loss, depth_error):
        t_pred = t_true + [0.0, 0.0, depth_error]
        y_true = np.concatenate([rot_true, t_true, [0.0, 0.0, 1.0]])[None, None].astype(np.float32)
        pred = tf.Variable(np.concatenate([rot_pred, t_pred])[None, None].astype(np.float32))
        with tf.GradientTape() as tape:
            value = TransformationLoss(points, pose_loss=pose_loss)(y_true, pred)
        return np.linalg.norm(tape.gradient(value, pred).numpy()[0, 0, :3])

    near_joint, far_joint = rotation_gradient("joint", 0.0), rotation_gradient("joint", 1000.0)
    near_split, far_split = rotation_gradient("disentangled", 0.0), rotation_gradient("disentangled", 1000.0)
    assert far_joint < 0.1 * near_joint
    np.testing.assert_allclose(far_split, near_split, rtol=1e-5)
    np.testing.assert_allclose(near_split, near_joint, rtol=1e-5)


def test_transformation_targets_use_the_true_scale():
    """A prediction with the instance's true scale and pose costs 0; the prior's size does not."""
    points, y_true, _ = transformation_inputs(np.random.default_rng(5), True)
    perfect = y_true[..., :9].copy()
    loss = TransformationLoss(points, scale_subnet=True)
    assert float(loss(y_true, perfect)) < 1e-3
    unit_scale = perfect.copy()
    unit_scale[..., 3:6] = 1.0
    assert float(loss(y_true, unit_scale)) > 1.0


def test_transformation_zero_positives_is_zero_with_finite_gradients():
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(6), True)
    y_true[..., -1] = np.minimum(y_true[..., -1], 0.0)
    pred = tf.Variable(y_pred)
    for symmetric_loss in losses.SYMMETRIC_LOSSES:
        with tf.GradientTape() as tape:
            value = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss)(y_true, pred)
        gradient = tape.gradient(value, pred)
        assert float(value) == 0.0
        assert gradient is None or np.all(gradient.numpy() == 0.0)


@pytest.mark.parametrize("symmetric_loss", losses.SYMMETRIC_LOSSES)
def test_gradients_reach_the_scale_channels_and_are_finite_at_zero_rotation(symmetric_loss):
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(7), True)
    y_true[..., :3] = 0.0
    y_pred[..., :3] = 0.0  # zero rotation on both sides
    loss = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss)
    for case in ("offset", "exact"):
        pred = tf.Variable(y_true[..., :9] if case == "exact" else y_pred)
        with tf.GradientTape() as tape:
            value = loss(y_true, pred)
        gradient = tape.gradient(value, pred).numpy()
        assert np.all(np.isfinite(gradient)), case
        positive = y_true[..., -1] == 1
        assert np.all(gradient[~positive] == 0.0)
        if case == "offset":
            scale_gradient = np.abs(gradient[..., 3:6][positive])
            assert np.all(scale_gradient.sum(axis=-1) > 0.0)
            assert np.any(np.abs(gradient[..., :3][positive]) > 0.0)  # rotation too, at angle 0
        else:
            assert float(value) < 1e-3


def test_gradients_reach_a_dense_scaling_head():
    """A tiny model whose Dense layer produces the scale slice gets finite, non-zero gradients."""
    anchors = 5
    rotation = keras.Input((anchors, 3), name="rotation")
    features = keras.Input((anchors, 4), name="features")
    translation = keras.Input((anchors, 3), name="translation")
    scaling = keras.layers.Dense(3, name="scaling", kernel_initializer="zeros", bias_initializer="ones")(features)
    output = keras.layers.Concatenate(name="transformation")([rotation, scaling, translation])
    model = keras.Model([rotation, features, translation], output)

    rng = np.random.default_rng(8)
    points = np.stack([cube_corners([60, 80, 100])])
    t_true = np.tile([[[0.0, 0.0, 800.0]]], (1, anchors, 1))
    y_true = np.concatenate(
        [
            np.zeros((1, anchors, 3)),  # zero rotation
            np.full((1, anchors, 3), 1.2),
            t_true,
            np.array([[[0], [1], [0], [1], [0]]]),  # symmetric and not
            np.zeros((1, anchors, 1)),
            np.array([[[1], [1], [1], [1], [0]]]),
        ],
        axis=-1,
    ).astype(np.float32)
    inputs = [np.zeros((1, anchors, 3), np.float32), rng.normal(size=(1, anchors, 4)).astype(np.float32), t_true.astype(np.float32)]
    for symmetric_loss in losses.SYMMETRIC_LOSSES:
        loss = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss)
        with tf.GradientTape() as tape:
            value = loss(y_true, model(inputs))
        kernel_gradient, bias_gradient = tape.gradient(value, model.get_layer("scaling").trainable_variables)
        for gradient in (kernel_gradient.numpy(), bias_gradient.numpy()):
            assert np.all(np.isfinite(gradient))
            assert np.all(np.abs(gradient) > 0.0)
        # The scale of 1 is below the true 1.2: the gradient step grows it.
        assert np.all(bias_gradient.numpy() < 0.0)


def test_plain_add_s_collapses_and_the_volume_term_stops_it():
    """A symmetric box seen with a 45 degree rotation error about z.

    Plain ADD-S is smaller for a shrunken prediction than for the true size (the
    collapse of the ePose paper); ADD-S + extent term has its minimum at the true
    size and costs more for the shrunken prediction than plain ADD-S saves.
    """
    points = cube_corners([80, 60, 100])[None].astype(np.float32)
    scales = np.round(np.linspace(0.3, 1.3, 21), 3)
    y_true = np.array([[[0, 0, 0, 1, 1, 1, 0, 0, 500, 1, 0, 1]]], np.float32)
    y_pred = np.tile(np.array([[[0, 0, 0.25, 1, 1, 1, 0, 0, 500]]], np.float32), (len(scales), 1, 1))
    y_pred[:, 0, 3:6] = scales[:, None]
    y_true = np.tile(y_true, (len(scales), 1, 1))

    def per_scale(symmetric_loss):
        loss = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss)
        return np.array([float(loss(y_true[i : i + 1], y_pred[i : i + 1])) for i in range(len(scales))])

    plain, volume = per_scale("add_s"), per_scale("add_s_volume")
    one, shrunk = int(np.where(scales == 1.0)[0][0]), int(np.argmin(plain))
    # Collapse: plain ADD-S prefers a smaller box (minimum at 0.9 here).
    assert scales[shrunk] < 1.0
    assert plain[shrunk] < plain[one] - 0.5
    # Guard: the minimum is the true size, and shrinking costs more than with ADD-S.
    assert scales[np.argmin(volume)] == 1.0
    assert volume[shrunk] - volume[one] > plain[shrunk] - plain[one]
    assert volume[shrunk] > volume[one]


@pytest.mark.parametrize("pose_loss, rotation_weight, symmetric_loss",
                         [("joint", 1.0, "add_s"), ("disentangled", 3.0, "add_s"), ("disentangled", 1.0, "add_s_volume")])
def test_scale_apart_matches_numpy(pose_loss, rotation_weight, symmetric_loss):
    points, y_true, y_pred = transformation_inputs(np.random.default_rng(21), True)
    loss = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss, pose_loss=pose_loss,
                              rotation_weight=rotation_weight, scale_loss="apart")
    expected = transformation_numpy(y_true, y_pred, points, True, symmetric_loss, pose_loss=pose_loss,
                                    rotation_weight=rotation_weight, scale_loss="apart")
    np.testing.assert_allclose(float(loss(y_true, y_pred)), expected, rtol=1e-4)
    shared = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss, pose_loss=pose_loss,
                                rotation_weight=rotation_weight)
    assert abs(float(shared(y_true, y_pred)) - expected) > 1e-2 * expected
    assert float(loss(y_true, y_true[..., :9].copy())) < 1e-3
    restored = TransformationLoss.from_config(json.loads(json.dumps(loss.get_config())))
    assert restored.scale_loss == "apart"
    np.testing.assert_allclose(float(restored(y_true, y_pred)), expected, rtol=1e-4)


@pytest.mark.parametrize("symmetric", [0, 1])
def test_with_the_scale_apart_a_rotation_error_no_longer_rewards_a_smaller_object(symmetric):
    """A box seen with a 45 degree rotation error about z, the scale swept.

    In the shared point term (ADD for the asymmetric box, ADD-S for the symmetric one) a smaller
    box scores better; with the scale apart the minimum is the true size, and the
    rotation error's share no longer depends on the predicted scale.
    """
    points = cube_corners([80, 60, 100])[None].astype(np.float32)
    scales = np.round(np.linspace(0.3, 1.3, 21), 3)
    y_true = np.tile(np.array([[[0, 0, 0, 1.1, 0.9, 1, 0, 0, 500, symmetric, 0, 1]]], np.float32), (len(scales), 1, 1))
    y_pred = np.tile(np.array([[[0, 0, 0.25, 1, 1, 1, 0, 0, 500]]], np.float32), (len(scales), 1, 1))
    y_pred[:, 0, 3:6] = scales[:, None] * y_true[:, 0, 3:6]

    def per_scale(scale_loss):
        loss = TransformationLoss(points, scale_subnet=True, scale_loss=scale_loss)
        return np.array([float(loss(y_true[i : i + 1], y_pred[i : i + 1])) for i in range(len(scales))])

    shared, apart = per_scale("shared"), per_scale("apart")
    one = int(np.where(scales == 1.0)[0][0])
    assert scales[np.argmin(shared)] < 1.0 and shared.min() < shared[one] - 0.1
    assert scales[np.argmin(apart)] == 1.0
    # At the true size the two agree; off it the rotation's share stays, and the scale's own term is
    # |p * (s - 1) s_true|, linear in |s - 1|.
    np.testing.assert_allclose(apart[one], shared[one], rtol=1e-6)
    own = apart - apart[one]
    radius = float(np.mean(np.linalg.norm(points[0] * y_true[0, 0, 3:6], axis=-1)))
    np.testing.assert_allclose(own, radius * np.abs(scales - 1.0), rtol=1e-4, atol=1e-3)


def test_scale_apart_needs_the_scale_subnet_and_a_known_name():
    points = cube_corners([80, 60, 100])[None].astype(np.float32)
    with pytest.raises(ValueError, match="scale_subnet=True"):
        TransformationLoss(points, scale_loss="apart")
    with pytest.raises(ValueError, match="scale_loss"):
        TransformationLoss(points, scale_subnet=True, scale_loss="separate")


def test_descent_on_the_scale_collapses_the_volume_under_plain_add_s_only():
    """Gradient descent on a per-axis scale, pose fixed with a rotation error.

    Plain ADD-S shrinks the volume to about half; with the extent term it stays near 1.
    """
    points = cube_corners([80, 60, 100])[None].astype(np.float32)
    y_true = tf.constant([[[0, 0, 0, 1, 1, 1, 0, 0, 500, 1, 0, 1]]], tf.float32)
    rotation, translation = tf.constant([0.1, 0.2, 0.3]), tf.constant([0.0, 0.0, 500.0])
    volumes = {}
    for symmetric_loss in losses.SYMMETRIC_LOSSES:
        loss = TransformationLoss(points, scale_subnet=True, symmetric_loss=symmetric_loss)
        scale = tf.Variable([1.0, 1.0, 1.0])

        @tf.function
        def step():
            with tf.GradientTape() as tape:
                value = loss(y_true, tf.concat([rotation, scale, translation], 0)[None, None])
            scale.assign_sub(1e-3 * tape.gradient(value, scale))

        for _ in range(300):
            step()
        volumes[symmetric_loss] = float(np.prod(scale.numpy()))
    assert volumes["add_s"] < 0.6
    assert 0.9 < volumes["add_s_volume"] < 1.1


# === serialization, compile ===


def all_losses():
    points = np.stack([cube_corners([50, 60, 70]), cube_corners([90, 40, 30])]).astype(np.float32)
    return [
        FocalLoss(alpha=0.3, gamma=1.5, cutoff=0.4),
        SmoothL1Loss(sigma=2.0),
        TransformationLoss(points, scale_subnet=True, symmetric_loss="add_s_volume", volume_weight=2.5),
        TransformationLoss(points),
    ]


def inputs_for(loss, rng):
    if isinstance(loss, FocalLoss):
        return classification_inputs(rng, classes=2)
    if isinstance(loss, SmoothL1Loss):
        state = random_states(rng, (2, 6))
        y_true = np.concatenate([rng.normal(size=(2, 6, 4)), state[..., None]], -1).astype(np.float32)
        return y_true, rng.normal(size=(2, 6, 4)).astype(np.float32)
    _, y_true, y_pred = transformation_inputs(rng, loss.scale_subnet, num_classes=2)
    return y_true, y_pred


@pytest.mark.parametrize("index", range(4))
def test_serialization_round_trip_gives_the_same_value(index):
    loss = all_losses()[index]
    y_true, y_pred = inputs_for(loss, np.random.default_rng(9))
    expected = float(loss(y_true, y_pred))
    from_config = type(loss).from_config(loss.get_config())
    serialized = keras.saving.serialize_keras_object(loss)
    assert serialized["registered_name"].startswith("efficientpose>")
    deserialized = keras.saving.deserialize_keras_object(serialized)
    for copy in (from_config, deserialized):
        assert type(copy) is type(loss)
        assert copy.get_config() == loss.get_config()
        np.testing.assert_allclose(float(copy(y_true, y_pred)), expected, rtol=1e-6)


def test_compile_fit_and_reload_with_the_loss_dict(tmp_path):
    anchors, classes = 6, 2
    points = np.stack([cube_corners([50, 60, 70]), cube_corners([90, 40, 30])]).astype(np.float32)
    features = keras.Input((anchors, 4))
    outputs = {
        "classification": keras.layers.Dense(classes, activation="sigmoid", name="classification")(features),
        "regression": keras.layers.Dense(4, name="regression")(features),
        "transformation": keras.layers.Dense(9, name="transformation", bias_initializer="ones")(features),
    }
    model = keras.Model(features, outputs)
    model.compile(
        optimizer=keras.optimizers.Adam(1e-4, clipnorm=0.001),
        loss=losses.build_losses(points, scale_subnet=True, symmetric_loss="add_s_volume"),
        loss_weights=dict(DEFAULT_LOSS_WEIGHTS),
    )
    rng = np.random.default_rng(10)
    y_cls, _ = classification_inputs(rng, batch=2, anchors=anchors, classes=classes)
    y_reg, _ = inputs_for(SmoothL1Loss(), rng)
    _, y_tr, _ = transformation_inputs(rng, True, batch=2, anchors=anchors, num_classes=2)
    x = rng.normal(size=(2, anchors, 4)).astype(np.float32)
    targets = {"classification": y_cls, "regression": y_reg, "transformation": y_tr}
    history = model.fit(x, targets, batch_size=2, epochs=2, verbose=0)
    assert all(np.isfinite(v) for v in history.history["loss"])

    path = tmp_path / "model.keras"
    model.save(path)
    reloaded = keras.saving.load_model(path)  # no custom_objects
    expected = model.evaluate(x, targets, verbose=0, return_dict=True)
    actual = reloaded.evaluate(x, targets, verbose=0, return_dict=True)
    np.testing.assert_allclose(actual["loss"], expected["loss"], rtol=1e-5)
    transformation = reloaded.loss["transformation"]
    assert isinstance(transformation, TransformationLoss)
    assert transformation.symmetric_loss == "add_s_volume"
    np.testing.assert_array_equal(transformation.model_points, points)


# === bad arguments ===


@pytest.mark.parametrize("shape", [(8, 3), (2, 8, 2), (0, 8, 3), (2, 0, 3)])
def test_wrong_model_points_shape_raises(shape):
    with pytest.raises(ValueError, match=re.escape(str(shape))):
        TransformationLoss(np.zeros(shape, np.float32))


def test_bad_arguments_raise_with_the_value():
    points = cube_corners([10, 20, 30])[None]
    with pytest.raises(ValueError, match="'add_x'"):
        TransformationLoss(points, symmetric_loss="add_x")
    with pytest.raises(ValueError, match="num_rotation_parameters \\(4\\)"):
        TransformationLoss(points, num_rotation_parameters=4)
    with pytest.raises(ValueError, match="scale_subnet=True"):
        TransformationLoss(points, symmetric_loss="add_s_volume")
    with pytest.raises(ValueError, match="volume_weight \\(-1"):
        TransformationLoss(points, scale_subnet=True, symmetric_loss="add_s_volume", volume_weight=-1)
    with pytest.raises(ValueError, match="NaN"):
        TransformationLoss(np.full((1, 8, 3), np.nan))
    with pytest.raises(ValueError, match="rotation_weight \\(2.0\\).*pose_loss='joint' has one term"):
        TransformationLoss(points, rotation_weight=2.0)
    with pytest.raises(ValueError, match="rotation_weight \\(0.0\\) must be a finite number > 0"):
        TransformationLoss(points, pose_loss="disentangled", rotation_weight=0.0)
    with pytest.raises(ValueError, match="alpha \\(1.5\\)"):
        FocalLoss(alpha=1.5)
    with pytest.raises(ValueError, match="sigma \\(0"):
        SmoothL1Loss(sigma=0)
    loss = TransformationLoss(points, scale_subnet=True)
    with pytest.raises(ValueError, match="6 channels; this loss expects 9"):
        loss(np.zeros((1, 2, 12), np.float32), np.zeros((1, 2, 6), np.float32))


# === tf.distribute ===

REPLICA_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import tensorflow as tf
    cpu = tf.config.list_physical_devices("CPU")[0]
    tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
    import keras
    from efficientpose.losses import DEFAULT_LOSS_WEIGHTS, build_losses

    data = np.load(sys.argv[1])
    targets = {name: data[name] for name in ("classification", "regression", "transformation")}

    def one_step(strategy, copies, initial):
        with strategy.scope():
            features = keras.Input(data["x"].shape[1:])
            outputs = {name: keras.layers.Dense(width, activation=activation, name=name)(features)
                       for name, width, activation in (("classification", 2, "sigmoid"), ("regression", 4, None),
                                                       ("transformation", 9, None))}
            model = keras.Model(features, outputs)
            if initial is not None:
                model.set_weights(initial)
            model.compile(optimizer=keras.optimizers.SGD(0.1),
                          loss=build_losses(data["points"], scale_subnet=True), loss_weights=DEFAULT_LOSS_WEIGHTS)
        before = [w.numpy() for w in model.trainable_weights]
        repeat = lambda a: np.concatenate([a] * copies)
        history = model.fit(repeat(data["x"]), {k: repeat(v) for k, v in targets.items()}, batch_size=copies,
                            epochs=1, shuffle=False, verbose=0)
        return before, [w.numpy() - b for w, b in zip(model.trainable_weights, before)], history.history["loss"][0]

    initial, single, single_loss = one_step(tf.distribute.get_strategy(), 1, None)
    strategy = tf.distribute.MirroredStrategy(["/cpu:0", "/cpu:1"])
    _, mirrored, mirrored_loss = one_step(strategy, 2, initial)
    print("RESULT " + json.dumps({
        "replicas": strategy.num_replicas_in_sync,
        "update_norm": float(sum(np.abs(u).sum() for u in single)),
        "max_difference": float(max(np.abs(a - b).max() for a, b in zip(single, mirrored))),
        "losses": [float(single_loss), float(mirrored_loss)]}))
""")


def test_one_step_under_mirrored_strategy_equals_one_step_without(tmp_path):
    """Each of two replicas gets the same sample: the update must equal the single-device one."""
    rng = np.random.default_rng(12)
    anchors = 6
    y_cls, _ = classification_inputs(rng, batch=1, anchors=anchors, classes=2)
    y_reg, _ = inputs_for(SmoothL1Loss(), rng)
    points, y_tr, _ = transformation_inputs(rng, True, batch=1, anchors=anchors, num_classes=2)
    data = tmp_path / "batch.npz"
    np.savez(data, x=rng.normal(size=(1, anchors, 4)).astype(np.float32), classification=y_cls,
             regression=y_reg[:1], transformation=y_tr, points=points)
    done = subprocess.run([sys.executable, "-c", REPLICA_SCRIPT, str(data)], capture_output=True, text=True,
                          timeout=240, env=dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3"),
                          cwd=str(pathlib.Path(__file__).resolve().parents[2]))
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(lines[-1][len("RESULT "):])
    assert result["replicas"] == 2 and result["update_norm"] > 1e-3
    assert result["max_difference"] <= 1e-6 * max(1.0, result["update_norm"])
    np.testing.assert_allclose(result["losses"][1], result["losses"][0], rtol=1e-5)
