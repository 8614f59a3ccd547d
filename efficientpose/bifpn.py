"""Bidirectional feature pyramid (BiFPN) built from a graph description.

Each cell has 8 fusion nodes: 4 top-down (P6, P5, P4, P3) and 4 bottom-up
(P4, P5, P6, P7). A node fuses its same-level inputs with one resampled
neighbour (nearest upsampling top-down, 3x3/2 max pooling bottom-up) by a
``WeightedAdd``, then applies swish, a separable 3x3 convolution and
BatchNormalization. Names follow the original EfficientPose
(``fpn_cells/cell_{c}/fnode{n}/op_after_combine{op}/conv``), with ``/``
written as ``.`` (see ``epose.core.naming``).

Faithful to the original: a cell outputs the bottom-up P3 and P7 but the
*top-down* P4, P5 and P6 nodes (the original's TODO notes this may be a
bug; the weight files depend on it, so it stays).
"""

from __future__ import annotations

from keras import layers

from epose.core.config import BN_EPSILON, BN_MOMENTUM
from efficientpose.layers import BatchNormalization, WeightedAdd, swish
from epose.core.naming import keras_name

# One fusion node: its level, the references it fuses at that level and the
# reference it resamples. A reference is ("in", level) for the cell input
# (in cell 0 each use of a backbone level 3-5 gets its own 1x1 projection),
# or ("node", n) for an earlier node of the same cell.
BIFPN_NODES = (
    dict(node=0, op=5, level=6, same=(("in", 6),), other=("in", 7), mode="up"),
    dict(node=1, op=6, level=5, same=(("in", 5),), other=("node", 0), mode="up"),
    dict(node=2, op=7, level=4, same=(("in", 4),), other=("node", 1), mode="up"),
    dict(node=3, op=8, level=3, same=(("in", 3),), other=("node", 2), mode="up"),
    dict(node=4, op=9, level=4, same=(("in", 4), ("node", 2)), other=("node", 3), mode="down"),
    dict(node=5, op=10, level=5, same=(("in", 5), ("node", 1)), other=("node", 4), mode="down"),
    dict(node=6, op=11, level=6, same=(("in", 6), ("node", 0)), other=("node", 5), mode="down"),
    dict(node=7, op=12, level=7, same=(("in", 7),), other=("node", 6), mode="down"),
)

# Which node gives each output level P3..P7 of a cell.
CELL_OUTPUT_NODES = (3, 2, 1, 0, 7)


def _bn(name, freeze_bn):
    return BatchNormalization(
        momentum=BN_MOMENTUM, epsilon=BN_EPSILON, name=keras_name(name), trainable=not freeze_bn
    )


def _project(feature, width, name, freeze_bn):
    x = layers.Conv2D(width, 1, padding="same", name=keras_name(f"{name}/conv2d"))(feature)
    return _bn(f"{name}/bn", freeze_bn)(x)


def bifpn_inputs(backbone_features, width, freeze_bn=False):
    """The P6 and P7 inputs of the first cell, made from C5.

    Returns:
        dict level -> tensor for levels 6 and 7 (strides 64 and 128).
    """
    c5 = backbone_features[-1]
    p6 = _project(c5, width, "resample_p6", freeze_bn)
    p6 = layers.MaxPooling2D(3, 2, padding="same", name="resample_p6.maxpool")(p6)
    p7 = layers.MaxPooling2D(3, 2, padding="same", name="resample_p7.maxpool")(p6)
    return {6: p6, 7: p7}


def bifpn_cell(inputs, width, cell, freeze_bn=False):
    """One BiFPN cell.

    Args:
        inputs: dict level -> (B, H_l, W_l, width) tensor for levels 3..7; in
            cell 0 levels 3..5 are backbone maps (any width), projected here.
        width: int. Channels of the cell.
        cell: int. Index of the cell (names and the cell-0 projections).
    Returns:
        dict level -> tensor for levels 3..7.
    """
    prefix = f"fpn_cells/cell_{cell}"
    nodes = {}

    def resolve(ref, node):
        kind, key = ref
        if kind == "node":
            return nodes[key]
        if cell == 0 and key <= 5:
            name = f"{prefix}/fnode{node['node']}/resample_0_{key - 3}_{node['op']}"
            return _project(inputs[key], width, name, freeze_bn)
        return inputs[key]

    for node in BIFPN_NODES:
        other = resolve(node["other"], node)
        if node["mode"] == "up":
            other = layers.UpSampling2D()(other)
        else:
            other = layers.MaxPooling2D(3, 2, padding="same")(other)
        same = [resolve(ref, node) for ref in node["same"]]
        base = f"{prefix}/fnode{node['node']}"
        x = WeightedAdd(name=keras_name(f"{base}/add"))(same + [other])
        x = layers.Activation(swish)(x)
        op = f"{base}/op_after_combine{node['op']}"
        x = layers.SeparableConv2D(width, 3, padding="same", use_bias=True, name=keras_name(f"{op}/conv"))(x)
        nodes[node["node"]] = _bn(f"{op}/bn", freeze_bn)(x)
    return {level: nodes[n] for level, n in zip(range(3, 8), CELL_OUTPUT_NODES)}


def build_bifpn(backbone_features, width, depth, freeze_bn=False):
    """Stacks ``depth`` BiFPN cells on the backbone's C3, C4, C5.

    Args:
        backbone_features: [C1, C2, C3, C4, C5] from ``efficientnet_features``.
        width: int. BiFPN channels.
        depth: int. Number of cells.
    Returns:
        [P3, P4, P5, P6, P7], each (B, S / 2**l, S / 2**l, width).
    """
    features = {3: backbone_features[2], 4: backbone_features[3], 5: backbone_features[4]}
    features.update(bifpn_inputs(backbone_features, width, freeze_bn))
    for cell in range(depth):
        features = bifpn_cell(features, width, cell, freeze_bn)
    return [features[level] for level in range(3, 8)]
