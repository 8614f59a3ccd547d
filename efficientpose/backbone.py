"""EfficientNet B0-B6 feature extractor with the original EfficientPose padding.

The original (after qubvel/efficientnet) uses ``padding="same"`` for the
strided convolutions. ``keras.applications.EfficientNet*`` pads explicitly
(``correct_pad`` + ``"valid"``), which shifts the sampling grid and gives
different outputs for the same weights, so this module builds the network
itself. Layer names (``stem_conv``, ``block2a_expand_conv``, ...) are the
original's, so ImageNet weights of either implementation load by name.
BatchNormalization here keeps Keras' defaults (momentum 0.99, epsilon 1e-3),
as the original backbone does.
"""

from __future__ import annotations

import dataclasses
import math
import string

from keras import initializers, layers

from efficientpose.layers import BatchNormalization, DepthwiseConv2D, swish

# (width coefficient, depth coefficient) per variant.
VARIANTS = {
    "B0": (1.0, 1.0),
    "B1": (1.0, 1.1),
    "B2": (1.1, 1.2),
    "B3": (1.2, 1.4),
    "B4": (1.4, 1.8),
    "B5": (1.6, 2.2),
    "B6": (1.8, 2.6),
}


@dataclasses.dataclass(frozen=True)
class BlockArgs:
    """One stage of MBConv blocks of EfficientNet-B0 (before width/depth scaling)."""

    kernel_size: int
    num_repeat: int
    input_filters: int
    output_filters: int
    expand_ratio: int
    strides: int
    se_ratio: float = 0.25


STAGES = (
    BlockArgs(3, 1, 32, 16, 1, 1),
    BlockArgs(3, 2, 16, 24, 6, 2),
    BlockArgs(5, 2, 24, 40, 6, 2),
    BlockArgs(3, 3, 40, 80, 6, 2),
    BlockArgs(5, 3, 80, 112, 6, 1),
    BlockArgs(5, 4, 112, 192, 6, 2),
    BlockArgs(3, 1, 192, 320, 6, 1),
)

CONV_INITIALIZER = initializers.VarianceScaling(scale=2.0, mode="fan_out", distribution="normal")


def round_filters(filters, width_coefficient, divisor=8):
    """Channels after width scaling, rounded to a multiple of ``divisor``."""
    filters *= width_coefficient
    new_filters = max(divisor, int(filters + divisor / 2) // divisor * divisor)
    if new_filters < 0.9 * filters:
        new_filters += divisor
    return int(new_filters)


def round_repeats(repeats, depth_coefficient):
    """Blocks of a stage after depth scaling."""
    return int(math.ceil(depth_coefficient * repeats))


def _batch_norm(name, freeze_bn):
    return BatchNormalization(axis=-1, name=name, trainable=not freeze_bn)


def mb_conv_block(x, args: BlockArgs, drop_rate, prefix, freeze_bn=False):
    """Mobile inverted bottleneck block with squeeze-and-excitation.

    Args:
        x: (B, H, W, args.input_filters) tensor.
        args: BlockArgs after scaling.
        drop_rate: float. Stochastic depth rate of the residual branch.
        prefix: str. Layer name prefix, e.g. ``"block2a_"``.
    Returns:
        (B, H / strides, W / strides, args.output_filters) tensor.
    """
    inputs = x
    filters = args.input_filters * args.expand_ratio
    if args.expand_ratio != 1:
        x = layers.Conv2D(
            filters, 1, padding="same", use_bias=False, kernel_initializer=CONV_INITIALIZER,
            name=prefix + "expand_conv",
        )(x)
        x = _batch_norm(prefix + "expand_bn", freeze_bn)(x)
        x = layers.Activation(swish, name=prefix + "expand_activation")(x)
    x = DepthwiseConv2D(
        args.kernel_size, strides=args.strides, padding="same", use_bias=False,
        depthwise_initializer=CONV_INITIALIZER, name=prefix + "dwconv",
    )(x)
    x = _batch_norm(prefix + "bn", freeze_bn)(x)
    x = layers.Activation(swish, name=prefix + "activation")(x)

    reduced = max(1, int(args.input_filters * args.se_ratio))
    se = layers.GlobalAveragePooling2D(name=prefix + "se_squeeze")(x)
    se = layers.Reshape((1, 1, filters), name=prefix + "se_reshape")(se)
    se = layers.Conv2D(
        reduced, 1, activation=swish, padding="same", kernel_initializer=CONV_INITIALIZER,
        name=prefix + "se_reduce",
    )(se)
    se = layers.Conv2D(
        filters, 1, activation="sigmoid", padding="same", kernel_initializer=CONV_INITIALIZER,
        name=prefix + "se_expand",
    )(se)
    x = layers.Multiply(name=prefix + "se_excite")([x, se])

    x = layers.Conv2D(
        args.output_filters, 1, padding="same", use_bias=False, kernel_initializer=CONV_INITIALIZER,
        name=prefix + "project_conv",
    )(x)
    x = _batch_norm(prefix + "project_bn", freeze_bn)(x)
    if args.strides == 1 and args.input_filters == args.output_filters:
        if drop_rate > 0:
            x = layers.Dropout(drop_rate, noise_shape=(None, 1, 1, 1), name=prefix + "drop")(x)
        x = layers.Add(name=prefix + "add")([x, inputs])
    return x


def efficientnet_features(image, variant="B0", drop_connect_rate=0.2, freeze_bn=False):
    """Builds the backbone on ``image`` and returns its feature maps.

    Args:
        image: (B, S, S, 3) Keras tensor, ImageNet-normalized RGB.
        variant: str. ``"B0"`` .. ``"B6"``.
        drop_connect_rate: float. Stochastic depth rate of the last block.
    Returns:
        [C1, C2, C3, C4, C5]: outputs of the stages before each stride-2 stage
        and of the last stage; strides 2, 4, 8, 16, 32.
    """
    if variant not in VARIANTS:
        raise ValueError(f"EfficientNet variant must be one of {sorted(VARIANTS)}, got {variant!r}.")
    width, depth = VARIANTS[variant]
    x = layers.Conv2D(
        round_filters(32, width), 3, strides=2, padding="same", use_bias=False,
        kernel_initializer=CONV_INITIALIZER, name="stem_conv",
    )(image)
    x = _batch_norm("stem_bn", freeze_bn)(x)
    x = layers.Activation(swish, name="stem_activation")(x)

    # The original divides by the unscaled block count, so deeper variants
    # reach drop rates above ``drop_connect_rate``; kept for faithfulness.
    total_blocks = sum(stage.num_repeat for stage in STAGES)
    block_index = 0
    features = []
    for stage_index, stage in enumerate(STAGES):
        args = dataclasses.replace(
            stage,
            input_filters=round_filters(stage.input_filters, width),
            output_filters=round_filters(stage.output_filters, width),
            num_repeat=round_repeats(stage.num_repeat, depth),
        )
        for repeat in range(args.num_repeat):
            if repeat > 0:
                args = dataclasses.replace(args, input_filters=args.output_filters, strides=1)
            prefix = f"block{stage_index + 1}{string.ascii_lowercase[repeat]}_"
            rate = drop_connect_rate * block_index / total_blocks
            x = mb_conv_block(x, args, rate, prefix, freeze_bn)
            block_index += 1
        is_last = stage_index == len(STAGES) - 1
        if is_last or STAGES[stage_index + 1].strides == 2:
            features.append(x)
    return features
