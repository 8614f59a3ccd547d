"""Matching detections to ground truth by 2D IoU, and average precision.

The rules are the original EfficientPose evaluation's (itself keras-retinanet's):
per image and class, detections are visited by decreasing score; each one is
compared with the annotation it overlaps most; it is a true positive when that
IoU is >= the threshold and the annotation was not matched before, otherwise a
false positive. Average precision is the area under the precision envelope
(py-faster-rcnn / VOC 2010+), with recall = true positives / annotations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epose.core.geometry import box_iou, check_boxes

MATCHING_STRATEGIES = ("original", "unassigned")
# What a false positive is (``false_positive_kinds``), and the largest IoU with an annotation below
# which it is background rather than a misplaced box of that object.
FALSE_POSITIVE_KINDS = ("duplicate", "mislocated", "background")
# The report key of each kind's count, in the order of the kinds.
FALSE_POSITIVE_KEYS = tuple(f"false_positives_{kind}" for kind in FALSE_POSITIVE_KINDS)
BACKGROUND_IOU = 0.1


@dataclass(frozen=True)
class ImageMatches:
    """Result of matching the detections of one image and class.

    Attributes:
        gt_index: (D,) int64. Index of the annotation matched by each
            detection (in the order given), -1 for a false positive.
        iou: (D,) float64. IoU with the annotation each detection was
            compared with (0 when there was none).
        max_iou: (D,) float64. The largest IoU of each detection with any
            annotation, taken or not (0 without annotations).
    """

    gt_index: np.ndarray
    iou: np.ndarray
    max_iou: np.ndarray

    @property
    def true_positives(self) -> np.ndarray:
        """(D,) bool: detections matched to an annotation."""
        return self.gt_index >= 0


def match_detections(detection_boxes, detection_scores, gt_boxes, iou_threshold=0.5,
                     strategy="original", pixel_offset=1.0):
    """Matches the detections of one image and one class to its annotations.

    Args:
        detection_boxes: (D, 4) x1, y1, x2, y2 in original-image pixels.
        detection_scores: (D,) confidences; detections are visited from the
            highest (ties keep the given order).
        gt_boxes: (G, 4) annotated boxes, same units.
        iou_threshold: float. Minimum IoU of a true positive (0.5).
        strategy: "original": a detection is compared with its best-overlapping
            annotation and is a false positive if that one is taken (the
            original EfficientPose); "unassigned": compared with the best
            annotation not yet taken (COCO style).
        pixel_offset: float added to box widths and heights, as in
            ``epose.core.geometry.box_iou`` (1: the original's inclusive pixels).
    Returns:
        ImageMatches with (D,) arrays in the order the detections were given.
    """
    if strategy not in MATCHING_STRATEGIES:
        raise ValueError(f"strategy must be one of {MATCHING_STRATEGIES}, got {strategy!r}.")
    if not 0.0 <= float(iou_threshold) <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold!r}.")
    det = check_boxes(detection_boxes, "detection_boxes")
    scores = np.asarray(detection_scores, dtype=np.float64).reshape(-1)
    if scores.shape[0] != det.shape[0]:
        raise ValueError(
            f"detection_scores must have one score per detection box ({det.shape[0]}), "
            f"got {scores.shape[0]}."
        )
    gt = check_boxes(gt_boxes, "gt_boxes")
    gt_index = np.full(det.shape[0], -1, dtype=np.int64)
    best_iou = np.zeros(det.shape[0])
    if det.shape[0] == 0 or gt.shape[0] == 0:
        return ImageMatches(gt_index, best_iou, np.zeros(det.shape[0]))
    overlaps = box_iou(det, gt, pixel_offset=pixel_offset)
    taken = np.zeros(gt.shape[0], dtype=bool)
    for d in np.argsort(-scores, kind="stable"):
        candidates = overlaps[d] if strategy == "original" else np.where(taken, -1.0, overlaps[d])
        g = int(np.argmax(candidates))
        best_iou[d] = max(candidates[g], 0.0)
        if candidates[g] >= iou_threshold and not taken[g]:
            taken[g] = True
            gt_index[d] = g
    return ImageMatches(gt_index, best_iou, overlaps.max(axis=1))


def false_positive_kinds(matches: ImageMatches, iou_threshold=0.5, background_iou=BACKGROUND_IOU) -> np.ndarray:
    """Why each detection that matched nothing is a false positive.

    A low mAP alone does not say whether a detector fires twice on one object,
    misplaces its box or fires where no object is; each asks for another
    remedy (the NMS, the box head, the scores).

    Args:
        matches: ImageMatches of one image and class.
        iou_threshold: float. The IoU of a true positive that ``matches`` was found with.
        background_iou: float. Below this largest IoU with any annotation a
            false positive is background (0.1).
    Returns:
        (D,) str: "" for a true positive; "duplicate" where the detection
        overlaps an annotation by ``iou_threshold`` or more that another,
        higher-scored detection matched; "mislocated" where its largest IoU
        is in [``background_iou``, ``iou_threshold``); "background" below.
    """
    kinds = np.full(matches.gt_index.shape[0], "", dtype=f"<U{max(map(len, FALSE_POSITIVE_KINDS))}")
    false = ~matches.true_positives
    kinds[false & (matches.max_iou >= iou_threshold)] = "duplicate"
    kinds[false & (matches.max_iou < iou_threshold) & (matches.max_iou >= background_iou)] = "mislocated"
    kinds[false & (matches.max_iou < background_iou)] = "background"
    return kinds


def compute_ap(recall, precision):
    """Area under the precision envelope of a precision-recall curve.

    Sentinels (recall 0 and 1, precision 0) are added, precision is made
    non-increasing from the right, and the area is summed where recall
    changes (the py-faster-rcnn rule used by the original).

    Args:
        recall: (K,) non-decreasing recall values in [0, 1].
        precision: (K,) precision values in [0, 1].
    Returns:
        float in [0, 1].
    """
    recall = np.asarray(recall, dtype=np.float64).reshape(-1)
    precision = np.asarray(precision, dtype=np.float64).reshape(-1)
    if recall.shape != precision.shape:
        raise ValueError(
            f"recall and precision must have the same length, got {recall.shape[0]} and "
            f"{precision.shape[0]}."
        )
    mrec = np.concatenate(([0.0], recall, [1.0]))
    mpre = np.concatenate(([0.0], precision, [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    changes = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[changes + 1] - mrec[changes]) * mpre[changes + 1]))


def average_precision(scores, true_positives, num_annotations):
    """Average precision of one class over a whole dataset.

    Args:
        scores: (D,) confidences of every detection of the class, all images.
        true_positives: (D,) bool, whether each detection matched an annotation.
        num_annotations: int. Annotations of the class, all images.
    Returns:
        float AP in [0, 1]; 0 when the class has no annotation (as the original).
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    hits = np.asarray(true_positives, dtype=bool).reshape(-1)
    if scores.shape != hits.shape:
        raise ValueError(
            f"scores and true_positives must have the same length, got {scores.shape[0]} and "
            f"{hits.shape[0]}."
        )
    if num_annotations < 0:
        raise ValueError(f"num_annotations must be >= 0, got {num_annotations}.")
    if num_annotations == 0:
        return 0.0
    if hits.sum() > num_annotations:
        raise ValueError(
            f"{int(hits.sum())} true positives cannot exceed the {num_annotations} annotations."
        )
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(hits[order])
    fp = np.cumsum(~hits[order])
    recall = tp / num_annotations
    precision = tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
    return compute_ap(recall, precision)
