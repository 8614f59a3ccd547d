"""Evaluation of a prediction model on a generator: the one implementation.

``evaluate`` runs the model on every image, matches its detections to the
ground truth (eval.matching), computes the pose errors (eval.metrics) and every
metric (eval.aggregate); optionally it draws ground-truth and predicted 3D
cubes, writes a JSON report and a PNG plot of accuracy against threshold. The
CLI and ``eval.callback.EvaluateCallback`` both call it.

Prediction model: inputs ``[image (B, S, S, 3) float32, camera (B, 6)
float32]``; outputs either the original EfficientPose's list ``[boxes (B, D, 4),
scores (B, D), labels (B, D), rotations (B, D, 3), translations (B, D, 3)]``,
optionally followed by ``scalings (B, D, 3)``, or a dict with those keys.
Boxes are x1, y1, x2, y2 in network-input pixels, rotations axis-angle / pi,
translations in dataset units; padding entries have score -1.

Generator: the original's methods (``size``, ``load_image``,
``load_annotations``, ``load_camera_matrix``, ``num_classes``,
``label_to_name``, ``get_models_3d_points_dict``, ``get_objects_diameter_dict``,
``get_bbox_3d_dict``, ``preprocess_image``, ``get_camera_parameter_input``,
``translation_scale_norm``, ``symmetric_objects`` with
``class_labels_to_object_ids``); where an optional one is missing a documented
fallback is used (see ``GeneratorView``).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass, field
from typing import Mapping

import cv2
import numpy as np

from eval import metrics
from eval.aggregate import ClassMatches, Thresholds, aggregate
from eval.matching import match_detections

OUTPUT_NAMES = ("boxes", "scores", "labels", "rotations", "translations")
OPTIONAL_OUTPUT_NAMES = ("scalings",)
REQUIRED_GENERATOR_METHODS = ("size", "load_image", "load_annotations", "load_camera_matrix", "num_classes")
DEFAULT_TRANSLATION_SCALE_NORM = 1000.0

# BGR colours of the drawings.
GT_COLOR = (0, 200, 0)
PRED_COLOR = (255, 80, 0)
CLASS_COLORS = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180),
                (70, 240, 240), (240, 50, 230), (210, 245, 60), (0, 128, 128), (170, 110, 40),
                (128, 0, 0), (128, 128, 0), (0, 0, 128), (128, 128, 128)]


# === Model outputs ===


def _to_numpy(value):
    if hasattr(value, "numpy"):
        value = value.numpy()
    return np.asarray(value)


def interpret_outputs(outputs) -> dict:
    """Names the outputs of a prediction model, for the first batch entry.

    Args:
        outputs: list/tuple ``[boxes, scores, labels, rotations,
            translations(, scalings)]`` or a dict with those keys.
    Returns:
        dict "boxes" (D, 4), "scores" (D,), "labels" (D,) int64, "rotations"
        (D, 3) axis-angle / pi, "translations" (D, 3), "scalings" (D, 3) or None.
    """
    expected = ("a list [boxes (B,D,4), scores (B,D), labels (B,D), rotations (B,D,3), "
                "translations (B,D,3)] optionally followed by scalings (B,D,3), or a dict with the "
                f"keys {list(OUTPUT_NAMES)} and optionally 'scalings'")
    if isinstance(outputs, Mapping):
        missing = [name for name in OUTPUT_NAMES if name not in outputs]
        if missing:
            raise ValueError(
                f"The prediction model's dict output lacks {missing} (it has {sorted(outputs)}); "
                f"expected {expected}."
            )
        named = {name: outputs[name] for name in OUTPUT_NAMES}
        named["scalings"] = outputs.get("scalings")
    elif isinstance(outputs, (list, tuple)):
        if len(outputs) not in (5, 6):
            raise ValueError(
                f"The prediction model returned {len(outputs)} outputs; expected {expected}."
            )
        named = dict(zip(OUTPUT_NAMES, outputs[:5]))
        named["scalings"] = outputs[5] if len(outputs) == 6 else None
    else:
        raise ValueError(
            f"The prediction model returned a {type(outputs).__name__}; expected {expected}."
        )
    arrays = {name: (None if value is None else _to_numpy(value)) for name, value in named.items()}
    shapes = {name: (None if a is None else a.shape) for name, a in arrays.items()}
    boxes = arrays["boxes"]
    ok = boxes.ndim == 3 and boxes.shape[2] == 4 and boxes.shape[0] >= 1
    if ok:
        batch, count = boxes.shape[:2]
        ok = (arrays["scores"].shape == (batch, count) and arrays["labels"].shape == (batch, count)
              and arrays["rotations"].ndim == 3 and arrays["rotations"].shape[:2] == (batch, count)
              and arrays["rotations"].shape[2] >= 3
              and arrays["translations"].shape == (batch, count, 3)
              and (arrays["scalings"] is None or arrays["scalings"].shape == (batch, count, 3)))
    if not ok:
        raise ValueError(f"The prediction model's outputs have shapes {shapes}; expected {expected}.")
    result = {name: arrays[name][0] for name in OUTPUT_NAMES}
    result["rotations"] = result["rotations"][:, :3]
    result["labels"] = result["labels"].astype(np.int64)
    result["scalings"] = None if arrays["scalings"] is None else arrays["scalings"][0]
    return result


@dataclass
class Detections:
    """Detections of one image, kept above the score threshold, best first.

    Attributes:
        boxes: (D, 4) x1, y1, x2, y2 in original-image pixels.
        scores: (D,). labels: (D,) int64.
        axis_angle: (D, 3) rotations in radians.
        translations: (D, 3) dataset units, camera frame.
        scalings: (D, 3) per-axis factors of the prior, or None.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    axis_angle: np.ndarray
    translations: np.ndarray
    scalings: np.ndarray | None


def select_detections(outputs: dict, image_scale, score_threshold=0.05, max_detections=100) -> Detections:
    """Keeps detections with score > threshold (the original's rule), best first.

    Args:
        outputs: from ``interpret_outputs``.
        image_scale: float. Resize factor of preprocessing; boxes are divided by it.
        score_threshold: float. max_detections: int.
    """
    scores = outputs["scores"].astype(np.float64)
    keep = np.flatnonzero(scores > score_threshold)
    keep = keep[np.argsort(-scores[keep], kind="stable")][:max_detections]
    scalings = outputs["scalings"]
    return Detections(
        boxes=outputs["boxes"][keep].astype(np.float64) / float(image_scale),
        scores=scores[keep],
        labels=outputs["labels"][keep],
        axis_angle=outputs["rotations"][keep].astype(np.float64) * math.pi,
        translations=outputs["translations"][keep].astype(np.float64),
        scalings=None if scalings is None else scalings[keep].astype(np.float64),
    )


# === Generator ===


def _object_diameter(points):
    """Largest distance between two points, data units (exact, over the hull)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        candidates = points[ConvexHull(points).vertices]
    except (QhullError, ValueError):  # flat or tiny point sets
        candidates = points
    difference = candidates[:, None, :] - candidates[None, :, :]
    return float(np.sqrt(np.max(np.einsum("ijk,ijk->ij", difference, difference))))


def _cube_of(points):
    low, high = points.min(axis=0), points.max(axis=0)
    return np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])


class GeneratorView:
    """What evaluation needs from a generator, with fallbacks for missing methods.

    - labels: ``range(num_classes())`` filtered by ``has_label`` if present.
    - points: ``get_models_3d_points_dict()``, else ``get_bbox_3d_dict()`` (cubes).
    - diameters: ``get_objects_diameter_dict()``, else ``get_object_diameter()``
      for one class, else the largest distance between the points.
    - cubes (drawing): ``get_bbox_3d_dict()``, else the points' bounding box.
    - symmetric: the override, else ``symmetric_objects`` (ids via
      ``class_labels_to_object_ids``, or names), else the annotations' flag
      ``rotations[:, -2]`` (the original's layout with 5 columns), else False.
    - preprocessing: ``preprocess_image`` / ``get_camera_parameter_input``,
      else ``epose.core.preprocessing`` at the model's input size.
    - translation_scale_norm: ``get_translation_scale_norm()``, the attribute,
      else 1000 (mm).
    """

    def __init__(self, generator, prediction_model=None, symmetric_classes=None):
        missing = [name for name in REQUIRED_GENERATOR_METHODS if not callable(getattr(generator, name, None))]
        if missing:
            raise TypeError(
                f"The generator {type(generator).__name__} lacks {missing}; evaluation needs the "
                f"original EfficientPose generator methods {list(REQUIRED_GENERATOR_METHODS)}, plus "
                "get_models_3d_points_dict() (or get_bbox_3d_dict())."
            )
        self.generator = generator
        has_label = getattr(generator, "has_label", None)
        self.labels = [label for label in range(int(generator.num_classes()))
                       if not callable(has_label) or has_label(label)]
        self.points = self._points_dict()
        self.diameters = self._diameters()
        self.cubes = self._cubes()
        self.names = {label: self._name(label) for label in self.labels}
        self._symmetric_fixed = self._symmetric_from_generator(symmetric_classes)
        self._symmetric_flags = {label: False for label in self.labels}
        self._flags_seen = False
        self.translation_scale_norm = self._translation_scale_norm()
        self.input_size = self._model_input_size(prediction_model)

    def _method(self, name):
        method = getattr(self.generator, name, None)
        return method if callable(method) else None

    def _points_dict(self):
        source = self._method("get_models_3d_points_dict") or self._method("get_bbox_3d_dict")
        if source is None:
            raise TypeError(
                f"The generator {type(self.generator).__name__} offers neither "
                "get_models_3d_points_dict() nor get_bbox_3d_dict(); evaluation needs each class's "
                "3D model points (P, 3) in dataset units."
            )
        table = source()
        points = {}
        for label in self.labels:
            if label not in table:
                raise ValueError(
                    f"The generator's 3D points have no entry for class {label} (it has {sorted(table)})."
                )
            points[label] = metrics._as_points(table[label], f"3D points of class {label}")
        return points

    def _diameters(self):
        table = {}
        method = self._method("get_objects_diameter_dict")
        if method is not None:
            table = dict(method())
        elif self._method("get_object_diameter") is not None and len(self.labels) == 1:
            table = {self.labels[0]: self.generator.get_object_diameter()}
        diameters = {}
        for label in self.labels:
            value = table.get(label)
            diameters[label] = float(value) if value is not None else _object_diameter(self.points[label])
            if not diameters[label] > 0:
                raise ValueError(f"Class {label} has diameter {diameters[label]!r}; expected a positive length.")
        return diameters

    def _cubes(self):
        method = self._method("get_bbox_3d_dict")
        table = method() if method is not None else {}
        cubes = {}
        for label in self.labels:
            cube = np.asarray(table[label], dtype=np.float64).reshape(-1, 3) if label in table else None
            cubes[label] = cube if cube is not None and cube.shape == (8, 3) else _cube_of(self.points[label])
        return cubes

    def _name(self, label):
        method = self._method("label_to_name")
        return str(method(label)) if method is not None else str(label)

    def _symmetric_from_generator(self, override):
        if override is not None:
            chosen = set(override)
            return {label: label in chosen or self.names[label] in chosen for label in self.labels}
        objects = getattr(self.generator, "symmetric_objects", None)
        if objects is None:
            return None
        objects = set(objects)
        ids = getattr(self.generator, "class_labels_to_object_ids", None) or {}
        return {label: (label in ids and ids[label] in objects) or self.names[label] in objects
                for label in self.labels}

    def note_annotation_flags(self, annotations):
        """Records the annotations' symmetric flags (the original's rotations[:, -2])."""
        if annotations.symmetric_flags is not None:
            self._flags_seen = True
            for label, flag in zip(annotations.labels, annotations.symmetric_flags):
                if label in self._symmetric_flags and flag:
                    self._symmetric_flags[label] = True

    def symmetric(self):
        """{label: bool}: which classes are scored with ADD-S in ADD(-S)."""
        if self._symmetric_fixed is not None:
            return dict(self._symmetric_fixed)
        if not self._flags_seen:
            warnings.warn(
                "The generator gives no symmetric objects (symmetric_objects with "
                "class_labels_to_object_ids, or a flag in rotations[:, -2]); ADD(-S) uses ADD for "
                "every class. Pass symmetric_classes=... to evaluate() to set them.",
                stacklevel=3,
            )
        return dict(self._symmetric_flags)

    def _translation_scale_norm(self):
        method = self._method("get_translation_scale_norm")
        value = method() if method is not None else getattr(self.generator, "translation_scale_norm", None)
        return float(value) if value is not None else DEFAULT_TRANSLATION_SCALE_NORM

    @staticmethod
    def _model_input_size(model):
        try:
            shape = model.inputs[0].shape
            return int(shape[1]) if shape[1] is not None else None
        except (AttributeError, IndexError, TypeError):
            return None

    def preprocess(self, image):
        """RGB uint8 (H, W, 3) -> ((S, S, 3) float32 input, scale)."""
        method = self._method("preprocess_image")
        if method is not None:
            return method(image.copy())
        from epose.core.preprocessing import preprocess_image

        if self.input_size is None:
            raise ValueError(
                "The generator has no preprocess_image() and the prediction model's input size is "
                "unknown; give the model a fixed input shape (S, S, 3) or the generator a "
                "preprocess_image(image) -> (input, scale)."
            )
        return preprocess_image(image, image_size=self.input_size)

    def camera_input(self, camera_matrix, scale):
        """(3, 3) K, scale -> (6,) float32 camera input of the network."""
        method = self._method("get_camera_parameter_input")
        if method is not None:
            return np.asarray(method(camera_matrix, scale, self.translation_scale_norm), dtype=np.float32)
        from epose.core.preprocessing import camera_parameters

        return camera_parameters(camera_matrix, scale, self.translation_scale_norm)


@dataclass
class Annotations:
    """Ground truth of one image: (N, ...) arrays in original-image units."""

    labels: np.ndarray
    boxes: np.ndarray
    axis_angle: np.ndarray
    translations: np.ndarray
    scales: np.ndarray | None
    symmetric_flags: np.ndarray | None = None


def read_annotations(annotations: Mapping, points: Mapping[int, np.ndarray], image_index=None) -> Annotations:
    """Checks and names one image's annotations dict.

    Instance scales: 'scales' (N, 3) factors of the prior, or 'sizes' (N, 3)
    extents in data units (divided by the prior's extents); else None.
    Symmetric flags: the original's ``rotations[:, -2]`` when rotations have
    5 or more columns (axis-angle, flag, class id); else None.
    """
    where = f"load_annotations({image_index})" if image_index is not None else "annotations"
    missing = [key for key in ("labels", "bboxes", "rotations", "translations") if key not in annotations]
    if missing:
        raise ValueError(
            f"{where} lacks {missing}; expected a dict with 'labels' (N,), 'bboxes' (N, 4), "
            "'rotations' (N, >=3) axis-angle radians and 'translations' (N, 3)."
        )
    labels = np.asarray(annotations["labels"]).reshape(-1).astype(np.int64)
    count = labels.shape[0]
    boxes = np.asarray(annotations["bboxes"], dtype=np.float64).reshape(count, -1)
    rotations = np.asarray(annotations["rotations"], dtype=np.float64).reshape(count, -1)
    translations = np.asarray(annotations["translations"], dtype=np.float64).reshape(count, -1)
    if boxes.shape[1] < 4 or rotations.shape[1] < 3 or translations.shape[1] != 3:
        raise ValueError(
            f"{where} has bboxes {boxes.shape}, rotations {rotations.shape}, translations "
            f"{translations.shape}; expected ({count}, 4), ({count}, >=3), ({count}, 3)."
        )
    scales = None
    if annotations.get("scales") is not None:
        scales = np.asarray(annotations["scales"], dtype=np.float64).reshape(count, 3)
    elif annotations.get("sizes") is not None:
        sizes = np.asarray(annotations["sizes"], dtype=np.float64).reshape(count, 3)
        scales = np.ones((count, 3))
        for k, label in enumerate(labels):
            if label in points:
                extent = np.ptp(points[label], axis=0)
                scales[k] = np.where(extent > 0, sizes[k] / np.where(extent > 0, extent, 1.0), 1.0)
    flags = rotations[:, -2] > 0.5 if rotations.shape[1] >= 5 else None
    return Annotations(labels, boxes[:, :4], rotations[:, :3], translations, scales, flags)


# === Accumulation ===


@dataclass
class _ClassAccumulator:
    num_annotations: int = 0
    scores: list = field(default_factory=list)
    true_positives: list = field(default_factory=list)
    pred_axis_angle: list = field(default_factory=list)
    pred_t: list = field(default_factory=list)
    pred_scale: list = field(default_factory=list)
    gt_axis_angle: list = field(default_factory=list)
    gt_t: list = field(default_factory=list)
    gt_scale: list = field(default_factory=list)
    camera: list = field(default_factory=list)

    def matches(self, points, has_pred_scale, has_gt_scale) -> ClassMatches:
        """Computes the pose errors of the matched detections (batched)."""
        scores = np.concatenate(self.scores) if self.scores else np.zeros(0)
        hits = np.concatenate(self.true_positives) if self.true_positives else np.zeros(0, dtype=bool)
        if not self.pred_t:
            return ClassMatches(self.num_annotations, scores, hits)
        R_pred = metrics.axis_angle_to_matrix(np.array(self.pred_axis_angle))
        R_gt = metrics.axis_angle_to_matrix(np.array(self.gt_axis_angle))
        t_pred, t_gt = np.array(self.pred_t), np.array(self.gt_t)
        scale = np.array(self.pred_scale) if has_pred_scale else None
        scale_gt = np.array(self.gt_scale) if has_gt_scale else None
        return ClassMatches(
            self.num_annotations, scores, hits,
            add=metrics.add(R_pred, t_pred, R_gt, t_gt, points, scale, scale_gt),
            add_s=metrics.add_s(R_pred, t_pred, R_gt, t_gt, points, scale, scale_gt),
            rotation_error=metrics.rotation_error(R_pred, R_gt),
            translation_error=metrics.translation_error(t_pred, t_gt),
            projection_error=metrics.projection_error_2d(
                R_pred, t_pred, R_gt, t_gt, points, np.array(self.camera), scale, scale_gt),
        )


def _predict(model, image, camera):
    inputs = [image[None].astype(np.float32), camera[None].astype(np.float32)]
    if hasattr(model, "predict_on_batch"):
        return model.predict_on_batch(inputs)
    return model(inputs)


# === The evaluation ===


def evaluate(prediction_model, generator, score_threshold=0.05, iou_threshold=0.5, save_path=None,
             report_path=None, plot_path=None, max_images=None, max_detections=100,
             symmetric_classes=None, thresholds: Thresholds | None = None, average="class",
             matching="original") -> dict:
    """Evaluates a prediction model on every image of a generator.

    Args:
        prediction_model: Keras model ``[image, camera] -> outputs`` (see the
            module docstring: the original's five outputs, optionally
            scalings, or a dict).
        generator: dataset with the original EfficientPose generator methods.
        score_threshold: float. Detections with score > this are kept (0.05).
        iou_threshold: float. 2D IoU of a true positive (0.5).
        save_path: folder for images with ground-truth (green) and predicted
            (blue) 3D cubes, ``<index>.png``; None: no images.
        report_path: JSON file for the returned dict; None: none.
        plot_path: PNG file of ADD(-S) and ADD-S accuracy against threshold.
        max_images: int or None. Evaluate only the first images.
        max_detections: int. Best detections kept per image (100).
        symmetric_classes: labels or names of symmetric classes; None: from
            the generator (see ``GeneratorView``).
        thresholds: Thresholds; None: 5 cm and 10 cm converted with the
            generator's translation_scale_norm (units per metre; 1000 for mm).
        average: "class" (mean over classes, the original) or "instance".
        matching: "original" or "unassigned" (see ``match_detections``).
    Returns:
        dict: "overall" {metric: float} with "ADD", "ADD-S", "ADD(-S)",
        "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S", "AUC_ADD(-S)",
        "mean_/std_translation_error" (data units), "mean_/std_rotation_error"
        (degrees), "mean_/std_ADD_error", "..._ADD-S_error",
        "..._ADD(-S)_error" (data units), "..._projection_error" (pixels) and
        counts; "per_class" {label: same, with "name"}; "curves";
        "thresholds"; "settings".
    """
    view = GeneratorView(generator, prediction_model, symmetric_classes)
    if thresholds is None:
        thresholds = Thresholds.for_units(view.translation_scale_norm)
    num_images = int(generator.size())
    if max_images is not None:
        if int(max_images) < 1:
            raise ValueError(f"max_images must be >= 1 or None, got {max_images!r}.")
        num_images = min(num_images, int(max_images))
    if save_path is not None:
        os.makedirs(save_path, exist_ok=True)

    accumulators = {label: _ClassAccumulator() for label in view.labels}
    has_pred_scale = has_gt_scale = False
    for index in range(num_images):
        raw_image = np.asarray(generator.load_image(index))
        camera_matrix = np.asarray(generator.load_camera_matrix(index), dtype=np.float64)
        gt = read_annotations(generator.load_annotations(index), view.points, index)
        view.note_annotation_flags(gt)
        image, scale = view.preprocess(raw_image)
        camera_input = view.camera_input(camera_matrix, scale)
        outputs = interpret_outputs(_predict(prediction_model, image, camera_input))
        detections = select_detections(outputs, scale, score_threshold, max_detections)
        has_pred_scale |= detections.scalings is not None
        has_gt_scale |= gt.scales is not None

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
            for d, g in zip(det_index[found.true_positives], gt_index[found.gt_index[found.true_positives]]):
                acc.pred_axis_angle.append(detections.axis_angle[d])
                acc.pred_t.append(detections.translations[d])
                acc.pred_scale.append(detections.scalings[d] if detections.scalings is not None else np.ones(3))
                acc.gt_axis_angle.append(gt.axis_angle[g])
                acc.gt_t.append(gt.translations[g])
                acc.gt_scale.append(gt.scales[g] if gt.scales is not None else np.ones(3))
                acc.camera.append(camera_matrix)

        if save_path is not None:
            drawing = draw_poses(raw_image, camera_matrix, gt, detections, view.cubes, view.names)
            cv2.imwrite(os.path.join(save_path, f"{index}.png"), drawing)

    class_matches = {label: acc.matches(view.points[label], has_pred_scale, has_gt_scale)
                     for label, acc in accumulators.items()}
    result = aggregate(class_matches, view.diameters, view.symmetric(), thresholds, view.names, average)
    result["settings"] = {
        "num_images": num_images,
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
        cv2.imwrite(str(plot_path), plot_accuracy_curves(result))
    return result


# === Outputs: summary, report, drawings, plot ===

SUMMARY_KEYS = ("ADD", "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S", "AUC_ADD(-S)",
                "mean_translation_error", "mean_rotation_error")


def format_summary(result: dict) -> str:
    """A text table: one row per class and the overall row."""
    header = f"{'class':<16}{'n':>6}" + "".join(f"{key:>14}" for key in SUMMARY_KEYS[:8])
    rows = [header]
    for entry in list(result["per_class"].values()) + [{"name": "overall", **result["overall"]}]:
        cells = "".join(
            f"{entry.get(key, math.nan):>14.4f}" if isinstance(entry.get(key), (int, float)) else f"{'-':>14}"
            for key in SUMMARY_KEYS[:8]
        )
        rows.append(f"{str(entry['name'])[:15]:<16}{int(entry.get('num_annotations', 0)):>6}{cells}")
    overall = result["overall"]
    rows.append(
        f"translation error {overall.get('mean_translation_error', math.nan):.3f} +- "
        f"{overall.get('std_translation_error', math.nan):.3f} (data units), rotation error "
        f"{overall.get('mean_rotation_error', math.nan):.3f} +- {overall.get('std_rotation_error', math.nan):.3f} deg"
    )
    return "\n".join(rows)


def _jsonable(value):
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    return value


def write_report(result: dict, path) -> None:
    """Writes the evaluation dict as strict JSON (NaN -> null), atomically.

    The text is written to a temporary file beside ``path`` and renamed, so an
    interrupted run never leaves a half-written report in place of a good one.
    """
    from epose.core.files import write_atomically  # here: importing efficientpose loads TensorFlow

    write_atomically(path, json.dumps(_jsonable(result), indent=2, allow_nan=False))


def _cube_edges(cube):
    """Index pairs of the 12 edges of a box given by its 8 corners in any order."""
    edges = []
    scale = max(float(np.ptp(cube)), 1e-12)
    for a in range(8):
        for b in range(a + 1, 8):
            if np.count_nonzero(np.abs(cube[a] - cube[b]) > 1e-6 * scale) == 1:
                edges.append((a, b))
    if len(edges) != 12:  # not an axis-aligned box: connect the 12 shortest pairs
        pairs = [(float(np.linalg.norm(cube[a] - cube[b])), a, b) for a in range(8) for b in range(a + 1, 8)]
        edges = [(a, b) for _, a, b in sorted(pairs)[:12]]
    return edges


def _draw_cube(image, cube, R, t, camera_matrix, scale, color):
    corners = metrics._transform(cube, R[None], t[None], None if scale is None else scale[None])[0]
    if np.any(corners[:, 2] <= 1e-6):
        return
    pixels = metrics._project(corners[None], camera_matrix[None])[0]
    if not np.all(np.isfinite(pixels)) or np.abs(pixels).max() > 1e5:
        return
    points = np.round(pixels).astype(np.int32)
    for a, b in _cube_edges(cube):
        cv2.line(image, tuple(int(v) for v in points[a]), tuple(int(v) for v in points[b]), color, 2, cv2.LINE_AA)


def draw_poses(image_rgb, camera_matrix, gt: Annotations, detections: Detections, cubes, names=None):
    """BGR image with ground-truth cubes (green) and predicted, scaled cubes (blue).

    Args:
        image_rgb: (H, W, 3) uint8 RGB. camera_matrix: (3, 3) K.
        gt: Annotations. detections: Detections (all kept, matched or not).
        cubes: {label: (8, 3) corners in the model frame}.
    Returns:
        (H, W, 3) uint8 BGR, ready for cv2.imwrite.
    """
    canvas = cv2.cvtColor(np.ascontiguousarray(image_rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    K = np.asarray(camera_matrix, dtype=np.float64)
    for k, label in enumerate(gt.labels):
        if label in cubes:
            R = metrics.axis_angle_to_matrix(gt.axis_angle[k])
            _draw_cube(canvas, cubes[label], R, gt.translations[k], K,
                       None if gt.scales is None else gt.scales[k], GT_COLOR)
    for k, label in enumerate(detections.labels):
        if label not in cubes:
            continue
        R = metrics.axis_angle_to_matrix(detections.axis_angle[k])
        scale = None if detections.scalings is None else detections.scalings[k]
        _draw_cube(canvas, cubes[label], R, detections.translations[k], K, scale, PRED_COLOR)
        x1, y1 = int(detections.boxes[k, 0]), int(detections.boxes[k, 1])
        text = f"{(names or {}).get(int(label), int(label))} {detections.scores[k]:.2f}"
        cv2.putText(canvas, text, (x1, max(12, y1 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, PRED_COLOR, 1, cv2.LINE_AA)
    return canvas


def _plot_panel(canvas, origin, size, xs, curves, title, x_label):
    x0, y0 = origin
    width, height = size
    left, bottom, top, right = 60, 45, 30, 15
    px0, py0, px1, py1 = x0 + left, y0 + top, x0 + width - right, y0 + height - bottom
    cv2.rectangle(canvas, (px0, py0), (px1, py1), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(canvas, title, (px0, y0 + 20), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    x_max = float(xs[-1]) if xs[-1] > 0 else 1.0
    for k in range(6):
        fraction = k / 5
        x = int(px0 + fraction * (px1 - px0))
        y = int(py1 - fraction * (py1 - py0))
        cv2.line(canvas, (x, py1), (x, py1 + 4), (0, 0, 0), 1)
        cv2.putText(canvas, f"{fraction * x_max:.3g}", (x - 12, py1 + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(canvas, (px0 - 4, y), (px0, y), (0, 0, 0), 1)
        cv2.line(canvas, (px0, y), (px1, y), (225, 225, 225), 1)
        cv2.putText(canvas, f"{fraction:.1f}", (px0 - 32, y + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(canvas, x_label, (px0 + 60, py1 + 38), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for name, (values, color, thickness) in curves.items():
        points = np.stack([px0 + np.asarray(xs) / x_max * (px1 - px0),
                           py1 - np.clip(values, 0, 1) * (py1 - py0)], axis=1)
        cv2.polylines(canvas, [np.round(points).astype(np.int32)], False, color, thickness, cv2.LINE_AA)


def plot_accuracy_curves(result: dict, width=1100, height=480):
    """BGR uint8 image: ADD(-S) accuracy vs threshold (fraction of the diameter)
    and ADD-S accuracy vs distance (data units), overall (black) and per class."""
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)
    legend_width = 180
    panel = ((width - legend_width) // 2, height)
    labels = [label for label in result["per_class"] if label in result["curves"]["ADD(-S)"]]
    for k, (kind, x_label) in enumerate((("ADD(-S)", "threshold / diameter"),
                                         ("ADD-S", "threshold (data units)"))):
        entry = result["curves"][kind]
        curves = {str(label): (entry[label], CLASS_COLORS[j % len(CLASS_COLORS)], 1)
                  for j, label in enumerate(labels)}
        if "overall" in entry:
            curves["overall"] = (entry["overall"], (0, 0, 0), 2)
        _plot_panel(canvas, (k * panel[0], 0), panel, entry["thresholds"], curves,
                    f"{kind} accuracy", x_label)
    font = cv2.FONT_HERSHEY_SIMPLEX
    x = 2 * panel[0] + 10
    rows = [("overall", (0, 0, 0))] + [(result["per_class"][label]["name"], CLASS_COLORS[j % len(CLASS_COLORS)])
                                       for j, label in enumerate(labels)]
    for j, (name, color) in enumerate(rows[: (height - 40) // 20]):
        y = 40 + 20 * j
        cv2.line(canvas, (x, y - 4), (x + 24, y - 4), color, 2)
        cv2.putText(canvas, str(name)[:18], (x + 30, y), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas
