"""Evaluation of a prediction model on a generator: the one implementation.

``evaluate`` runs the model on every image, matches its detections to the
ground truth (eval.matching), computes the pose errors (eval.metrics) and every
metric (eval.aggregate); optionally it draws ground-truth and predicted 3D
cubes (eval.plots), writes a JSON report (eval.report) and a PNG plot of
accuracy against threshold. The CLI and ``eval.callback.EvaluateCallback``
both call it. The prediction model's outputs are described in
eval.detections, the generator's methods in eval.generator_view.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

from epose.core import geometry
from epose.core.files import write_atomically
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD, MAX_DETECTIONS
from eval import metrics
from eval.aggregate import ClassMatches, Thresholds, aggregate, size_errors
from eval.detections import Detections, filtered_model, interpret_outputs, predict, select_detections
from eval.generator_view import Annotations, GeneratorView
from eval.matching import false_positive_kinds, match_detections
from eval.plots import draw_poses, plot_accuracy_curves
from eval.report import write_report

# === Accumulation ===


@dataclass
class _ClassAccumulator:
    """One class's detections over all images: scores, hits and the matched poses.

    Poses are lists of (3,) arrays: axis-angle radians, translations and
    scales (1 where none); ``camera`` the (3, 3) K of each match's image.
    """

    num_annotations: int = 0
    scores: list = field(default_factory=list)
    true_positives: list = field(default_factory=list)
    false_positive_kinds: list = field(default_factory=list)
    pred_axis_angle: list = field(default_factory=list)
    pred_t: list = field(default_factory=list)
    pred_scale: list = field(default_factory=list)
    gt_axis_angle: list = field(default_factory=list)
    gt_t: list = field(default_factory=list)
    gt_scale: list = field(default_factory=list)
    gt_symmetric: list = field(default_factory=list)
    camera: list = field(default_factory=list)

    def matches(self, points, has_pred_scale, has_gt_scale) -> ClassMatches:
        """Computes the pose errors of the matched detections (batched)."""
        scores = np.concatenate(self.scores) if self.scores else np.zeros(0)
        hits = np.concatenate(self.true_positives) if self.true_positives else np.zeros(0, dtype=bool)
        kinds = np.concatenate(self.false_positive_kinds) if self.false_positive_kinds else np.zeros(0, dtype=str)
        if not self.pred_t:
            return ClassMatches(self.num_annotations, scores, hits, false_positive_kinds=kinds)
        R_pred = geometry.axis_angle_to_matrix(np.array(self.pred_axis_angle))
        R_gt = geometry.axis_angle_to_matrix(np.array(self.gt_axis_angle))
        t_pred, t_gt = np.array(self.pred_t), np.array(self.gt_t)
        scale = np.array(self.pred_scale) if has_pred_scale else None
        scale_gt = np.array(self.gt_scale) if has_gt_scale else None
        # Without a predicted scale the size is the prior's: no size figure.
        size_error, volume_ratio = (size_errors(scale, np.ones_like(scale) if scale_gt is None else scale_gt)
                                    if has_pred_scale else (np.zeros(0), np.zeros(0)))
        return ClassMatches(
            self.num_annotations, scores, hits,
            add=metrics.add(R_pred, t_pred, R_gt, t_gt, points, scale, scale_gt),
            add_s=metrics.add_s(R_pred, t_pred, R_gt, t_gt, points, scale, scale_gt),
            rotation_error=metrics.rotation_error(R_pred, R_gt),
            translation_error=metrics.translation_error(t_pred, t_gt),
            projection_error=metrics.projection_error_2d(
                R_pred, t_pred, R_gt, t_gt, points, np.array(self.camera), scale, scale_gt),
            size_error=size_error, volume_ratio=volume_ratio,
            symmetric=np.array(self.gt_symmetric, dtype=bool), false_positive_kinds=kinds,
        )


def _accumulate(accumulators, detections: Detections, gt: Annotations, camera_matrix, iou_threshold, matching):
    """Matches one image's detections to its ground truth, class by class, into the accumulators."""
    for label, acc in accumulators.items():
        det_index = np.flatnonzero(detections.labels == label)
        gt_index = np.flatnonzero(gt.labels == label)
        acc.num_annotations += gt_index.size
        if det_index.size == 0:
            continue
        found = match_detections(detections.boxes[det_index], detections.scores[det_index],
                                 gt.boxes[gt_index], iou_threshold, strategy=matching)
        acc.scores.append(detections.scores[det_index])
        acc.true_positives.append(found.true_positives)
        acc.false_positive_kinds.append(false_positive_kinds(found, iou_threshold))
        for d, g in zip(det_index[found.true_positives], gt_index[found.gt_index[found.true_positives]]):
            acc.pred_axis_angle.append(detections.axis_angle[d])
            acc.pred_t.append(detections.translations[d])
            acc.pred_scale.append(detections.scalings[d] if detections.scalings is not None else np.ones(3))
            acc.gt_axis_angle.append(gt.axis_angle[g])
            acc.gt_t.append(gt.translations[g])
            acc.gt_scale.append(gt.scales[g] if gt.scales is not None else np.ones(3))
            acc.gt_symmetric.append(bool(gt.symmetric_flags[g]) if gt.symmetric_flags is not None else False)
            acc.camera.append(camera_matrix)


def _image_count(generator, max_images):
    count = int(generator.size())
    if max_images is None:
        return count
    if int(max_images) < 1:
        raise ValueError(f"max_images must be >= 1 or None, got {max_images!r}.")
    return min(count, int(max_images))


# === The evaluation ===


def image_detections(prediction_model, generator, view=None, score_threshold=EVALUATION_SCORE_THRESHOLD,
                     max_detections=MAX_DETECTIONS, max_images=None, filtered=False, unreadable=None):
    """Runs a prediction model on a generator's images, one at a time: the one prediction loop.

    Args:
        prediction_model: as ``evaluate`` takes it; made to keep detections down to
            ``score_threshold`` with ``filtered_model`` unless ``filtered`` says it is already.
        generator: a dataset generator (eval.generator_view).
        view: GeneratorView of the generator and the model, or None (one is made).
        score_threshold: float. Detections with a higher score are kept.
        max_detections: int. Best detections per image.
        max_images: int or None. Only the first images.
        filtered: bool. True when ``prediction_model`` comes from ``filtered_model`` already.
        unreadable: dict or None. An image that cannot be read (``OSError`` from
            ``load_image``) is skipped with a warning and recorded here as {index: reason},
            so that one damaged file does not end an evaluation; None: a new dict. Raises
            ``OSError`` when no image could be read.
    Yields:
        (index, raw image (H, W, 3) uint8 RGB, camera matrix (3, 3), Detections, seconds):
        ``seconds`` is the wall-clock time of preprocessing and prediction (reading the file
        is not counted).
    """
    model = prediction_model if filtered else filtered_model(prediction_model, score_threshold, max_detections)
    view = GeneratorView(generator, model) if view is None else view
    unreadable = {} if unreadable is None else unreadable
    count = _image_count(generator, max_images)
    for index in range(count):
        try:
            raw_image = np.asarray(generator.load_image(index))
        except OSError as error:
            unreadable[index] = str(error)
            warnings.warn(f"evaluation: skipped image {index}: {error} ({len(unreadable)} of {count} skipped so "
                          "far; its objects are left out of the figures)", stacklevel=2)
            continue
        camera_matrix = np.asarray(generator.load_camera_matrix(index), dtype=np.float64)
        start = time.perf_counter()
        image, scale = view.preprocess(raw_image)
        outputs = interpret_outputs(predict(model, image, view.camera_input(camera_matrix, scale)))
        detections = view.detections(select_detections(outputs, scale, score_threshold, max_detections))
        yield index, raw_image, camera_matrix, detections, time.perf_counter() - start
    if count and len(unreadable) == count:
        raise OSError(f"none of the {count} evaluated images can be read (e.g. {next(iter(unreadable.values()))})")


def collect_detections(hook, prediction_model, generator, **options):
    """Calls ``hook(index, detections, seconds)`` for each image of ``image_detections``; returns ``hook``.

    The standalone form of a per-image hook of ``evaluate`` (the BOP, nuScenes and
    KITTI result writers); ``options`` are ``image_detections``'s.
    """
    for index, _, _, detections, seconds in image_detections(prediction_model, generator, **options):
        hook(index, detections, seconds)
    return hook


def evaluate(prediction_model, generator, score_threshold=EVALUATION_SCORE_THRESHOLD, iou_threshold=0.5,
             save_path=None, report_path=None, plot_path=None, max_images=None, max_detections=MAX_DETECTIONS,
             symmetric_classes=None, thresholds: Thresholds | None = None, average="class",
             matching="original", per_image=()) -> dict:
    """Evaluates a prediction model on every image of a generator.

    Args:
        prediction_model: the model of ``efficientpose.build_efficientpose``
            (evaluated through ``prediction_view(score_threshold)``, so it
            yields every detection above ``score_threshold`` whatever its own
            filter), or any Keras model ``[image, camera] -> outputs`` (see
            eval.detections): such a model's own detection filter applies
            first, and detections it drops are never seen.
        generator: dataset with the original EfficientPose generator methods.
        score_threshold: float. Detections with score > this are kept
            (``EVALUATION_SCORE_THRESHOLD``, 0.05).
        iou_threshold: float. 2D IoU of a true positive (0.5).
        save_path: folder for images with ground-truth (green) and predicted
            (blue) 3D cubes, ``<index>.png``; None: no images.
        report_path: JSON file for the returned dict; None: none.
        plot_path: PNG file of ADD(-S) and ADD-S accuracy against threshold (replaced whole or not at all).
        max_images: int or None. Evaluate only the first images.
        max_detections: int. Best detections kept per image (100).
        symmetric_classes: labels or names of symmetric classes; None: from
            the generator (see ``GeneratorView``).
        thresholds: Thresholds; None: 5 cm and 10 cm converted with the
            generator's translation_scale_norm (units per metre; 1000 for mm).
        average: "class" (mean over classes, the original) or "instance".
        matching: "original" or "unassigned" (see ``match_detections``).
        per_image: callables ``hook(index, detections, seconds)`` called with each image's
            Detections (as ``image_detections`` yields them), so that writers of other
            result forms (BOP CSV, nuScenes submission, KITTI labels) share this one pass.
    Returns:
        dict: "overall" {metric: float} with "ADD", "ADD-S", "ADD(-S)",
        "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S", "AUC_ADD(-S)", the
        mean, standard deviation and median of each error over the matched
        detections: "mean_/std_/median_translation_error" (data units),
        "..._rotation_error" (degrees), "..._ADD_error", "..._ADD-S_error",
        "..._ADD(-S)_error" (data units), "..._projection_error" (pixels),
        "..._size_error_percent", "..._volume_ratio" and
        "..._volume_ratio_symmetric" and "..._volume_ratio_asymmetric" (instances
        of symmetric objects and of the others; NaN without a predicted scale) and counts:
        "num_annotations", "num_detections", "num_matched" and the false positives by
        kind (``eval.matching.false_positive_kinds``), "false_positives_duplicate",
        "false_positives_mislocated", "false_positives_background";
        "per_class" {label: same, with "name"}; "curves";
        "thresholds"; "settings".
    """
    model = filtered_model(prediction_model, score_threshold, max_detections)
    view = GeneratorView(generator, model, symmetric_classes)
    if thresholds is None:
        thresholds = Thresholds.for_units(view.translation_scale_norm)
    num_images = _image_count(generator, max_images)
    if save_path is not None:
        os.makedirs(save_path, exist_ok=True)

    accumulators = {label: _ClassAccumulator() for label in view.labels}
    has_pred_scale = has_gt_scale = False
    unreadable = {}
    for index, raw_image, camera_matrix, detections, seconds in image_detections(
            model, generator, view, score_threshold, max_detections, num_images, filtered=True,
            unreadable=unreadable):
        gt = view.annotations(generator.load_annotations(index), index)
        view.note_annotation_flags(gt)
        for hook in per_image:
            hook(index, detections, seconds)
        has_pred_scale |= detections.scalings is not None
        has_gt_scale |= gt.scales is not None
        _accumulate(accumulators, detections, gt, camera_matrix, iou_threshold, matching)
        if save_path is not None:
            picture = draw_poses(raw_image, camera_matrix, gt, detections, view.cubes, view.names)
            cv2.imwrite(os.path.join(save_path, f"{index}.png"), picture)

    class_matches = {label: acc.matches(view.points[label], has_pred_scale, has_gt_scale)
                     for label, acc in accumulators.items()}
    result = aggregate(class_matches, view.diameters, view.symmetric(), thresholds, view.names, average)
    result["settings"] = {
        "num_images": num_images - len(unreadable),
        # Images that could not be read: left out, their objects with them.
        "unreadable_images": {str(index): reason for index, reason in unreadable.items()},
        "score_threshold": float(score_threshold),
        "iou_threshold": float(iou_threshold),
        "max_detections": int(max_detections),
        "matching": matching,
        "translation_scale_norm": view.translation_scale_norm,
        "predicted_scale": bool(has_pred_scale),
        "instance_scale": bool(has_gt_scale),
    }
    if report_path is not None:
        write_report(result, report_path)
    if plot_path is not None:
        _write_png(plot_path, plot_accuracy_curves(result))
    return result


def _write_png(path, image_bgr) -> None:
    """Writes a BGR image as a PNG file, whole or not at all (an existing file is kept on failure)."""
    ok, encoded = cv2.imencode(".png", image_bgr)
    if not ok:
        raise OSError(f"cannot encode the {image_bgr.shape} image as PNG for {path}")
    write_atomically(path, encoded.tobytes())
