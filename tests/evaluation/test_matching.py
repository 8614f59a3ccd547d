"""Matching by 2D IoU, average precision and aggregation: hand-computed cases."""

import math

import numpy as np
import pytest

from eval.aggregate import ClassMatches, Thresholds, aggregate
from eval.matching import average_precision, box_iou, compute_ap, false_positive_kinds, match_detections


def test_box_iou_hand_values():
    # Inclusive pixel corners (the original): 10 x 10 boxes sharing 5 x 10 pixels.
    assert box_iou([[0, 0, 9, 9]], [[5, 0, 14, 9]], pixel_offset=1.0)[0, 0] == pytest.approx(50 / 150)
    assert box_iou([[0, 0, 10, 10]], [[5, 0, 15, 10]], pixel_offset=0.0)[0, 0] == pytest.approx(1 / 3)
    iou = box_iou([[0, 0, 9, 9], [100, 100, 109, 109]], [[0, 0, 9, 9], [0, 0, 4, 9], [50, 50, 60, 60]], pixel_offset=1.0)
    np.testing.assert_allclose(iou, [[1.0, 0.5, 0.0], [0.0, 0.0, 0.0]])
    assert box_iou(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)


def test_no_detections_and_no_annotations():
    empty = match_detections(np.zeros((0, 4)), np.zeros(0), [[0, 0, 9, 9]])
    assert empty.gt_index.shape == (0,)
    unmatched = match_detections([[0, 0, 9, 9], [5, 5, 20, 20]], [0.9, 0.8], np.zeros((0, 4)))
    np.testing.assert_array_equal(unmatched.gt_index, [-1, -1])
    assert not unmatched.true_positives.any()
    # No annotations: AP is 0 (as the original); no detections: AP 0 too.
    assert average_precision([0.9, 0.8], [False, False], 0) == 0.0
    assert average_precision([], [], 3) == 0.0


def test_duplicate_detections_only_the_best_scoring_one_matches():
    gt = [[10, 10, 49, 49]]
    # Given in increasing score: the matching visits by score, the result keeps the given order.
    found = match_detections([[10, 10, 49, 49], [11, 10, 49, 49]], [0.3, 0.9], gt)
    np.testing.assert_array_equal(found.gt_index, [-1, 0])
    np.testing.assert_allclose(found.iou, [1.0, 39 * 40 / 1600])
    # Precision 1 at recall 1, then 0.5: AP 1.
    assert average_precision([0.3, 0.9], found.true_positives, 1) == pytest.approx(1.0)


def test_false_positives_are_told_apart_as_duplicate_mislocated_or_background():
    gt = [[0, 0, 99, 99]]
    dets = [[0, 0, 99, 99],      # the match
            [5, 0, 104, 99],     # the same object again (IoU 0.9 with a taken annotation)
            [50, 0, 149, 99],    # IoU 1/3: a misplaced box
            [300, 300, 399, 399]]  # nothing there
    for strategy in ("original", "unassigned"):
        found = match_detections(dets, [0.9, 0.8, 0.7, 0.6], gt, strategy=strategy)
        np.testing.assert_allclose(found.max_iou, [1.0, 95 * 100 / 10500, 1 / 3, 0.0])
        kinds = false_positive_kinds(found, iou_threshold=0.5)
        assert kinds.tolist() == ["", "duplicate", "mislocated", "background"]
    # A lower bar for the background, and no annotations at all.
    assert false_positive_kinds(match_detections(dets, [0.9, 0.8, 0.7, 0.6], gt), 0.5, background_iou=0.5
                                ).tolist() == ["", "duplicate", "background", "background"]
    assert false_positive_kinds(match_detections(dets[:2], [0.9, 0.8], []), 0.5).tolist() == ["background"] * 2


def test_aggregate_counts_false_positives_by_kind_over_classes_and_only_where_known():
    kinds = ["", "duplicate", "background"]
    c0 = ClassMatches(1, scores=[0.9, 0.8, 0.7], true_positives=[True, False, False], add=[1.0], add_s=[1.0],
                      rotation_error=[1.0], translation_error=[1.0], projection_error=[1.0],
                      false_positive_kinds=kinds)
    empty = ClassMatches(0, scores=[0.5], true_positives=[False], false_positive_kinds=["background"])
    result = aggregate({0: c0, 3: empty}, {0: 100.0, 3: 10.0}, {})
    assert result["per_class"][0]["false_positives_duplicate"] == 1
    overall = result["overall"]
    assert (overall["false_positives_duplicate"], overall["false_positives_mislocated"],
            overall["false_positives_background"]) == (1, 0, 2)
    # Kinds not given: no counts, rather than counts of zero.
    unknown = ClassMatches(1, scores=[0.9, 0.8], true_positives=[True, False], add=[1.0], add_s=[1.0],
                           rotation_error=[1.0], translation_error=[1.0], projection_error=[1.0])
    assert "false_positives_duplicate" not in aggregate({0: unknown}, {0: 100.0}, {})["overall"]
    with pytest.raises(ValueError, match="one entry per detection"):
        ClassMatches(0, scores=[0.5], true_positives=[False], false_positive_kinds=["", "background"])
    with pytest.raises(ValueError, match="one of"):
        ClassMatches(0, scores=[0.5], true_positives=[False], false_positive_kinds=["ghost"])


def test_iou_threshold_is_inclusive_and_below_it_is_a_false_positive():
    gt = [[0, 0, 9, 9]]
    half = [[0, 0, 4, 9]]  # IoU exactly 0.5
    assert match_detections(half, [0.5], gt, iou_threshold=0.5).gt_index[0] == 0
    assert match_detections(half, [0.5], gt, iou_threshold=0.51).gt_index[0] == -1


def test_original_strategy_vs_unassigned():
    gts = [[0, 0, 99, 99], [30, 0, 129, 99]]
    dets = [[0, 0, 99, 99], [10, 0, 109, 99]]  # the second overlaps gt 0 best (0.82), gt 1 by 0.67
    original = match_detections(dets, [0.9, 0.8], gts, strategy="original")
    np.testing.assert_array_equal(original.gt_index, [0, -1])
    coco = match_detections(dets, [0.9, 0.8], gts, strategy="unassigned")
    np.testing.assert_array_equal(coco.gt_index, [0, 1])
    with pytest.raises(ValueError, match="strategy must be one of"):
        match_detections(dets, [0.9, 0.8], gts, strategy="hungarian")


def test_average_precision_hand_value():
    # Sorted: TP, FP, TP with 2 annotations -> recall .5 .5 1, precision 1 .5 2/3.
    ap = average_precision([0.7, 0.9, 0.8], [True, True, False], 2)
    assert ap == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)
    # Missed annotations cap the recall: one TP of 4 annotations.
    assert average_precision([0.9], [True], 4) == pytest.approx(0.25)
    assert compute_ap([], []) == 0.0


def test_matching_bad_inputs():
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        match_detections([[0, 0, 1]], [0.5], [[0, 0, 1, 1]])
    with pytest.raises(ValueError, match="one score per detection"):
        match_detections([[0, 0, 1, 1]], [0.5, 0.4], [[0, 0, 1, 1]])
    with pytest.raises(ValueError, match="cannot exceed"):
        average_precision([0.9, 0.8], [True, True], 1)


def make_class(num_annotations, add, add_s, rot, trans, proj, extra_false=0):
    matched = len(add)
    scores = np.concatenate([np.linspace(0.9, 0.5, matched), np.full(extra_false, 0.1)])
    hits = np.concatenate([np.ones(matched, bool), np.zeros(extra_false, bool)])
    return ClassMatches(num_annotations, scores, hits, add=add, add_s=add_s, rotation_error=rot,
                        translation_error=trans, projection_error=proj)


def test_aggregate_hand_computed_metrics():
    # Class 0 (not symmetric, diameter 100 -> bound 10): 3 matches of 4 annotations.
    c0 = make_class(4, add=[0.0, 5.0, 20.0], add_s=[0.0, 2.0, 4.0], rot=[1.0, 4.0, 10.0],
                    trans=[10.0, 60.0, 20.0], proj=[1.0, 6.0, 2.0], extra_false=1)
    # Class 1 (symmetric, diameter 50 -> bound 5): 2 matches of 2 annotations.
    c1 = make_class(2, add=[30.0, 40.0], add_s=[1.0, 10.0], rot=[90.0, 3.0], trans=[1.0, 2.0],
                    proj=[30.0, 3.0])
    result = aggregate({0: c0, 1: c1}, {0: 100.0, 1: 50.0}, {1: True}, Thresholds(), {0: "a", 1: "b"})
    a, b = result["per_class"][0], result["per_class"][1]
    assert a["name"] == "a" and a["num_annotations"] == 4 and a["num_matched"] == 3
    assert a["ADD"] == pytest.approx(2 / 4)  # 0 and 5 <= 10
    assert a["ADD-S"] == pytest.approx(3 / 4)
    assert a["ADD(-S)"] == a["ADD"]
    assert a["5cm_5deg"] == pytest.approx(1 / 4)  # only (10 mm, 1 deg)
    assert a["2D_projection"] == pytest.approx(2 / 4)
    assert a["mean_translation_error"] == pytest.approx(30.0)
    assert a["std_translation_error"] == pytest.approx(np.std([10.0, 60.0, 20.0]))
    assert a["mean_ADD(-S)_error"] == pytest.approx(25 / 3)
    # AUC of ADD(-S) over 0..10: mean of max(0, 1 - e/10) with the miss as 0.
    assert a["AUC_ADD(-S)"] == pytest.approx((1.0 + 0.5 + 0.0 + 0.0) / 4)
    # AUC of ADD-S up to 100 mm.
    assert a["AUC_ADD-S"] == pytest.approx((1.0 + 0.98 + 0.96 + 0.0) / 4)
    assert a["mAP"] == pytest.approx(0.75)  # 3 TPs first (precision 1 to recall .75), FP last
    assert b["ADD"] == 0.0 and b["ADD-S"] == pytest.approx(0.5) and b["ADD(-S)"] == pytest.approx(0.5)
    assert b["mean_ADD(-S)_error"] == pytest.approx(5.5)
    overall = result["overall"]
    assert overall["ADD(-S)"] == pytest.approx((0.5 + 0.5) / 2)
    assert overall["ADD"] == pytest.approx((0.5 + 0.0) / 2)
    assert overall["num_annotations"] == 6 and overall["num_matched"] == 5
    weighted = aggregate({0: c0, 1: c1}, {0: 100.0, 1: 50.0}, {1: True}, average="instance")
    assert weighted["overall"]["ADD"] == pytest.approx((0.5 * 4 + 0.0 * 2) / 6)
    # Curves: accuracy at the last threshold equals the accuracy.
    curve = result["curves"]["ADD(-S)"]
    assert curve["thresholds"][-1] == pytest.approx(0.1)
    assert curve[0][-1] == pytest.approx(a["ADD(-S)"]) and curve[0][0] == pytest.approx(0.25)
    assert curve["overall"][-1] == pytest.approx(overall["ADD(-S)"])
    assert result["curves"]["ADD-S"]["thresholds"][-1] == pytest.approx(100.0)


def test_aggregate_skips_classes_without_annotations():
    c0 = make_class(2, add=[1.0], add_s=[1.0], rot=[1.0], trans=[1.0], proj=[1.0])
    empty = ClassMatches(0, scores=[0.8], true_positives=[False])
    result = aggregate({0: c0, 3: empty}, {0: 100.0, 3: 10.0}, {})
    assert result["per_class"][3]["mAP"] == 0.0 and "ADD" not in result["per_class"][3]
    assert result["overall"]["ADD"] == pytest.approx(0.5)
    assert result["overall"]["num_detections"] == 2
    nothing = aggregate({3: empty}, {3: 10.0}, {})
    assert math.isnan(nothing["overall"]["ADD(-S)"])
    # Annotations but no match: accuracies 0, error statistics undefined.
    missed = aggregate({0: ClassMatches(3)}, {0: 10.0}, {})
    assert missed["overall"]["ADD(-S)"] == 0.0 and math.isnan(missed["overall"]["mean_ADD_error"])


def test_thresholds_for_units_and_bad_aggregate_inputs():
    assert Thresholds.for_units(1000.0).translation == pytest.approx(50.0)
    assert Thresholds.for_units(1.0).auc_max_distance == pytest.approx(0.1)
    with pytest.raises(ValueError, match="pixels must be a finite number > 0"):
        Thresholds(pixels=0)
    with pytest.raises(ValueError, match="one value per matched detection"):
        ClassMatches(2, scores=[0.9], true_positives=[True], add=[1.0, 2.0])
    with pytest.raises(ValueError, match="positive diameter for class 0"):
        aggregate({0: ClassMatches(1)}, {}, {})
    with pytest.raises(ValueError, match="average must be one of"):
        aggregate({0: ClassMatches(1)}, {0: 1.0}, {}, average="median")
