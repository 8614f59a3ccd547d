"""Training losses of EfficientPose / ePose as serializable Keras losses.

Three losses, one per training output of the model:

* ``FocalLoss`` for ``classification`` (sigmoid scores, RetinaNet focal loss),
* ``SmoothL1Loss`` for ``regression`` (2D box deltas),
* ``TransformationLoss`` for ``transformation`` (rotation, optional scale,
  translation): ADD on asymmetric and ADD-S on symmetric objects, computed on
  the prior points of each class (cube corners or mesh samples) in dataset
  units (mm for Linemod).

Every loss returns one scalar per batch, normalised the way the original
(keras-retinanet / EfficientPose) does: the focal and smooth L1 sums are
divided by the number of positive anchors in the batch (at least 1), the
transformation loss is the mean over positive anchors (0 when there are none;
``pose_weighting="instance"`` averages over object instances instead).
Sample weights are therefore not meaningful for these losses.

Under a ``tf.distribute`` strategy each loss also divides by the number of
replicas (``_per_replica``): Keras scales per-sample losses by 1 / replicas
before the replicas' gradients are summed, but leaves a loss that returns a
scalar as it is, so without the factor gradients and reported values would
be ``replicas`` times too large. With one replica the factor is 1.

The columns of the transformation output and target are named in one place,
``epose.core.outputs.transformation_target_layout``.

Differences from the originals:

* the points are never zero padded: ``model_points`` has one fixed number of
  points per class, chosen by the caller;
* with ``scale_subnet=True`` the predicted scale is ``y_pred[..., 3:6]`` and the
  target points use the instance's true scale ``y_true[..., 3:6]``, so the
  scale is supervised by the instance's own size, not by the class prior;
* ADD-S is the metric's definition: the mean over *target* points of the
  distance to the nearest *predicted* point. The ePose/EfficientPose code
  averages over predicted points instead, which a learned scale can drive to
  0 by shrinking the whole prediction onto one target point.
"""

from __future__ import annotations

import keras
import numpy as np
import tensorflow as tf

from efficientpose.rotations import axis_angle_to_matrix, rotation_matrix
from epose.core.config import (DEFAULT_LOSS_WEIGHTS, POSE_LOSSES, POSE_WEIGHTINGS, ROTATION_PARAMETERS,
                                SCALE_LOSSES)
from epose.core.outputs import (
    NUM_ROTATION_PARAMETERS,
    transformation_target_layout,
    transformation_target_width,
    transformation_width,
)

__all__ = ["DEFAULT_LOSS_WEIGHTS", "ORIGINAL_FOCAL_GAMMA", "FocalLoss", "SmoothL1Loss", "TransformationLoss",
           "add_distance", "add_s_distance", "axis_angle_to_matrix", "build_losses", "extent_log_error",
           "transform_points"]

# The original EfficientPose train.py calls its focal loss with gamma = 1.5
# (keras-retinanet's default is 2.0, which FocalLoss uses by default).
ORIGINAL_FOCAL_GAMMA = 1.5

SYMMETRIC_LOSSES = ("add_s", "add_s_volume")

# Anchor states in the last column of every target.
_IGNORE, _BACKGROUND, _POSITIVE = -1.0, 0.0, 1.0


def _anchor_state(y_true):
    """The anchor state (B, A) of a target: -1 ignore, 0 background, 1 positive."""
    return tf.round(y_true[..., -1])


def _per_replica(value):
    """A batch-scalar loss divided by the replicas of the current tf.distribute strategy."""
    replicas = tf.distribute.get_strategy().num_replicas_in_sync
    return value / tf.cast(replicas, value.dtype)


def _safe_sqrt(x):
    """sqrt(x) for x >= 0 with a zero (not NaN) gradient at x = 0."""
    positive = x > 0.0
    return tf.where(positive, tf.sqrt(tf.where(positive, x, tf.ones_like(x))), tf.zeros_like(x))


def transform_points(points, rotation, translation, scale=None):
    """Scales, rotates and translates point sets: ``R (points * scale) + t``.

    Args:
        points: float tensor (N, P, 3). Points in the object frame (mm).
        rotation: float tensor (N, 3, 3). Rotation matrices.
        translation: float tensor (N, 3). Translations (mm).
        scale: float tensor (N, 3) or None. Per-axis scale of the points
            (unitless); None means 1.

    Returns:
        Float tensor (N, P, 3): the transformed points (mm).
    """
    if scale is not None:
        points = points * scale[:, None, :]
    return tf.einsum("nij,npj->npi", rotation, points) + translation[:, None, :]


def add_distance(points_pred, points_true):
    """ADD: mean distance between corresponding points.

    Args:
        points_pred: float tensor (N, P, 3). Points under the predicted pose (mm).
        points_true: float tensor (N, P, 3). The same points under the true pose (mm).

    Returns:
        Float tensor (N,): mean point distance per instance (mm).
    """
    return tf.reduce_mean(_safe_sqrt(tf.reduce_sum(tf.square(points_pred - points_true), axis=-1)), axis=-1)


def add_s_distance(points_pred, points_true):
    """ADD-S: mean over true points of the distance to the nearest predicted point.

    Memory is O(N * P^2): fine for cube corners and a few hundred mesh points.

    Args:
        points_pred: float tensor (N, P, 3). Points under the predicted pose (mm).
        points_true: float tensor (N, P, 3). Points under the true pose (mm).

    Returns:
        Float tensor (N,): mean nearest-point distance per instance (mm).
    """
    # (N, P_true, P_pred) squared distances; the min of squares, then one sqrt.
    diff = points_true[:, :, None, :] - points_pred[:, None, :, :]
    nearest_sq = tf.reduce_min(tf.reduce_sum(tf.square(diff), axis=-1), axis=-1)
    return tf.reduce_mean(_safe_sqrt(nearest_sq), axis=-1)


def extent_log_error(scale_pred, scale_true, floor=1e-6):
    """Mean per-axis |log(predicted scale / true scale)| (unitless).

    Args:
        scale_pred: float tensor (N, 3). Predicted per-axis scale; values below
            ``floor`` are clamped to it (a linear scale head may go negative).
        scale_true: float tensor (N, 3). True per-axis scale (> 0).
        floor: float. Smallest scale used in the logarithm.

    Returns:
        Float tensor (N,).
    """
    ratio = tf.maximum(scale_pred, floor) / tf.maximum(scale_true, floor)
    return tf.reduce_mean(tf.abs(tf.math.log(ratio)), axis=-1)


@keras.saving.register_keras_serializable(package="efficientpose")
class FocalLoss(keras.losses.Loss):
    """Focal loss of the classification output (Lin et al. 2017, RetinaNet).

    Per non-ignored anchor and class: ``w * BCE(label, score)`` with
    ``w = alpha * (1 - p)^gamma`` for positive labels (label > cutoff) and
    ``(1 - alpha) * p^gamma`` for negative ones; summed over anchors and
    classes and divided by the number of positive anchors (at least 1).

    Args:
        alpha: float. Weight of positive labels, in [0, 1].
        gamma: float. Focusing exponent, >= 0. The original EfficientPose
            trains with ``ORIGINAL_FOCAL_GAMMA`` (1.5).
        cutoff: float. Labels above it count as positive.

    Call:
        y_true: (B, A, C + 1). One-hot labels, then the anchor state
            (-1 ignore, 0 background, 1 positive).
        y_pred: (B, A, C). Sigmoid scores in [0, 1].
        Returns a scalar.
    """

    def __init__(self, alpha=0.25, gamma=2.0, cutoff=0.5, name="focal_loss", **kwargs):
        super().__init__(name=name, **kwargs)
        if not 0.0 <= float(alpha) <= 1.0:
            raise ValueError(f"alpha ({alpha}) must lie in [0, 1].")
        if float(gamma) < 0.0:
            raise ValueError(f"gamma ({gamma}) must be >= 0.")
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        self.cutoff = float(cutoff)

    def call(self, y_true, y_pred):
        labels = y_true[..., :-1]
        state = _anchor_state(y_true)
        epsilon = keras.config.epsilon()
        scores = tf.clip_by_value(y_pred, epsilon, 1.0 - epsilon)

        is_label = labels > self.cutoff
        alpha_factor = tf.where(is_label, self.alpha, 1.0 - self.alpha)
        focal_weight = alpha_factor * tf.pow(tf.where(is_label, 1.0 - scores, scores), self.gamma)
        bce = -(labels * tf.math.log(scores) + (1.0 - labels) * tf.math.log(1.0 - scores))
        per_class = focal_weight * bce

        keep = tf.not_equal(state, _IGNORE)[..., None]
        total = tf.reduce_sum(tf.where(keep, per_class, tf.zeros_like(per_class)))
        positives = tf.reduce_sum(tf.cast(tf.equal(state, _POSITIVE), total.dtype))
        return _per_replica(total / tf.maximum(positives, 1.0))

    def get_config(self):
        config = super().get_config()
        config.update(alpha=self.alpha, gamma=self.gamma, cutoff=self.cutoff)
        return config


@keras.saving.register_keras_serializable(package="efficientpose")
class SmoothL1Loss(keras.losses.Loss):
    """Smooth L1 (Huber-like) loss of the box regression output.

    Per positive anchor and coordinate, with ``x = |pred - target|``:
    ``0.5 * (sigma * x)^2`` if ``x < 1 / sigma^2``, else ``x - 0.5 / sigma^2``;
    summed and divided by the number of positive anchors (at least 1).

    Args:
        sigma: float > 0. Where the loss turns from quadratic to linear
            (at ``x = 1 / sigma^2``).

    Call:
        y_true: (B, A, 4 + 1). Box deltas (unitless, normalised), then the
            anchor state.
        y_pred: (B, A, 4). Predicted box deltas.
        Returns a scalar.
    """

    def __init__(self, sigma=3.0, name="smooth_l1_loss", **kwargs):
        super().__init__(name=name, **kwargs)
        if float(sigma) <= 0.0:
            raise ValueError(f"sigma ({sigma}) must be > 0.")
        self.sigma = float(sigma)

    def call(self, y_true, y_pred):
        state = _anchor_state(y_true)
        sigma_sq = self.sigma**2
        diff = tf.abs(y_pred - y_true[..., :-1])
        per_coord = tf.where(diff < 1.0 / sigma_sq, 0.5 * sigma_sq * tf.square(diff), diff - 0.5 / sigma_sq)

        positive = tf.equal(state, _POSITIVE)
        total = tf.reduce_sum(tf.where(positive[..., None], per_coord, tf.zeros_like(per_coord)))
        positives = tf.reduce_sum(tf.cast(positive, total.dtype))
        return _per_replica(total / tf.maximum(positives, 1.0))

    def get_config(self):
        config = super().get_config()
        config.update(sigma=self.sigma)
        return config


@keras.saving.register_keras_serializable(package="efficientpose")
class TransformationLoss(keras.losses.Loss):
    """ADD / ADD-S point loss of the transformation output (EfficientPose, ePose).

    For every positive anchor, with ``p`` the prior points of its class:

    * predicted points ``R_pred (p * s_pred) + t_pred``,
    * target points ``R_true (p * s_true) + t_true`` (the instance's own points:
      ``s_true`` is its size relative to the prior; both scales are 1 when
      ``scale_subnet`` is False),
    * ADD (mean distance of corresponding points) for asymmetric instances,
      ADD-S (mean over target points of the distance to the nearest predicted
      point) for symmetric ones.

    The loss is the mean over positive anchors (by default; see
    ``pose_weighting``), in the units of ``model_points`` (mm), and 0 when
    the batch has no positive anchor.

    ``symmetric_loss="add_s_volume"`` adds, on symmetric instances only,
    ``volume_weight * r_true * mean_k |log(s_pred_k / s_true_k)|``, where
    ``r_true`` is the mean distance (mm) of the instance's true points from
    the object origin. ADD-S alone rewards shrinking the predicted points when
    the rotation is off (a smaller point set sits nearer to all target points),
    which collapses the volume (ePose paper). The term is per axis, not on the
    log volume, so one axis cannot collapse while another grows; it is scaled
    by ``r_true`` to be in mm like ADD-S, so one weight fits every dataset.
    ADD-S can gain at most about ``r_true`` mm per unit of log scale from
    shrinking, so ``volume_weight`` of 1 or more keeps the true size a
    minimum in typical cases. It requires ``scale_subnet=True``.

    ``pose_loss="disentangled"`` splits the point loss in two terms: the
    rotation (and scale) term compares ``R_pred (p * s_pred) + t_true`` with
    the target points, and the translation term adds ``|t_pred - t_true|``
    (mm). In the joint form a translation error much larger than the object
    turns the rotation's gradient into the mean of nearly parallel
    per-point directions, which cancels over points centred on the origin;
    the split gives the rotation its full gradient whatever the translation
    error (docs/RESULTS.md says what each form reached in training).
    Both forms are 0 exactly at the true pose.

    ``scale_loss="apart"`` (with ``scale_subnet``) takes the predicted scale
    out of the point term, whose predicted points then carry the true scale
    (``R_pred (p * s_true) + t``), and adds a term of its own: the point
    distance at the true rotation and translation, ``mean_k |p_k * (s_pred -
    s_true)|`` (mm; weighed like the point term, by ``rotation_weight``). In
    the shared point term of ePose (``"shared"``) a smaller object sits nearer
    to all target points whenever the rotation is off, so the size shrinks
    while the rotation is still being learned, for asymmetric objects as for
    symmetric ones; the scale's own term has its minimum at the true size
    whatever the rotation. Both forms are 0 exactly at the true pose and size.

    ``pose_weighting="instance"`` averages each object instance's positive
    anchors first, then the instances, so that every object of the batch
    weighs the same. In the original's mean over anchors an object weighs by
    the anchors it covers, which grow with its area in the image: on the
    built-in data an object at 0.4-0.6 m has about seven times the positive
    anchors of one at 1.0-1.2 m. An instance is the anchors of one image with
    the same true translation (two objects never share one).

    Args:
        model_points: array-like (num_classes, P, 3), float. Prior points of
            each class in the object frame (mm): cube corners or mesh samples,
            the same number P for every class, no padding.
        num_rotation_parameters: int. The form of the predicted rotation: 3
            (axis-angle / pi, the original's) or 6 (the continuous 6D form of
            ``efficientpose.rotations``). The targets are axis-angle in both cases.
        scale_subnet: bool. Whether the output and the targets carry a scale.
        symmetric_loss: str. ``"add_s"`` or ``"add_s_volume"``.
        volume_weight: float >= 0. Weight of the extent term of
            ``"add_s_volume"``.
        pose_loss: str. ``"joint"`` (the original's: one point loss of the
            whole pose) or ``"disentangled"`` (see above).
        rotation_weight: float > 0. Factor of the point term (rotation and
            scale, or the rotation and the scale's own term with
            ``scale_loss="apart"``) of the disentangled form against its translation term; 1
            weighs a mm of either alike. The joint form has one term, so it
            takes only 1. From random weights the translation term dominates
            the gradient on the layers the heads share (``python benchmark.py
            gradients`` measures each term's).
        pose_weighting: str. ``"anchor"`` (the original's: the mean over
            positive anchors) or ``"instance"`` (the mean over instances of
            the mean over their anchors).
        scale_loss: str. ``"shared"`` (ePose's: the predicted scale in the
            point term) or ``"apart"`` (its own term, see above); ``"apart"``
            requires ``scale_subnet=True``.

    Call:
        y_true: (B, A, T + 3), T = ``transformation_width(scale_subnet)``: rotation
            (3, axis-angle in radians divided by pi), scale (3, only with
            ``scale_subnet``), translation (3, mm, camera frame), is_symmetric
            (0/1), class id, anchor state.
        y_pred: (B, A, W), W = ``self.width``: rotation (3, axis-angle / pi,
            or 6, the 6D form), scale (3, only with
            ``scale_subnet``), translation (3, mm).
        Returns a scalar (mm).
    """

    def __init__(
        self,
        model_points,
        num_rotation_parameters=3,
        scale_subnet=False,
        symmetric_loss="add_s",
        volume_weight=1.0,
        pose_loss="joint",
        rotation_weight=1.0,
        pose_weighting="anchor",
        scale_loss="shared",
        name="transformation_loss",
        **kwargs,
    ):
        super().__init__(name=name, **kwargs)
        points = np.asarray(model_points, dtype=np.float32)
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] < 1 or points.shape[1] < 1:
            raise ValueError(
                f"model_points must have shape (num_classes, num_points, 3) with at least one class "
                f"and one point; got shape {points.shape}."
            )
        if not np.all(np.isfinite(points)):
            raise ValueError("model_points contains NaN or infinite values.")
        if num_rotation_parameters not in ROTATION_PARAMETERS.values():
            raise ValueError(
                f"num_rotation_parameters ({num_rotation_parameters}) must be one of {sorted(ROTATION_PARAMETERS.values())}: "
                "3 for axis-angle, 6 for the 6D form."
            )
        if symmetric_loss not in SYMMETRIC_LOSSES:
            raise ValueError(f"symmetric_loss ({symmetric_loss!r}) must be one of {SYMMETRIC_LOSSES}.")
        if symmetric_loss == "add_s_volume" and not scale_subnet:
            raise ValueError(
                f"symmetric_loss ({symmetric_loss!r}) needs scale_subnet=True: without a predicted scale "
                "the extent term is always 0."
            )
        if float(volume_weight) < 0.0:
            raise ValueError(f"volume_weight ({volume_weight}) must be >= 0.")
        if pose_loss not in POSE_LOSSES:
            raise ValueError(f"pose_loss ({pose_loss!r}) must be one of {POSE_LOSSES}.")
        rotation_weight = float(rotation_weight)
        if not (np.isfinite(rotation_weight) and rotation_weight > 0.0):
            raise ValueError(f"rotation_weight ({rotation_weight}) must be a finite number > 0.")
        if rotation_weight != 1.0 and pose_loss != "disentangled":
            raise ValueError(
                f"rotation_weight ({rotation_weight}) weighs the rotation term against the translation term of "
                f"pose_loss='disentangled'; pose_loss={pose_loss!r} has one term, so give rotation_weight=1.0 "
                "or pose_loss='disentangled'.")
        if pose_weighting not in POSE_WEIGHTINGS:
            raise ValueError(f"pose_weighting ({pose_weighting!r}) must be one of {POSE_WEIGHTINGS}.")
        if scale_loss not in SCALE_LOSSES:
            raise ValueError(f"scale_loss ({scale_loss!r}) must be one of {SCALE_LOSSES}.")
        if scale_loss == "apart" and not scale_subnet:
            raise ValueError(
                f"scale_loss ({scale_loss!r}) gives the predicted scale its own term, which needs "
                "scale_subnet=True; without a scale output give scale_loss='shared'.")
        self.scale_loss = scale_loss
        self.pose_weighting = pose_weighting
        self.rotation_weight = rotation_weight
        self.pose_loss = pose_loss
        self.model_points = points
        self.num_rotation_parameters = int(num_rotation_parameters)
        self.scale_subnet = bool(scale_subnet)
        self.symmetric_loss = symmetric_loss
        self.volume_weight = float(volume_weight)

    @property
    def width(self):
        """Channels W of ``y_pred``."""
        return transformation_width(self.scale_subnet, self.num_rotation_parameters)

    def _split(self, tensor, num_rotation_parameters):
        """Named slices of a (N, >= W) transformation: rotation (N, 3, 3), scale (None without one), translation."""
        layout = transformation_target_layout(self.scale_subnet, num_rotation_parameters)
        return {
            "rotation": rotation_matrix(tensor[:, layout["rotation"]], num_rotation_parameters),
            "scale": tensor[:, layout["scale"]] if self.scale_subnet else None,
            "translation": tensor[:, layout["translation"]],
        }

    def call(self, y_true, y_pred):
        width = self.width
        if y_pred.shape[-1] is not None and y_pred.shape[-1] != width:
            raise ValueError(f"y_pred has {y_pred.shape[-1]} channels; this loss expects {width}.")
        target_width = transformation_target_width(self.scale_subnet)
        if y_true.shape[-1] is not None and y_true.shape[-1] != target_width:
            raise ValueError(f"y_true has {y_true.shape[-1]} channels; this loss expects {target_width}.")

        layout = transformation_target_layout(self.scale_subnet)
        positive = tf.where(tf.equal(_anchor_state(y_true), _POSITIVE))
        true = tf.gather_nd(y_true, positive)  # (N, T + 3)
        pred = tf.gather_nd(y_pred, positive)  # (N, W)
        is_symmetric = tf.round(true[:, layout["is_symmetric"]][:, 0]) > 0.5
        class_ids = tf.cast(tf.round(true[:, layout["class_id"]][:, 0]), tf.int32)

        prior = tf.gather(tf.constant(self.model_points, dtype=y_pred.dtype), class_ids)  # (N, P, 3)
        t = self._split(true, NUM_ROTATION_PARAMETERS)
        p = self._split(pred, self.num_rotation_parameters)
        points_true = transform_points(prior, t["rotation"], t["translation"], t["scale"])
        disentangled = self.pose_loss == "disentangled"
        apart = self.scale_loss == "apart"
        # Disentangled: the rotation term sees the true translation, the translation has its own term.
        # Scale apart: the point term sees the true scale, the scale has its own term.
        points_pred = transform_points(prior, p["rotation"], t["translation"] if disentangled else p["translation"],
                                       t["scale"] if apart else p["scale"])

        # One loss per positive anchor, in the order of ``positive``: ADD on asymmetric, ADD-S on symmetric ones.
        asymmetric = tf.logical_not(is_symmetric)
        anchors = tf.range(tf.shape(positive)[0])
        per_anchor = tf.dynamic_stitch(
            [tf.boolean_mask(anchors, asymmetric), tf.boolean_mask(anchors, is_symmetric)],
            [add_distance(tf.boolean_mask(points_pred, asymmetric), tf.boolean_mask(points_true, asymmetric)),
             add_s_distance(tf.boolean_mask(points_pred, is_symmetric), tf.boolean_mask(points_true, is_symmetric))])
        per_anchor = tf.reshape(per_anchor, [-1])
        if apart:
            # |R_true (p * s_pred) - R_true (p * s_true)|: a rotation keeps lengths.
            per_anchor += add_distance(prior * p["scale"][:, None, :], prior * t["scale"][:, None, :])
        per_anchor *= self.rotation_weight
        if disentangled:
            per_anchor += _safe_sqrt(tf.reduce_sum(tf.square(p["translation"] - t["translation"]), axis=-1))

        if self.symmetric_loss == "add_s_volume":
            scale_true = tf.boolean_mask(t["scale"], is_symmetric)
            scale_pred = tf.boolean_mask(p["scale"], is_symmetric)
            object_points = tf.boolean_mask(prior, is_symmetric) * scale_true[:, None, :]
            radius = tf.reduce_mean(_safe_sqrt(tf.reduce_sum(tf.square(object_points), axis=-1)), axis=-1)
            extent = self.volume_weight * radius * extent_log_error(scale_pred, scale_true)
            per_anchor = tf.tensor_scatter_nd_add(per_anchor, tf.boolean_mask(anchors, is_symmetric)[:, None], extent)

        weights = self._anchor_weights(positive, t["translation"], per_anchor.dtype)
        total = tf.reduce_sum(weights * per_anchor)
        return _per_replica(total / tf.maximum(tf.reduce_sum(weights), 1.0))

    def _anchor_weights(self, positive, translation, dtype):
        """(N,) weight of each positive anchor: 1 (``"anchor"``), or 1 / the positive anchors of its
        instance (``"instance"``; the anchors of one image with the same true translation), so that the
        weights of an instance sum to 1."""
        if self.pose_weighting == "anchor":
            return tf.ones(tf.shape(positive)[:1], dtype)
        keys = tf.concat([tf.cast(positive[:, :1], translation.dtype), translation], axis=1)  # (N, 4)
        instances, instance_of = tf.raw_ops.UniqueV2(x=keys, axis=tf.constant([0], tf.int64))
        anchors_per_instance = tf.math.unsorted_segment_sum(tf.ones_like(instance_of, dtype), instance_of,
                                                            tf.shape(instances)[0])
        return 1.0 / tf.gather(anchors_per_instance, instance_of)

    def get_config(self):
        config = super().get_config()
        config.update(
            model_points=self.model_points.tolist(),
            num_rotation_parameters=self.num_rotation_parameters,
            scale_subnet=self.scale_subnet,
            symmetric_loss=self.symmetric_loss,
            volume_weight=self.volume_weight,
            pose_loss=self.pose_loss,
            rotation_weight=self.rotation_weight,
            pose_weighting=self.pose_weighting,
            scale_loss=self.scale_loss,
        )
        return config


def build_losses(model_points, scale_subnet=False, symmetric_loss="add_s", volume_weight=1.0,
                 focal_gamma=ORIGINAL_FOCAL_GAMMA, num_rotation_parameters=NUM_ROTATION_PARAMETERS,
                 pose_loss="joint", rotation_weight=1.0, pose_weighting="anchor", scale_loss="shared"):
    """The ``loss`` dict for ``model.compile``, keyed by output name.

    Args:
        model_points: array-like (num_classes, P, 3). Prior points (mm).
        scale_subnet: bool. Whether the model has the scaling head.
        symmetric_loss: str. ``"add_s"`` or ``"add_s_volume"``.
        volume_weight: float. Extent-term weight of ``"add_s_volume"``.
        focal_gamma: float. Focal exponent; the original trains with
            ``ORIGINAL_FOCAL_GAMMA`` (1.5).
        num_rotation_parameters: int. The model's rotation form, 3 or 6.
        pose_loss: str. ``"joint"`` (the original's) or ``"disentangled"``
            (``TransformationLoss``).
        rotation_weight: float > 0. The disentangled form's rotation-term factor.
        pose_weighting: str. ``"anchor"`` (the original's) or ``"instance"``
            (``TransformationLoss``).
        scale_loss: str. ``"shared"`` (ePose's) or ``"apart"``
            (``TransformationLoss``; with ``scale_subnet``).

    Returns:
        dict: ``{"classification": FocalLoss, "regression": SmoothL1Loss,
        "transformation": TransformationLoss}``; pair it with
        ``DEFAULT_LOSS_WEIGHTS``.
    """
    return {
        "classification": FocalLoss(gamma=focal_gamma),
        "regression": SmoothL1Loss(),
        "transformation": TransformationLoss(
            model_points,
            num_rotation_parameters=num_rotation_parameters,
            scale_subnet=scale_subnet,
            symmetric_loss=symmetric_loss,
            volume_weight=volume_weight,
            pose_loss=pose_loss,
            rotation_weight=rotation_weight,
            pose_weighting=pose_weighting,
            scale_loss=scale_loss,
        ),
    }
