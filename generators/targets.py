"""Training targets of a batch: per-anchor classification, box and transformation targets.

Numpy only. The layouts (``epose.core.outputs``) are those of the original
EfficientPose, inherited from keras-retinanet:

* ``classification`` (B, A, C + 1): one-hot class, then the anchor state.
* ``regression`` (B, A, 4 + 1): box deltas (ty, tx, th, tw), then the state.
* ``transformation`` (B, A, W): the per-instance ``transformation_targets``
  of the anchor's box (``transformation_targets()``), then the state.

The anchor state is -1 (ignore), 0 (background) or 1 (foreground): an anchor
is foreground at IoU >= 0.5 with a box (and the best anchor of each box always
is), ignored between 0.4 and 0.5, and ignored when its centre lies at or
beyond the valid extent of its image.
"""

from __future__ import annotations

import math

import numpy as np

from epose.core.anchors import assign_anchors, bbox_transform
from epose.core.outputs import transformation_target_layout


def transformation_targets(annotations, scale_targets=False):
    """Per-instance ``transformation`` target rows, without the anchor state.

    Args:
        annotations: dict with ``rotations`` (N, 5) = axis-angle (3, radians),
            is_symmetric, class id; ``translations`` (N, 3) dataset units;
            and with ``scale_targets`` also ``scales`` (N, 3).
        scale_targets: bool. Include the 3 scale columns.
    Returns:
        (N, W - 1) float64 in the columns of
        ``outputs.transformation_target_layout(scale_targets)``: rotation / pi,
        [scale,] translation, is_symmetric, class id.
    """
    rotations = np.asarray(annotations["rotations"], dtype=np.float64)
    columns = {
        "rotation": rotations[:, :3] / math.pi,
        "scale": annotations.get("scales"),
        "translation": annotations["translations"],
        "is_symmetric": rotations[:, 3:4],
        "class_id": rotations[:, 4:5],
    }
    layout = transformation_target_layout(scale_targets)
    parts = [np.asarray(columns[name], dtype=np.float64).reshape(len(rotations), column.stop - column.start)
             for name, column in layout.items() if name != "anchor_state"]
    return np.concatenate(parts, axis=1)


def anchor_targets(anchors, annotations_group, num_classes, transformation_width, valid_extents,
                   negative_overlap=0.4, positive_overlap=0.5):
    """Anchor targets of a batch (numpy).

    Args:
        anchors: (A, 4) boxes x1 y1 x2 y2, network-input pixels.
        annotations_group: list of B annotation dicts with ``bboxes`` (N, 4)
            in network-input pixels, ``labels`` (N,) and
            ``transformation_targets`` (N, W - 1).
        num_classes: int C.
        transformation_width: int W (including the anchor state).
        valid_extents: list of B (height, width): anchors whose centre lies
            at or beyond it are ignored.
    Returns:
        dict of float32 ``classification`` (B, A, C + 1), ``regression``
        (B, A, 5), ``transformation`` (B, A, W).
    """
    batch, count = len(annotations_group), anchors.shape[0]
    classification = np.zeros((batch, count, num_classes + 1), dtype=np.float32)
    regression = np.zeros((batch, count, 4 + 1), dtype=np.float32)
    transformation = np.zeros((batch, count, transformation_width), dtype=np.float32)
    centres = np.stack([(anchors[:, 0] + anchors[:, 2]) / 2, (anchors[:, 1] + anchors[:, 3]) / 2], axis=1)
    for b, annotations in enumerate(annotations_group):
        boxes = annotations["bboxes"]
        state = np.zeros((count,), dtype=np.float32)
        if boxes.shape[0]:
            match = assign_anchors(anchors, boxes, negative_overlap, positive_overlap)
            positive, argmax = match["positive"], match["argmax"]
            state[match["ignore"]] = -1
            state[positive] = 1
            labels = annotations["labels"].astype(np.int64)
            classification[b, positive, labels[argmax[positive]]] = 1
            regression[b, :, :4] = bbox_transform(anchors, boxes[argmax])
            transformation[b, :, :-1] = annotations["transformation_targets"][argmax]
        height, width = valid_extents[b]
        state[(centres[:, 0] >= width) | (centres[:, 1] >= height)] = -1
        classification[b, :, -1] = state
        regression[b, :, -1] = state
        transformation[b, :, -1] = state
    return {"classification": classification, "regression": regression, "transformation": transformation}
