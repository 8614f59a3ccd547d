"""The prediction heads: box, class, rotation, translation and scaling nets.

One ``Head`` layer serves all five: a variant is a parameter, not a copy.
A head is shared across the pyramid levels P3..P7 (same convolutions) but
keeps one normalization layer per level and layer, and it takes *all*
levels in one call, so the level index is a loop variable, never state
changed in ``call`` (the original counted calls in a Python attribute, which
broke on a second call).

Structure per level (``depth`` = D, ``iteration_steps`` = N):
    D x [SeparableConv 3x3 -> norm(level) -> activation]
    -> initial prediction
    N x [concat(features, prediction) -> (D-1) x [SeparableConv -> norm(step, level)
         -> activation] -> delta; prediction += delta]      (pose heads only)
The refinement convolutions are shared across steps; their norms are not.

Sublayer names are the original's (``rotation-0``, ``rotation-0-gn-3``,
``iterative-rotation-sub-0-0-gn-3``, ``rotation-init-predict``, ...), so a
head is matched with the original's nested sub-model group by sublayer name.
"""

from __future__ import annotations

import math

import keras
from keras import initializers, layers, ops

from epose.core.config import BN_EPSILON, BN_MOMENTUM, GN_EPSILON
from efficientpose.layers import BatchNormalization, swish

LEVELS = (3, 4, 5, 6, 7)


def prior_probability_bias(probability=0.01):
    """Bias initializer giving sigmoid(bias) = probability (focal-loss prior)."""
    return initializers.Constant(-math.log((1.0 - probability) / probability))


@keras.saving.register_keras_serializable(package="efficientpose")
class Head(keras.layers.Layer):
    """A subnet applied to every pyramid level.

    Args:
        prefix: str. Sublayer name stem: ``"box"``, ``"class"``,
            ``"rotation"``, ``"translation"`` or ``"scaling"``.
        width: int. Channels of the hidden layers.
        depth: int. Hidden separable conv layers (the refinement uses depth - 1).
        outputs: list of (tag, values): per-anchor values of each prediction
            conv. ``[["", 4]]`` for boxes, ``[["xy", 2], ["z", 1]]`` for
            translation. Their outputs are concatenated on the last axis.
        num_anchors: int. Anchors per location.
        iteration_steps: int. Refinement steps; 0 for the box and class nets.
        norm: str. ``"batch"`` or ``"group"``.
        gn_groups: int. Groups of GroupNormalization.
        activation: str. ``"swish"`` (original) or ``"relu"`` (ePose's scaling net).
        output_activation: str or None. ``"sigmoid"`` for the class net.
        prior_probability: float or None. Initial score of the class net.
        freeze_bn: bool. Keep BatchNormalization statistics fixed.
    Input: list of 5 tensors (B, H_l, W_l, C) for P3..P7.
    Output: list of 5 tensors (B, H_l * W_l * num_anchors, sum(values)).
    """

    def __init__(
        self,
        prefix,
        width,
        depth,
        outputs,
        num_anchors=9,
        iteration_steps=0,
        norm="batch",
        gn_groups=4,
        activation="swish",
        output_activation=None,
        prior_probability=None,
        freeze_bn=False,
        **kwargs,
    ):
        super().__init__(**kwargs)
        if norm not in ("batch", "group"):
            raise ValueError(f"Head norm must be 'batch' or 'group', got {norm!r}.")
        if depth < 1 or (iteration_steps and depth < 2):
            raise ValueError(f"Head depth must be >= 1 (>= 2 with refinement), got {depth!r}.")
        self.prefix = prefix
        self.width = int(width)
        self.depth = int(depth)
        self.head_outputs = [(str(tag), int(values)) for tag, values in outputs]
        self.num_anchors = int(num_anchors)
        self.iteration_steps = int(iteration_steps)
        self.norm = norm
        self.gn_groups = int(gn_groups)
        self.activation = activation
        self.output_activation = output_activation
        self.prior_probability = prior_probability
        self.freeze_bn = bool(freeze_bn)
        self.num_values = sum(values for _, values in self.head_outputs)

        # === Layers ===
        conv = dict(kernel_size=3, strides=1, padding="same", bias_initializer="zeros",
                    depthwise_initializer=initializers.VarianceScaling(),
                    pointwise_initializer=initializers.VarianceScaling())
        norm_tag = "bn" if norm == "batch" else "gn"
        self.convs = [layers.SeparableConv2D(self.width, name=f"{prefix}-{i}", **conv) for i in range(self.depth)]
        self.norms = [
            [self._norm_layer(f"{prefix}-{i}-{norm_tag}-{level}") for level in LEVELS]
            for i in range(self.depth)
        ]
        predict_conv = dict(conv)
        if prior_probability is not None:
            predict_conv["bias_initializer"] = prior_probability_bias(prior_probability)
        middle = "-init" if self.iteration_steps else ""
        self.predict = [
            layers.SeparableConv2D(
                self.num_anchors * values, name=f"{prefix}{_tag(tag)}{middle}-predict", **predict_conv
            )
            for tag, values in self.head_outputs
        ]
        sub = f"iterative-{prefix}-sub"
        self.iter_convs = [
            layers.SeparableConv2D(self.width, name=f"{sub}-{i}", **conv)
            for i in range(self.depth - 1 if self.iteration_steps else 0)
        ]
        self.iter_norms = [
            [[self._norm_layer(f"{sub}-{k}-{i}-{norm_tag}-{level}") for level in LEVELS]
             for i in range(len(self.iter_convs))]
            for k in range(self.iteration_steps)
        ]
        self.iter_predict = [
            layers.SeparableConv2D(
                self.num_anchors * values, name=f"iterative-{prefix}{_tag(tag)}-sub-predict", **conv
            )
            for tag, values in self.head_outputs
        ] if self.iteration_steps else []

    def _norm_layer(self, name):
        if self.norm == "batch":
            return BatchNormalization(
                momentum=BN_MOMENTUM, epsilon=BN_EPSILON, name=name, trainable=not self.freeze_bn
            )
        return layers.GroupNormalization(groups=self.gn_groups, axis=-1, epsilon=GN_EPSILON, name=name)

    def build(self, input_shape):
        channels = input_shape[0][-1]
        spatial = (None, None, None)
        for i, conv in enumerate(self.convs):
            conv.build(spatial + (channels if i == 0 else self.width,))
        hidden = spatial + (self.width,)
        for layer in [n for row in self.norms for n in row] + self.predict:
            layer.build(hidden)
        refine_in = spatial + (self.width + self.num_anchors * self.num_values,)
        for i, conv in enumerate(self.iter_convs):
            conv.build(refine_in if i == 0 else hidden)
        for layer in [n for step in self.iter_norms for row in step for n in row] + self.iter_predict:
            layer.build(hidden)

    def _activate(self, x):
        return ops.relu(x) if self.activation == "relu" else swish(x)

    def _level(self, feature, level):
        x = feature
        for i, conv in enumerate(self.convs):
            x = self._activate(self.norms[i][level](conv(x)))
        predictions = [predict(x) for predict in self.predict]
        for step in range(self.iteration_steps):
            y = ops.concatenate([x] + predictions, axis=-1)
            for i, conv in enumerate(self.iter_convs):
                y = self._activate(self.iter_norms[step][i][level](conv(y)))
            predictions = [p + predict(y) for p, predict in zip(predictions, self.iter_predict)]
        height, width = feature.shape[1], feature.shape[2]
        anchors = -1 if height is None or width is None else height * width * self.num_anchors
        flat = [
            ops.reshape(p, (-1, anchors, values)) for p, (_, values) in zip(predictions, self.head_outputs)
        ]
        out = flat[0] if len(flat) == 1 else ops.concatenate(flat, axis=-1)
        if self.output_activation == "sigmoid":
            out = ops.sigmoid(out)
        return out

    def call(self, features):
        if len(features) != len(LEVELS):
            raise ValueError(f"Head expects {len(LEVELS)} pyramid levels, got {len(features)}.")
        return [self._level(feature, level) for level, feature in enumerate(features)]

    def compute_output_shape(self, input_shape):
        shapes = []
        for shape in input_shape:
            h, w = shape[1], shape[2]
            anchors = None if h is None or w is None else h * w * self.num_anchors
            shapes.append((shape[0], anchors, self.num_values))
        return shapes

    def get_config(self):
        return {
            **super().get_config(),
            "prefix": self.prefix,
            "width": self.width,
            "depth": self.depth,
            "outputs": [list(o) for o in self.head_outputs],
            "num_anchors": self.num_anchors,
            "iteration_steps": self.iteration_steps,
            "norm": self.norm,
            "gn_groups": self.gn_groups,
            "activation": self.activation,
            "output_activation": self.output_activation,
            "prior_probability": self.prior_probability,
            "freeze_bn": self.freeze_bn,
        }

    def sublayers_by_name(self):
        """dict sublayer name -> layer, for weight loading."""
        # The original's order: main convs, predictions, norms, then the
        # refinement sub-model's convs, predictions, norms.
        found = list(self.convs) + list(self.predict) + [n for row in self.norms for n in row]
        found += list(self.iter_convs) + list(self.iter_predict)
        found += [n for step in self.iter_norms for row in step for n in row]
        return {layer.name: layer for layer in found}


def _tag(tag):
    return f"-{tag}" if tag else ""
