"""The parts of evaluate(): the detection filter per purpose, detections, generator view, report, drawings.

The model is a real keras.Model returning fixed detections through a score
filter layer; a model with ``prediction_view`` gets a view at the evaluation
threshold, as ``efficientpose.build_efficientpose``'s model does.
"""

import json
import math

import keras
import numpy as np
import pytest

from epose.core import drawing, geometry
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD, MAX_DETECTIONS
from eval.detections import filtered_model, interpret_outputs, select_detections
from eval.evaluate import evaluate
from eval.generator_view import Annotations, GeneratorView
from eval.plots import GT_COLOR, draw_poses
from eval.report import format_summary, write_report

SIZE = 64  # network input = image side: preprocessing scale 1
K = np.array([[500.0, 0.0, 32.0], [0.0, 500.0, 32.0], [0.0, 0.0, 1.0]])
POINTS = geometry.cube_corners([40.0, 40.0, 40.0], order="canonical")  # mm
GT_BOX = [10.0, 10.0, 40.0, 40.0]
GT_T = [0.0, 0.0, 1000.0]
# (box, score, label): the true pose at 0.3 (below the model's own 0.5 filter),
# a miss elsewhere at 0.9, the true pose again at 0.04 (below evaluation's 0.05), padding.
DETECTIONS = [(GT_BOX, 0.3, 0), ([45.0, 45.0, 60.0, 60.0], 0.9, 0), (GT_BOX, 0.04, 0), ([0.0] * 4, -1.0, -1)]


class FixedDetections(keras.layers.Layer):
    """The DETECTIONS for every image: [boxes, scores, labels, rotations, translations]."""

    def call(self, image, camera):
        count = len(DETECTIONS)
        values = [np.array([d[0] for d in DETECTIONS], np.float32), np.array([d[1] for d in DETECTIONS], np.float32),
                  np.array([d[2] for d in DETECTIONS], np.int32), np.zeros((count, 3), np.float32),
                  np.tile(np.array(GT_T, np.float32), (count, 1))]
        batch = keras.ops.shape(image)[0]
        return [keras.ops.repeat(keras.ops.convert_to_tensor(v)[None], batch, axis=0) for v in values]


class ScoreFilter(keras.layers.Layer):
    """Marks detections with score <= threshold as padding (score -1, label -1)."""

    def __init__(self, score_threshold, **kwargs):
        super().__init__(**kwargs)
        self.score_threshold = float(score_threshold)

    def call(self, outputs):
        boxes, scores, labels, rotations, translations = outputs
        kept = scores > self.score_threshold
        return [boxes, keras.ops.where(kept, scores, -1.0), keras.ops.where(kept, labels, -1), rotations, translations]


class Detector(keras.Model):
    """Fixed detections behind a 0.5 filter, with views at other thresholds sharing its layers."""

    def __init__(self, score_threshold=0.5):
        image, camera = keras.Input((SIZE, SIZE, 3)), keras.Input((6,))
        source = FixedDetections()
        super().__init__([image, camera], ScoreFilter(score_threshold)(source(image, camera)))
        self.source = source
        self.view_calls = []

    def prediction_view(self, score_threshold=None, max_detections=None, nms_threshold=None):
        self.view_calls.append((score_threshold, max_detections))
        image, camera = self.inputs
        return keras.Model([image, camera], ScoreFilter(score_threshold)(self.source(image, camera)))


class OneImageGenerator:
    """The required generator methods: one 64 x 64 image with one cube at 1 m."""

    def size(self):
        return 1

    def num_classes(self):
        return 1

    def load_image(self, index):
        return np.zeros((SIZE, SIZE, 3), np.uint8)

    def load_camera_matrix(self, index):
        return K.copy()

    def load_annotations(self, index):
        return {"labels": np.array([0]), "bboxes": np.array([GT_BOX]), "rotations": np.zeros((1, 3)),
                "translations": np.array([GT_T])}

    def get_models_3d_points_dict(self):
        return {0: POINTS}


@pytest.fixture(scope="module")
def detector():
    return Detector()


def test_evaluate_sees_detections_below_the_models_own_filter(detector):
    result = evaluate(detector, OneImageGenerator(), symmetric_classes=[])
    assert detector.view_calls[-1] == (EVALUATION_SCORE_THRESHOLD, MAX_DETECTIONS)
    overall = result["overall"]
    # The 0.9 miss and the 0.3 hit count; the 0.04 one is under 0.05.
    assert overall["num_detections"] == 2 and overall["num_matched"] == 1
    assert overall["ADD"] == 1.0 and overall["mean_translation_error"] == pytest.approx(0.0, abs=1e-4)
    assert overall["mAP"] == pytest.approx(0.5)  # a miss first, then the hit: precision 1/2 at recall 1
    assert result["settings"]["score_threshold"] == EVALUATION_SCORE_THRESHOLD


def test_a_plain_prediction_model_keeps_its_own_filter(detector):
    plain = keras.Model(detector.inputs, detector.outputs)
    assert filtered_model(plain, 0.05) is plain
    overall = evaluate(plain, OneImageGenerator(), symmetric_classes=[])["overall"]
    assert overall["num_detections"] == 1 and overall["num_matched"] == 0 and overall["ADD"] == 0.0


class DamagedImageGenerator(OneImageGenerator):
    """Three copies of the one image; ``damaged`` of them cannot be read."""

    def __init__(self, damaged):
        self.damaged = set(damaged)

    def size(self):
        return 3

    def load_image(self, index):
        if index in self.damaged:
            raise OSError(f"Cannot read the image {index}.png (not an image file, or damaged)")
        return super().load_image(index)


def test_an_unreadable_image_is_skipped_counted_and_named_and_the_others_are_scored(detector):
    with pytest.warns(UserWarning, match="skipped image 1: Cannot read the image 1.png"):
        result = evaluate(detector, DamagedImageGenerator([1]), symmetric_classes=[])
    assert result["overall"]["num_annotations"] == 2 and result["overall"]["ADD"] == 1.0
    assert result["settings"]["num_images"] == 2
    assert result["settings"]["unreadable_images"] == {"1": "Cannot read the image 1.png (not an image file, or damaged)"}
    assert "1 unreadable images skipped" in format_summary(result)
    with pytest.warns(UserWarning), pytest.raises(OSError, match="none of the 3 evaluated images can be read"):
        evaluate(detector, DamagedImageGenerator([0, 1, 2]), symmetric_classes=[])


def test_the_evaluation_says_what_its_false_positives_are(detector):
    # The true pose at 0.3 matches; the detection at 0.9 overlaps nothing.
    result = evaluate(detector, OneImageGenerator(), symmetric_classes=[])
    overall = result["overall"]
    assert overall["num_detections"] == 2 and overall["num_matched"] == 1
    assert (overall["false_positives_duplicate"], overall["false_positives_mislocated"],
            overall["false_positives_background"]) == (0, 0, 1)
    assert "false positives: 0 duplicate, 0 mislocated, 1 background" in format_summary(result)


def test_a_higher_evaluation_threshold_reaches_the_view(detector):
    overall = evaluate(detector, OneImageGenerator(), score_threshold=0.5, symmetric_classes=[])["overall"]
    assert detector.view_calls[-1] == (0.5, MAX_DETECTIONS)
    assert overall["num_detections"] == 1 and overall["num_matched"] == 0


def test_select_detections_hand_computed():
    outputs = interpret_outputs([
        np.array([[[0, 0, 10, 20], [2, 4, 6, 8], [1, 1, 2, 2]]], np.float32),
        np.array([[0.2, 0.7, 0.05]], np.float32),
        np.array([[1, 0, 2]]),
        np.array([[[0.5, 0, 0], [0, 0.25, 0], [0, 0, 0]]], np.float32),
        np.array([[[1, 2, 3], [4, 5, 6], [7, 8, 9]]], np.float32),
    ])
    kept = select_detections(outputs, image_scale=0.5, score_threshold=0.05, max_detections=2)
    np.testing.assert_allclose(kept.scores, [0.7, 0.2], rtol=1e-6)  # 0.05 is not > 0.05
    np.testing.assert_array_equal(kept.labels, [0, 1])
    np.testing.assert_allclose(kept.boxes, [[4, 8, 12, 16], [0, 0, 20, 40]])  # divided by the scale
    np.testing.assert_allclose(kept.axis_angle, [[0, math.pi / 4, 0], [math.pi / 2, 0, 0]], rtol=1e-6)
    np.testing.assert_allclose(kept.translations, [[4, 5, 6], [1, 2, 3]])
    assert kept.scalings is None
    assert len(select_detections(outputs, 1.0, max_detections=1).scores) == 1



def _scaled_outputs(rotations, scalings):
    count = len(rotations)
    return interpret_outputs([
        np.tile(np.array(GT_BOX, np.float32), (1, count, 1)), np.full((1, count), 0.9, np.float32),
        np.zeros((1, count), np.int64), np.asarray(rotations, np.float32)[None] / np.float32(math.pi),
        np.tile(np.array(GT_T, np.float32), (1, count, 1)), np.asarray(scalings, np.float32)[None],
    ])


def test_select_detections_folds_pairs_of_negative_factors_into_the_rotation():
    turn = [0.3, -0.2, 2.9]  # more than a half turn from none: (-1, -1, 1) turns it by another half turn
    raw = [turn, turn, turn]
    scalings = [[-0.5, -2.0, 1.0], [1.0, -1.0, 1.0], [0.5, 2.0, 1.0]]
    kept = select_detections(_scaled_outputs(raw, scalings), image_scale=1.0)
    np.testing.assert_allclose(kept.scalings, [[0.5, 2.0, 1.0], [1.0, -1.0, 1.0], [0.5, 2.0, 1.0]], rtol=1e-6)
    half_turn_z = np.diag([-1.0, -1.0, 1.0])
    R_raw = geometry.axis_angle_to_matrix(np.asarray(raw, np.float32).astype(np.float64))
    np.testing.assert_allclose(geometry.axis_angle_to_matrix(kept.axis_angle[0]), R_raw[0] @ half_turn_z, atol=1e-6)
    # Without a pair of negative factors the rotation is the output's, unconverted.
    np.testing.assert_allclose(kept.axis_angle[1:], np.asarray(raw, np.float32)[1:].astype(np.float64), rtol=1e-6)
    # The posed points are the outputs' in every case.
    posed = geometry.transform_points(POINTS, geometry.axis_angle_to_matrix(kept.axis_angle), kept.translations,
                                      kept.scalings)
    np.testing.assert_allclose(posed, geometry.transform_points(POINTS, R_raw, kept.translations,
                                                                np.asarray(scalings)), atol=1e-3)


class ScaledDetector:
    """The true pose as a half turn about z with the factors (-1, -1, 1): the same cube."""

    inputs = [keras.Input((SIZE, SIZE, 3)), keras.Input((6,))]

    def predict_on_batch(self, inputs):
        outputs = _scaled_outputs([[0.0, 0.0, math.pi]], [[-1.0, -1.0, 1.0]])
        return [outputs[name][None] for name in ("boxes", "scores", "labels", "rotations", "translations", "scalings")]


def test_a_half_turn_with_two_negative_factors_is_scored_as_the_true_rotation():
    overall = evaluate(ScaledDetector(), OneImageGenerator(), symmetric_classes=[])["overall"]
    assert overall["num_matched"] == 1 and overall["ADD"] == 1.0
    assert overall["mean_rotation_error"] == pytest.approx(0.0, abs=1e-3)
    assert overall["mean_size_error_percent"] == pytest.approx(0.0, abs=1e-4)

def test_generator_view_fallbacks_give_the_canonical_bounding_cube_and_the_diameter(detector):
    view = GeneratorView(OneImageGenerator(), detector, symmetric_classes=[])
    np.testing.assert_allclose(view.cubes[0], POINTS)  # the points' bounding box, canonical order
    assert view.diameters[0] == pytest.approx(40.0 * math.sqrt(3.0))
    assert view.input_size == SIZE and view.translation_scale_norm == 1000.0
    assert view.names == {0: "0"} and view.symmetric() == {0: False}


def test_draw_poses_draws_the_ground_truth_cube_as_drawing_does():
    image = np.zeros((SIZE, SIZE, 3), np.uint8)
    gt = Annotations(labels=np.array([0]), boxes=np.array([GT_BOX]), axis_angle=np.zeros((1, 3)),
                     translations=np.array([GT_T]), scales=None)
    none = select_detections(interpret_outputs([np.zeros((1, 1, 4)), -np.ones((1, 1)), np.zeros((1, 1)),
                                                np.zeros((1, 1, 3)), np.zeros((1, 1, 3))]), 1.0)
    picture = draw_poses(image, K, gt, none, {0: POINTS})
    expected = drawing.draw_posed_cube(np.zeros_like(image), POINTS, np.eye(3), GT_T, K, GT_COLOR)
    np.testing.assert_array_equal(picture, expected)
    assert picture.any() and picture.shape == image.shape and picture.dtype == np.uint8


def test_report_is_strict_json_and_the_summary_has_a_row_per_class(tmp_path):
    result = {"overall": {"ADD": 0.5, "mAP": float("nan"), "num_annotations": 2},
              "per_class": {0: {"name": "ape", "ADD": np.float32(0.5), "num_annotations": np.int64(2),
                                "curve": np.array([0.0, 1.0])}}}
    write_report(result, tmp_path / "report.json")
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["overall"]["mAP"] is None and report["per_class"]["0"]["curve"] == [0.0, 1.0]
    assert report["per_class"]["0"]["num_annotations"] == 2
    rows = format_summary(result).splitlines()
    assert rows[1].startswith("ape") and rows[2].startswith("overall") and "0.5000" in rows[2]


def test_the_plot_is_a_whole_png_and_a_failed_write_keeps_the_old_one(detector, tmp_path, monkeypatch):
    import cv2

    from epose.core import files

    path = tmp_path / "accuracy.png"
    evaluate(detector, OneImageGenerator(), symmetric_classes=[], plot_path=path)
    written = path.read_bytes()
    assert cv2.imdecode(np.frombuffer(written, np.uint8), cv2.IMREAD_COLOR).shape == (480, 1100, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["accuracy.png"]  # no temporary left

    def fail(source, target):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        evaluate(detector, OneImageGenerator(), symmetric_classes=[], plot_path=path)
    assert path.read_bytes() == written and sorted(p.name for p in tmp_path.iterdir()) == ["accuracy.png"]


class PartnerPriorGenerator(OneImageGenerator):
    """The cube trained with another object's cube as its class prior (the swap experiment): the instance
    scales are the cube's size over that prior, not 1."""

    PRIOR = np.array([80.0, 20.0, 40.0])

    def load_annotations(self, index):
        return dict(super().load_annotations(index), scales=(np.full(3, 40.0) / self.PRIOR)[None])

    def get_class_priors(self):
        return self.PRIOR[None]


def test_instance_scales_of_another_objects_prior_score_the_objects_own_points(detector):
    view = GeneratorView(PartnerPriorGenerator())
    np.testing.assert_allclose(view.prior_factors[0], [2.0, 0.5, 1.0])
    gt = view.annotations(PartnerPriorGenerator().load_annotations(0))
    np.testing.assert_allclose(gt.scales, [[1.0, 1.0, 1.0]])  # factors of the points ADD scores
    # The true pose, detected at 0.3: no error, as without any prior.
    result = evaluate(detector, PartnerPriorGenerator())
    assert result["overall"]["ADD"] == 1.0 and result["overall"]["mean_ADD_error"] == pytest.approx(0.0, abs=1e-9)
    # A prior equal to the points' extent leaves every factor as it is.
    same = PartnerPriorGenerator()
    same.PRIOR = np.full(3, 40.0)
    assert GeneratorView(same).prior_factors == {}
    assert GeneratorView(same).to_point_factors([0], np.array([[1.5, 1.0, 1.0]])).tolist() == [[1.5, 1.0, 1.0]]
