"""The shared base of driving datasets: camera images annotated with 3D boxes (nuScenes, KITTI).

The dataset readers (``generators.nuscenes``, ``generators.kitti``) turn their
files into pure per-image annotations in metres; this module turns those into
the annotations of ``generators.common`` (``pose_annotations``), derives the
class size priors from the kept boxes (``annotation_priors``) and holds the
loading hooks both generators share (``DrivingGenerator``).

Units: lengths are metres times ``units_per_metre`` (1.0: metres). The
network divides tz by ``translation_scale_norm``; the default of 10 m (in the
chosen unit) keeps the raw depth of driving scenes (a few metres to about
80 m) near 1, as Linemod's default of 1000 does for its depths in mm.
"""

from __future__ import annotations

import cv2
import numpy as np

from epose.core import geometry
from epose.core.meshes import ModelInfo
from generators.common import Generator, ObjectModel

# Default translation_scale_norm, in metres (multiplied by units_per_metre).
DEFAULT_TRANSLATION_SCALE_NORM_M = 10.0


# === Class size priors ===


def class_size_priors(sizes, labels, num_classes):
    """Per-class mean box size.

    Args:
        sizes: (N, 3) sizes, any unit and axis order.
        labels: (N,) int class labels.
        num_classes: int.
    Returns:
        (num_classes, 3) float64 means; NaN rows for classes without boxes.
    """
    sizes = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    priors = np.full((num_classes, 3), np.nan)
    for label in range(num_classes):
        members = sizes[labels == label]
        if len(members):
            priors[label] = members.mean(axis=0)
    return priors


def prior_sizes(sizes, labels, num_classes, fallback_sizes=None, fallback_labels=None):
    """Per-class mean sizes with fallbacks for classes that have no kept box.

    A class without kept boxes takes the mean of its boxes in
    ``fallback_sizes`` (e.g. before the visibility rules), else the mean over
    all boxes. Returns (num_classes, 3) float64.

    Raises:
        ValueError: there is no box at all to average.
    """
    priors = class_size_priors(sizes, labels, num_classes)
    if fallback_sizes is not None:
        fallback = class_size_priors(fallback_sizes, fallback_labels, num_classes)
        priors = np.where(np.isnan(priors), fallback, priors)
    everything = np.concatenate(
        [np.asarray(sizes, dtype=np.float64).reshape(-1, 3)]
        + ([np.asarray(fallback_sizes, dtype=np.float64).reshape(-1, 3)] if fallback_sizes is not None else [])
    )
    if np.isnan(priors).any():
        if not len(everything):
            raise ValueError("No box to average into class size priors; pass size_priors explicitly.")
        priors = np.where(np.isnan(priors), everything.mean(axis=0), priors)
    return priors


def annotation_priors(annotations, num_classes, fallback_sizes=None, fallback_labels=None):
    """``prior_sizes`` of the kept boxes of per-image annotation dicts (``sizes``, ``labels``)."""
    sizes = [a["sizes"] for a in annotations]
    labels = [a["labels"] for a in annotations]
    return prior_sizes(
        np.concatenate(sizes) if sizes else np.zeros((0, 3)),
        np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64),
        num_classes, fallback_sizes, fallback_labels,
    )


# === Annotations ===


def pose_annotations(annotations, class_priors, symmetric_labels, units_per_metre=1.0):
    """Pure annotations (metres) -> the layout of ``generators.common``.

    Args:
        annotations: a ``frame_annotations`` dict (nuScenes or KITTI), metres.
        class_priors: (C, 3) prior sizes along the object axes, dataset units.
        symmetric_labels: labels trained with ADD-S.
        units_per_metre: float. Dataset unit (1.0: metres, 1000.0: mm).
    Returns:
        dict with the common keys ``labels``, ``bboxes`` (pixels),
        ``rotations`` (N, 5) axis-angle (rad), is_symmetric, class id,
        ``translations`` (N, 3) and ``sizes`` (N, 3) in dataset units,
        ``translations_x_y_2D``, ``object_ids`` (= labels), ``scales`` (sizes
        / class prior), ``mask_values`` (1..N, the instance's value in
        ``load_mask``), and the dataset's own keys (``corners`` in dataset
        units; all of them describe the image before any augmentation).
    """
    out = dict(annotations)
    labels = np.asarray(annotations["labels"], dtype=np.int64)
    num = len(labels)
    symmetric = np.isin(labels, np.asarray(sorted(symmetric_labels), dtype=np.int64))
    out["rotations"] = np.concatenate(
        [np.asarray(annotations["rotations"], dtype=np.float64).reshape(num, 3),
         symmetric.astype(np.float64)[:, None], labels.astype(np.float64)[:, None]],
        axis=1,
    )
    out["translations"] = np.asarray(annotations["translations"], dtype=np.float64) * units_per_metre
    out["sizes"] = np.asarray(annotations["sizes"], dtype=np.float64) * units_per_metre
    out["corners"] = np.asarray(annotations["corners"], dtype=np.float64) * units_per_metre
    out["object_ids"] = labels.copy()
    out["scales"] = out["sizes"] / np.asarray(class_priors, dtype=np.float64)[labels].reshape(num, 3)
    out["mask_values"] = np.arange(1, num + 1, dtype=np.int64)
    return out


# === Generator ===


class DrivingGenerator(Generator):
    """Shared hooks of camera images annotated with 3D boxes (nuScenes, KITTI).

    Each class is one "object" whose model is its prior cube (the class's
    mean size, centred on the origin): its loss points are the 8 corners
    (``points="cube"``) and the scale targets are instance size / prior. No
    dataset masks exist: ``load_mask`` draws each box's projected cube hull
    with the value of its ``mask_values`` entry (nearer boxes on top), so the
    6DoF augmentation can recompute 2D boxes.

    Subclasses set up their data and call ``_init_driving``; the loading
    hooks read ``self._images`` (paths), ``self._image_sizes`` (width,
    height), ``self._camera_matrices`` and ``self._annotations``.
    """

    def _init_driving(self, *, class_names, size_priors, symmetric_classes, units_per_metre,
                      translation_scale_norm, points="cube", **kwargs):
        if points != "cube":
            raise ValueError(f"{type(self).__name__} has no meshes: points must be 'cube', got {points!r}.")
        if not units_per_metre > 0:
            raise ValueError(f"units_per_metre must be > 0 (1 for metres, 1000 for mm), got {units_per_metre!r}.")
        priors_m = np.asarray(size_priors, dtype=np.float64)
        if priors_m.shape != (len(class_names), 3) or not np.all(priors_m > 0):
            raise ValueError(
                f"size_priors must be ({len(class_names)}, 3) positive sizes in metres, got {priors_m.tolist()}."
            )
        self.units_per_metre = float(units_per_metre)
        self.size_priors_m = priors_m
        priors = priors_m * self.units_per_metre
        # === Class tables for generators.common ===
        self.class_to_name = dict(enumerate(class_names))
        self.class_labels_to_object_ids = {label: label for label in self.class_to_name}
        self.class_object_ids = {label: (label,) for label in self.class_to_name}
        self.object_models = {
            label: ObjectModel(
                object_id=label,
                name=name,
                info=ModelInfo(diameter=float(np.linalg.norm(priors[label])), minimum=-priors[label] / 2, size=priors[label]),
            )
            for label, name in self.class_to_name.items()
        }
        # Symmetric classes that are not among the kept classes play no part.
        self.symmetric_object_ids = frozenset(
            label for label, name in enumerate(class_names) if name in set(symmetric_classes)
        )
        if translation_scale_norm is None:
            translation_scale_norm = DEFAULT_TRANSLATION_SCALE_NORM_M * self.units_per_metre
        Generator.__init__(self, translation_scale_norm=translation_scale_norm, points="cube", **kwargs)
        self._annotations = [
            pose_annotations(a, self.class_priors, self.symmetric_object_ids, self.units_per_metre)
            for a in self._pure_annotations
        ]

    # === Loading hooks ===
    def size(self):
        return len(self._images)

    def load_image(self, image_index):
        path = self._images[image_index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise FileNotFoundError(f"Cannot read the image {path} (image {image_index} of {type(self).__name__}).")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def load_mask(self, image_index):
        annotations = self._annotations[image_index]
        width, height = self._image_sizes[image_index]
        depths = np.linalg.norm(annotations["translations"], axis=1)
        return geometry.cube_masks(annotations["corners_2d"], depths, (height, width))

    def mask_values(self, annotations):
        return annotations["mask_values"]

    def load_annotations(self, image_index):
        return {key: np.array(value, copy=True) for key, value in self._annotations[image_index].items()}

    def load_camera_matrix(self, image_index):
        return np.array(self._camera_matrices[image_index], dtype=np.float64, copy=True)
