"""The detection filter of the prediction model (score threshold, class-wise NMS, top-k) in numpy.

``filter_detections`` selects exactly what ``efficientpose.layers.FilterDetections``
selects, so an export that ends before the filter (TFLite, or ``nms="numpy"``)
gives the Keras model's detections; ``ExportedModel`` applies it at load time.
"""

from __future__ import annotations

import numpy as np

from epose.core.outputs import INFERENCE_SCORE_THRESHOLD, MAX_DETECTIONS, NMS_THRESHOLD, PREDICTION_OUTPUTS

# The filter's parameters as FilterDetections' config names them, with the
# values of an export that carries none.
DEFAULT_FILTER = dict(score_threshold=INFERENCE_SCORE_THRESHOLD, max_detections=MAX_DETECTIONS,
                      nms_threshold=NMS_THRESHOLD, class_specific_filter=True, nms=True)


def nms_iou(box, boxes):
    """IoU of one box with many, exactly as tf.image.non_max_suppression computes it.

    Not ``epose.core.geometry.box_iou``: to select the same boxes as the graph
    at ties, this one keeps TensorFlow's float32 arithmetic and its rule for
    corners given in either order.

    Args:
        box: (4,) float32 corners; boxes: (N, 4) float32 corners (any corner order).
    Returns:
        (N,) float32 IoU; 0 where either box has no area.
    """
    lo_a, hi_a = np.minimum(box[:2], box[2:]), np.maximum(box[:2], box[2:])
    lo_b, hi_b = np.minimum(boxes[:, :2], boxes[:, 2:]), np.maximum(boxes[:, :2], boxes[:, 2:])
    area_a = (hi_a[0] - lo_a[0]) * (hi_a[1] - lo_a[1])
    area_b = (hi_b[:, 0] - lo_b[:, 0]) * (hi_b[:, 1] - lo_b[:, 1])
    inter = np.maximum(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b), np.float32(0)).prod(axis=1)
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where((area_a > 0) & (area_b > 0), inter / union, np.float32(0))
    return iou.astype(np.float32)


def non_max_suppression(boxes, scores, max_output_size, iou_threshold):
    """Greedy NMS with the selection rule of tf.image.non_max_suppression.

    Candidates are visited by descending score (ties: lower index first); one is
    kept unless its IoU with a kept box is above ``iou_threshold``.

    Args:
        boxes: (N, 4) float32. scores: (N,) float32. max_output_size: int.
        iou_threshold: float.
    Returns:
        (K,) int64 indices into ``boxes``, K <= max_output_size, best first.
    """
    boxes = np.asarray(boxes, np.float32)
    order = np.argsort(-np.asarray(scores, np.float32), kind="stable")
    kept = []
    threshold = np.float32(iou_threshold)
    while order.size and len(kept) < max_output_size:
        best, order = order[0], order[1:]
        kept.append(best)
        if order.size:
            order = order[nms_iou(boxes[best], boxes[order]) <= threshold]
    return np.asarray(kept, dtype=np.int64)


def filter_detections(boxes, classification, others, score_threshold=INFERENCE_SCORE_THRESHOLD,
                      max_detections=MAX_DETECTIONS, nms_threshold=NMS_THRESHOLD, class_specific_filter=True,
                      nms=True):
    """Score threshold, NMS and top-k for one image: FilterDetections in numpy.

    Args:
        boxes: (A, 4) float32 network-input pixels. classification: (A, C) scores.
        others: list of (A, k) arrays gathered alongside (rotation, translation, scaling).
        score_threshold, max_detections, nms_threshold, class_specific_filter, nms:
            as ``efficientpose.layers.FilterDetections``.
    Returns:
        [boxes (D, 4), scores (D,), labels (D,) int32, *others (D, k)], best first,
        D = max_detections, padded with -1.
    """
    boxes = np.asarray(boxes, np.float32)
    classification = np.asarray(classification, np.float32)
    threshold = np.float32(score_threshold)

    def indices_for(scores):
        keep = np.flatnonzero(scores > threshold)
        if nms and keep.size:
            keep = keep[non_max_suppression(boxes[keep], scores[keep], max_detections, nms_threshold)]
        return keep

    if class_specific_filter:
        parts = [(indices_for(classification[:, c]), c) for c in range(classification.shape[1])]
        anchors = np.concatenate([keep for keep, _ in parts]).astype(np.int64)
        labels = np.concatenate([np.full(keep.size, c, np.int64) for keep, c in parts])
    else:
        anchors = indices_for(classification.max(axis=1)).astype(np.int64)
        labels = classification.argmax(axis=1)[anchors]
    scores = classification[anchors, labels]
    top = np.argsort(-scores, kind="stable")[:max_detections]
    anchors, labels, scores = anchors[top], labels[top], scores[top]
    pad = max_detections - top.size

    def padded(values, dtype):
        values = np.asarray(values, dtype)
        return np.concatenate([values, np.full((pad,) + values.shape[1:], -1, dtype)])

    return [padded(boxes[anchors], np.float32), padded(scores, np.float32), padded(labels, np.int32)] + [
        padded(np.asarray(o)[anchors], np.float32) for o in others
    ]


def filter_batch(raw, **filter_config):
    """``filter_detections`` over a batch of raw outputs.

    Args:
        raw: dict with ``boxes`` (B, A, 4), ``classification`` (B, A, C),
            ``rotation`` (B, A, 3), ``translation`` (B, A, 3) [, ``scaling``].
        **filter_config: arguments of ``filter_detections``.
    Returns:
        dict boxes (B, D, 4), scores (B, D), labels (B, D) int32, rotations,
        translations [, scalings] (B, D, 3).
    """
    names = ["rotation", "translation"] + (["scaling"] if raw.get("scaling") is not None else [])
    per_image = [filter_detections(raw["boxes"][b], raw["classification"][b], [raw[n][b] for n in names],
                                   **filter_config) for b in range(len(raw["boxes"]))]
    out_names = PREDICTION_OUTPUTS[: 3 + len(names)]
    return {name: np.stack([p[k] for p in per_image]) for k, name in enumerate(out_names)}
