"""Anchor boxes, translation anchors and their target encodings (numpy).

Conventions of the original EfficientPose (inherited from keras-retinanet):

* Boxes are ``(x1, y1, x2, y2)`` in pixels of the network input.
* Box regression deltas are ordered ``(ty, tx, th, tw)``:
  ``tx = (cx - cx_a) / w_a``, ``tw = log(w / w_a)``, likewise for y and h.
* Translation anchors are ``(x, y, stride)``: the anchor's centre in pixels
  and the stride of its pyramid level. The translation head predicts
  ``(dx, dy, tz)``; the 2D object centre is ``anchor_xy + d * stride``.
* Anchors are ordered level by level (P3..P7), then row-major over the
  feature map, then over the 9 shapes of a location (scales outer,
  ratios inner), matching the order of the heads' reshaped outputs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from epose.core.geometry import box_iou


@dataclasses.dataclass(frozen=True)
class AnchorParameters:
    """The parameters that define how anchors are generated.

    Attributes:
        sizes: Base anchor side per pyramid level, pixels.
        strides: Stride of each pyramid level, pixels.
        ratios: Aspect ratios h / w used at each location.
        scales: Scales applied to the base size at each location.
    """

    sizes: tuple = (32, 64, 128, 256, 512)
    strides: tuple = (8, 16, 32, 64, 128)
    ratios: tuple = (1.0, 0.5, 2.0)
    scales: tuple = (2.0**0, 2.0 ** (1.0 / 3.0), 2.0 ** (2.0 / 3.0))

    def __post_init__(self):
        if len(self.sizes) != len(self.strides):
            raise ValueError(
                f"sizes ({len(self.sizes)} levels) and strides ({len(self.strides)} levels) "
                "must have one entry per pyramid level."
            )

    @property
    def num_anchors(self) -> int:
        """Anchors per feature-map location (9 by default)."""
        return len(self.ratios) * len(self.scales)


DEFAULT_ANCHOR_PARAMETERS = AnchorParameters()
PYRAMID_LEVELS = (3, 4, 5, 6, 7)


def feature_map_shapes(image_shape, pyramid_levels=PYRAMID_LEVELS):
    """Spatial shape of each pyramid level: ceil(side / 2**level).

    Args:
        image_shape: (height, width) of the network input, pixels.
    Returns:
        List of (height, width) per level.
    """
    shape = np.asarray(image_shape[:2])
    return [tuple(int(v) for v in (shape + 2**level - 1) // (2**level)) for level in pyramid_levels]


def generate_anchors(base_size=16, ratios=None, scales=None):
    """Reference anchors centred on (0, 0).

    Returns:
        (len(ratios) * len(scales), 4) array of (x1, y1, x2, y2), scales outer
        and ratios inner; a ratio r gives h = w * r at constant area.
    """
    params = DEFAULT_ANCHOR_PARAMETERS
    ratios = np.asarray(params.ratios if ratios is None else ratios, dtype=np.float64)
    scales = np.asarray(params.scales if scales is None else scales, dtype=np.float64)
    side = base_size * np.repeat(scales, len(ratios))
    tiled_ratios = np.tile(ratios, len(scales))
    widths = np.sqrt(side * side / tiled_ratios)
    heights = widths * tiled_ratios
    return np.stack([-widths / 2, -heights / 2, widths / 2, heights / 2], axis=1)


def _grid_centres(shape, stride):
    """(H*W, 2) centres (x, y) of the cells of a feature map, row-major."""
    xs = (np.arange(shape[1]) + 0.5) * stride
    ys = (np.arange(shape[0]) + 0.5) * stride
    grid_x, grid_y = np.meshgrid(xs, ys)
    return np.stack([grid_x.ravel(), grid_y.ravel()], axis=1)


def anchors_for_shape(image_shape, anchor_params=None, pyramid_levels=PYRAMID_LEVELS):
    """All anchors and translation anchors for a network input.

    Args:
        image_shape: (height, width) of the network input, pixels.
        anchor_params: AnchorParameters; None for the defaults.
    Returns:
        anchors: (A, 4) float32 boxes (x1, y1, x2, y2), pixels.
        translation_anchors: (A, 3) float32 (x, y, stride), pixels.
    """
    params = anchor_params or DEFAULT_ANCHOR_PARAMETERS
    boxes, translation = [], []
    for idx, shape in enumerate(feature_map_shapes(image_shape, pyramid_levels)):
        stride = params.strides[idx]
        reference = generate_anchors(params.sizes[idx], params.ratios, params.scales)
        centres = _grid_centres(shape, stride)
        shifted = reference[None, :, :] + np.tile(centres, 2)[:, None, :]
        boxes.append(shifted.reshape(-1, 4))
        xy = np.repeat(centres, len(reference), axis=0)
        translation.append(np.concatenate([xy, np.full((len(xy), 1), stride)], axis=1))
    return np.concatenate(boxes).astype(np.float32), np.concatenate(translation).astype(np.float32)


def num_anchors_for_size(image_size, anchor_params=None):
    """Number of anchors of a square input of ``image_size`` pixels."""
    params = anchor_params or DEFAULT_ANCHOR_PARAMETERS
    shapes = feature_map_shapes((image_size, image_size))
    return sum(h * w for h, w in shapes) * params.num_anchors


# === Encodings (targets) and their inverses ===

def bbox_transform(anchors, gt_boxes):
    """Box regression targets (ty, tx, th, tw) of ``gt_boxes`` against ``anchors``.

    Args:
        anchors: (N, 4) boxes (x1, y1, x2, y2), pixels.
        gt_boxes: (N, 4) matched ground-truth boxes, pixels.
    Returns:
        (N, 4) float array of deltas.
    """
    anchors = np.asarray(anchors, dtype=np.float64)
    gt_boxes = np.asarray(gt_boxes, dtype=np.float64)
    wa = anchors[:, 2] - anchors[:, 0]
    ha = anchors[:, 3] - anchors[:, 1]
    cxa = anchors[:, 0] + wa / 2.0
    cya = anchors[:, 1] + ha / 2.0
    w = gt_boxes[:, 2] - gt_boxes[:, 0]
    h = gt_boxes[:, 3] - gt_boxes[:, 1]
    cx = gt_boxes[:, 0] + w / 2.0
    cy = gt_boxes[:, 1] + h / 2.0
    eps = 1e-7
    ha, wa, h, w = ha + eps, wa + eps, h + eps, w + eps
    return np.stack([(cy - cya) / ha, (cx - cxa) / wa, np.log(h / ha), np.log(w / wa)], axis=1)


def bbox_transform_inv(anchors, deltas):
    """Inverse of ``bbox_transform`` (numpy): boxes (x1, y1, x2, y2) from deltas."""
    anchors = np.asarray(anchors, dtype=np.float64)
    deltas = np.asarray(deltas, dtype=np.float64)
    wa = anchors[..., 2] - anchors[..., 0]
    ha = anchors[..., 3] - anchors[..., 1]
    cxa = (anchors[..., 0] + anchors[..., 2]) / 2
    cya = (anchors[..., 1] + anchors[..., 3]) / 2
    ty, tx, th, tw = (deltas[..., i] for i in range(4))
    w = np.exp(tw) * wa
    h = np.exp(th) * ha
    cx = tx * wa + cxa
    cy = ty * ha + cya
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=-1)


def translation_transform(translation_anchors, gt_translations):
    """Translation targets (dx, dy, tz) for 2D centres and depths.

    Args:
        translation_anchors: (N, 3) (x, y, stride), pixels.
        gt_translations: (N, 3) (x_2d, y_2d, tz): the projected object centre
            in network-input pixels and its depth (dataset units, e.g. mm).
    Returns:
        (N, 3) float array: offsets in strides, and tz unchanged.
    """
    translation_anchors = np.asarray(translation_anchors, dtype=np.float64)
    gt_translations = np.asarray(gt_translations, dtype=np.float64)
    strides = translation_anchors[:, 2]
    dx = (gt_translations[:, 0] - translation_anchors[:, 0]) / strides
    dy = (gt_translations[:, 1] - translation_anchors[:, 1]) / strides
    return np.stack([dx, dy, gt_translations[:, 2]], axis=1)


def assign_anchors(anchors, gt_boxes, negative_overlap=0.4, positive_overlap=0.5):
    """Matches anchors to ground-truth boxes as the original does.

    An anchor is positive when its best IoU is >= ``positive_overlap``, and
    the best anchor of each ground-truth box is always positive; anchors with
    a best IoU in (``negative_overlap``, ``positive_overlap``) are ignored.

    Returns:
        dict with ``positive`` (A,) bool, ``ignore`` (A,) bool and ``argmax``
        (A,) int: the index of each anchor's best ground-truth box.
    """
    # The original's +1 pixel convention, so that anchor assignment matches it exactly.
    overlaps = box_iou(anchors, gt_boxes, pixel_offset=1.0)
    argmax = np.argmax(overlaps, axis=1)
    best = overlaps[np.arange(len(argmax)), argmax]
    positive = best >= positive_overlap
    positive[np.argmax(overlaps, axis=0)] = True
    ignore = (best > negative_overlap) & ~positive
    return {"positive": positive, "ignore": ignore, "argmax": argmax}
