"""BOP results: the CSV of pose estimates that bop_toolkit scores.

The file (bop_toolkit's ``inout.load_bop_results`` / ``save_bop_results``, "bop19")::

    scene_id,im_id,obj_id,score,R,t,time
    2,3,5,0.93,r11 r12 r13 r21 r22 r23 r31 r32 r33,tx ty tz,0.125

one line per estimate: integer BOP ids, the confidence, R (model -> camera) as 9
space-separated row-major values, t as 3 space-separated values in mm (camera
frame), and the seconds spent on the image (the same for every estimate of an
image, which bop_toolkit checks; -1 when unknown). bop_toolkit parses a file
name ``METHOD_DATASET-SPLIT.csv`` (e.g. ``epose_lmo-test.csv``; METHOD without
``_``) to know what was estimated.

``predict_estimates`` runs a prediction model over a generator that names its
images with BOP ids (``image_key``, ``object_id_of_label``: ``generators.bop``);
everything else here is plain numpy and text.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from epose.core import geometry
from epose.core.files import write_atomically
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD, MAX_DETECTIONS
from eval.evaluate import collect_detections

BOP_CSV_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
UNKNOWN_TIME = -1.0


@dataclasses.dataclass(frozen=True)
class BopEstimate:
    """One pose estimate of a BOP results file.

    Attributes:
        scene_id, im_id, obj_id: int. BOP ids.
        score: float. Confidence (higher is better).
        R: (3, 3) float64 rotation, model -> camera.
        t: (3,) float64 translation, mm, camera frame.
        time: float. Seconds spent on the image; -1 when unknown.
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = UNKNOWN_TIME


def _number(value) -> str:
    """The shortest text that reads back as the same float64 (``repr``), without numpy's type."""
    return repr(float(value))


def format_row(estimate: BopEstimate) -> str:
    """One CSV line (no newline) of an estimate."""
    R = np.asarray(estimate.R, dtype=np.float64).reshape(9)
    t = np.asarray(estimate.t, dtype=np.float64).reshape(3)
    return ",".join([str(int(estimate.scene_id)), str(int(estimate.im_id)), str(int(estimate.obj_id)),
                     _number(estimate.score), " ".join(map(_number, R)), " ".join(map(_number, t)),
                     _number(estimate.time)])


def format_csv(estimates) -> str:
    """The whole file: the header, then one line per estimate, each ending with a newline."""
    return "".join(line + "\n" for line in [BOP_CSV_HEADER] + [format_row(e) for e in estimates])


def write_bop_csv(path, estimates):
    """Writes a results file atomically; returns its pathlib.Path."""
    return write_atomically(path, format_csv(estimates))


def parse_csv(text, source="the BOP results"):
    """BopEstimates of a results file's text (header line optional, as in bop_toolkit)."""
    estimates = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or (number == 1 and line.strip() == BOP_CSV_HEADER):
            continue
        fields = line.split(",")
        try:
            if len(fields) != 7:
                raise ValueError(f"{len(fields)} comma-separated fields, expected 7 ({BOP_CSV_HEADER})")
            R = np.array(fields[4].split(), dtype=np.float64)
            t = np.array(fields[5].split(), dtype=np.float64)
            if R.size != 9 or t.size != 3:
                raise ValueError(f"R has {R.size} values and t {t.size}; expected 9 and 3")
            estimates.append(BopEstimate(int(fields[0]), int(fields[1]), int(fields[2]), float(fields[3]),
                                         R.reshape(3, 3), t, float(fields[6])))
        except ValueError as error:
            raise ValueError(f"{source}, line {number}: {error}: {line!r}") from error
    return estimates


def read_bop_csv(path):
    """BopEstimates of a results file."""
    with open(path, encoding="utf-8") as handle:
        return parse_csv(handle.read(), str(path))


def estimates_of_image(scene_id, im_id, detections, object_ids, seconds=UNKNOWN_TIME):
    """The BopEstimates of one image's detections.

    Args:
        scene_id, im_id: int. The image's BOP ids.
        detections: ``eval.detections.Detections`` (axis-angle radians, translations in mm).
        object_ids: {class label: BOP object id}.
        seconds: float. Time spent on the image (-1: unknown).
    """
    rotations = geometry.axis_angle_to_matrix(np.asarray(detections.axis_angle, dtype=np.float64).reshape(-1, 3))
    return [BopEstimate(int(scene_id), int(im_id), int(object_ids[int(label)]), float(score), R,
                        np.asarray(t, dtype=np.float64), float(seconds))
            for label, score, R, t in zip(detections.labels, detections.scores, rotations, detections.translations)]


def predict_estimates(prediction_model, generator, score_threshold=EVALUATION_SCORE_THRESHOLD,
                      max_detections=MAX_DETECTIONS, max_images=None):
    """Runs a prediction model on a BOP generator's images; returns every BopEstimate.

    The time of an image is the wall-clock seconds of its preprocessing and
    prediction (loading the file is not counted).

    Args:
        prediction_model: as ``eval.evaluate.evaluate`` takes it.
        generator: a generator with ``image_key(index) -> (scene_id, im_id)``
            and ``object_id_of_label(label)`` (``generators.bop.BopGenerator``),
            translations in mm.
        score_threshold: float. Detections with a higher score are written.
        max_detections: int. Best detections per image.
        max_images: int or None. Only the first images.
    """
    return collect_detections(BopEstimates(generator), prediction_model, generator, score_threshold=score_threshold,
                              max_detections=max_detections, max_images=max_images).estimates


class BopEstimates:
    """Collects the BopEstimates of each image: a per-image hook of ``eval.evaluate.evaluate``.

    Args:
        generator: a generator with ``image_key(index) -> (scene_id, im_id)`` and
            ``object_id_of_label(label)`` (``generators.bop.BopGenerator``), translations in mm.
    Attributes:
        estimates: list of BopEstimate, in image order.
    """

    def __init__(self, generator):
        if not callable(getattr(generator, "image_key", None)):
            raise TypeError(f"{type(generator).__name__} names no image by BOP ids (image_key); BOP results need "
                            "a BOP dataset (generators.bop.BopGenerator).")
        self.generator, self.estimates, self._object_ids = generator, [], {}

    def __call__(self, index, detections, seconds=UNKNOWN_TIME):
        for label in np.unique(detections.labels):
            if int(label) not in self._object_ids:
                self._object_ids[int(label)] = self.generator.object_id_of_label(int(label))
        self.estimates.extend(estimates_of_image(*self.generator.image_key(index), detections, self._object_ids,
                                                 seconds))
