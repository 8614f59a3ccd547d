"""Size error and volume ratio of a predicted scale (ePose's scale subnet), by hand."""

import math

import numpy as np
import pytest

from eval.aggregate import ClassMatches, aggregate, size_errors
from eval.detections import Detections


def test_size_error_is_the_mean_relative_axis_error_in_percent_and_the_volume_ratio_its_product():
    error, ratio = size_errors([[1.1, 0.9, 1.0], [0.5, 0.5, 0.5]], [[1.0, 1.0, 1.0], [1.0, 0.5, 0.25]])
    np.testing.assert_allclose(error, [(10 + 10 + 0) / 3, (50 + 0 + 100) / 3])
    np.testing.assert_allclose(ratio, [1.1 * 0.9, 0.125 / 0.125])


def test_a_negative_predicted_factor_is_a_mirror_and_its_extent_its_magnitude():
    # (-1, -1, 1) is a half turn about z: the true size, seen with another rotation.
    error, ratio = size_errors([[-1.0, -1.0, 1.0], [-1.0, 0.5, 1.0]], [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(error, [0.0, (0 + 50 + 0) / 3])
    np.testing.assert_allclose(ratio, [1.0, 0.5])


def _detections(labels, scalings):
    count = len(labels)
    return Detections(boxes=np.zeros((count, 4)), scores=np.ones(count), labels=np.asarray(labels),
                      axis_angle=np.zeros((count, 3)), translations=np.zeros((count, 3)),
                      scalings=None if scalings is None else np.asarray(scalings, dtype=np.float64))


def test_detection_sizes_are_the_class_prior_times_the_factors_magnitude():
    priors = [[4.0, 2.0, 1.5], [10.0, 3.0, 3.5]]
    sizes = _detections([1, 0], [[-0.5, 1.0, 2.0], [1.0, -1.0, 1.0]]).sizes(priors)
    np.testing.assert_allclose(sizes, [[5.0, 3.0, 7.0], [4.0, 2.0, 1.5]])
    np.testing.assert_allclose(_detections([1, 1], None).sizes(priors), [[10.0, 3.0, 3.5]] * 2)


def test_size_errors_refuse_bad_shapes_and_non_positive_true_sizes():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        size_errors([[1.0, 1.0]], [[1.0, 1.0]])
    with pytest.raises(ValueError, match="> 0"):
        size_errors([[1.0, 1.0, 1.0]], [[1.0, 0.0, 1.0]])


def _matches(size_error=(), volume_ratio=()):
    return ClassMatches(2, scores=[0.9, 0.8], true_positives=[True, True], add=[1.0, 2.0], add_s=[1.0, 2.0],
                        rotation_error=[1.0, 1.0], translation_error=[1.0, 1.0], projection_error=[1.0, 1.0],
                        size_error=size_error, volume_ratio=volume_ratio)


def test_aggregate_reports_the_mean_size_error_and_volume_ratio_and_nan_without_a_scale():
    with_scale = aggregate({0: _matches([10.0, 30.0], [0.5, 1.5])}, {0: 100.0}, {0: False})
    assert with_scale["overall"]["mean_size_error_percent"] == pytest.approx(20.0)
    assert with_scale["overall"]["mean_volume_ratio"] == pytest.approx(1.0)
    without = aggregate({0: _matches()}, {0: 100.0}, {0: False})
    assert math.isnan(without["overall"]["mean_size_error_percent"])


def test_the_median_volume_ratio_shows_a_collapse_that_a_few_outliers_hide_from_the_mean():
    # Four of five instances shrink to a twentieth of their volume, one grows fifty-fold.
    ratios = [0.05, 0.04, 0.06, 0.05, 50.0]
    matches = ClassMatches(5, scores=[0.9] * 5, true_positives=[True] * 5, add=[1.0] * 5, add_s=[1.0] * 5,
                           rotation_error=[1.0] * 5, translation_error=[1.0, 2.0, 3.0, 4.0, 100.0],
                           projection_error=[1.0] * 5, size_error=[60.0] * 5, volume_ratio=ratios,
                           symmetric=[True, True, True, False, False])
    overall = aggregate({0: matches}, {0: 100.0}, {0: False})["overall"]
    assert overall["mean_volume_ratio"] == pytest.approx(10.04)
    assert overall["median_volume_ratio"] == pytest.approx(0.05)
    assert overall["median_volume_ratio_symmetric"] == pytest.approx(0.05)
    assert overall["median_volume_ratio_asymmetric"] == pytest.approx(25.025)
    assert overall["median_translation_error"] == pytest.approx(3.0)
    empty = aggregate({0: _matches()}, {0: 100.0}, {0: False})["overall"]
    assert math.isnan(empty["median_volume_ratio"]) and math.isnan(empty["median_size_error_percent"])


def test_class_matches_refuse_size_figures_that_do_not_match_the_detections():
    with pytest.raises(ValueError, match="size_error must have one value per matched detection"):
        _matches([10.0], [1.0])


def test_the_volume_ratio_is_split_by_each_instances_symmetry_and_aggregated_per_group():
    from eval.evaluate import _ClassAccumulator

    camera = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    pose = dict(pred_axis_angle=[np.zeros(3)] * 3, pred_t=[np.array([0.0, 0.0, 1000.0])] * 3,
                gt_axis_angle=[np.zeros(3)] * 3, gt_t=[np.array([0.0, 0.0, 1000.0])] * 3, camera=[camera] * 3)
    accumulator = _ClassAccumulator(num_annotations=3, scores=[np.array([0.9, 0.8, 0.7])],
                                    true_positives=[np.ones(3, dtype=bool)],
                                    pred_scale=[np.full(3, 0.5), np.ones(3), np.full(3, 2.0)],
                                    gt_scale=[np.ones(3)] * 3, gt_symmetric=[True, False, False], **pose)
    points = np.array([[-10.0, -10.0, -10.0], [10.0, 10.0, 10.0]])
    matches = accumulator.matches(points, has_pred_scale=True, has_gt_scale=True)
    np.testing.assert_allclose(matches.volume_ratio_symmetric, [0.125])  # half of each axis
    np.testing.assert_allclose(matches.volume_ratio_asymmetric, [1.0, 8.0])
    overall = aggregate({0: matches}, {0: 34.6}, {0: False})["overall"]
    assert overall["mean_volume_ratio_symmetric"] == pytest.approx(0.125)
    assert overall["mean_volume_ratio_asymmetric"] == pytest.approx(4.5)
    # Without a predicted scale neither group has a ratio.
    unscaled = _ClassAccumulator(num_annotations=3, scores=[np.array([0.9, 0.8, 0.7])],
                                 true_positives=[np.ones(3, dtype=bool)], pred_scale=[np.ones(3)] * 3,
                                 gt_scale=[np.ones(3)] * 3, gt_symmetric=[True, False, False], **pose)
    plain = unscaled.matches(points, has_pred_scale=False, has_gt_scale=False)
    assert plain.volume_ratio_symmetric.size == plain.volume_ratio_asymmetric.size == 0


def test_class_matches_refuse_symmetry_flags_that_do_not_match_the_detections():
    with pytest.raises(ValueError, match=r"symmetric must have one value per matched detection \(2\) or none, got 1"):
        ClassMatches(2, scores=[0.9, 0.8], true_positives=[True, True], add=[1.0, 2.0], add_s=[1.0, 2.0],
                     rotation_error=[1.0, 1.0], translation_error=[1.0, 1.0], projection_error=[1.0, 1.0],
                     size_error=[1.0, 1.0], volume_ratio=[1.0, 1.0], symmetric=[True])
