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


def test_class_matches_refuse_size_figures_that_do_not_match_the_detections():
    with pytest.raises(ValueError, match="size_error must have one value per matched detection"):
        _matches([10.0], [1.0])
