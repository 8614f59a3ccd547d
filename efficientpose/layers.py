"""Custom Keras layers of EfficientPose / ePose.

All layers are registered serializable (``package="efficientpose"``), return
their constructor arguments from ``get_config`` and change no state in
``call``, so ``keras.saving.load_model`` needs no ``custom_objects``.
Anchors are not inputs: layers that need them compute them from the input
size in ``__init__`` (a deterministic function of their config).
"""

from __future__ import annotations

import keras
import numpy as np
import tensorflow as tf
from keras import ops

from efficientpose.rotations import to_axis_angle_over_pi
from epose.core.anchors import AnchorParameters, anchors_for_shape
from epose.core.outputs import INFERENCE_SCORE_THRESHOLD, MAX_DETECTIONS, NMS_THRESHOLD

_PACKAGE = "efficientpose"


def _anchor_params_from_config(value):
    if value is None:
        return None
    if isinstance(value, AnchorParameters):
        return value
    return AnchorParameters(**{k: tuple(v) for k, v in value.items()})


def _anchor_params_to_config(value):
    if value is None:
        return None
    return {k: list(getattr(value, k)) for k in ("sizes", "strides", "ratios", "scales")}


@keras.saving.register_keras_serializable(package=_PACKAGE)
class WeightedAdd(keras.layers.Layer):
    """Fast normalized fusion of BiFPN inputs (the original ``wBiFPNAdd``).

    ``out = sum_i relu(w_i) * x_i / (sum_i relu(w_i) + epsilon)``, with one
    trainable weight per input initialised to ``1 / num_inputs``.

    Args:
        epsilon: float. Stabilizer of the normalization.
    Input: list of tensors of identical shape (B, H, W, C).
    Output: (B, H, W, C).
    """

    def __init__(self, epsilon=1e-4, **kwargs):
        super().__init__(**kwargs)
        self.epsilon = epsilon

    def build(self, input_shape):
        num_inputs = len(input_shape)
        self.w = self.add_weight(
            name="w",
            shape=(num_inputs,),
            initializer=keras.initializers.Constant(1.0 / num_inputs),
            trainable=True,
        )

    def call(self, inputs):
        w = ops.relu(self.w)
        total = inputs[0] * w[0]
        for i in range(1, len(inputs)):
            total = total + inputs[i] * w[i]
        return total / (ops.sum(w) + self.epsilon)

    def compute_output_shape(self, input_shape):
        return input_shape[0]

    def get_config(self):
        return {**super().get_config(), "epsilon": self.epsilon}


# Of a (..., 3) tensor (x, y, depth): True for the two image columns. The per-anchor layers below pick
# each column's values with it (``ops.where``) instead of slicing the columns and stacking them
# again over every anchor, which OpenVINO's CPU plugin runs in a slow reference kernel.
_XY_COLUMNS = (True, True, False)


class _AnchorLayer(keras.layers.Layer):
    """Base of the layers that apply predictions to the anchors of a square input.

    Args:
        image_size: int. Side of the network input, pixels.
        anchor_params: AnchorParameters (or its dict) or None for the defaults.
    """

    def __init__(self, image_size, anchor_params=None, **kwargs):
        super().__init__(**kwargs)
        self.image_size = int(image_size)
        self.anchor_params = _anchor_params_from_config(anchor_params)
        self._anchors, self._translation_anchors = (
            a[None] for a in anchors_for_shape((self.image_size, self.image_size), self.anchor_params)
        )

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {
            **super().get_config(),
            "image_size": self.image_size,
            "anchor_params": _anchor_params_to_config(self.anchor_params),
        }


@keras.saving.register_keras_serializable(package=_PACKAGE)
class RegressBoxes(_AnchorLayer):
    """Applies box deltas (ty, tx, th, tw) to the anchors of a square input.

    Args:
        image_size: int. Side of the network input, pixels.
        anchor_params: AnchorParameters (or its dict) or None for the defaults.
    Input: deltas (B, A, 4).
    Output: boxes (B, A, 4) as (x1, y1, x2, y2), network-input pixels.
    """

    # The box as four columns at once: x1, y1, x2, y2 = centre + size * (-1/2, -1/2, 1/2, 1/2), each
    # column reading its delta by index. Per element the arithmetic of cx = tx * wa + cxa,
    # w = exp(tw) * wa and x1 = cx - w / 2; computed on the (B, A, 4) tensor, without per-column
    # slices and a stack over every anchor (a slow reference kernel in OpenVINO's CPU plugin).
    _CENTRE_DELTAS = (1, 0, 1, 0)  # tx, ty, tx, ty of (ty, tx, th, tw)
    _SIZE_DELTAS = (3, 2, 3, 2)  # tw, th, tw, th
    _HALF = (-0.5, -0.5, 0.5, 0.5)

    def __init__(self, image_size, anchor_params=None, **kwargs):
        super().__init__(image_size, anchor_params, **kwargs)
        anchors = self._anchors.astype(np.float32)
        sizes = anchors[..., 2:] - anchors[..., :2]
        centres = (anchors[..., :2] + anchors[..., 2:]) / np.float32(2.0)
        self._sizes = np.concatenate([sizes, sizes], axis=-1)  # (1, A, 4): wa, ha, wa, ha
        self._centres = np.concatenate([centres, centres], axis=-1)  # cxa, cya, cxa, cya

    def call(self, deltas):
        sizes = ops.convert_to_tensor(self._sizes, dtype=deltas.dtype)
        centres = ops.convert_to_tensor(self._centres, dtype=deltas.dtype)
        centre = ops.take(deltas, self._CENTRE_DELTAS, axis=-1) * sizes + centres
        size = ops.exp(ops.take(deltas, self._SIZE_DELTAS, axis=-1)) * sizes
        return centre + size * ops.convert_to_tensor(self._HALF, dtype=deltas.dtype)


@keras.saving.register_keras_serializable(package=_PACKAGE)
class ClipBoxes(keras.layers.Layer):
    """Clips boxes to [0, image_size - 1] (the original ``ClipBoxes``).

    Args:
        image_size: int. Side of the square network input, pixels.
    Input/Output: boxes (B, A, 4) as (x1, y1, x2, y2).
    """

    def __init__(self, image_size, **kwargs):
        super().__init__(**kwargs)
        self.image_size = int(image_size)

    def call(self, boxes):
        return ops.clip(boxes, 0.0, float(self.image_size - 1))

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {**super().get_config(), "image_size": self.image_size}


@keras.saving.register_keras_serializable(package=_PACKAGE)
class RegressTranslation(_AnchorLayer):
    """Applies (dx, dy) offsets to the translation anchors; passes tz through.

    Args:
        image_size: int. Side of the network input, pixels.
        anchor_params: AnchorParameters (or its dict) or None for the defaults.
    Input: raw translation (B, A, 3) = (dx, dy, tz) with dx, dy in strides.
    Output: (B, A, 3) = (x, y, tz), x and y in network-input pixels.
    """

    def __init__(self, image_size, anchor_params=None, **kwargs):
        super().__init__(image_size, anchor_params, **kwargs)
        anchors = self._translation_anchors.astype(np.float32)
        # (x, y, tz) = (ax, ay, 0) + (dx, dy, tz) * (stride, stride, 1): all three columns in one
        # product and sum, exactly x = ax + dx * stride, y alike, tz unchanged, with no stack
        # over every anchor (see RegressBoxes).
        self._offsets = np.concatenate([anchors[..., :2], np.zeros_like(anchors[..., 2:])], axis=-1)
        self._factors = np.concatenate([anchors[..., 2:], anchors[..., 2:], np.ones_like(anchors[..., 2:])], axis=-1)

    def call(self, raw):
        offsets = ops.convert_to_tensor(self._offsets, dtype=raw.dtype)
        factors = ops.convert_to_tensor(self._factors, dtype=raw.dtype)
        return offsets + raw * factors


@keras.saving.register_keras_serializable(package=_PACKAGE)
class AnchorDepth(_AnchorLayer):
    """The depth of the translation head's ``depth_form="anchor"``: a log-factor of each anchor's depth.

    ``tz = exp(raw_z) * depth_reference * fx * image_scale / (side * translation_scale_norm)``: the
    depth at which an object of size ``depth_reference`` looks as large as the anchor (side
    ``sqrt(w * h)``, network-input pixels), times ``exp(raw_z)``. A head shared by the pyramid levels
    sees an object at one level as it sees a twice as large one at the next; a raw depth would have
    to differ between them, this factor does not (the box deltas are anchor-relative for the same
    reason). ``tz`` is in the units that ``CalculateTxTy`` multiplies by ``translation_scale_norm``.

    Args:
        image_size: int. Side of the network input, pixels.
        depth_reference: float. An object size in dataset units (mm for Linemod): the depth at
            ``raw_z = 0`` is that of an object this large filling the anchor.
        anchor_params: AnchorParameters (or its dict) or None for the defaults.
    Inputs: [raw translation (B, A, 3) = (dx, dy, raw_z),
             camera (B, 6) = [fx, fy, cx, cy, translation_scale_norm, image_scale]].
    Output: (B, A, 3) = (dx, dy, tz).
    """

    # A diverging head's exp() overflows float32 at 88; clipped well below, the depth stays finite
    # after its products with the camera values.
    MAX_LOG_FACTOR = 20.0

    def __init__(self, image_size, depth_reference, anchor_params=None, **kwargs):
        super().__init__(image_size, anchor_params, **kwargs)
        self.depth_reference = float(depth_reference)
        boxes = self._anchors[0]
        self._sides = ((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])) ** 0.5

    def call(self, inputs):
        raw, camera = inputs
        sides = ops.convert_to_tensor(self._sides, dtype=raw.dtype)
        fx, tz_scale, image_scale = camera[:, 0:1], camera[:, 4:5], camera[:, 5:6]
        factor = ops.exp(ops.clip(raw[..., 2], -self.MAX_LOG_FACTOR, self.MAX_LOG_FACTOR))
        tz = factor * self.depth_reference * fx * image_scale / (sides * tz_scale)
        return ops.where(ops.convert_to_tensor(_XY_COLUMNS), raw, tz[..., None])

    def compute_output_shape(self, input_shape):
        return input_shape[0]

    def get_config(self):
        return {**super().get_config(), "depth_reference": self.depth_reference}


@keras.saving.register_keras_serializable(package=_PACKAGE)
class BoxDepth(AnchorDepth):
    """The depth of ``depth_form="box"``: a log-factor of the depth at which the object fills its predicted box.

    As ``AnchorDepth``, with the side ``sqrt(w * h)`` of the box that the box head predicts at the
    anchor (``RegressBoxes`` of its deltas) in place of the anchor's own. The box head reads the
    object's apparent size relative to its anchor; with it the depth head is left the factor that
    the object's shape and turn give its box, which does not change with the depth. The box deltas
    pass no gradient from here: the box loss alone trains them.

    Args:
        image_size: int. Side of the network input, pixels.
        depth_reference: float. An object size in dataset units (mm for Linemod): the depth at
            ``raw_z = 0`` is that of an object this large filling the predicted box.
        anchor_params: AnchorParameters (or its dict) or None for the defaults.
    Inputs: [raw translation (B, A, 3) = (dx, dy, raw_z),
             camera (B, 6) = [fx, fy, cx, cy, translation_scale_norm, image_scale],
             box deltas (B, A, 4) = (ty, tx, th, tw)].
    Output: (B, A, 3) = (dx, dy, tz).
    """

    def call(self, inputs):
        raw, camera, deltas = inputs
        deltas = ops.stop_gradient(deltas)
        # sqrt(w * h) of the predicted box is the anchor's side times exp((th + tw) / 2): a nearer
        # (larger) object is the same factor nearer, so that log-factor is subtracted from raw_z
        # (AnchorDepth clips the result).
        log_size = (deltas[..., 2] + deltas[..., 3]) / 2.0
        return super().call([ops.where(ops.convert_to_tensor(_XY_COLUMNS), raw, raw - log_size[..., None]), camera])


@keras.saving.register_keras_serializable(package=_PACKAGE)
class CalculateTxTy(keras.layers.Layer):
    """Back-projects the 2D centre and depth into a camera-frame translation.

    ``Tz = tz * translation_scale_norm``, ``Tx = (x / image_scale - cx) * Tz / fx``,
    ``Ty = (y / image_scale - cy) * Tz / fy``.

    Inputs: [xy_tz (B, A, 3) from ``RegressTranslation``,
             camera (B, 6) = [fx, fy, cx, cy, translation_scale_norm, image_scale]].
    Output: (B, A, 3) translation in dataset units (mm for Linemod), camera frame.
    """

    # Columns x and y of the (B, A, 3) tensor take the camera's x / y values, column tz the neutral
    # ones: the three columns are computed at once, each by its own formula's arithmetic (see
    # _XY_COLUMNS).

    def call(self, inputs):
        xy_tz, camera = inputs
        camera = camera[:, None, :]  # (B, 1, 6)
        xy = ops.convert_to_tensor(_XY_COLUMNS)
        tz_scale = camera[..., 4:5]
        # (x / image_scale - cx, y / image_scale - cy, tz)
        centred = xy_tz / ops.where(xy, camera[..., 5:6], 1.0) - ops.where(xy, camera[..., 2:5], 0.0)
        depth = centred[..., 2:3] * tz_scale  # Tz = tz * translation_scale_norm
        # (.. * Tz / fx, .. * Tz / fy, tz * translation_scale_norm / 1)
        return centred * ops.where(xy, depth, tz_scale) / ops.where(xy, camera[..., 0:3], 1.0)

    def compute_output_shape(self, input_shape):
        return input_shape[0]


@keras.saving.register_keras_serializable(package=_PACKAGE)
class ScaleActivation(keras.layers.Layer):
    """Maps the raw scaling head output to the predicted per-axis scale.

    Args:
        mode: str. ``"linear"`` (ePose: scale = raw) or ``"exp_offset"``
            (scale = exp(raw) + offset, which bounds the volume from below).
        offset: float. Lower bound of the scale for ``"exp_offset"``.
    Input/Output: (B, A, 3), unitless factors of the class prior's size.
    """

    MODES = ("linear", "exp_offset")

    def __init__(self, mode="linear", offset=0.2, **kwargs):
        super().__init__(**kwargs)
        if mode not in self.MODES:
            raise ValueError(f"ScaleActivation mode must be one of {self.MODES}, got {mode!r}.")
        self.mode = mode
        self.offset = float(offset)

    def call(self, raw):
        if self.mode == "linear":
            return raw
        return ops.exp(raw) + self.offset

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {**super().get_config(), "mode": self.mode, "offset": self.offset}


@keras.saving.register_keras_serializable(package=_PACKAGE)
class RotationToAxisAngle(keras.layers.Layer):
    """The rotation head's 6D output as the original's axis-angle / pi.

    The prediction outputs and every export keep the original's rotation
    form; this layer sits between a 6D rotation head and the detection filter.

    Input: (B, A, 6), offsets of the first two matrix columns from the
    identity's (``efficientpose.rotations.six_d_to_matrix``).
    Output: (B, A, 3), axis-angle in radians divided by pi.
    """

    def call(self, six_d):
        return to_axis_angle_over_pi(six_d, 6)

    def compute_output_shape(self, input_shape):
        return tuple(input_shape[:-1]) + (3,)


def filter_detections(
    boxes,
    classification,
    others,
    score_threshold=INFERENCE_SCORE_THRESHOLD,
    max_detections=MAX_DETECTIONS,
    nms_threshold=NMS_THRESHOLD,
    class_specific_filter=True,
    nms=True,
):
    """Score threshold, NMS and top-k for one image (TensorFlow ops).

    Args:
        boxes: (A, 4) boxes (x1, y1, x2, y2).
        classification: (A, C) class scores.
        others: list of (A, k) tensors gathered alongside (rotation, ...).
    Returns:
        [boxes (D, 4), scores (D,), labels (D,) int32, *others (D, k)], with
        D = max_detections, padded with -1 where fewer detections survive.
    """

    def indices_for(scores, label):
        keep = tf.where(scores > score_threshold)[:, 0]
        if nms:
            selected = tf.image.non_max_suppression(
                tf.gather(boxes, keep),
                tf.gather(scores, keep),
                max_output_size=max_detections,
                iou_threshold=nms_threshold,
            )
            keep = tf.gather(keep, selected)
        labels = tf.cast(label, tf.int64) * tf.ones_like(keep)
        return tf.stack([keep, labels], axis=1)

    if class_specific_filter:
        num_classes = classification.shape[-1]
        pairs = tf.concat([indices_for(classification[:, c], c) for c in range(num_classes)], axis=0)
    else:
        best = tf.reduce_max(classification, axis=1)
        keep_pairs = indices_for(best, 0)
        labels = tf.gather(tf.argmax(classification, axis=1), keep_pairs[:, 0])
        pairs = tf.stack([keep_pairs[:, 0], labels], axis=1)

    scores = tf.gather_nd(classification, pairs)
    k = tf.minimum(max_detections, tf.shape(scores)[0])
    scores, top = tf.nn.top_k(scores, k=k)
    anchor_indices = tf.gather(pairs[:, 0], top)
    labels = tf.cast(tf.gather(pairs[:, 1], top), tf.int32)
    pad = tf.maximum(0, max_detections - tf.shape(scores)[0])

    def padded(tensor):
        tensor = tf.gather(tensor, anchor_indices)
        return tf.pad(tensor, [[0, pad], [0, 0]], constant_values=-1)

    outputs = [
        padded(boxes),
        tf.pad(scores, [[0, pad]], constant_values=-1),
        tf.pad(labels, [[0, pad]], constant_values=-1),
    ] + [padded(t) for t in others]
    outputs[0].set_shape([max_detections, 4])
    outputs[1].set_shape([max_detections])
    outputs[2].set_shape([max_detections])
    for tensor, source in zip(outputs[3:], others):
        tensor.set_shape([max_detections, source.shape[-1]])
    return outputs


@keras.saving.register_keras_serializable(package=_PACKAGE)
class FilterDetections(keras.layers.Layer):
    """Score threshold, class-specific NMS and top-k over a batch.

    Args:
        score_threshold: float. Minimum score of a kept detection.
        max_detections: int. Detections per image (padded with -1).
        nms_threshold: float. IoU above which a lower-scored box is suppressed.
        class_specific_filter: bool. NMS per class (original) or over the best class.
        nms: bool. Apply NMS at all.
    Inputs: [boxes (B, A, 4), classification (B, A, C), *others (B, A, k_i)]
        where others are rotation, translation and optionally scaling.
    Outputs: [boxes (B, D, 4), scores (B, D), labels (B, D) int32, *others (B, D, k_i)].
    """

    def __init__(
        self,
        score_threshold=INFERENCE_SCORE_THRESHOLD,
        max_detections=MAX_DETECTIONS,
        nms_threshold=NMS_THRESHOLD,
        class_specific_filter=True,
        nms=True,
        **kwargs,
    ):
        super().__init__(**kwargs)
        self.score_threshold = float(score_threshold)
        self.max_detections = int(max_detections)
        self.nms_threshold = float(nms_threshold)
        self.class_specific_filter = bool(class_specific_filter)
        self.nms = bool(nms)

    def call(self, inputs):
        boxes, classification, *others = inputs

        def per_image(args):
            return filter_detections(
                args[0],
                args[1],
                list(args[2:]),
                score_threshold=self.score_threshold,
                max_detections=self.max_detections,
                nms_threshold=self.nms_threshold,
                class_specific_filter=self.class_specific_filter,
                nms=self.nms,
            )

        signature = [
            tf.TensorSpec((self.max_detections, 4), boxes.dtype),
            tf.TensorSpec((self.max_detections,), classification.dtype),
            tf.TensorSpec((self.max_detections,), tf.int32),
        ] + [tf.TensorSpec((self.max_detections, t.shape[-1]), t.dtype) for t in others]
        return tf.map_fn(per_image, [boxes, classification, *others], fn_output_signature=signature)

    def compute_output_shape(self, input_shape):
        boxes_shape, _, *others = input_shape
        batch, detections = boxes_shape[0], self.max_detections
        return [(batch, detections, 4), (batch, detections), (batch, detections)] + [
            (batch, detections, s[-1]) for s in others
        ]

    def compute_output_spec(self, inputs):
        boxes, classification, *others = inputs
        shapes = self.compute_output_shape([boxes.shape, classification.shape] + [t.shape for t in others])
        dtypes = [boxes.dtype, classification.dtype, "int32"] + [t.dtype for t in others]
        return [keras.KerasTensor(s, dtype=d) for s, d in zip(shapes, dtypes)]

    def get_config(self):
        return {
            **super().get_config(),
            "score_threshold": self.score_threshold,
            "max_detections": self.max_detections,
            "nms_threshold": self.nms_threshold,
            "class_specific_filter": self.class_specific_filter,
            "nms": self.nms,
        }


@keras.saving.register_keras_serializable(package=_PACKAGE)
class BatchNormalization(keras.layers.BatchNormalization):
    """keras.layers.BatchNormalization whose training pass runs TensorFlow's fused kernel.

    Same weights, config and semantics (inference mode when ``training`` is
    false or the layer is not trainable, so ``freeze_bn`` works as in the
    original). In training, float32 NHWC maps use ``FusedBatchNormV3``,
    one kernel for the forward and one for the backward pass, where Keras 3
    composes several ops. Inference keeps Keras' composed ops, which
    TensorFlow's graph optimizer fuses itself, and masks, other ranks or
    axes and float16 inputs keep Keras' code.
    """

    def call(self, inputs, training=None, mask=None):
        fusable = (len(inputs.shape) == 4 and self.axis in (-1, 3) and mask is None and self.center
                   and self.scale and not self.synchronized and inputs.dtype == "float32")
        if not (fusable and training and self.trainable):
            return super().call(inputs, training=training, mask=mask)
        outputs, mean, variance = tf.compat.v1.nn.fused_batch_norm(
            inputs, self.gamma, self.beta, epsilon=self.epsilon, is_training=True)
        # The kernel returns the unbiased batch variance; Keras keeps the biased one.
        count = tf.cast(tf.reduce_prod(tf.shape(inputs)[:-1]), variance.dtype)
        variance = variance * (count - 1.0) / tf.maximum(count, 1.0)
        self.moving_mean.assign(self.moving_mean * self.momentum + mean * (1.0 - self.momentum))
        self.moving_variance.assign(self.moving_variance * self.momentum + variance * (1.0 - self.momentum))
        return outputs


@keras.saving.register_keras_serializable(package=_PACKAGE)
class DepthwiseConv2D(keras.layers.DepthwiseConv2D):
    """keras.layers.DepthwiseConv2D with a faster kernel gradient for 5x5 and larger kernels.

    Same weights, config, forward pass and input gradient. On the TensorFlow
    backend, for kernels larger than 3x3 (EfficientNet's 5x5 blocks), the
    gradient of the kernel is computed by ``depthwise_kernel_gradient``: a
    forward depthwise convolution of the input with the output gradient as
    its filter, which is the same sum. oneDNN's kernel-gradient op is slower
    than that convolution for 5x5 kernels on CPU and not for 3x3 ones, which
    keep it. Other cases (bias, activation, depth multiplier, dilation,
    channels first) keep Keras' code.
    """

    def call(self, inputs):
        kernel_size = tuple(self.kernel_size)
        custom = (keras.backend.backend() == "tensorflow" and kernel_size[0] > 3 and not self.use_bias
                  and self.activation in (None, keras.activations.linear) and self.depth_multiplier == 1
                  and tuple(self.dilation_rate) == (1, 1) and self.data_format == "channels_last")
        if not custom:
            return super().call(inputs)
        return _depthwise_conv(inputs, self.kernel, tuple(self.strides), self.padding.upper())


def _depthwise_conv(inputs, kernel, strides, padding):
    """ops.depthwise_conv with the kernel gradient of ``depthwise_kernel_gradient`` (TensorFlow)."""

    @tf.custom_gradient
    def forward(x, k):
        y = ops.depthwise_conv(x, k, strides=strides, padding=padding.lower())

        def gradient(dy):
            dx = tf.raw_ops.DepthwiseConv2dNativeBackpropInput(
                input_sizes=tf.shape(x), filter=k, out_backprop=dy,
                strides=[1, strides[0], strides[1], 1], padding=padding)
            return dx, depthwise_kernel_gradient(x, dy, tuple(k.shape[:2]), strides, padding)

        return y, gradient

    # A tensor, not the variable: the gradient then reaches the variable through its read.
    return forward(inputs, tf.convert_to_tensor(kernel))


def depthwise_kernel_gradient(x, dy, kernel_size, strides, padding):
    """Gradient of a depthwise convolution's (kh, kw, C, 1) kernel, as a forward depthwise convolution.

    ``dK[i, j, c] = sum_{n, h, w} x_pad[n, s h + i, s w + j, c] dy[n, h, w, c]``
    is the depthwise convolution (VALID, filter dilated by the stride) of the
    padded input, batch folded into channels, with ``dy`` as the filter.

    Args:
        x: (N, H, W, C) input of the convolution.
        dy: (N, Ho, Wo, C) gradient of its output.
        kernel_size: (kh, kw) ints.
        strides: (sh, sw) ints.
        padding: "SAME" (TensorFlow's split: the smaller half at the top/left) or "VALID".
    Returns:
        (kh, kw, C, 1) tensor, the dtype of ``x``.
    """
    kh, kw = kernel_size
    sh, sw = strides
    shape = tf.shape(x)
    n, h, w, c = shape[0], shape[1], shape[2], shape[3]
    ho, wo = tf.shape(dy)[1], tf.shape(dy)[2]
    if padding == "SAME":
        pad_h = tf.maximum((ho - 1) * sh + kh - h, 0)
        pad_w = tf.maximum((wo - 1) * sw + kw - w, 0)
        x = tf.pad(x, [[0, 0], [pad_h // 2, pad_h - pad_h // 2], [pad_w // 2, pad_w - pad_w // 2], [0, 0]])
    elif padding != "VALID":
        raise ValueError(f"padding must be 'SAME' or 'VALID', got {padding!r}.")
    # (N, H', W', C) -> (1, H', W', N C) and (N, Ho, Wo, C) -> (Ho, Wo, N C, 1): the batch becomes channels.
    folded = tf.reshape(tf.transpose(x, [1, 2, 0, 3]), [1, tf.shape(x)[1], tf.shape(x)[2], n * c])
    filters = tf.reshape(tf.transpose(dy, [1, 2, 0, 3]), [ho, wo, n * c, 1])
    sums = tf.nn.depthwise_conv2d(folded, filters, strides=[1, 1, 1, 1], padding="VALID", dilations=[sh, sw])
    sums = tf.reshape(sums[0, :kh, :kw, :], [kh, kw, n, c])
    return tf.reduce_sum(sums, axis=2)[..., None]


@keras.saving.register_keras_serializable(package=_PACKAGE)
def swish(x):
    """Swish (SiLU), ``x * sigmoid(x)``, whose gradient reuses the forward sigmoid.

    The same values as ``keras.activations.swish``. TensorFlow's own swish
    recomputes the sigmoid in the backward pass to save memory, at the cost
    of time; here the gradient is ``dy * (s + y * (1 - s))`` with
    ``s = sigmoid(x)`` and ``y = x s`` kept from the forward pass. Other
    backends use Keras' swish.

    Args:
        x: tensor of any shape.
    Returns:
        tensor of the shape and dtype of ``x``.
    """
    if keras.backend.backend() != "tensorflow":
        return keras.activations.swish(x)
    return _swish_keeping_sigmoid(x)


@tf.custom_gradient
def _swish_keeping_sigmoid(x):
    s = tf.sigmoid(x)
    y = x * s

    def gradient(dy):
        return dy * (s + y * (1.0 - s))

    return y, gradient
