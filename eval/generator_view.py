"""What evaluation reads from a generator: classes, 3D points, cubes, ground truth.

Generator: the original EfficientPose's methods (``size``, ``load_image``,
``load_annotations``, ``load_camera_matrix``, ``num_classes``,
``label_to_name``, ``get_models_3d_points_dict``, ``get_objects_diameter_dict``,
``get_bbox_3d_dict``, ``preprocess_image``, ``get_camera_parameter_input``,
``translation_scale_norm``, ``symmetric_objects`` with
``class_labels_to_object_ids``); where an optional one is missing a documented
fallback is used (see ``GeneratorView``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np

from epose.core import geometry
from epose.core.preprocessing import camera_parameters, preprocess_image
from eval import metrics

REQUIRED_GENERATOR_METHODS = ("size", "load_image", "load_annotations", "load_camera_matrix", "num_classes")
DEFAULT_TRANSLATION_SCALE_NORM = 1000.0  # units per metre: mm


def _bounding_cube(points):
    """(8, 3) canonical-order corners of the axis-aligned box around (P, 3) points."""
    low = points.min(axis=0)
    return geometry.box_corners(low, points.max(axis=0) - low)


class GeneratorView:
    """What evaluation needs from a generator, with fallbacks for missing methods.

    - labels: ``range(num_classes())`` filtered by ``has_label`` if present.
    - points: ``get_models_3d_points_dict()``, else ``get_bbox_3d_dict()`` (cubes).
    - diameters: ``get_objects_diameter_dict()``, else ``get_object_diameter()``
      for one class, else the largest distance between the points.
    - cubes (drawing): ``get_bbox_3d_dict()`` (8 corners in the canonical
      order, ``geometry.CUBE_SIGNS``), else the points' bounding box.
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
        self.prior_factors = self._prior_factors()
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

    def _prior_factors(self):
        """{label: (3,) the class prior's extent / the evaluated points' extent}, for the classes where they
        differ: a class trained with another object's cube as its prior (``loss_model_from``). The
        instance scales and the predicted scales are factors of the prior; ``to_point_factors`` makes
        them factors of the points that ADD scores."""
        method = self._method("get_class_priors")
        if method is None:
            return {}
        priors = np.asarray(method(), dtype=np.float64).reshape(-1, 3)
        factors = {}
        for label in self.labels:
            extent = np.ptp(self.points[label], axis=0)
            # A dataset's models_info gives a mesh's extent rounded: within 1 % it is the points' own.
            if label < len(priors) and np.all(extent > 0) and not np.allclose(priors[label], extent, rtol=0.01):
                factors[label] = priors[label] / extent
        return factors

    def to_point_factors(self, labels, factors):
        """(N, 3) per-axis factors of the class priors of ``labels`` (N,) -> factors of ``points``; None stays
        None, and so do the factors of classes whose prior is their points' extent."""
        if factors is None or not self.prior_factors:
            return factors
        factors = np.array(factors, dtype=np.float64).reshape(-1, 3)
        for k, label in enumerate(np.asarray(labels).reshape(-1)):
            factors[k] = factors[k] * self.prior_factors.get(int(label), 1.0)
        return factors

    def annotations(self, annotations, image_index=None) -> "Annotations":
        """``read_annotations`` of one image, its instance scales as factors of ``points``."""
        gt = read_annotations(annotations, self.points, image_index)
        return replace(gt, scales=self.to_point_factors(gt.labels, gt.scales))

    def detections(self, detections):
        """Detections with their predicted scales as factors of ``points`` (``to_point_factors``)."""
        return replace(detections, scalings=self.to_point_factors(detections.labels, detections.scalings))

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
            diameters[label] = float(value) if value is not None else geometry.object_diameter(self.points[label])
            if not diameters[label] > 0:
                raise ValueError(f"Class {label} has diameter {diameters[label]!r}; expected a positive length.")
        return diameters

    def _cubes(self):
        method = self._method("get_bbox_3d_dict")
        table = method() if method is not None else {}
        cubes = {}
        for label in self.labels:
            cube = np.asarray(table[label], dtype=np.float64).reshape(-1, 3) if label in table else None
            cubes[label] = cube if cube is not None and cube.shape == (8, 3) else _bounding_cube(self.points[label])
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
        return camera_parameters(camera_matrix, scale, self.translation_scale_norm)


@dataclass
class Annotations:
    """Ground truth of one image.

    Attributes:
        labels: (N,) int64.
        boxes: (N, 4) x1, y1, x2, y2 in original-image pixels.
        axis_angle: (N, 3) rotations in radians.
        translations: (N, 3) dataset units, camera frame.
        scales: (N, 3) per-axis factors of the class prior (of the evaluated points after
            ``GeneratorView.annotations``), or None.
        symmetric_flags: (N,) bool from the original's layout, or None.
    """

    labels: np.ndarray
    boxes: np.ndarray
    axis_angle: np.ndarray
    translations: np.ndarray
    scales: np.ndarray | None
    symmetric_flags: np.ndarray | None = None


def _instance_scales(annotations, labels, points):
    """(N, 3) per-axis factors of the prior from 'scales', or from 'sizes' (data units); else None."""
    count = labels.shape[0]
    if annotations.get("scales") is not None:
        return np.asarray(annotations["scales"], dtype=np.float64).reshape(count, 3)
    if annotations.get("sizes") is None:
        return None
    sizes = np.asarray(annotations["sizes"], dtype=np.float64).reshape(count, 3)
    scales = np.ones((count, 3))
    for k, label in enumerate(labels):
        if label in points:
            extent = np.ptp(points[label], axis=0)
            scales[k] = np.where(extent > 0, sizes[k] / np.where(extent > 0, extent, 1.0), 1.0)
    return scales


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
    scales = _instance_scales(annotations, labels, points)
    flags = rotations[:, -2] > 0.5 if rotations.shape[1] >= 5 else None
    return Annotations(labels, boxes[:, :4], rotations[:, :3], translations, scales, flags)
