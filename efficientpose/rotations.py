"""Rotation forms of the rotation head, as TensorFlow functions (batched, float32-safe).

The head predicts one of two forms (``ModelConfig.num_rotation_parameters``):

* 3: the original's axis-angle vector divided by pi;
* 6: the continuous 6D form: the first two columns of the rotation matrix,
  made orthonormal by Gram-Schmidt. Every rotation has a neighbourhood in which
  this map is smooth, which axis-angle (and any 3- or 4-number form) cannot
  offer; that continuity is what makes it easier to regress. The raw outputs
  are offsets from the identity's two columns, so a head whose outputs start
  near zero starts at the identity rotation, as the axis-angle head does.

The targets, the prediction outputs and every file format stay axis-angle:
``to_axis_angle_over_pi`` converts the 6D form where the network's outputs
leave the graph.
"""

from __future__ import annotations

import math

import tensorflow as tf

from epose.core.config import ROTATION_PARAMETERS

# Below this squared angle (rad^2) Rodrigues' coefficients use their Taylor series.
_SMALL_ANGLE_SQUARED = 1e-6
# Norms below this are treated as zero when normalising (a degenerate 6D output).
_EPSILON = 1e-8


def axis_angle_to_matrix(axis_angle):
    """Rotation matrices from axis-angle vectors (Rodrigues' formula).

    ``R = I + a K + b K^2`` with ``K`` the cross-product matrix of the
    axis-angle vector ``v`` (not normalised), ``theta = |v|``,
    ``a = sin(theta) / theta`` and ``b = (1 - cos(theta)) / theta^2``. Near
    ``theta = 0`` both coefficients switch to their Taylor series, so values
    and gradients stay finite at the zero rotation.

    Args:
        axis_angle: float tensor (..., 3). Rotation vector in radians
            (axis times angle).

    Returns:
        Float tensor (..., 3, 3), rotating column vectors: ``x' = R x``.
    """
    v = tf.convert_to_tensor(axis_angle)
    theta_sq = tf.reduce_sum(tf.square(v), axis=-1)
    small = theta_sq < _SMALL_ANGLE_SQUARED
    safe_sq = tf.where(small, tf.ones_like(theta_sq), theta_sq)
    theta = tf.sqrt(safe_sq)
    a = tf.where(small, 1.0 - theta_sq / 6.0, tf.sin(theta) / theta)
    b = tf.where(small, 0.5 - theta_sq / 24.0, (1.0 - tf.cos(theta)) / safe_sq)

    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = tf.zeros_like(x)
    k = tf.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1)
    k = tf.reshape(k, tf.concat([tf.shape(v)[:-1], [3, 3]], axis=0))
    eye = tf.eye(3, dtype=v.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * tf.matmul(k, k)


def _normalized(v):
    return v / tf.maximum(tf.norm(v, axis=-1, keepdims=True), _EPSILON)


def six_d_to_matrix(six_d):
    """Rotation matrices from the head's 6D outputs.

    Args:
        six_d: float tensor (..., 6): offsets of the first (0:3) and second
            (3:6) matrix column from the identity's (1, 0, 0) and (0, 1, 0).

    Returns:
        Float tensor (..., 3, 3): columns ``b1 = a1 / |a1|``, ``b2`` = ``a2``
        made orthogonal to ``b1`` and normalised, ``b3 = b1 x b2``.
    """
    six_d = tf.convert_to_tensor(six_d)
    identity = tf.constant([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=six_d.dtype)
    columns = six_d + identity
    b1 = _normalized(columns[..., 0:3])
    a2 = columns[..., 3:6]
    b2 = _normalized(a2 - tf.reduce_sum(b1 * a2, axis=-1, keepdims=True) * b1)
    return tf.stack([b1, b2, _cross(b1, b2)], axis=-1)


def _cross(a, b):
    """a x b of (..., 3) tensors, written out: OpenVINO's converter has no rule for TensorFlow's Cross op."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return tf.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def matrix_to_axis_angle(matrix):
    """Axis-angle vectors (..., 3), radians, of rotation matrices (..., 3, 3).

    Through the unit quaternion, taken from whichever of its four components
    is largest (Shepperd's method), so the result stays exact near 0 and near
    pi. The angle is in [0, pi].
    """
    m = tf.convert_to_tensor(matrix)
    r00, r01, r02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    r10, r11, r12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    r20, r21, r22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 * (component)^2 of w, x, y, z.
    squares = tf.stack([1.0 + r00 + r11 + r22, 1.0 + r00 - r11 - r22,
                        1.0 - r00 + r11 - r22, 1.0 - r00 - r11 + r22], axis=-1)
    pick = tf.argmax(squares, axis=-1)
    big = 0.5 * tf.sqrt(tf.maximum(tf.reduce_max(squares, axis=-1), _EPSILON))  # the largest component
    quarter = 0.25 / big
    # Each row: (w, x, y, z) computed from the component that row takes as the largest.
    from_w = tf.stack([big, (r21 - r12) * quarter, (r02 - r20) * quarter, (r10 - r01) * quarter], axis=-1)
    from_x = tf.stack([(r21 - r12) * quarter, big, (r01 + r10) * quarter, (r02 + r20) * quarter], axis=-1)
    from_y = tf.stack([(r02 - r20) * quarter, (r01 + r10) * quarter, big, (r12 + r21) * quarter], axis=-1)
    from_z = tf.stack([(r10 - r01) * quarter, (r02 + r20) * quarter, (r12 + r21) * quarter, big], axis=-1)
    candidates = tf.stack([from_w, from_x, from_y, from_z], axis=-2)  # (..., 4, 4)
    quaternion = tf.gather(candidates, pick, axis=-2, batch_dims=len(pick.shape))
    quaternion = quaternion * tf.where(quaternion[..., :1] < 0.0, -1.0, 1.0)  # w >= 0: angle <= pi
    w, vector = quaternion[..., 0], quaternion[..., 1:]
    sine = tf.norm(vector, axis=-1)
    angle = 2.0 * tf.atan2(sine, w)
    # angle / sin(angle / 2) -> 2 as the angle -> 0.
    factor = tf.where(sine > 1e-7, angle / tf.maximum(sine, 1e-7), 2.0 / tf.maximum(w, _EPSILON))
    return vector * factor[..., None]


def rotation_matrix(rotation, num_rotation_parameters):
    """Rotation matrices (..., 3, 3) of the head's rotation output.

    Args:
        rotation: float tensor (..., 3) axis-angle / pi, or (..., 6) 6D offsets.
        num_rotation_parameters: 3 or 6, the form of ``rotation``.
    """
    if num_rotation_parameters == 3:
        return axis_angle_to_matrix(rotation * math.pi)
    if num_rotation_parameters == 6:
        return six_d_to_matrix(rotation)
    raise ValueError(f"num_rotation_parameters must be one of {sorted(ROTATION_PARAMETERS.values())}, "
                     f"got {num_rotation_parameters!r}.")


def to_axis_angle_over_pi(rotation, num_rotation_parameters):
    """The head's rotation output as the original's axis-angle / pi (..., 3)."""
    if num_rotation_parameters == 3:
        return tf.convert_to_tensor(rotation)
    return matrix_to_axis_angle(rotation_matrix(rotation, num_rotation_parameters)) / math.pi
