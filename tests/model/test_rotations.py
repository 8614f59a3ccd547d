"""The rotation head's forms: 6D and axis-angle to matrices, matrices to axis-angle, the 6D model."""

import math

import numpy as np
import pytest
import tensorflow as tf
from scipy.spatial.transform import Rotation

from efficientpose import rotations
from efficientpose.losses import TransformationLoss
from epose.core import geometry
from epose.core.outputs import transformation_target_width


def _rotations():
    """Random rotations plus the hard cases: identity, exactly pi, just under pi, tiny angles."""
    random = Rotation.random(64, random_state=0).as_matrix()
    hard = Rotation.from_rotvec([[0, 0, 0], [math.pi, 0, 0], [0, math.pi, 0], [1, 1, 0] / np.sqrt(2) * math.pi,
                                 [0, 0, math.pi - 1e-4], [1e-7, 0, 0], [0, -2e-5, 1e-5]]).as_matrix()
    return np.concatenate([random, hard]).astype(np.float32)


def test_matrix_to_axis_angle_inverts_rodrigues_everywhere_including_pi_and_zero():
    R = _rotations()
    vectors = rotations.matrix_to_axis_angle(tf.constant(R)).numpy()
    np.testing.assert_allclose(Rotation.from_rotvec(vectors).as_matrix(), R, atol=2e-6)
    assert np.all(np.linalg.norm(vectors, axis=-1) <= math.pi + 1e-5)
    np.testing.assert_allclose(vectors[-2], [1e-7, 0, 0], atol=1e-9)


def test_six_d_of_a_rotation_gives_it_back_and_zero_is_the_identity():
    R = _rotations()
    six_d = np.concatenate([R[:, :, 0] - [1, 0, 0], R[:, :, 1] - [0, 1, 0]], axis=1)
    np.testing.assert_allclose(rotations.six_d_to_matrix(tf.constant(six_d)).numpy(), R, atol=1e-6)
    np.testing.assert_allclose(rotations.six_d_to_matrix(tf.zeros((1, 6))).numpy()[0], np.eye(3), atol=0)


def test_any_six_numbers_give_a_proper_rotation():
    raw = tf.constant(np.random.default_rng(1).normal(scale=3.0, size=(100, 6)), tf.float32)
    R = rotations.six_d_to_matrix(raw).numpy()
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)


def test_the_six_d_map_has_gradients_at_the_identity():
    raw = tf.Variable(tf.zeros((2, 6)))
    with tf.GradientTape() as tape:
        loss = tf.reduce_sum(rotations.six_d_to_matrix(raw) * tf.constant(np.random.default_rng(0).normal(size=(3, 3)),
                                                                          tf.float32))
    gradient = tape.gradient(loss, raw).numpy()
    assert np.all(np.isfinite(gradient)) and np.abs(gradient).sum() > 0


def test_an_unknown_rotation_form_is_refused_by_name():
    with pytest.raises(ValueError, match="3, 6"):
        rotations.rotation_matrix(tf.zeros((1, 4)), 4)
    with pytest.raises(ValueError, match="3 for axis-angle, 6 for the 6D form"):
        TransformationLoss(np.ones((1, 8, 3)), num_rotation_parameters=4)


def _targets(R_true, t_true, width):
    """A (1, 1, width) transformation target: axis-angle / pi, translation, flag, class, positive."""
    target = np.zeros((1, 1, width), np.float32)
    target[0, 0, :3] = geometry.matrix_to_axis_angle(R_true) / math.pi
    target[0, 0, 3:6] = t_true
    target[0, 0, -1] = 1.0
    return target


def test_the_loss_of_a_six_d_prediction_is_the_add_of_its_matrix_against_the_axis_angle_target():
    points = np.random.default_rng(0).normal(scale=50.0, size=(1, 20, 3)).astype(np.float32)
    R_true = Rotation.from_rotvec([0.3, -1.0, 2.5]).as_matrix()
    R_pred = Rotation.from_rotvec([0.2, -1.1, 2.4]).as_matrix()
    t_true, t_pred = np.array([10.0, -5.0, 800.0]), np.array([12.0, -5.0, 790.0])
    loss = TransformationLoss(points, num_rotation_parameters=6)
    prediction = np.concatenate([R_pred[:, 0] - [1, 0, 0], R_pred[:, 1] - [0, 1, 0], t_pred])[None, None].astype(np.float32)
    y_true = _targets(R_true, t_true, transformation_target_width(False))
    expected = np.mean(np.linalg.norm((points[0] @ R_pred.T + t_pred) - (points[0] @ R_true.T + t_true), axis=-1))
    assert float(loss(y_true, prediction)) == pytest.approx(expected, rel=1e-4)
    with pytest.raises(ValueError, match="expects 9"):
        loss(y_true, prediction[..., :6])


def test_the_conversion_layer_turns_six_d_outputs_into_axis_angle_over_pi():
    from efficientpose.layers import RotationToAxisAngle

    vectors = np.array([[0.3, -1.0, 2.5], [0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    R = Rotation.from_rotvec(vectors).as_matrix()
    six_d = np.concatenate([R[:, :, 0] - [1, 0, 0], R[:, :, 1] - [0, 1, 0]], axis=1)[None].astype(np.float32)
    layer = RotationToAxisAngle()
    np.testing.assert_allclose(layer(six_d).numpy()[0], vectors / math.pi, atol=2e-6)
    assert RotationToAxisAngle.from_config(layer.get_config()).compute_output_shape((2, 5, 6)) == (2, 5, 3)


def test_a_six_d_model_has_six_rotation_channels_and_axis_angle_predictions():
    from efficientpose.model import build_efficientpose

    model = build_efficientpose(0, 1, input_size=128, num_rotation_parameters=6)
    assert model.get_layer("rotation").output.shape[-1] == 6
    assert model.outputs[2].shape[-1] == 9
    rotation = model.prediction.outputs[model.prediction_output_names.index("rotations")]
    assert rotation.shape[-1] == 3
    rebuilt = type(model).from_config(model.get_config())
    assert rebuilt.config.num_rotation_parameters == 6
