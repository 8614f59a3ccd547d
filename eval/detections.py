"""The detections of a prediction model, named, filtered and in original-image units.

A prediction model takes ``[image (B, S, S, 3) float32, camera (B, 6)
float32]`` and returns either the original EfficientPose's list ``[boxes (B,
D, 4), scores (B, D), labels (B, D), rotations (B, D, 3), translations (B, D,
3)]``, optionally followed by ``scalings (B, D, 3)``, or a dict with those
keys. Boxes are x1, y1, x2, y2 in network-input pixels, rotations axis-angle
/ pi, translations in dataset units; padding entries have score -1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from epose.core import geometry
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD, MAX_DETECTIONS, PREDICTION_OUTPUTS

OUTPUT_NAMES = PREDICTION_OUTPUTS[:5]
SCALINGS = PREDICTION_OUTPUTS[5]
_EXPECTED = ("a list [boxes (B,D,4), scores (B,D), labels (B,D), rotations (B,D,3), translations (B,D,3)] "
             f"optionally followed by scalings (B,D,3), or a dict with the keys {list(OUTPUT_NAMES)} "
             f"and optionally {SCALINGS!r}")


def filtered_model(prediction_model, score_threshold=EVALUATION_SCORE_THRESHOLD, max_detections=MAX_DETECTIONS):
    """The model to run for detections down to ``score_threshold``.

    A model with ``prediction_view`` (``efficientpose.build_efficientpose``'s)
    gives a view sharing its weights whose detection filter keeps scores
    down to ``score_threshold`` and ``max_detections`` per image. Any other
    prediction model is returned as it is: its own filter then applies, so it
    never yields detections its filter drops.
    """
    view = getattr(prediction_model, "prediction_view", None)
    if callable(view):
        return view(score_threshold=score_threshold, max_detections=max_detections)
    return prediction_model


def predict(model, image, camera):
    """Runs a prediction model on one image: (S, S, 3) input, (6,) camera -> raw outputs (batch 1)."""
    inputs = [image[None].astype(np.float32), camera[None].astype(np.float32)]
    if hasattr(model, "predict_on_batch"):
        return model.predict_on_batch(inputs)
    return model(inputs)


def _to_numpy(value):
    if hasattr(value, "numpy"):
        value = value.numpy()
    return np.asarray(value)


def _named(outputs) -> dict:
    """{name: output} of a list or dict of outputs; "scalings" None when absent."""
    if isinstance(outputs, Mapping):
        missing = [name for name in OUTPUT_NAMES if name not in outputs]
        if missing:
            raise ValueError(
                f"The prediction model's dict output lacks {missing} (it has {sorted(outputs)}); "
                f"expected {_EXPECTED}."
            )
        named = {name: outputs[name] for name in OUTPUT_NAMES}
        named[SCALINGS] = outputs.get(SCALINGS)
        return named
    if isinstance(outputs, (list, tuple)):
        if len(outputs) not in (5, 6):
            raise ValueError(f"The prediction model returned {len(outputs)} outputs; expected {_EXPECTED}.")
        named = dict(zip(OUTPUT_NAMES, outputs[:5]))
        named[SCALINGS] = outputs[5] if len(outputs) == 6 else None
        return named
    raise ValueError(f"The prediction model returned a {type(outputs).__name__}; expected {_EXPECTED}.")


def _shapes_fit(arrays) -> bool:
    boxes = arrays["boxes"]
    if not (boxes.ndim == 3 and boxes.shape[2] == 4 and boxes.shape[0] >= 1):
        return False
    batch, count = boxes.shape[:2]
    rotations, scalings = arrays["rotations"], arrays[SCALINGS]
    return (arrays["scores"].shape == (batch, count) and arrays["labels"].shape == (batch, count)
            and rotations.ndim == 3 and rotations.shape[:2] == (batch, count) and rotations.shape[2] >= 3
            and arrays["translations"].shape == (batch, count, 3)
            and (scalings is None or scalings.shape == (batch, count, 3)))


def interpret_outputs(outputs) -> dict:
    """Names the outputs of a prediction model, for the first batch entry.

    Args:
        outputs: list/tuple ``[boxes, scores, labels, rotations,
            translations(, scalings)]`` or a dict with those keys.
    Returns:
        dict "boxes" (D, 4) network-input pixels, "scores" (D,), "labels"
        (D,) int64, "rotations" (D, 3) axis-angle / pi, "translations" (D, 3)
        dataset units, "scalings" (D, 3) or None.
    """
    arrays = {name: (None if value is None else _to_numpy(value)) for name, value in _named(outputs).items()}
    if not _shapes_fit(arrays):
        shapes = {name: (None if a is None else a.shape) for name, a in arrays.items()}
        raise ValueError(f"The prediction model's outputs have shapes {shapes}; expected {_EXPECTED}.")
    result = {name: arrays[name][0] for name in OUTPUT_NAMES}
    result["rotations"] = result["rotations"][:, :3]
    result["labels"] = result["labels"].astype(np.int64)
    result[SCALINGS] = None if arrays[SCALINGS] is None else arrays[SCALINGS][0]
    return result


@dataclass
class Detections:
    """Detections of one image, kept above the score threshold, best first.

    Attributes:
        boxes: (D, 4) x1, y1, x2, y2 in original-image pixels.
        scores: (D,). labels: (D,) int64.
        axis_angle: (D, 3) rotations in radians.
        translations: (D, 3) dataset units, camera frame.
        scalings: (D, 3) per-axis factors of the prior, or None. Two negative factors are a half
            turn of the box of their magnitudes: ``select_detections`` folds each such pair into
            the rotation, so that the rotation is the object's (at most one factor stays negative,
            a mirror).
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    axis_angle: np.ndarray
    translations: np.ndarray
    scalings: np.ndarray | None

    def sizes(self, priors) -> np.ndarray:
        """(D, 3) object sizes: each detection's class prior times its predicted factors' magnitude.

        Args:
            priors: (C, 3) per-class sizes (any unit; the result has it).
        Returns:
            The prior alone without a scaling output. A negative factor mirrors the
            object, so its extent along that axis is the factor's magnitude (as in
            ``eval.aggregate.size_errors``).
        """
        sizes = np.asarray(priors, dtype=np.float64)[self.labels]
        return sizes if self.scalings is None else sizes * np.abs(self.scalings)


def select_detections(outputs: dict, image_scale, score_threshold=EVALUATION_SCORE_THRESHOLD,
                      max_detections=MAX_DETECTIONS) -> Detections:
    """Keeps detections with score > threshold (the original's rule), best first.

    Pairs of negative scale factors are folded into the rotation (``geometry.fold_scale_signs``):
    the posed points are those of the raw outputs.

    Args:
        outputs: from ``interpret_outputs``.
        image_scale: float. Resize factor of preprocessing (network-input
            pixels per original pixel); boxes are divided by it.
        score_threshold: float. max_detections: int.
    """
    scores = outputs["scores"].astype(np.float64)
    keep = np.flatnonzero(scores > score_threshold)
    keep = keep[np.argsort(-scores[keep], kind="stable")][:max_detections]
    axis_angle = outputs["rotations"][keep].astype(np.float64) * math.pi
    scalings = outputs[SCALINGS]
    if scalings is not None:
        axis_angle, scalings = _folded(axis_angle, scalings[keep].astype(np.float64))
    return Detections(
        boxes=outputs["boxes"][keep].astype(np.float64) / float(image_scale),
        scores=scores[keep],
        labels=outputs["labels"][keep],
        axis_angle=axis_angle,
        translations=outputs["translations"][keep].astype(np.float64),
        scalings=scalings,
    )


def _folded(axis_angle, scalings):
    """(D, 3) axis-angle and (D, 3) factors with each pair of negative factors folded into the
    rotation (``geometry.fold_scale_signs``): the same posed points, the object's own rotation."""
    rows = np.flatnonzero(np.count_nonzero(scalings < 0, axis=-1) >= 2)
    if rows.size == 0:
        return axis_angle, scalings
    axis_angle, scalings = axis_angle.copy(), scalings.copy()
    rotation, scalings[rows] = geometry.fold_scale_signs(geometry.axis_angle_to_matrix(axis_angle[rows]),
                                                         scalings[rows])
    axis_angle[rows] = geometry.matrix_to_axis_angle(rotation)
    return axis_angle, scalings
