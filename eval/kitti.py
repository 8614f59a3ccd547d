"""KITTI 3D object evaluation: 3D IoU of boxes turned about y, and AP|R40.

Boxes are given as KITTI labels give them, in the (rectified) camera frame:
``location`` (x, y, z) is the centre of the box's *bottom* face in metres
(camera y points down, so the box spans y - h .. y), ``dimensions`` are
(h, w, l) metres and ``rotation_y`` (radians) turns the box's length axis
from the camera's x axis about the camera's y axis.

The 3D IoU is exact: the intersection of the two rotated rectangles in the
bird's-eye (x, z) plane (convex polygon clipping) times the overlap of the
two height intervals, over the union of the volumes.

The AP follows the official KITTI devkit (``evaluate_object.cpp``) and its
AP|R40 variant (Simonelli et al. 2019):

* per class and difficulty, a ground-truth box counts when its class is the
  class evaluated and it passes the difficulty's limits (2D box height
  >= min_height px, occlusion <= max_occlusion, truncation <=
  max_truncation). It is *ignored* (neither missed nor a true positive;
  detections on it are not false positives) when it fails those limits or
  belongs to the neighbouring class ("Van" for "Car", "Person_sitting" for
  "Pedestrian"). Other classes and ``DontCare`` play no part: in the 3D
  metric the devkit's DontCare regions never overlap a detection, their 3D
  boxes being placeholders;
* detections of the class with a 2D box lower than min_height are ignored
  (when predictions carry no ``bbox`` none is);
* each ground-truth box takes the highest-scoring free detection with IoU
  above the class threshold (Car 0.7, Pedestrian and Cyclist 0.5); the
  scores of these true positives give the thresholds at which recall reaches
  1/40 .. 40/40; at each threshold the matching is redone (preferring the
  largest IoU) and recall and precision are measured; AP|R40 is the mean over
  r = 1/40 .. 40/40 of the best precision at recall >= r, in percent.

One difference from the devkit: it takes the i-th of its sampled thresholds
to stand for recall i/40, which holds only with 40 or more ground-truth
boxes (the toy set of ``tests/test_kitti.py``, 2 of 3 cars found and one
false positive, scores 1.7% there and 43.3% here); here
each threshold carries its measured recall, so small sets are scored right
and large ones agree with the devkit up to its 1/n rounding of recall.
"""

from __future__ import annotations

import math

import numpy as np

from epose.core.datasets import (
    DIFFICULTIES,
    DIFFICULTY_LIMITS,
    EVALUATED_CLASSES,
    NEIGHBOUR_CLASSES,
    difficulty_levels,
)
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from eval.detections import filtered_model, interpret_outputs
from generators.kitti import poses_to_objects, split_projection

# === Tables ===

# 3D IoU a detection needs to be a true positive.
MIN_OVERLAP_3D = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}

# Recall points of AP|R40: 1/40 .. 40/40 (recall 0 is left out).
NUM_RECALL_POINTS = 40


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


def box3d_iou(box_a, box_b):
    """3D IoU of two KITTI boxes turned about y.

    Args:
        box_a, box_b: (7,) ``(x, y, z, h, w, l, rotation_y)``: bottom-face
            centre (m, camera frame, y down), dimensions (m), angle (radians).
    Returns:
        float in [0, 1].
    """
    a = np.asarray(box_a, dtype=np.float64)
    b = np.asarray(box_b, dtype=np.float64)
    # Boxes span [y - h, y]; far-apart footprints cannot meet.
    height = min(a[1], b[1]) - max(a[1] - a[3], b[1] - b[3])
    reach = 0.5 * (np.hypot(a[4], a[5]) + np.hypot(b[4], b[5]))
    if height <= 0 or np.hypot(a[0] - b[0], a[2] - b[2]) >= reach:
        return 0.0
    intersection = bev_intersection_area(a, b) * height
    union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - intersection
    return float(intersection / union) if union > 0 else 0.0


def box3d_iou_matrix(boxes_a, boxes_b):
    """Pairwise 3D IoU (N, M) of (N, 7) and (M, 7) KITTI boxes."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    out = np.zeros((len(a), len(b)))
    for i in range(len(a)):
        for j in range(len(b)):
            out[i, j] = box3d_iou(a[i], b[j])
    return out


def kitti_boxes(objects):
    """(N, 7) ``(x, y, z, h, w, l, rotation_y)`` of a dict of object arrays."""
    location = np.asarray(objects["location"], dtype=np.float64).reshape(-1, 3)
    dimensions = np.asarray(objects["dimensions"], dtype=np.float64).reshape(-1, 3)
    rotation = np.asarray(objects["rotation_y"], dtype=np.float64).reshape(-1, 1)
    return np.concatenate([location, dimensions, rotation], axis=1)


# === Matching and statistics ===

def _image_flags(ground_truth, predictions, class_name, difficulty):
    """Ignore flags of one image for a class and difficulty.

    Returns:
        (gt_flags (G,), det_flags (D,)): 0 counts, 1 ignored, -1 not this class.
    """
    limits = DIFFICULTY_LIMITS[difficulty]
    names = np.asarray(ground_truth["name"], dtype=object)
    bbox = np.asarray(ground_truth["bbox"], dtype=np.float64).reshape(-1, 4)
    heights = bbox[:, 3] - bbox[:, 1]
    fails = (
        (np.asarray(ground_truth["occluded"], dtype=np.float64) > limits["max_occlusion"])
        | (np.asarray(ground_truth["truncated"], dtype=np.float64) > limits["max_truncation"])
        | (heights < limits["min_height"])
    )
    lower = np.array([str(n).lower() for n in names], dtype=object)
    same = lower == class_name.lower()
    neighbour = lower == NEIGHBOUR_CLASSES.get(class_name, "\0").lower()
    gt_flags = np.where(same & ~fails, 0, np.where(same | neighbour, 1, -1))

    det_names = np.array([str(n).lower() for n in predictions["name"]], dtype=object)
    det_same = det_names == class_name.lower()
    if "bbox" in predictions and len(det_names):
        det_box = np.asarray(predictions["bbox"], dtype=np.float64).reshape(-1, 4)
        det_low = np.abs(det_box[:, 3] - det_box[:, 1]) < limits["min_height"]
    else:
        det_low = np.zeros(len(det_names), dtype=bool)
    det_flags = np.where(det_low, 1, np.where(det_same, 0, -1))
    return gt_flags.astype(np.int64), det_flags.astype(np.int64)


def _match_image(overlaps, scores, gt_flags, det_flags, min_overlap, threshold=None):
    """TP / FP / FN of one image (the devkit's ``computeStatistics``).

    Args:
        overlaps: (G, D) IoU.
        scores: (D,) detection scores.
        gt_flags, det_flags: from ``_image_flags``.
        min_overlap: IoU a match must exceed.
        threshold: None for the threshold pass (each ground truth takes the
            highest-scoring candidate, no FP counted); else the score below
            which detections are dropped, and FP are counted.
    Returns:
        dict ``tp``, ``fp``, ``fn`` (ints) and ``tp_scores`` (list).
    """
    num_dets = len(scores)
    assigned = np.zeros(num_dets, dtype=bool)
    usable = det_flags != -1
    if threshold is not None:
        usable &= scores >= threshold
    tp = fn = 0
    tp_scores = []
    for g in np.flatnonzero(gt_flags != -1):
        candidates = usable & ~assigned & (overlaps[g] > min_overlap)
        chosen = -1
        if threshold is None:
            if candidates.any():
                indices = np.flatnonzero(candidates)
                chosen = indices[np.argmax(scores[indices])]
        else:
            valid = candidates & (det_flags == 0)
            if valid.any():
                indices = np.flatnonzero(valid)
                chosen = indices[np.argmax(overlaps[g, indices])]
            elif candidates.any():
                chosen = np.flatnonzero(candidates)[0]
        if chosen < 0:
            fn += int(gt_flags[g] == 0)
        elif gt_flags[g] == 1 or det_flags[chosen] == 1:
            assigned[chosen] = True
        else:
            tp += 1
            tp_scores.append(float(scores[chosen]))
            assigned[chosen] = True
    fp = 0
    if threshold is not None:
        fp = int(np.sum(usable & ~assigned & (det_flags == 0)))
    return {"tp": tp, "fp": fp, "fn": fn, "tp_scores": tp_scores}


def recall_thresholds(tp_scores, num_ground_truth, num_recalls=NUM_RECALL_POINTS):
    """Scores at which the recall of the threshold pass reaches k / num_recalls.

    For each k = 1 .. num_recalls, the score of the ceil(k * n / num_recalls)-th
    best true positive (n = ``num_ground_truth``), when there is one.

    Returns:
        list of distinct scores, descending (at most ``num_recalls``).
    """
    scores = sorted((float(s) for s in tp_scores), reverse=True)
    chosen = []
    for k in range(1, num_recalls + 1):
        index = math.ceil(k * num_ground_truth / num_recalls - 1e-9) - 1
        if index < len(scores) and (not chosen or scores[index] != chosen[-1]):
            chosen.append(scores[index])
    return chosen


def average_precision_r40(recalls, precisions, num_recalls=NUM_RECALL_POINTS):
    """AP|R40 in percent of a precision / recall curve.

    The mean over r = 1/40 .. 40/40 of the interpolated precision at r: the
    largest precision among the points with recall >= r (0 when none).

    Args:
        recalls, precisions: (T,) points of the curve, in [0, 1].
    """
    recalls = np.asarray(recalls, dtype=np.float64).reshape(-1)
    precisions = np.asarray(precisions, dtype=np.float64).reshape(-1)
    total = 0.0
    for k in range(1, num_recalls + 1):
        reached = recalls >= k / num_recalls - 1e-9
        total += precisions[reached].max() if reached.any() else 0.0
    return float(total / num_recalls * 100.0)


def _as_image_list(objects, what):
    """Image-ordered list of object dicts from a list or a mapping keyed by image id."""
    if isinstance(objects, dict):
        return [objects[key] for key in sorted(objects)], sorted(objects)
    if isinstance(objects, (list, tuple)):
        return list(objects), list(range(len(objects)))
    raise TypeError(f"{what} must be a list of per-image dicts or a dict keyed by image id, got {type(objects).__name__}.")


def _empty_like_predictions():
    return {"name": [], "location": np.zeros((0, 3)), "dimensions": np.zeros((0, 3)), "rotation_y": np.zeros(0), "score": np.zeros(0)}


def _class_ap(overlaps, scores, flags, num_gt, min_overlap):
    """AP|R40 (percent) of one class and difficulty over all images.

    Args:
        overlaps: per image, the (G, D) 3D IoU of ground truth and detections.
        scores: per image, (D,) detection scores.
        flags: per image, ``_image_flags``' (ground truth, detection) flags.
        num_gt: int > 0. Ground-truth boxes that count.
        min_overlap: float. Minimum 3D IoU of a true positive.
    """
    tp_scores = []
    for overlap, score, (g, d) in zip(overlaps, scores, flags):
        tp_scores += _match_image(overlap, score, g, d, min_overlap)["tp_scores"]
    recalls, precisions = [], []
    for threshold in recall_thresholds(tp_scores, num_gt):
        tp = fp = 0
        for overlap, score, (g, d) in zip(overlaps, scores, flags):
            stats = _match_image(overlap, score, g, d, min_overlap, threshold)
            tp += stats["tp"]
            fp += stats["fp"]
        recalls.append(tp / num_gt)
        precisions.append(tp / (tp + fp) if tp + fp else 0.0)
    return average_precision_r40(recalls, precisions)


def evaluate_kitti(
    predictions,
    ground_truth,
    classes=EVALUATED_CLASSES,
    min_overlaps=None,
    difficulties=DIFFICULTIES,
):
    """KITTI 3D AP|R40 per class and difficulty.

    Args:
        predictions: per image (a list, or a dict keyed by image id with the
            same keys as ``ground_truth``), a dict of arrays: ``name`` (D,),
            ``location`` (D, 3) bottom centre m, ``dimensions`` (D, 3)
            (h, w, l) m, ``rotation_y`` (D,) rad, ``score`` (D,), and
            optionally ``bbox`` (D, 4) pixels (for the height rule).
        ground_truth: per image, the same arrays without ``score`` plus
            ``bbox`` (G, 4) pixels, ``occluded`` (G,) and ``truncated`` (G,)
            (what ``generators.kitti.read_label_file`` returns).
        classes: class names to evaluate.
        min_overlaps: ``{class: IoU}``; defaults to ``MIN_OVERLAP_3D``.
        difficulties: subset of ``DIFFICULTIES``.
    Returns:
        dict with ``ap_3d`` ``{class: {difficulty: AP in percent}}`` (NaN
        when no ground truth counts), ``mean_ap_3d`` ``{difficulty: mean
        over classes with ground truth}``, ``num_ground_truth`` ``{class:
        {difficulty: int}}`` and ``min_overlaps`` ``{class: IoU}``.
    """
    gt_list, gt_keys = _as_image_list(ground_truth, "ground_truth")
    if isinstance(predictions, dict) and isinstance(ground_truth, dict):
        unknown = sorted(set(predictions) - set(ground_truth), key=str)
        if unknown:
            raise KeyError(f"predictions name images absent from the ground truth: {unknown[:10]}")
        pred_list = [predictions.get(key, _empty_like_predictions()) for key in gt_keys]
    else:
        pred_list, _ = _as_image_list(predictions, "predictions")
    if len(pred_list) != len(gt_list):
        raise ValueError(
            f"predictions cover {len(pred_list)} images but the ground truth {len(gt_list)}; give one entry per image."
        )
    overlaps_table = dict(MIN_OVERLAP_3D if min_overlaps is None else min_overlaps)
    missing = [name for name in classes if name not in overlaps_table]
    if missing:
        raise KeyError(f"No minimum IoU for classes {missing}; known: {sorted(overlaps_table)}.")
    bad = [d for d in difficulties if d not in DIFFICULTY_LIMITS]
    if bad:
        raise ValueError(f"Unknown difficulties {bad}; use {list(DIFFICULTIES)}.")

    ap = {name: {} for name in classes}
    counts = {name: {} for name in classes}
    for name in classes:
        min_overlap = overlaps_table[name]
        overlaps = [
            box3d_iou_matrix(kitti_boxes(gt), kitti_boxes(pred)) for gt, pred in zip(gt_list, pred_list)
        ]
        scores = [np.asarray(pred["score"], dtype=np.float64).reshape(-1) for pred in pred_list]
        for difficulty in difficulties:
            flags = [_image_flags(gt, pred, name, difficulty) for gt, pred in zip(gt_list, pred_list)]
            num_gt = int(sum(np.sum(g == 0) for g, _ in flags))
            counts[name][difficulty] = num_gt
            if num_gt == 0:
                ap[name][difficulty] = float("nan")
                continue
            ap[name][difficulty] = _class_ap(overlaps, scores, flags, num_gt, min_overlap)
    mean_ap = {}
    for difficulty in difficulties:
        values = [ap[name][difficulty] for name in classes if not np.isnan(ap[name][difficulty])]
        mean_ap[difficulty] = float(np.mean(values)) if values else float("nan")
    return {
        "ap_3d": ap,
        "mean_ap_3d": mean_ap,
        "num_ground_truth": counts,
        "min_overlaps": {name: overlaps_table[name] for name in classes},
    }


def evaluate_generator(prediction_model, generator, score_threshold=EVALUATION_SCORE_THRESHOLD, max_images=None):
    """KITTI 3D AP|R40 of a prediction model on a ``generators.kitti.KittiGenerator``.

    Each detection's size is its class prior times the predicted scale (the
    prior alone without a scaling output); poses go back to KITTI label
    arrays with ``generators.kitti.poses_to_objects``.

    Returns:
        dict as ``evaluate_kitti``.
    """
    prediction_model = filtered_model(prediction_model, score_threshold)
    priors = np.asarray(generator.get_class_priors(), dtype=np.float64)
    count = generator.size() if max_images is None else min(int(max_images), generator.size())
    predictions, ground_truth = [], []
    for index in range(count):
        image, scale = generator.preprocess_image(generator.load_image(index))
        camera = generator.get_camera_parameter_input(generator.load_camera_matrix(index), scale,
                                                      generator.get_translation_scale_norm())
        out = interpret_outputs(prediction_model.predict_on_batch([image[None], camera[None]]))
        keep = out["scores"] > score_threshold
        labels = out["labels"][keep]
        sizes = priors[labels] * (out["scalings"][keep] if out["scalings"] is not None else 1.0)
        _, offset = split_projection(generator.images[index].projection)
        predictions.append(poses_to_objects(
            labels, out["scores"][keep], out["rotations"][keep] * math.pi, out["translations"][keep], sizes,
            generator.class_to_name, offset, units_per_metre=generator.units_per_metre,
            bboxes=out["boxes"][keep] / scale))
        ground_truth.append(generator.ground_truth[index])
    return evaluate_kitti(predictions, ground_truth)
