"""KITTI object evaluation as the official KITTI devkit computes it.

Boxes are given as KITTI labels give them, in the (rectified) camera frame:
``bbox`` (x1, y1, x2, y2) pixels, ``location`` (x, y, z) the centre of the
box's *bottom* face in metres (camera y points down, so the box spans
y - h .. y), ``dimensions`` (h, w, l) metres, ``rotation_y`` (radians) the
turn of the length axis from the camera's x axis about its y axis, and
``alpha`` (radians) the observation angle.

Per class (Car, Pedestrian, Cyclist), difficulty (easy, moderate, hard) and
metric (2D boxes, bird's-eye-view boxes, 3D boxes; AOS rides on the 2D
matching), the devkit's rules:

* Ground truth of the class counts unless it is harder than the
  difficulty: occlusion > 0 / 1 / 2, truncation > 0.15 / 0.30 / 0.50, or a
  2D box height (y2 - y1) *at most* 40 / 25 / 25 px. Such boxes, and boxes
  of the neighbouring class (Van for Car, Person_sitting for Pedestrian),
  are *ignored*: neither missed nor found, and a detection matched to them
  is no false positive. Other classes play no part. Names compare without
  case.
* A detection is ignored when its 2D box height, truncated to whole pixels,
  is *below* the minimum height - whatever its class, so that such a
  detection can also take (and so neutralise) a ground-truth box of
  another class. Detections of other classes play no part otherwise.
* ``DontCare`` regions swallow detections no ground truth took whose
  overlap with them, over the detection's own area (2D, BEV) or volume
  (3D), exceeds the class's threshold. (Their placeholder 3D boxes, at
  -1000 m, never do in BEV or 3D.)
* A match needs an overlap *above* the class's threshold: Car 0.7,
  Pedestrian and Cyclist 0.5 in every metric (``"standard"``); the
  devkit's easier set (``"loose"``) lowers BEV and 3D to 0.5 / 0.25 / 0.25.
* Score thresholds (``score_thresholds``, the devkit's ``getThresholds``):
  every ground-truth box, in file order, takes the highest-scoring free
  candidate; the scores of these true positives, sorted, are walked and a
  score is kept whenever its recall (i + 1) / n is the closest to the next
  step of a ladder 0, 1/40, 2/40, ... (the last score is always kept).
  Then, at each kept threshold, detections scoring below it are dropped and
  every ground-truth box takes the candidate of largest overlap (an ignored
  detection only when no valid one overlaps); precision = TP / (TP + FP).
* The i-th threshold's precision is put at position i of a 41-point curve
  (positions past the last threshold are 0) and made non-increasing (the
  max over later positions). AP|R40 = the mean of positions 1..40, AP|R11
  = the mean of positions 0, 4, ..., 40, in percent. Position i stands for
  recall i/40 only when there are 40 or more ground-truth boxes: with
  fewer there are fewer thresholds than positions, and a perfect detector
  of 2 boxes scores 2.5 % AP|R40 (the devkit's figure, kept as it is).
* AOS: the same curve with the orientation similarity, the sum over true
  positives of (1 + cos(alpha_gt - alpha_det)) / 2 over TP + FP, in place
  of the precision. It is not computed (NaN) when any detection's alpha is
  the devkit's invalid -10 (or missing).
* A metric of a class is evaluated only if some detection of the class
  carries it (2D: x1 >= 0; BEV: x, z != -1000, w, l > 0; 3D: x, y, z !=
  -1000, h, w, l > 0); its values are NaN otherwise.

Two departures, both where the devkit gives no usable number: a class with
no ground truth in a difficulty is NaN (the devkit: 0), and a class with no
detection at all scores 0 (the devkit skips it).

``python -m eval.kitti GT_DIR DET_DIR [--json OUT]`` evaluates two folders
of label files (``main``); ``write_label_folder`` writes detections in the
devkit's format; docs/formats/kitti.md describes both.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import pathlib
import sys

import numpy as np

from epose.core.datasets import (
    DIFFICULTIES,
    DIFFICULTY_LIMITS,
    EVALUATED_CLASSES,
    NEIGHBOUR_CLASSES,
    difficulty_levels,  # noqa: F401 (re-exported: the difficulty a box belongs to)
)
from epose.core.files import write_atomically
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from eval.evaluate import collect_detections
from generators.kitti import poses_to_objects, read_label_file, split_projection, stack_objects


# === Tables ===

BOX_METRICS = ("2D", "BEV", "3D")
# AOS is computed with the 2D matching.
METRICS = BOX_METRICS + ("AOS",)
AP_KINDS = ("AP11", "AP40")

# Overlap a match must exceed, per metric and class.
_STANDARD = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
_LOOSE = {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}
MIN_OVERLAPS = {
    "standard": {"2D": _STANDARD, "BEV": _STANDARD, "3D": _STANDARD},
    "loose": {"2D": _STANDARD, "BEV": _LOOSE, "3D": _LOOSE},
}

# Positions of the precision curve: recall 0, 1/40, ..., 40/40.
NUM_SAMPLE_POINTS = 41
# Positions averaged by each AP: 1..40 (recall 0 left out) and 0, 4, ..., 40.
AP_POSITIONS = {"AP11": tuple(range(0, NUM_SAMPLE_POINTS, 4)), "AP40": tuple(range(1, NUM_SAMPLE_POINTS))}

DONT_CARE = "DontCare"
# The devkit's "not given" values of a label line (its writeLabels.m defaults).
INVALID_VALUES = {"truncated": -1.0, "occluded": -1, "alpha": -10.0, "bbox": -1.0, "dimensions": -1.0,
                  "location": -1000.0, "rotation_y": -10.0}
INVALID_ALPHA = -10.0
INVALID_COORDINATE = -1000.0

# The devkit's "no candidate yet" score: lower scores are never taken.
_NO_DETECTION = -10000000.0

EXIT_OK, EXIT_BAD_INPUT = 0, 2


def result_key(class_name, metric, kind, difficulty):
    """The flat result name, e.g. ``Car_3D_AP40_moderate``."""
    return f"{class_name}_{metric}_{kind}_{difficulty}"


# === Geometry ===

def bev_rectangle(x, z, length, width, rotation_y):
    """Corners (4, 2) of a box's footprint in the bird's-eye (x, z) plane, metres.

    Counter-clockwise in (x, z) for any angle: the local corners
    (l/2, w/2), (l/2, -w/2), (-l/2, -w/2), (-l/2, w/2) turned by
    ``rotation_y`` (x' = c x + s z, z' = -s x + c z) and shifted.
    """
    c, s = np.cos(rotation_y), np.sin(rotation_y)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64) * [length / 2, width / 2]
    turned = np.stack([c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1]], axis=1)
    polygon = turned + [x, z]
    return polygon if signed_area(polygon) >= 0 else polygon[::-1]


def signed_area(polygon):
    """Shoelace area of an (N, 2) polygon: positive when counter-clockwise."""
    p = np.asarray(polygon, dtype=np.float64)
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def clip_convex_polygon(subject, clip):
    """Intersection of two convex counter-clockwise polygons (Sutherland-Hodgman).

    Args:
        subject, clip: (N, 2) and (M, 2) vertices, counter-clockwise.
    Returns:
        (K, 2) vertices of the intersection (K = 0 when it is empty).
    """
    output = [tuple(p) for p in np.asarray(subject, dtype=np.float64)]
    clip = np.asarray(clip, dtype=np.float64)
    for i in range(len(clip)):
        if not output:
            break
        a, b = clip[i], clip[(i + 1) % len(clip)]
        edge = b - a

        def side(p):
            # > 0: left of the edge a -> b, inside a counter-clockwise polygon.
            return edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0])

        points, output = output, []
        for j in range(len(points)):
            current, following = np.array(points[j]), np.array(points[(j + 1) % len(points)])
            s_current, s_following = side(current), side(following)
            if s_current >= 0:
                output.append(tuple(current))
            if (s_current >= 0) != (s_following >= 0):
                fraction = s_current / (s_current - s_following)
                output.append(tuple(current + fraction * (following - current)))
    return np.array(output, dtype=np.float64).reshape(-1, 2)


def bev_intersection_area(box_a, box_b):
    """Area (m^2) shared by two boxes' bird's-eye footprints.

    Args:
        box_a, box_b: (7,) ``(x, y, z, h, w, l, rotation_y)`` KITTI boxes.
    """
    poly_a = bev_rectangle(box_a[0], box_a[2], box_a[5], box_a[4], box_a[6])
    poly_b = bev_rectangle(box_b[0], box_b[2], box_b[5], box_b[4], box_b[6])
    return max(signed_area(clip_convex_polygon(poly_a, poly_b)), 0.0)


def _footprints_apart(a, b):
    """True when two footprints cannot meet: centres farther apart than their half diagonals."""
    reach = 0.5 * (math.hypot(a[4], a[5]) + math.hypot(b[4], b[5]))
    return math.hypot(a[0] - b[0], a[2] - b[2]) >= reach


def _ratio(shared, whole):
    return float(shared / whole) if whole > 0 else 0.0


def bev_overlap(ground_truth_box, detection_box, over="union"):
    """Bird's-eye overlap of two KITTI boxes (the devkit's ``groundBoxOverlap``).

    Args:
        ground_truth_box, detection_box: (7,) ``(x, y, z, h, w, l,
            rotation_y)``, metres and radians.
        over: ``"union"`` for the IoU of the footprints, ``"detection"``
            for the shared area over the detection's (DontCare regions).
    Returns:
        float in [0, 1].
    """
    g = np.asarray(ground_truth_box, dtype=np.float64)
    d = np.asarray(detection_box, dtype=np.float64)
    if _footprints_apart(g, d):
        return 0.0
    shared = bev_intersection_area(g, d)
    area_g, area_d = g[4] * g[5], d[4] * d[5]
    return _ratio(shared, area_d if over == "detection" else area_g + area_d - shared)


def box3d_overlap(ground_truth_box, detection_box, over="union"):
    """3D overlap of two KITTI boxes turned about y (the devkit's ``box3DOverlap``).

    The footprints' shared area (convex polygon clipping) times the overlap
    of the height intervals [y - h, y].

    Args:
        ground_truth_box, detection_box: (7,) ``(x, y, z, h, w, l,
            rotation_y)``: bottom-face centre (m, camera frame, y down),
            dimensions (m), angle (radians).
        over: ``"union"`` for the IoU, ``"detection"`` for the shared volume
            over the detection's (DontCare regions).
    Returns:
        float in [0, 1].
    """
    g = np.asarray(ground_truth_box, dtype=np.float64)
    d = np.asarray(detection_box, dtype=np.float64)
    height = min(g[1], d[1]) - max(g[1] - g[3], d[1] - d[3])
    if height <= 0 or _footprints_apart(g, d):
        return 0.0
    shared = bev_intersection_area(g, d) * height
    volume_g, volume_d = g[3] * g[4] * g[5], d[3] * d[4] * d[5]
    return _ratio(shared, volume_d if over == "detection" else volume_g + volume_d - shared)


def box3d_iou(box_a, box_b):
    """3D IoU of two KITTI boxes ``(x, y, z, h, w, l, rotation_y)``: float in [0, 1]."""
    return box3d_overlap(box_a, box_b)


def box3d_iou_matrix(boxes_a, boxes_b):
    """Pairwise 3D IoU (N, M) of (N, 7) and (M, 7) KITTI boxes."""
    return box_overlaps("3D", boxes_a, boxes_b)


def image_overlaps(ground_truth_boxes, detection_boxes, over="union"):
    """Pairwise 2D overlap (G, D) of image boxes (the devkit's ``imageBoxOverlap``).

    Args:
        ground_truth_boxes, detection_boxes: (G, 4) and (D, 4) x1, y1, x2, y2
            pixels (no +1: a box spans x2 - x1 pixels).
        over: ``"union"`` (IoU) or ``"detection"`` (shared area over the
            detection's).
    """
    g = np.asarray(ground_truth_boxes, dtype=np.float64).reshape(-1, 1, 4)
    d = np.asarray(detection_boxes, dtype=np.float64).reshape(1, -1, 4)
    width = np.minimum(g[..., 2], d[..., 2]) - np.maximum(g[..., 0], d[..., 0])
    height = np.minimum(g[..., 3], d[..., 3]) - np.maximum(g[..., 1], d[..., 1])
    shared = np.where((width > 0) & (height > 0), width * height, 0.0)
    area_g = (g[..., 2] - g[..., 0]) * (g[..., 3] - g[..., 1])
    area_d = (d[..., 2] - d[..., 0]) * (d[..., 3] - d[..., 1])
    whole = np.broadcast_to(area_d, shared.shape) if over == "detection" else area_g + area_d - shared
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((shared > 0) & (whole > 0), shared / whole, 0.0)


def box_overlaps(metric, ground_truth_boxes, detection_boxes, over="union"):
    """Pairwise overlap (G, D) in one metric.

    Args:
        metric: ``"2D"`` (boxes (N, 4) pixels), ``"BEV"`` or ``"3D"``
            (boxes (N, 7) ``(x, y, z, h, w, l, rotation_y)``).
        over: ``"union"`` or ``"detection"`` (see ``box3d_overlap``).
    """
    if metric == "2D":
        return image_overlaps(ground_truth_boxes, detection_boxes, over)
    pair = {"BEV": bev_overlap, "3D": box3d_overlap}[metric]
    g = np.asarray(ground_truth_boxes, dtype=np.float64).reshape(-1, 7)
    d = np.asarray(detection_boxes, dtype=np.float64).reshape(-1, 7)
    out = np.zeros((len(g), len(d)))
    for i in range(len(g)):
        for j in range(len(d)):
            out[i, j] = pair(g[i], d[j], over)
    return out


def kitti_boxes(objects):
    """(N, 7) ``(x, y, z, h, w, l, rotation_y)`` of a dict of object arrays."""
    location = np.asarray(objects["location"], dtype=np.float64).reshape(-1, 3)
    dimensions = np.asarray(objects["dimensions"], dtype=np.float64).reshape(-1, 3)
    rotation = np.asarray(objects["rotation_y"], dtype=np.float64).reshape(-1, 1)
    return np.concatenate([location, dimensions, rotation], axis=1)


def _metric_boxes(metric, objects):
    """The boxes ``box_overlaps`` takes for ``metric``."""
    if metric == "2D":
        return _column(objects, "bbox", 4)
    return kitti_boxes(objects)


def _column(objects, key, width=None):
    """``objects[key]`` as float64 (N,) or (N, width); the devkit's invalid value where absent."""
    count = len(objects["name"])
    if key in objects:
        values = np.asarray(objects[key], dtype=np.float64)
    else:
        values = np.full((count, width or 1), INVALID_VALUES[key], dtype=np.float64)
    return values.reshape(count, width) if width else values.reshape(count)


# === The devkit's rules ===

def _lower(names):
    return [str(name).lower() for name in names]


def ignore_flags(ground_truth, detections, class_name, difficulty):
    """Flags of one image's boxes for a class and difficulty (the devkit's ``cleanData``).

    Args:
        ground_truth, detections: object dicts (``read_label_file``'s keys;
            detections without ``bbox`` have no height and are never too low).
        class_name: the class evaluated; difficulty: a key of ``DIFFICULTY_LIMITS``.
    Returns:
        dict with ``ground_truth`` (G,) int: 0 counts, 1 ignored (harder
        than the difficulty, or the neighbouring class), -1 no part;
        ``detections`` (D,) int: 0 counts, 1 ignored (too low), -1 no part;
        ``dontcare`` (G,) bool: the DontCare regions.
    """
    limits = DIFFICULTY_LIMITS[difficulty]
    target = class_name.lower()
    neighbour = NEIGHBOUR_CLASSES.get(class_name, "").lower()
    names = np.array(_lower(ground_truth["name"]), dtype=object)
    bbox = _column(ground_truth, "bbox", 4)
    harder = (
        (_column(ground_truth, "occluded") > limits["max_occlusion"])
        | (_column(ground_truth, "truncated") > limits["max_truncation"])
        | (bbox[:, 3] - bbox[:, 1] <= limits["min_height"])
    )
    same = names == target
    near = (names == neighbour) if neighbour else np.zeros(len(names), dtype=bool)
    gt_flags = np.where(same & ~harder, 0, np.where(near | same, 1, -1))

    det_names = np.array(_lower(detections["name"]), dtype=object)
    if "bbox" in detections:
        det_box = _column(detections, "bbox", 4)
        # The devkit stores the height in an integer: whole pixels, truncated.
        low = np.trunc(np.abs(det_box[:, 1] - det_box[:, 3])) < limits["min_height"]
    else:
        low = np.zeros(len(det_names), dtype=bool)
    det_flags = np.where(low, 1, np.where(det_names == target, 0, -1))
    return {
        "ground_truth": gt_flags.astype(np.int64),
        "detections": det_flags.astype(np.int64),
        "dontcare": names == DONT_CARE.lower(),
    }


def image_statistics(overlaps, scores, gt_flags, det_flags, min_overlap, threshold=None,
                     dontcare_overlaps=None, alpha_differences=None):
    """TP, FP and FN of one image (the devkit's ``computeStatistics``).

    Args:
        overlaps: (G, D) overlap of each ground truth with each detection.
        scores: (D,) detection scores.
        gt_flags, det_flags: (G,), (D,) from ``ignore_flags``.
        min_overlap: the overlap a match must exceed.
        threshold: None for the threshold pass (each ground truth takes the
            highest-scoring candidate; no FP counted); else detections below
            it are dropped, each ground truth takes the candidate of largest
            overlap, and FP are counted.
        dontcare_overlaps: (C, D) overlap of each DontCare region with each
            detection, over the detection's area; None for none.
        alpha_differences: (G, D) alpha_gt - alpha_det, radians, for the
            orientation similarity; None to skip it.
    Returns:
        dict ``tp``, ``fp``, ``fn`` (ints), ``tp_scores`` (list) and
        ``similarity`` (sum over TP of (1 + cos(delta alpha)) / 2).
    """
    overlaps = np.asarray(overlaps, dtype=np.float64).tolist()
    scores = np.asarray(scores, dtype=np.float64).tolist()
    gt_flags, det_flags = list(map(int, gt_flags)), list(map(int, det_flags))
    count = len(scores)
    usable = [det_flags[j] != -1 and (threshold is None or scores[j] >= threshold) for j in range(count)]
    assigned = [False] * count
    tp = fn = 0
    tp_scores, similarity = [], 0.0
    for g, row in enumerate(overlaps):
        if gt_flags[g] == -1:
            continue
        chosen, best_score, best_overlap, on_ignored = -1, _NO_DETECTION, 0.0, False
        for j in range(count):
            if not usable[j] or assigned[j] or not row[j] > min_overlap:
                continue
            if threshold is None:
                if scores[j] > best_score:
                    chosen, best_score = j, scores[j]
            elif det_flags[j] == 0 and (row[j] > best_overlap or on_ignored):
                chosen, best_overlap, on_ignored = j, row[j], False
            elif det_flags[j] == 1 and chosen < 0:
                # A too-low detection is taken only while no valid one overlaps.
                chosen, on_ignored = j, True
        if chosen < 0:
            fn += gt_flags[g] == 0
            continue
        assigned[chosen] = True
        if gt_flags[g] == 0 and det_flags[chosen] == 0:
            tp += 1
            tp_scores.append(scores[chosen])
            if alpha_differences is not None:
                similarity += (1.0 + math.cos(alpha_differences[g][chosen])) / 2.0
    fp = 0
    if threshold is not None:
        regions = [] if dontcare_overlaps is None else np.asarray(dontcare_overlaps, dtype=np.float64).tolist()
        for j in range(count):
            if usable[j] and not assigned[j] and det_flags[j] == 0:
                fp += not any(region[j] > min_overlap for region in regions)
    return {"tp": tp, "fp": fp, "fn": int(fn), "tp_scores": tp_scores, "similarity": similarity}


def score_thresholds(tp_scores, num_ground_truth, num_points=NUM_SAMPLE_POINTS):
    """The devkit's ``getThresholds``: scores giving recall steps of 1 / (num_points - 1).

    The true-positive scores, sorted descending, are walked; the i-th gives
    recall (i + 1) / n. It is skipped when the next one's recall is closer
    to the current step than its own, otherwise kept, and the step advances
    by 1 / (num_points - 1). The last score is always kept.

    Args:
        tp_scores: scores of the threshold pass's true positives.
        num_ground_truth: n, the ground-truth boxes that count.
    Returns:
        list of scores, descending (repeats kept: one per position).
    """
    scores = sorted((float(s) for s in tp_scores), reverse=True)
    chosen, step = [], 0.0
    for i, score in enumerate(scores):
        last = i == len(scores) - 1
        own, following = (i + 1) / num_ground_truth, (i + 2) / num_ground_truth
        if not last and following - step < step - own:
            continue
        chosen.append(score)
        step += 1.0 / (num_points - 1.0)
    return chosen


def sampled_curve(values, num_points=NUM_SAMPLE_POINTS):
    """The devkit's curve: value i at position i, 0 past the last, then the max over later positions.

    Args:
        values: per threshold (in ``score_thresholds`` order), the precision
            or the orientation similarity.
    Returns:
        (num_points,) non-increasing float64.
    """
    curve = np.zeros(num_points)
    values = np.asarray(values, dtype=np.float64).reshape(-1)[:num_points]
    curve[:len(values)] = values
    return np.maximum.accumulate(curve[::-1])[::-1]


def average_precisions(curve):
    """``{"AP11": ..., "AP40": ...}`` in percent of a 41-point ``sampled_curve``."""
    curve = np.asarray(curve, dtype=np.float64).reshape(-1)
    if len(curve) != NUM_SAMPLE_POINTS:
        raise ValueError(f"a KITTI curve has {NUM_SAMPLE_POINTS} points, got {len(curve)}")
    return {kind: float(curve[list(positions)].mean() * 100.0) for kind, positions in AP_POSITIONS.items()}


# === One class, difficulty and metric over all images ===

class _ImageCase:
    """One image's boxes that take part for a class, difficulty and metric, and a cache of its statistics."""

    def __init__(self, overlaps, dontcare, scores, gt_flags, det_flags, alpha_differences):
        self.overlaps, self.dontcare, self.scores = overlaps, dontcare, scores
        self.gt_flags, self.det_flags, self.alpha_differences = gt_flags, det_flags, alpha_differences
        self.ascending = sorted(scores.tolist())
        self._cache = {}

    def statistics(self, min_overlap, threshold=None):
        if threshold is None:
            return image_statistics(self.overlaps, self.scores, self.gt_flags, self.det_flags, min_overlap)
        # The outcome depends only on which detections reach the threshold.
        key = len(self.ascending) - bisect.bisect_left(self.ascending, threshold)
        if key not in self._cache:
            self._cache[key] = image_statistics(
                self.overlaps, self.scores, self.gt_flags, self.det_flags, min_overlap, threshold,
                self.dontcare, self.alpha_differences)
        return self._cache[key]


def _image_case(overlaps, dontcare, ground_truth, detections, flags, orientation):
    """The ``_ImageCase`` of one image: ground truth and detections with flag -1 left out."""
    g = np.flatnonzero(flags["ground_truth"] != -1)
    d = np.flatnonzero(flags["detections"] != -1)
    differences = None
    if orientation:
        differences = (_column(ground_truth, "alpha")[g][:, None] - _column(detections, "alpha")[d][None, :]).tolist()
    return _ImageCase(overlaps[np.ix_(g, d)], dontcare[:, d], _column(detections, "score")[d],
                      flags["ground_truth"][g], flags["detections"][d], differences)


def _evaluate_cases(cases, num_ground_truth, min_overlap, orientation):
    """Curves of one class, difficulty and metric: ``{"precision": (41,), "aos": (41,) or None}``."""
    tp_scores = []
    for case in cases:
        tp_scores += case.statistics(min_overlap)["tp_scores"]
    thresholds = score_thresholds(tp_scores, num_ground_truth)
    precisions, similarities = [], []
    for threshold in thresholds:
        tp = fp = 0
        similarity = 0.0
        for case in cases:
            stats = case.statistics(min_overlap, threshold)
            tp, fp, similarity = tp + stats["tp"], fp + stats["fp"], similarity + stats["similarity"]
        # (Thresholds are true-positive scores, so TP + FP > 0 but in contrived cases.)
        precisions.append(tp / (tp + fp) if tp + fp else 0.0)
        similarities.append(similarity / (tp + fp) if tp + fp else 0.0)
    return {
        "precision": sampled_curve(precisions),
        "aos": sampled_curve(similarities) if orientation else None,
    }


def _evaluated_metrics(predictions, class_name):
    """The devkit's test of which metrics a class's detections carry: ``{metric: bool}``."""
    found = {metric: False for metric in METRICS}
    seen = False
    for objects in predictions:
        mine = np.array(_lower(objects["name"]), dtype=object) == class_name.lower()
        if not mine.any():
            continue
        seen = True
        if "bbox" in objects:
            found["2D"] |= bool((_column(objects, "bbox", 4)[mine, 0] >= 0).any())
        x, y, z = _column(objects, "location", 3)[mine].T
        h, w, l = _column(objects, "dimensions", 3)[mine].T
        bev = (x != INVALID_COORDINATE) & (z != INVALID_COORDINATE) & (w > 0) & (l > 0)
        found["BEV"] |= bool(bev.any())
        found["3D"] |= bool((bev & (y != INVALID_COORDINATE) & (h > 0)).any())
    if not seen:
        # Nothing detected: every metric is evaluated and scores 0.
        found = {metric: True for metric in METRICS}
    # AOS needs every detection's alpha (any class); the devkit drops it otherwise.
    found["AOS"] = found["2D"] and all(
        "alpha" in objects and not np.any(_column(objects, "alpha") == INVALID_ALPHA) for objects in predictions)
    return found


def _overlap_table(min_overlaps, classes):
    """``{metric: {class: IoU}}`` from a set name or a mapping (missing metrics from "standard")."""
    if isinstance(min_overlaps, str):
        if min_overlaps not in MIN_OVERLAPS:
            raise ValueError(f"Unknown overlap set {min_overlaps!r}; use one of {sorted(MIN_OVERLAPS)} or a mapping.")
        table = MIN_OVERLAPS[min_overlaps]
    else:
        table = {**MIN_OVERLAPS["standard"], **dict(min_overlaps)}
    unknown = sorted(set(table) - set(BOX_METRICS))
    if unknown:
        raise KeyError(f"Unknown metrics {unknown} in min_overlaps; the box metrics are {list(BOX_METRICS)}.")
    missing = sorted({(m, c) for m in BOX_METRICS for c in classes if c not in table[m]})
    if missing:
        raise KeyError(f"No minimum overlap for (metric, class) {missing}; give min_overlaps[metric][class].")
    return {metric: {name: float(table[metric][name]) for name in classes} for metric in BOX_METRICS}


def _image_overlaps(metric, ground_truth, detections):
    """(ground truth (G, D) IoU, DontCare regions (C, D) overlap over the detection) of one image."""
    gt_boxes, det_boxes = _metric_boxes(metric, ground_truth), _metric_boxes(metric, detections)
    regions = np.array(_lower(ground_truth["name"]), dtype=object) == DONT_CARE.lower()
    return box_overlaps(metric, gt_boxes, det_boxes), box_overlaps(metric, gt_boxes[regions], det_boxes, "detection")


def _as_image_list(objects, what):
    """Image-ordered list of object dicts from a list or a mapping keyed by image id."""
    if isinstance(objects, dict):
        return [objects[key] for key in sorted(objects)], sorted(objects)
    if isinstance(objects, (list, tuple)):
        return list(objects), list(range(len(objects)))
    raise TypeError(f"{what} must be a list of per-image dicts or a dict keyed by image id, "
                    f"got {type(objects).__name__}.")


def _paired_images(predictions, ground_truth):
    """(prediction list, ground-truth list) in the same image order."""
    gt_list, gt_keys = _as_image_list(ground_truth, "ground_truth")
    if isinstance(predictions, dict) and isinstance(ground_truth, dict):
        unknown = sorted(set(predictions) - set(ground_truth), key=str)
        if unknown:
            raise KeyError(f"predictions name images absent from the ground truth: {unknown[:10]}")
        pred_list = [predictions.get(key, stack_objects([])) for key in gt_keys]
    else:
        pred_list, _ = _as_image_list(predictions, "predictions")
    if len(pred_list) != len(gt_list):
        raise ValueError(
            f"predictions cover {len(pred_list)} images but the ground truth {len(gt_list)}; give one entry per image."
        )
    return pred_list, gt_list


def evaluate_kitti(predictions, ground_truth, classes=EVALUATED_CLASSES, min_overlaps="standard",
                   difficulties=DIFFICULTIES):
    """KITTI AP|R11 and AP|R40 of 2D, BEV and 3D boxes and AOS, per class and difficulty.

    Args:
        predictions: per image (a list, or a dict keyed by image id with keys
            of ``ground_truth``), a dict of arrays: ``name`` (D,), ``score``
            (D,), ``location`` (D, 3) bottom centre m, ``dimensions`` (D, 3)
            (h, w, l) m, ``rotation_y`` (D,) rad, and for 2D and AOS
            ``bbox`` (D, 4) pixels and ``alpha`` (D,) rad.
        ground_truth: per image, ``read_label_file``'s arrays (``name``,
            ``truncated``, ``occluded``, ``alpha``, ``bbox``, ``dimensions``,
            ``location``, ``rotation_y``), DontCare and other classes included.
        classes: class names to evaluate.
        min_overlaps: ``"standard"`` or ``"loose"`` (``MIN_OVERLAPS``), or
            ``{metric: {class: overlap}}`` (missing metrics: standard).
        difficulties: subset of ``DIFFICULTIES``.
    Returns:
        dict with
        ``ap``: ``{result_key(class, metric, kind, difficulty): percent}``,
        metric in ``METRICS``, kind in ``AP_KINDS`` (NaN where not evaluated
        or no ground truth counts);
        ``curves``: ``{class: {metric: {difficulty: (41,) curve or None}}}``;
        ``num_ground_truth``: ``{class: {difficulty: int}}``;
        ``evaluated``: ``{class: {metric: bool}}``;
        ``min_overlaps``: ``{box metric: {class: overlap}}``;
        ``ap_3d``: ``{class: {difficulty: 3D AP|R40}}`` and ``mean_ap_3d``:
        ``{difficulty: mean over classes with ground truth}``.
    """
    pred_list, gt_list = _paired_images(predictions, ground_truth)
    table = _overlap_table(min_overlaps, classes)
    bad = [d for d in difficulties if d not in DIFFICULTY_LIMITS]
    if bad:
        raise ValueError(f"Unknown difficulties {bad}; use {list(DIFFICULTIES)}.")

    ap, curves, counts, evaluated = {}, {}, {}, {}
    overlaps = {}  # metric -> per image (ground truth (G, D), DontCare (C, D)), shared by the classes
    for name in classes:
        evaluated[name] = _evaluated_metrics(pred_list, name)
        curves[name] = {metric: {} for metric in METRICS}
        counts[name] = {}
        flags = {d: [ignore_flags(gt, pred, name, d) for gt, pred in zip(gt_list, pred_list)] for d in difficulties}
        for difficulty in difficulties:
            counts[name][difficulty] = int(sum(np.sum(f["ground_truth"] == 0) for f in flags[difficulty]))
        for metric in BOX_METRICS:
            orientation = metric == "2D" and evaluated[name]["AOS"]
            reported = (metric, "AOS") if metric == "2D" else (metric,)
            if not evaluated[name][metric]:
                for difficulty in difficulties:
                    for shown in reported:
                        curves[name][shown][difficulty] = None
                continue
            if metric not in overlaps:
                overlaps[metric] = [_image_overlaps(metric, gt, pred) for gt, pred in zip(gt_list, pred_list)]
            for difficulty in difficulties:
                cases = [_image_case(o, c, gt, pred, f, orientation)
                         for (o, c), gt, pred, f in zip(overlaps[metric], gt_list, pred_list, flags[difficulty])]
                result = None
                if counts[name][difficulty]:
                    result = _evaluate_cases(cases, counts[name][difficulty], table[metric][name], orientation)
                curves[name][metric][difficulty] = None if result is None else result["precision"]
                if metric == "2D":
                    curves[name]["AOS"][difficulty] = None if result is None else result["aos"]
        for metric in METRICS:
            values = {}
            for difficulty in difficulties:
                curve = curves[name][metric].get(difficulty)
                missing = dict.fromkeys(AP_KINDS, math.nan)
                values[difficulty] = average_precisions(curve) if curve is not None else missing
            for kind in AP_KINDS:
                for difficulty in difficulties:
                    ap[result_key(name, metric, kind, difficulty)] = values[difficulty][kind]

    ap_3d = {name: {d: ap[result_key(name, "3D", "AP40", d)] for d in difficulties} for name in classes}
    mean_ap_3d = {}
    for difficulty in difficulties:
        values = [ap_3d[name][difficulty] for name in classes if not math.isnan(ap_3d[name][difficulty])]
        mean_ap_3d[difficulty] = float(np.mean(values)) if values else math.nan
    return {
        "ap": ap,
        "curves": curves,
        "num_ground_truth": counts,
        "evaluated": evaluated,
        "min_overlaps": table,
        "ap_3d": ap_3d,
        "mean_ap_3d": mean_ap_3d,
    }


def format_table(result):
    """The devkit-style report of ``evaluate_kitti``'s result: per class and AP kind, one row per metric."""
    lines = []
    classes = list(result["num_ground_truth"])
    difficulties = list(next(iter(result["num_ground_truth"].values()), {}))
    for name in classes:
        overlaps = ", ".join(f"{metric} {result['min_overlaps'][metric][name]:.2f}" for metric in BOX_METRICS)
        boxes = " / ".join(str(result["num_ground_truth"][name][d]) for d in difficulties)
        for kind in AP_KINDS:
            lines.append(f"{name} {kind[:2]}|R{kind[2:]} (overlap {overlaps}; ground truth {boxes})")
            lines.append("       " + "".join(f"{d:>10}" for d in difficulties))
            for metric in METRICS:
                values = [result["ap"][result_key(name, metric, kind, d)] for d in difficulties]
                cells = "".join(f"{'-':>10}" if math.isnan(v) else f"{v:10.4f}" for v in values)
                lines.append(f"  {metric:<5}{cells}")
    return "\n".join(lines)


# === Label files ===

def format_label_line(objects, index):
    """Line ``index`` of an object dict in the devkit's label format (no newline).

    ``type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y
    [score]``: six decimals (pixels, metres, radians), the angles wrapped to
    [-pi, pi) as the devkit's writeLabels.m does; the score, when the dict
    has one, in full (its order decides the thresholds). Missing fields get
    the devkit's invalid values (``INVALID_VALUES``), which stay as they are.
    """
    name = str(objects["name"][index])
    if not name or any(c.isspace() for c in name):
        raise ValueError(f"object {index}: a KITTI type is one word, got {name!r}")
    numbers = [_column(objects, "truncated")[index], _wrapped(_column(objects, "alpha")[index]),
               *_column(objects, "bbox", 4)[index], *_column(objects, "dimensions", 3)[index],
               *_column(objects, "location", 3)[index], _wrapped(_column(objects, "rotation_y")[index])]
    occluded = int(_column(objects, "occluded")[index])
    text = [name, f"{numbers[0]:.6f}", str(occluded)] + [f"{v:.6f}" for v in numbers[1:]]
    if "score" in objects:
        text.append(repr(float(np.asarray(objects["score"], dtype=np.float64).reshape(-1)[index])))
    return " ".join(text)


def _wrapped(angle):
    """An angle in [-pi, pi) (radians); the invalid -10 as it is."""
    if angle == INVALID_ALPHA or not math.isfinite(angle):
        return float(angle)
    return (float(angle) + math.pi) % (2 * math.pi) - math.pi


def write_label_file(path, objects):
    """Writes one image's objects as a KITTI label file (one line each; empty for none).

    Args:
        path: the file (e.g. ``.../data/000007.txt``).
        objects: a dict of arrays as ``read_label_file`` returns (``score``
            makes it a detection file).
    Returns:
        pathlib.Path written.
    """
    lines = [format_label_line(objects, i) for i in range(len(objects["name"]))]
    return write_atomically(path, "".join(line + "\n" for line in lines))


def _image_file_name(image_id):
    """``NNNNNN.txt`` of an int id or a string id."""
    if isinstance(image_id, (int, np.integer)):
        return f"{int(image_id):06d}.txt"
    text = str(image_id)
    if not text or "/" in text or "\\" in text:
        raise ValueError(f"a KITTI image id names a file, got {image_id!r}")
    return f"{text}.txt"


def write_label_folder(folder, objects_by_image):
    """Writes ``NNNNNN.txt`` per image into ``folder`` (the devkit's ``results/<name>/data``).

    Args:
        folder: created if missing.
        objects_by_image: ``{image id: object dict}``; int ids become six
            digits, string ids are used as they are. An image without
            objects gets an empty file (the devkit needs one per image).
    Returns:
        list of pathlib.Path written, in id order.
    """
    folder = pathlib.Path(folder)
    return [write_label_file(folder / _image_file_name(key), objects_by_image[key])
            for key in sorted(objects_by_image, key=str)]


def read_label_folder(folder, ids=None, detections=False):
    """The label files of a folder: ``{image id: read_label_file dict}``.

    Args:
        folder: holds ``<id>.txt`` files.
        ids: the ids to read; None for every ``*.txt`` of the folder.
            A listed id without a file is an image without objects.
        detections: a result folder: every line needs the 16th (score) field.
    Raises:
        FileNotFoundError naming the folder; ValueError naming file and line.
    """
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        kind = "detection" if detections else "label"
        raise FileNotFoundError(f"KITTI {kind} folder {folder} does not exist.")
    if ids is None:
        ids = sorted(path.stem for path in folder.glob("*.txt"))
    out = {}
    for image_id in ids:
        path = folder / f"{image_id}.txt"
        out[image_id] = read_label_file(path, require_score=detections) if path.is_file() else stack_objects([])
    return out


# === A prediction model on a KittiGenerator ===

def evaluate_generator(prediction_model, generator, score_threshold=EVALUATION_SCORE_THRESHOLD, max_images=None,
                       label_dir=None, min_overlaps="standard"):
    """KITTI AP of a prediction model on a ``generators.kitti.KittiGenerator``.

    Each detection's size is its class prior times the predicted scale's
    magnitude (``Detections.sizes``); poses go back to KITTI label
    arrays with ``generators.kitti.poses_to_objects``.

    Args:
        label_dir: when given, the detections are also written there, one
            ``<image id>.txt`` per image (see ``write_label_folder``).
    Returns:
        dict as ``evaluate_kitti``.
    """
    collected = collect_detections(KittiDetections(generator), prediction_model, generator,
                                   score_threshold=score_threshold, max_images=max_images)
    return collected.evaluate(label_dir, min_overlaps)


class KittiDetections:
    """Collects each image's detections as KITTI objects: a per-image hook of ``eval.evaluate.evaluate``.

    Each detection's size is its class prior times the predicted scale's
    magnitude (``Detections.sizes``); poses go back to KITTI label
    arrays with ``generators.kitti.poses_to_objects``.

    Args:
        generator: ``generators.kitti.KittiGenerator``.
    Attributes:
        predictions: {image index: stacked objects}.
    """

    def __init__(self, generator):
        self.generator, self.predictions = generator, {}
        self._priors = np.asarray(generator.get_class_priors(), dtype=np.float64)

    def __call__(self, index, detections, seconds=None):
        generator = self.generator
        labels = detections.labels
        sizes = detections.sizes(self._priors)
        _, offset = split_projection(generator.images[index].projection)
        self.predictions[index] = poses_to_objects(
            labels, detections.scores, detections.axis_angle, detections.translations, sizes,
            generator.class_to_name, offset, units_per_metre=generator.units_per_metre, bboxes=detections.boxes)

    def evaluate(self, label_dir=None, min_overlaps="standard"):
        """``evaluate_kitti`` of the images collected; with ``label_dir`` their label files are written too."""
        indices = sorted(self.predictions)
        if label_dir is not None:
            write_label_folder(label_dir, {self.generator.images[i].image_id: self.predictions[i] for i in indices})
        return evaluate_kitti([self.predictions[i] for i in indices],
                              [self.generator.ground_truth[i] for i in indices], min_overlaps=min_overlaps)


# === Command line: python -m eval.kitti GT_DIR DET_DIR ===

def build_parser():
    parser = argparse.ArgumentParser(
        prog="python -m eval.kitti",
        description="KITTI object evaluation as the official devkit computes it: AP|R11 and AP|R40 of 2D, "
                    "BEV and 3D boxes and AOS, per class and difficulty.")
    parser.add_argument("gt_dir", metavar="GT_DIR",
                        help="ground-truth label folder (label_2: one NNNNNN.txt per image)")
    parser.add_argument("det_dir", metavar="DET_DIR",
                        help="detection folder (one NNNNNN.txt per image, 16 fields a line, the last the score)")
    parser.add_argument("--json", default=None, metavar="OUT",
                        help="write {Class}_{2D|BEV|3D|AOS}_{AP11|AP40}_{easy|moderate|hard} (percent) to OUT")
    parser.add_argument("--classes", nargs="+", default=list(EVALUATED_CLASSES),
                        help=f"classes to evaluate (default: {' '.join(EVALUATED_CLASSES)})")
    parser.add_argument("--overlaps", choices=sorted(MIN_OVERLAPS), default="standard",
                        help="minimum overlaps: standard (0.7 / 0.5 / 0.5 everywhere) or loose "
                             "(BEV and 3D 0.5 / 0.25 / 0.25)")
    parser.add_argument("--only-detected", action="store_true",
                        help="evaluate only the images that have a detection file (as the offline devkit does); "
                             "by default a missing file is an image without detections")
    return parser


def _read_folders(args):
    """(ground truth, detections) dicts keyed by image id; raises OSError / ValueError on bad input."""
    ground_truth = read_label_folder(args.gt_dir)
    if not ground_truth:
        raise ValueError(f"KITTI label folder {args.gt_dir} holds no .txt files.")
    det_folder = pathlib.Path(args.det_dir)
    if not det_folder.is_dir():
        raise FileNotFoundError(f"KITTI detection folder {det_folder} does not exist.")
    present = sorted(path.stem for path in det_folder.glob("*.txt"))
    extra = sorted(set(present) - set(ground_truth))
    if extra:
        raise ValueError(f"{det_folder} has detection files without ground truth in {args.gt_dir}: "
                         f"{', '.join(f'{i}.txt' for i in extra[:5])}{' ...' if len(extra) > 5 else ''}")
    if args.only_detected:
        if not present:
            raise ValueError(f"--only-detected: {det_folder} holds no .txt files.")
        ground_truth = {key: ground_truth[key] for key in present}
    unknown = sorted(set(args.classes) - set(MIN_OVERLAPS[args.overlaps]["3D"]))
    if unknown:
        raise ValueError(f"--classes: no overlap threshold for {unknown}; the devkit evaluates "
                         f"{' '.join(EVALUATED_CLASSES)}.")
    return ground_truth, read_label_folder(det_folder, sorted(ground_truth), detections=True)


def _jsonable(values):
    return {key: (None if math.isnan(value) else round(value, 6)) for key, value in values.items()}


def main(argv=None) -> int:
    """Evaluates GT_DIR against DET_DIR, prints the table, writes --json; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        ground_truth, detections = _read_folders(args)
    except (OSError, ValueError) as error:
        print(f"python -m eval.kitti: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    result = evaluate_kitti(detections, ground_truth, classes=tuple(args.classes), min_overlaps=args.overlaps)
    print(f"KITTI evaluation of {args.det_dir} against {args.gt_dir} ({len(ground_truth)} images)")
    print(format_table(result))
    if args.json:
        write_atomically(args.json, json.dumps(_jsonable(result["ap"]), indent=2, allow_nan=False) + "\n")
        print(f"Results written to {args.json}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
