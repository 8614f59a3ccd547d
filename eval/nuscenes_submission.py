"""The nuScenes detection submission: camera-frame detections -> the devkit's results JSON.

The devkit's detection evaluation (``nuscenes.eval.detection``, mAP and NDS)
reads one JSON file::

    {"meta": {"use_camera": true, "use_lidar": false, "use_radar": false,
              "use_map": false, "use_external": false},
     "results": {sample_token: [sample_result, ...], ...}}

with every sample of the evaluated split present (an empty list where
nothing was found), at most ``MAX_BOXES_PER_SAMPLE`` results a sample, and
each ``sample_result`` holding ``sample_token``, ``translation`` (global
frame, metres), ``size`` (w, l, h metres), ``rotation`` (global quaternion
w, x, y, z), ``velocity`` (vx, vy m/s: 0, 0 here, the model does not estimate
it), ``detection_name`` (a class of ``DETECTION_CLASSES``),
``detection_score`` (float) and ``attribute_name`` (``DEFAULT_ATTRIBUTES``
of the class, "" for classes without attributes).

Detections come per camera image, in that camera's frame, in the dataset's
unit (``units_per_metre``; 1000 for mm); they are moved camera -> ego ->
global with the image's ``calibrated_sensor`` and ``ego_pose`` records
(``generators.nuscenes.boxes_to_global``, the inverse of the reader's own
transform). The images of one sample (its cameras) share one result list; a
box seen by two cameras is submitted twice (no cross-camera suppression).
"""

from __future__ import annotations

import json
import math
from typing import Mapping

import numpy as np

from epose.core import geometry
from epose.core.datasets import DEFAULT_ATTRIBUTES, DETECTION_ATTRIBUTES, DETECTION_CLASSES
from epose.core.files import write_atomically
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from eval.evaluate import collect_detections
from generators.nuscenes import boxes_to_global

# The devkit rejects a submission with more results in one sample.
MAX_BOXES_PER_SAMPLE = 500

# Inputs a camera-only model uses (the devkit's `meta` block).
SUBMISSION_META = {
    "use_camera": True,
    "use_lidar": False,
    "use_radar": False,
    "use_map": False,
    "use_external": False,
}

RESULT_FIELDS = ("sample_token", "translation", "size", "rotation", "velocity", "detection_name",
                 "detection_score", "attribute_name")
_FIELD_LENGTHS = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}


# === Detections -> sample results ===

def sample_results(frame, labels, scores, axis_angle, translations, sizes, class_names, units_per_metre=1.0):
    """The submission entries of one camera image's detections.

    Args:
        frame: the image's record (``generators.nuscenes.camera_frames``):
            ``sample_token``, ``ego_pose``, ``calibrated_sensor``.
        labels: (D,) int class labels.
        scores: (D,) detection scores.
        axis_angle: (D, 3) box frame -> camera frame, axis-angle, radians
            (box x forward = length, y left = width, z up = height).
        translations: (D, 3) box centres in the camera frame, dataset units.
        sizes: (D, 3) (l, w, h) along the box's x, y, z, dataset units.
        class_names: ``{label: detection class}`` or a sequence in label order.
        units_per_metre: float. Dataset unit (1: metres, 1000: mm).
    Returns:
        list of D ``sample_result`` dicts (metres, global frame), in the
        input order.
    Raises:
        ValueError: a label without a name, or a name that is not a
            detection class.
    """
    names = dict(class_names) if isinstance(class_names, Mapping) else dict(enumerate(class_names))
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    count = len(labels)
    unknown = sorted({int(label) for label in labels if names.get(int(label)) not in DETECTION_CLASSES})
    if unknown:
        raise ValueError(
            f"Labels {unknown} have no nuScenes detection class in {names}; classes are {list(DETECTION_CLASSES)}."
        )
    rotations = geometry.axis_angle_to_matrix(np.asarray(axis_angle, dtype=np.float64).reshape(count, 3))
    posed = boxes_to_global(
        rotations.reshape(count, 3, 3),
        np.asarray(translations, dtype=np.float64).reshape(count, 3) / units_per_metre,
        frame["ego_pose"], frame["calibrated_sensor"],
    )
    quaternions = geometry.matrix_to_quaternion(posed["rotation"]).reshape(count, 4)
    size_wlh = np.asarray(sizes, dtype=np.float64).reshape(count, 3)[:, [1, 0, 2]] / units_per_metre
    scores = np.asarray(scores, dtype=np.float64).reshape(count)
    results = []
    for k in range(count):
        name = names[int(labels[k])]
        results.append({
            "sample_token": frame["sample_token"],
            "translation": [float(v) for v in posed["translation"][k]],
            "size": [float(v) for v in size_wlh[k]],
            "rotation": [float(v) for v in quaternions[k]],
            "velocity": [0.0, 0.0],
            "detection_name": name,
            "detection_score": float(scores[k]),
            "attribute_name": DEFAULT_ATTRIBUTES[name],
        })
    return results


def build_submission(sample_tokens, results, max_boxes=MAX_BOXES_PER_SAMPLE, meta=None):
    """The submission of a split: every sample present, its best results first.

    Args:
        sample_tokens: every sample token of the evaluated split.
        results: iterable of ``sample_result`` dicts, any order and camera.
        max_boxes: int. Results kept per sample, the highest scores.
        meta: the ``meta`` block (default ``SUBMISSION_META``).
    Returns:
        dict ``{"meta": ..., "results": {token: [sample_result, ...]}}``,
        each list sorted by descending score (ties keep their order).
    Raises:
        ValueError: a result of a sample outside ``sample_tokens``.
    """
    grouped = {token: [] for token in sample_tokens}
    for result in results:
        token = result["sample_token"]
        if token not in grouped:
            raise ValueError(f"A result belongs to the sample {token!r}, which is not in the evaluated split.")
        grouped[token].append(result)
    kept = {}
    for token, entries in grouped.items():
        order = sorted(range(len(entries)), key=lambda i: -entries[i]["detection_score"])
        kept[token] = [entries[i] for i in order[:max_boxes]]
    return {"meta": dict(SUBMISSION_META if meta is None else meta), "results": kept}


# === Checks and writing ===

def submission_problems(submission, sample_tokens=None, max_boxes=MAX_BOXES_PER_SAMPLE):
    """What the devkit's loader would reject in a submission (an empty list: nothing).

    Checks the ``meta`` and ``results`` blocks, every field of every result
    (lengths, finite numbers, known class and attribute, float score, the
    result under its own sample), the box count per sample and, when
    ``sample_tokens`` is given, that the token set is exactly the split's.

    Returns:
        list of str, one per problem (at most 20, then a count).
    """
    problems = []
    if not isinstance(submission.get("meta"), Mapping) or set(submission["meta"]) != set(SUBMISSION_META):
        problems.append(f"meta must have the keys {sorted(SUBMISSION_META)}, got {submission.get('meta')!r}")
    results = submission.get("results")
    if not isinstance(results, Mapping):
        return problems + [f"results must map sample tokens to lists, got {type(results).__name__}"]
    if sample_tokens is not None:
        missing, extra = sorted(set(sample_tokens) - set(results)), sorted(set(results) - set(sample_tokens))
        if missing or extra:
            problems.append(f"sample tokens differ from the split's: missing {missing[:5]}, extra {extra[:5]}")
    for token, entries in results.items():
        if len(entries) > max_boxes:
            problems.append(f"sample {token!r} has {len(entries)} results, more than {max_boxes}")
        for index, entry in enumerate(entries):
            problems.extend(f"results[{token!r}][{index}]: {problem}" for problem in _result_problems(token, entry))
    if len(problems) > 20:
        problems = problems[:20] + [f"... and {len(problems) - 20} more"]
    return problems


def _result_problems(token, entry):
    absent = [field for field in RESULT_FIELDS if field not in entry]
    if absent:
        return [f"lacks the fields {absent}"]
    problems = []
    if entry["sample_token"] != token:
        problems.append(f"sample_token {entry['sample_token']!r} under the sample {token!r}")
    for field, length in _FIELD_LENGTHS.items():
        values = entry[field]
        if len(values) != length or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            problems.append(f"{field} must be {length} finite numbers, got {values!r}")
    if entry["detection_name"] not in DETECTION_CLASSES:
        problems.append(f"detection_name {entry['detection_name']!r} is not one of {list(DETECTION_CLASSES)}")
    if entry["attribute_name"] not in DETECTION_ATTRIBUTES + ("",):
        problems.append(f"attribute_name {entry['attribute_name']!r} is not one of {list(DETECTION_ATTRIBUTES)} or ''")
    score = entry["detection_score"]
    if not isinstance(score, float) or not math.isfinite(score):
        problems.append(f"detection_score must be a finite float, got {score!r}")
    return problems


def write_submission(submission, path, sample_tokens=None):
    """Checks a submission (``submission_problems``) and writes it as JSON, atomically.

    Raises:
        ValueError: the submission has problems (all of them in the message).
    Returns:
        pathlib.Path of the written file.
    """
    problems = submission_problems(submission, sample_tokens)
    if problems:
        raise ValueError(f"Not a valid nuScenes detection submission ({path}):\n  " + "\n  ".join(problems))
    return write_atomically(path, json.dumps(submission))


# === A model on a generator ===

def predict_submission(prediction_model, generator, score_threshold=EVALUATION_SCORE_THRESHOLD, max_images=None):
    """The submission of a prediction model on a ``generators.nuscenes.NuScenesGenerator``.

    Each detection's size is its class prior (``generator.size_priors_m``)
    times the predicted scale's magnitude (``Detections.sizes``).
    Every sample of the generator's split is present, also those whose
    images were not run (``max_images``) or that have no image of the
    chosen cameras.

    Args:
        prediction_model: a prediction model (``eval.detections``).
        generator: ``NuScenesGenerator`` (its ``frames``, ``sample_tokens``,
            ``class_to_name``, ``size_priors_m``, ``units_per_metre``).
        score_threshold: float. Detections scoring above it are submitted.
        max_images: int or None. Run only the first images.
    Returns:
        the submission dict (``build_submission``).
    """
    return collect_detections(SubmissionResults(generator), prediction_model, generator,
                              score_threshold=score_threshold, max_images=max_images).submission()


class SubmissionResults:
    """Collects each image's submission entries: a per-image hook of ``eval.evaluate.evaluate``.

    Args:
        generator: ``NuScenesGenerator`` (its ``frames``, ``sample_tokens``,
            ``class_to_name``, ``size_priors_m``, ``units_per_metre``).
    """

    def __init__(self, generator):
        self.generator, self.results = generator, []
        self._priors_m = np.asarray(generator.size_priors_m, dtype=np.float64)

    def __call__(self, index, detections, seconds=None):
        generator = self.generator
        sizes = detections.sizes(self._priors_m) * generator.units_per_metre
        self.results.extend(sample_results(
            generator.frames[index], detections.labels, detections.scores, detections.axis_angle,
            detections.translations, sizes, generator.class_to_name, generator.units_per_metre))

    def submission(self):
        """The submission dict (``build_submission``) of every sample of the split."""
        return build_submission(self.generator.sample_tokens, self.results)
