"""Aggregation of per-detection pose errors into every reported metric.

One function, ``aggregate``, turns the matched errors of each class into the
accuracies (correct / annotations, as the original EfficientPose), the mAP,
the error statistics and the AUCs, per class and overall.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Mapping

import numpy as np

from eval.matching import FALSE_POSITIVE_KEYS, FALSE_POSITIVE_KINDS, average_precision

AVERAGES = ("class", "instance")


@dataclass(frozen=True)
class Thresholds:
    """Correctness thresholds, in the units of the data.

    Attributes:
        diameter_fraction: ADD / ADD-S / ADD(-S) correct if the error is
            <= this fraction of the object's diameter (0.1).
        translation: 5cm 5deg translation bound, data units (50 for mm).
        rotation_deg: 5cm 5deg rotation bound in degrees (5).
        pixels: 2D projection bound in pixels (5).
        auc_max_distance: upper end of the YCB-style ADD-S AUC, data units
            (10 cm: 100 for mm).
        curve_points: samples of the accuracy-threshold curves.
    """

    diameter_fraction: float = 0.1
    translation: float = 50.0
    rotation_deg: float = 5.0
    pixels: float = 5.0
    auc_max_distance: float = 100.0
    curve_points: int = 101

    def __post_init__(self):
        for name in ("diameter_fraction", "translation", "rotation_deg", "pixels", "auc_max_distance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"Thresholds.{name} must be a finite number > 0, got {value!r}.")
        if not isinstance(self.curve_points, int) or self.curve_points < 2:
            raise ValueError(f"Thresholds.curve_points must be an int >= 2, got {self.curve_points!r}.")

    @classmethod
    def for_units(cls, units_per_metre=1000.0, **overrides):
        """Thresholds for data in units with ``units_per_metre`` (1000: mm)."""
        if not units_per_metre > 0:
            raise ValueError(f"units_per_metre must be > 0, got {units_per_metre!r}.")
        values = {"translation": 0.05 * units_per_metre, "auc_max_distance": 0.1 * units_per_metre}
        values.update(overrides)
        return cls(**values)


def _vector(values, dtype=np.float64):
    return np.asarray(values if values is not None else [], dtype=dtype).reshape(-1)


@dataclass
class ClassMatches:
    """Everything the evaluation found for one class, over all images.

    Attributes:
        num_annotations: int. Ground-truth instances of the class.
        scores: (D,) confidences of all its detections.
        true_positives: (D,) bool, whether each matched an annotation.
        add, add_s: (M,) ADD and ADD-S of the M matched detections, data units.
        rotation_error: (M,) degrees.
        translation_error: (M,) data units.
        projection_error: (M,) mean 2D reprojection error, pixels.
        size_error: (M,) or (0,) without a predicted scale: mean over the three
            axes of |predicted - true size| / true size, percent.
        volume_ratio: (M,) or (0,): predicted / true volume (unitless).
        symmetric: (M,) bool, whether each matched instance is of a symmetric
            object (instance flags, so that a class joining several objects is
            covered), or (0,) when not known.
        false_positive_kinds: (D,) str, what each detection that matched
            nothing is ("" for a true positive; see
            ``eval.matching.false_positive_kinds``), or (0,) when not known.
    ``volume_ratio_symmetric`` and ``volume_ratio_asymmetric`` are the
    ``volume_ratio`` of the matched instances of symmetric objects and of the
    others ((0,) without ratios or flags): a collapse of the size can hit either.
    """

    num_annotations: int
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    true_positives: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    add: np.ndarray = field(default_factory=lambda: np.zeros(0))
    add_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rotation_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    translation_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    projection_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    size_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    volume_ratio: np.ndarray = field(default_factory=lambda: np.zeros(0))
    symmetric: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    false_positive_kinds: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))

    def __post_init__(self):
        self.scores = _vector(self.scores)
        self.true_positives = _vector(self.true_positives, bool)
        if self.scores.shape != self.true_positives.shape:
            raise ValueError(
                f"scores ({self.scores.shape[0]}) and true_positives ({self.true_positives.shape[0]}) "
                "must have one entry per detection."
            )
        matched = int(self.true_positives.sum())
        for name in ("add", "add_s", "rotation_error", "translation_error", "projection_error"):
            values = _vector(getattr(self, name))
            if values.shape[0] != matched:
                raise ValueError(
                    f"{name} must have one value per matched detection ({matched}), got {values.shape[0]}."
                )
            setattr(self, name, values)
        for name, dtype in (("size_error", np.float64), ("volume_ratio", np.float64), ("symmetric", bool)):
            values = _vector(getattr(self, name), dtype)
            if values.shape[0] not in (0, matched):
                raise ValueError(
                    f"{name} must have one value per matched detection ({matched}) or none, got {values.shape[0]}."
                )
            setattr(self, name, values)
        self.false_positive_kinds = np.asarray(self.false_positive_kinds, dtype=str).reshape(-1)
        if self.false_positive_kinds.shape[0] not in (0, self.scores.shape[0]):
            raise ValueError(
                f"false_positive_kinds must have one entry per detection ({self.scores.shape[0]}) or none, "
                f"got {self.false_positive_kinds.shape[0]}."
            )
        unknown = set(self.false_positive_kinds.tolist()) - {"", *FALSE_POSITIVE_KINDS}
        if unknown:
            raise ValueError(f"false_positive_kinds must be '' or one of {FALSE_POSITIVE_KINDS}, got {sorted(unknown)}.")
        if not 0 <= matched <= self.num_annotations:
            raise ValueError(
                f"{matched} matched detections cannot exceed the {self.num_annotations} annotations."
            )

    @property
    def volume_ratio_symmetric(self) -> np.ndarray:
        return self._volume_ratio_of(True)

    @property
    def volume_ratio_asymmetric(self) -> np.ndarray:
        return self._volume_ratio_of(False)

    def false_positive_counts(self) -> dict:
        """{"false_positives_<kind>": count} of each kind; {} when the kinds are not known."""
        if self.false_positive_kinds.shape != self.scores.shape:
            return {}
        return {key: int(np.count_nonzero(self.false_positive_kinds == kind))
                for key, kind in zip(FALSE_POSITIVE_KEYS, FALSE_POSITIVE_KINDS)}

    def _volume_ratio_of(self, symmetric: bool) -> np.ndarray:
        if self.volume_ratio.size == 0 or self.symmetric.size == 0:
            return np.zeros(0)
        return self.volume_ratio[self.symmetric == symmetric]


def size_errors(scale_pred, scale_true):
    """Size error (N,) in percent and volume ratio (N,) of predicted against true scales.

    Args:
        scale_pred, scale_true: (N, 3) per-axis sizes relative to the class prior
            (unitless; the prior's size cancels out of both figures).
    Returns:
        (mean over axes of ||pred| - true| / true * 100, prod(|pred|) / prod(true)). A
        negative predicted factor mirrors the object: its extent along that axis is |pred|.
        Two negative factors are a half turn, which the rotation can take up, so the sign
        of a factor is no size.
    """
    scale_pred, scale_true = np.asarray(scale_pred, np.float64), np.asarray(scale_true, np.float64)
    if scale_pred.shape != scale_true.shape or scale_pred.shape[-1:] != (3,):
        raise ValueError(f"scales must both be (N, 3), got {scale_pred.shape} and {scale_true.shape}.")
    if np.any(scale_true <= 0):
        raise ValueError("true scales must be > 0.")
    extent = np.abs(scale_pred)
    error = np.mean(np.abs(extent - scale_true) / scale_true, axis=-1) * 100.0
    return error, np.prod(extent, axis=-1) / np.prod(scale_true, axis=-1)


def _accuracy(errors, bound, num_annotations):
    return float(np.count_nonzero(errors <= bound) / num_annotations)


def _auc(normalized_errors, num_annotations):
    """Exact area under accuracy(threshold) for thresholds 0..1, normalized to [0, 1].

    accuracy(x) = #{e <= x} / N is a step function; its integral over [0, 1]
    is the mean of max(0, 1 - e) over the annotations (misses add 0).
    """
    return float(np.sum(np.clip(1.0 - normalized_errors, 0.0, None)) / num_annotations)


def _curve(normalized_errors, num_annotations, grid):
    return (np.searchsorted(np.sort(normalized_errors), grid, side="right") / num_annotations).tolist()


def _stats(values):
    """(mean, standard deviation, median) of ``values``; NaN for each without values.

    The median is reported beside the mean because a few extreme instances can lift a mean far from
    what most instances show: most predicted volumes collapsed to nearly nothing and a handful grown
    tenfold give a mean volume ratio near 1.
    """
    if values.size == 0:
        return math.nan, math.nan, math.nan
    return float(values.mean()), float(values.std()), float(np.median(values))


def _class_metrics(m: ClassMatches, diameter, symmetric, thr: Thresholds, grid):
    n = m.num_annotations
    mixed = m.add_s if symmetric else m.add
    bound = thr.diameter_fraction * diameter
    correct_5_5 = (m.translation_error <= thr.translation) & (m.rotation_error <= thr.rotation_deg)
    metrics = {
        "num_annotations": int(n),
        "num_detections": int(m.scores.size),
        "num_matched": int(m.true_positives.sum()),
        **m.false_positive_counts(),
        "symmetric": bool(symmetric),
        "diameter": float(diameter),
        "mAP": average_precision(m.scores, m.true_positives, n),
        "ADD": _accuracy(m.add, bound, n),
        "ADD-S": _accuracy(m.add_s, bound, n),
        "ADD(-S)": _accuracy(mixed, bound, n),
        "5cm_5deg": float(np.count_nonzero(correct_5_5) / n),
        "2D_projection": _accuracy(m.projection_error, thr.pixels, n),
        "AUC_ADD-S": _auc(m.add_s / thr.auc_max_distance, n),
        "AUC_ADD(-S)": _auc(mixed / bound, n),
    }
    for key, values in (
        ("translation_error", m.translation_error),
        ("rotation_error", m.rotation_error),
        ("ADD_error", m.add),
        ("ADD-S_error", m.add_s),
        ("ADD(-S)_error", mixed),
        ("projection_error", m.projection_error),
        ("size_error_percent", m.size_error),
        ("volume_ratio", m.volume_ratio),
        ("volume_ratio_symmetric", m.volume_ratio_symmetric),
        ("volume_ratio_asymmetric", m.volume_ratio_asymmetric),
    ):
        metrics[f"mean_{key}"], metrics[f"std_{key}"], metrics[f"median_{key}"] = _stats(values)
    curves = {
        "ADD(-S)": _curve(mixed / diameter, n, grid["fraction"]),
        "ADD-S": _curve(m.add_s, n, grid["distance"]),
    }
    return metrics, curves


COUNT_KEYS = ("num_annotations", "num_detections", "num_matched")
# Per-class entries that describe the class rather than measure it.
CLASS_FACTS = ("name", "symmetric", "diameter")
# Overall metrics that are NaN when no class has annotations.
ACCURACY_KEYS = ("mAP", "ADD", "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "AUC_ADD-S", "AUC_ADD(-S)")


def _per_class(class_matches, diameters, symmetric, thr, names, grid):
    """({label: metrics}, {label: curves}, {label: annotations}) of the classes, sorted by label."""
    per_class, class_curves, weights = {}, {}, {}
    for label in sorted(class_matches):
        matches = class_matches[label]
        if not isinstance(matches, ClassMatches):
            raise TypeError(f"class_matches[{label!r}] must be a ClassMatches, got {type(matches).__name__}.")
        if label not in diameters or not diameters[label] > 0:
            raise ValueError(
                f"diameters must give a positive diameter for class {label!r}, got "
                f"{diameters.get(label)!r}."
            )
        name = (names or {}).get(label, str(label))
        if matches.num_annotations == 0:
            per_class[label] = {"name": name, "num_annotations": 0,
                                "num_detections": int(matches.scores.size), "num_matched": 0,
                                **matches.false_positive_counts(), "mAP": 0.0}
            continue
        metrics, curves = _class_metrics(matches, float(diameters[label]), bool(symmetric.get(label, False)), thr, grid)
        per_class[label] = {"name": name, **metrics}
        class_curves[label] = curves
        weights[label] = matches.num_annotations
    return per_class, class_curves, weights


def _class_weights(weights, labels, average):
    """(L,) weight of each class in the overall values: 1 ("class") or its annotations ("instance")."""
    return np.array([1.0 if average == "class" else weights[label] for label in labels], dtype=np.float64)


def _overall(per_class, weights, average):
    """Counts summed over classes; metrics averaged over the classes with annotations."""
    overall = {key: sum(int(c.get(key, 0)) for c in per_class.values()) for key in COUNT_KEYS}
    if per_class and all(key in c for c in per_class.values() for key in FALSE_POSITIVE_KEYS):
        overall.update({key: sum(c[key] for c in per_class.values()) for key in FALSE_POSITIVE_KEYS})
    labels = list(weights)
    if not labels:
        overall.update({key: math.nan for key in ACCURACY_KEYS})
        return overall
    w = _class_weights(weights, labels, average)
    for key in (k for k in per_class[labels[0]] if k not in COUNT_KEYS + FALSE_POSITIVE_KEYS + CLASS_FACTS):
        values = np.array([per_class[label][key] for label in labels])
        finite = np.isfinite(values)
        overall[key] = float(np.sum(values[finite] * w[finite]) / np.sum(w[finite])) if finite.any() else math.nan
    return overall


def _curves(class_curves, weights, average, grid):
    """Accuracy curves per class and overall, with their threshold axes."""
    labels = list(weights)
    curves = {}
    for kind, axis in (("ADD(-S)", "fraction"), ("ADD-S", "distance")):
        entry = {"thresholds": grid[axis].tolist()}
        if labels:
            stacked = np.array([class_curves[label][kind] for label in labels])
            w = _class_weights(weights, labels, average)
            entry["overall"] = (w @ stacked / w.sum()).tolist()
        for label in labels:
            entry[label] = class_curves[label][kind]
        curves[kind] = entry
    return curves


def aggregate(class_matches: Mapping[int, ClassMatches], diameters: Mapping[int, float],
              symmetric: Mapping[int, bool], thresholds: Thresholds | None = None,
              names: Mapping[int, str] | None = None, average: str = "class") -> dict:
    """Every metric, per class and overall, from the matched errors of each class.

    Accuracies are correct / annotations (unmatched annotations count as
    misses). ADD(-S) uses ADD-S for symmetric classes and ADD otherwise.
    Classes without annotations get NaN metrics (mAP 0, as the original) and
    are left out of the overall values.

    Args:
        class_matches: {label: ClassMatches}.
        diameters: {label: diameter in data units} for every label.
        symmetric: {label: bool}; labels left out count as not symmetric.
        thresholds: Thresholds (default: mm data).
        names: optional {label: class name} for the report.
        average: "class": overall = mean over classes with annotations (the
            original's default); "instance": weighted by annotations.
    Returns:
        dict with
          "overall": {metric: float} (the keys of a class, counts summed: the
                     detections, matches and, where every class knows them, the
                     false positives by kind, "false_positives_duplicate",
                     "..._mislocated" and "..._background"),
          "per_class": {label: {"name", metric: float, ...}},
          "curves": {"ADD(-S)": {"thresholds": fractions of the diameter,
                     "overall": [...], label: [...]}, "ADD-S": {"thresholds":
                     data units up to auc_max_distance, ...}},
          "thresholds": the Thresholds as a dict, "average": average.
    """
    if average not in AVERAGES:
        raise ValueError(f"average must be one of {AVERAGES}, got {average!r}.")
    thr = thresholds or Thresholds()
    grid = {
        "fraction": np.linspace(0.0, thr.diameter_fraction, thr.curve_points),
        "distance": np.linspace(0.0, thr.auc_max_distance, thr.curve_points),
    }
    per_class, class_curves, weights = _per_class(class_matches, diameters, symmetric, thr, names, grid)
    return {"overall": _overall(per_class, weights, average), "per_class": per_class,
            "curves": _curves(class_curves, weights, average, grid), "thresholds": asdict(thr), "average": average}
