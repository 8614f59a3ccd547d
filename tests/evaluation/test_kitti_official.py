"""KITTI AP as the official devkit computes it: hand-computed cases, label files, the CLI.

Boxes are hand-placed so that each detection overlaps only the box it is
meant for (IoU 1 there, 0 elsewhere) in 2D, BEV and 3D alike; every
expected value is worked out in the comment beside it from the devkit's
rules (``eval/kitti.py``'s module docstring).
"""

import json
import math
import random

import numpy as np
import pytest

from eval import kitti
from generators.kitti import stack_objects

DIMENSIONS = {"Car": (1.5, 1.6, 4.0), "Van": (2.0, 1.9, 4.8), "Truck": (3.0, 2.5, 9.0),
              "Pedestrian": (1.75, 0.6, 0.8), "Person_sitting": (1.2, 0.6, 0.8), "Cyclist": (1.7, 0.6, 1.8)}


def obj(name, slot, score=None, height=60.0, alpha=0.0, truncated=0.0, occluded=0, shift=0.0, size_of=None):
    """One object at place ``slot``: a 50 px wide 2D box at x = 60 slot px, a 3D box at x = 10 slot m.

    The 3D box's length runs along the camera's x axis (rotation_y 0), its
    dimensions those of class ``size_of`` (default ``name``). ``shift``
    moves the 2D box by that many pixels and the 3D box by as many
    decimetres along x, to make a detection overlap its box less. DontCare
    gets the devkit's placeholder 3D box.
    """
    h, w, l = DIMENSIONS.get(size_of or name, (-1.0, -1.0, -1.0))
    x1 = 60.0 * slot + shift
    location = [-30.0 + 10.0 * slot + shift / 10, 1.6, 30.0] if name != "DontCare" else [-1000.0] * 3
    return {"name": name, "truncated": truncated, "occluded": occluded, "alpha": alpha,
            "bbox": [x1, 100.0, x1 + 50.0, 100.0 + height], "dimensions": [h, w, l], "location": location,
            "rotation_y": 0.0 if name != "DontCare" else -10.0, "score": 1.0 if score is None else score}


def image(*objects):
    return stack_objects(list(objects))


def ap(result, name, metric, kind, difficulty="easy"):
    return result["ap"][kitti.result_key(name, metric, kind, difficulty)]


# === The devkit's score thresholds, curve and averages ===

def test_score_thresholds_follow_the_recall_ladder():
    # 3 boxes, 2 found: recall 1/3 and 2/3, each nearer its step than the next is: both kept.
    assert kitti.score_thresholds([0.8, 0.9], 3) == [0.9, 0.8]
    # 97 boxes, 10 found (scores 10..1): the i-th (0-based) gives recall (i + 1) / 97 and is
    # skipped when (i + 2) / 97 is nearer the step k / 40, i.e. 40 i + 60 < 97 k:
    # kept i = 0 (60 < 0 no), 1 (100 < 97 no), 4 (220 < 194 no), 6 (300 < 291 no) and the last.
    # (97 makes no step an exact tie, which floating point would decide, as in the devkit.)
    assert kitti.score_thresholds(range(10, 0, -1), 97) == [10, 9, 6, 4, 1]
    # 80 boxes, all found: i = 0, then every other one (recall k / 40), 41 in all.
    kept = kitti.score_thresholds(range(80, 0, -1), 80)
    assert kept == [80] + list(range(79, 0, -2)) and len(kept) == 41
    # 40 boxes, all found: every score kept, 40 thresholds for 41 positions.
    assert kitti.score_thresholds(range(40, 0, -1), 40) == list(range(40, 0, -1))
    assert kitti.score_thresholds([], 5) == []


def test_curve_is_the_max_over_later_positions_and_the_averages_pick_positions():
    curve = kitti.sampled_curve([0.5, 2 / 3, 0.25])
    np.testing.assert_allclose(curve[:4], [2 / 3, 2 / 3, 0.25, 0.0])
    assert curve.shape == (41,) and not curve[3:].any()
    values = kitti.average_precisions(curve)
    assert values["AP40"] == pytest.approx((2 / 3 + 0.25) / 40 * 100)  # positions 1 and 2
    assert values["AP11"] == pytest.approx(2 / 3 / 11 * 100)  # position 0 only (then 4, 8, ...)
    with pytest.raises(ValueError, match="41 points, got 11"):
        kitti.average_precisions(np.ones(11))


# === Fewer than 40 boxes: the devkit's position mapping ===

def test_three_cars_two_found_one_false_positive_in_every_metric():
    ground_truth = [image(obj("Car", 0, alpha=0.2), obj("Car", 1)), image(obj("Car", 0, alpha=-1.0))]
    detections = [
        image(obj("Car", 0, 0.9, alpha=0.2), obj("Car", 5, 0.95, alpha=2.0)),  # a hit, a false positive
        image(obj("Car", 0, 0.8, alpha=-1.0 + math.pi / 2)),  # a hit 90 degrees off in alpha
    ]
    result = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",))
    assert result["num_ground_truth"]["Car"] == {"easy": 3, "moderate": 3, "hard": 3}
    # Thresholds 0.9 and 0.8: precision 1/2 then 2/3 -> curve (2/3, 2/3, 0, ...).
    for metric in kitti.BOX_METRICS:
        np.testing.assert_allclose(result["curves"]["Car"][metric]["moderate"][:3], [2 / 3, 2 / 3, 0])
        assert ap(result, "Car", metric, "AP40", "moderate") == pytest.approx(2 / 3 / 40 * 100)  # 1.67
        assert ap(result, "Car", metric, "AP11", "moderate") == pytest.approx(2 / 3 / 11 * 100)  # 6.06
    # AOS: at 0.9 (1 + cos 0) / 2 over TP + FP = 2 -> 1/2; at 0.8 (1 + 0.5) / 3 -> 1/2.
    np.testing.assert_allclose(result["curves"]["Car"]["AOS"]["hard"][:3], [0.5, 0.5, 0])
    assert ap(result, "Car", "AOS", "AP40", "hard") == pytest.approx(0.5 / 40 * 100)
    assert ap(result, "Car", "AOS", "AP11", "hard") == pytest.approx(0.5 / 11 * 100)
    assert result["ap_3d"]["Car"]["easy"] == pytest.approx(2 / 3 / 40 * 100)


def test_no_ground_truth_is_nan_and_no_detection_is_zero():
    ground_truth = [image(obj("Car", 0), obj("Pedestrian", 2))]
    result = kitti.evaluate_kitti([image(obj("Car", 0, 0.5))], ground_truth)
    assert math.isnan(ap(result, "Cyclist", "3D", "AP11"))  # no cyclist at all
    assert ap(result, "Pedestrian", "3D", "AP11") == 0.0  # a pedestrian, never detected
    assert result["mean_ap_3d"]["easy"] == 0.0  # Car (one box: position 0 only) and Pedestrian


# === 40 boxes and more ===

def _cars(count, per_image=10):
    """``count`` easy cars, ``per_image`` an image, in slots 0, 1, ..."""
    return [image(*(obj("Car", s) for s in range(min(per_image, count - start))))
            for start in range(0, count, per_image)]


def _found(ground_truth, scores, alphas=None):
    """Each car detected exactly, with the given scores (image by image, slot by slot)."""
    out, index = [], 0
    for objects in ground_truth:
        found = []
        for slot in range(len(objects["name"])):
            alpha = 0.0 if alphas is None else alphas[index]
            found.append(obj("Car", slot, scores[index], alpha=alpha))
            index += 1
        out.append(found)
    return out


def test_forty_cars_all_found_lose_the_last_position():
    ground_truth = _cars(40)
    detections = [image(*d) for d in _found(ground_truth, np.linspace(1.0, 0.61, 40))]
    result = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",))
    # 40 thresholds fill positions 0..39 with precision 1; position 40 stays 0.
    assert ap(result, "Car", "3D", "AP40") == pytest.approx(39 / 40 * 100)
    assert ap(result, "Car", "2D", "AP11") == pytest.approx(10 / 11 * 100)


def test_eighty_cars_and_a_false_positive_below_the_fortieth():
    ground_truth = _cars(80)
    scores = np.linspace(1.0, 0.21, 80)
    found = _found(ground_truth, scores)
    found[0].append(obj("Car", 12, (scores[39] + scores[40]) / 2))  # a false positive
    result = kitti.evaluate_kitti([image(*d) for d in found], ground_truth, classes=("Car",))
    # Thresholds: the 1st, 2nd, 4th, ..., 80th found (position j holds 2 j of them for j >= 1).
    # Up to 40 found (j <= 20) precision is 1; then 2 j / (2 j + 1), rising to 80 / 81, so
    # the max over later positions makes 21..40 equal 80 / 81.
    curve = result["curves"]["Car"]["BEV"]["moderate"]
    np.testing.assert_allclose(curve, [1.0] * 21 + [80 / 81] * 20)
    assert ap(result, "Car", "BEV", "AP40", "moderate") == pytest.approx((20 + 20 * 80 / 81) / 40 * 100)
    assert ap(result, "Car", "3D", "AP11", "hard") == pytest.approx((6 + 5 * 80 / 81) / 11 * 100)


def test_aos_with_known_orientation_errors():
    ground_truth = _cars(80)
    # The 40 best exact in alpha, the other 40 off by 90 degrees: similarity 1/2 each.
    alphas = [0.0] * 40 + [math.pi / 2] * 40
    detections = [image(*d) for d in _found(ground_truth, np.linspace(1.0, 0.21, 80), alphas)]
    result = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",))
    # Position j >= 1 holds 2 j detections, all true: similarity (min(2 j, 40) + max(2 j - 40, 0) / 2) / (2 j).
    expected = [1.0] + [(min(2 * j, 40) + max(2 * j - 40, 0) / 2) / (2 * j) for j in range(1, 41)]
    np.testing.assert_allclose(result["curves"]["Car"]["AOS"]["easy"], expected)
    assert ap(result, "Car", "AOS", "AP40") == pytest.approx(sum(expected[1:]) / 40 * 100)
    assert ap(result, "Car", "AOS", "AP11") == pytest.approx(sum(expected[::4]) / 11 * 100)
    assert ap(result, "Car", "2D", "AP40") == pytest.approx(100.0)
    # One alpha of -10 (the devkit's "none") anywhere switches AOS off.
    detections[3]["alpha"][0] = -10.0
    result = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",))
    assert math.isnan(ap(result, "Car", "AOS", "AP40")) and ap(result, "Car", "2D", "AP40") == 100.0


# === What is ignored ===

def test_neighbouring_class_other_class_and_dontcare():
    ground_truth = [image(obj("Car", 0), obj("Van", 1), obj("Truck", 2), obj("DontCare", 3, height=80.0),
                          obj("Person_sitting", 4), obj("Pedestrian", 5))]
    detections = [image(
        obj("Car", 0, 0.5),  # the car
        obj("Car", 1, 0.9, size_of="Van"),  # on the van: ignored
        obj("Car", 2, 0.7),  # on the truck: a false positive
        obj("Car", 3, 0.8),  # inside the DontCare region (2D); its placeholder 3D box takes nothing
        obj("Pedestrian", 4, 0.6, size_of="Person_sitting"),  # on the sitting person: ignored
        obj("Pedestrian", 5, 0.4),  # the pedestrian
    )]
    result = kitti.evaluate_kitti(detections, ground_truth, classes=("Car", "Pedestrian"))
    assert result["num_ground_truth"]["Car"]["easy"] == 1
    # One car: one threshold (0.5), at position 0 only (AP|R11 = precision / 11).
    # 2D: TP 1, FP 1 (the truck's) -> 1/2; BEV and 3D: the DontCare one is a FP too -> 1/3.
    assert ap(result, "Car", "2D", "AP11") == pytest.approx(1 / 2 / 11 * 100)
    assert ap(result, "Car", "BEV", "AP11") == pytest.approx(1 / 3 / 11 * 100)
    assert ap(result, "Car", "3D", "AP11") == pytest.approx(1 / 3 / 11 * 100)
    assert ap(result, "Car", "3D", "AP40") == 0.0
    assert ap(result, "Pedestrian", "3D", "AP11") == pytest.approx(100 / 11)  # no false positive


def test_minimum_height_occlusion_and_truncation_per_difficulty():
    ground_truth = [image(
        obj("Car", 0, height=40.0),  # at most 40 px: not easy (the devkit's <=), moderate
        obj("Car", 1, height=41.0),  # easy
        obj("Car", 2, occluded=1),  # moderate
        obj("Car", 3, truncated=0.4),  # hard
        obj("Car", 4, occluded=3),  # none
    )]
    detections = [image(
        obj("Car", 0, 0.9, height=40.0), obj("Car", 1, 0.8, height=41.0), obj("Car", 2, 0.7), obj("Car", 3, 0.6),
        obj("Car", 4, 0.65),
        obj("Car", 7, 0.95, height=39.9),  # a false positive 39 whole pixels high: ignored in easy only
    )]
    result = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",))
    assert result["num_ground_truth"]["Car"] == {"easy": 1, "moderate": 3, "hard": 4}
    # easy: one box (0.8); the others' detections are taken by ignored boxes, the low one ignored.
    assert ap(result, "Car", "2D", "AP11", "easy") == pytest.approx(100 / 11)
    # moderate: thresholds 0.9, 0.8, 0.7 with the false positive: 1/2, 2/3, 3/4 -> 3/4 at 0..2.
    assert ap(result, "Car", "3D", "AP11", "moderate") == pytest.approx(0.75 / 11 * 100)
    assert ap(result, "Car", "3D", "AP40", "moderate") == pytest.approx(0.75 * 2 / 40 * 100)
    # hard: 0.9 .. 0.6: 1/2, 2/3, 3/4, 4/5 -> 4/5 at 0..3.
    assert ap(result, "Car", "BEV", "AP40", "hard") == pytest.approx(0.8 * 3 / 40 * 100)


def test_metrics_the_detections_do_not_carry_are_not_evaluated():
    ground_truth = [image(obj("Car", 0))]
    bev_only = obj("Car", 0, 0.9)
    bev_only["location"][1], bev_only["dimensions"][0] = -1000.0, -1.0  # no height: BEV, not 3D
    result = kitti.evaluate_kitti([image(bev_only)], ground_truth, classes=("Car",))
    assert result["evaluated"]["Car"] == {"2D": True, "BEV": True, "3D": False, "AOS": True}
    assert math.isnan(ap(result, "Car", "3D", "AP11")) and ap(result, "Car", "BEV", "AP11") == pytest.approx(100 / 11)
    no_box = obj("Car", 0, 0.9)
    no_box["bbox"] = [-1.0] * 4  # no 2D box: no 2D, no AOS, and 0 px high, so ignored everywhere
    result = kitti.evaluate_kitti([image(no_box)], ground_truth, classes=("Car",))
    assert result["evaluated"]["Car"] == {"2D": False, "BEV": True, "3D": True, "AOS": False}
    assert math.isnan(ap(result, "Car", "AOS", "AP40")) and ap(result, "Car", "3D", "AP11") == 0.0


def test_loose_overlaps_lower_bev_and_3d_only():
    ground_truth = [image(obj("Car", 0), obj("Car", 2))]
    # 4 dm along a 4 m car: BEV and 3D IoU 3.6 / 4.4 = 0.82, 2D (4 px of 50) 46 / 54 = 0.85;
    # 10 dm: 3 / 5 = 0.6 and 40 / 60 = 0.67.
    detections = [image(obj("Car", 0, 0.9, shift=4.0), obj("Car", 2, 0.8, shift=10.0))]
    standard = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",))
    loose = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",), min_overlaps="loose")
    # standard: 1 of 2 found at 0.9 -> curve (1, 0, ...); loose: both in BEV / 3D -> (1, 1, 0, ...).
    assert ap(standard, "Car", "3D", "AP40") == 0.0 and ap(loose, "Car", "3D", "AP40") == pytest.approx(2.5)
    assert ap(loose, "Car", "BEV", "AP40") == pytest.approx(2.5)
    assert ap(loose, "Car", "2D", "AP40") == 0.0  # 2D keeps 0.7
    assert loose["min_overlaps"] == {"2D": {"Car": 0.7}, "BEV": {"Car": 0.5}, "3D": {"Car": 0.5}}
    assert kitti.MIN_OVERLAPS["loose"]["3D"] == {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}
    custom = kitti.evaluate_kitti(detections, ground_truth, classes=("Car",), min_overlaps={"3D": {"Car": 0.4}})
    assert ap(custom, "Car", "3D", "AP40") == pytest.approx(2.5) and ap(custom, "Car", "BEV", "AP40") == 0.0
    with pytest.raises(ValueError, match="Unknown overlap set 'easy'"):
        kitti.evaluate_kitti(detections, ground_truth, min_overlaps="easy")


def test_overlaps_of_hand_made_boxes():
    box = kitti.kitti_boxes(image(obj("Car", 0)))[0]  # 4 m long along x, 1.6 m wide, 1.5 m high
    moved = box + [1.0, 0, 0, 0, 0, 0, 0]  # 1 m along its length: 3 / 5 shared
    assert kitti.bev_overlap(box, moved) == pytest.approx(0.6)
    assert kitti.box3d_overlap(box, moved) == pytest.approx(0.6)
    lifted = box + [0, -0.75, 0, 0, 0, 0, 0]  # half the height: same footprint
    assert kitti.bev_overlap(box, lifted) == pytest.approx(1.0)
    assert kitti.box3d_overlap(box, lifted) == pytest.approx(1 / 3)
    assert kitti.box3d_overlap(box, lifted, over="detection") == pytest.approx(1 / 2)
    far = box + [20.0, 0, 0, 0, 0, 0, 0]
    np.testing.assert_allclose(kitti.box3d_iou_matrix([box], [moved, far]), [[0.6, 0.0]])
    np.testing.assert_allclose(
        kitti.image_overlaps([[0, 0, 10, 10]], [[5, 0, 15, 10], [0, 0, 5, 5], [20, 20, 30, 30]]),
        [[1 / 3, 1 / 4, 0.0]])
    np.testing.assert_allclose(kitti.image_overlaps([[0, 0, 10, 10]], [[5, 0, 15, 10]], over="detection"), [[0.5]])


# === Label files ===

def test_label_files_round_trip(tmp_path):
    detections = image(obj("Car", 0, 0.123456789, alpha=-1.25), obj("Pedestrian", 3, 1e-7, truncated=0.3))
    paths = kitti.write_label_folder(tmp_path / "data", {7: detections, 8: stack_objects([])})
    assert [p.name for p in paths] == ["000007.txt", "000008.txt"] and paths[1].read_text() == ""
    first = paths[0].read_text().splitlines()[0].split()
    assert len(first) == 16 and first[0] == "Car" and first[2] == "0" and first[15] == "0.123456789"
    back = kitti.read_label_folder(tmp_path / "data", detections=True)
    assert sorted(back) == ["000007", "000008"] and len(back["000008"]["name"]) == 0
    for key in ("truncated", "occluded", "alpha", "bbox", "dimensions", "location", "rotation_y"):
        np.testing.assert_allclose(back["000007"][key], detections[key], atol=5e-7)
    np.testing.assert_array_equal(back["000007"]["score"], detections["score"])  # exactly
    assert back["000007"]["name"].tolist() == ["Car", "Pedestrian"]
    # Angles are written in [-pi, pi), as the devkit's writeLabels.m writes them.
    turned = image(obj("Car", 0, 0.5, alpha=3 * math.pi / 2))
    turned["rotation_y"][0] = -7.0
    kitti.write_label_file(tmp_path / "turned.txt", turned)
    line = (tmp_path / "turned.txt").read_text().split()
    assert float(line[3]) == pytest.approx(-math.pi / 2) and float(line[14]) == pytest.approx(2 * math.pi - 7.0)


def test_missing_fields_get_the_devkits_invalid_values(tmp_path):
    path = kitti.write_label_file(tmp_path / "a.txt", {"name": ["Car"], "bbox": [[1, 2, 3, 4]], "score": [0.5]})
    assert path.read_text().split() == [
        "Car", "-1.000000", "-1", "-10.000000", "1.000000", "2.000000", "3.000000", "4.000000",
        "-1.000000", "-1.000000", "-1.000000", "-1000.000000", "-1000.000000", "-1000.000000", "-10.000000", "0.5"]
    with pytest.raises(ValueError, match="one word"):
        kitti.write_label_file(tmp_path / "b.txt", {"name": ["Big car"], "score": [0.5]})


def test_reading_names_the_file_and_line(tmp_path):
    folder = tmp_path / "det"
    folder.mkdir()
    line = "Car -1 -1 0 1 2 3 60 1.5 1.6 4 1 1.6 20 0"
    (folder / "000001.txt").write_text(f"{line} 0.9\n{line}\n")
    with pytest.raises(ValueError, match=r"000001\.txt, line 2: a KITTI detection line has 16 fields"):
        kitti.read_label_folder(folder, detections=True)
    assert len(kitti.read_label_folder(folder)["000001"]["name"]) == 2  # ground truth: 15 or 16
    with pytest.raises(FileNotFoundError, match="KITTI detection folder .*nope does not exist"):
        kitti.read_label_folder(tmp_path / "nope", detections=True)


# === A generated set, scored by the compiled official devkit ===

def generated_set(seed=7, images=150):
    """Random ground truth and detections in every rule's reach, from ``random.random`` only (stable).

    Returns:
        (ground truth, detections): ``{image id: object dict}``.
    """
    u = random.Random(seed).random
    pick = lambda seq: seq[int(u() * len(seq))]  # noqa: E731
    types = ["Car"] * 6 + ["Van", "Truck", "Pedestrian", "Pedestrian", "Person_sitting", "Cyclist", "Cyclist",
                           "DontCare"]
    ground_truth, detections = {}, {}
    for index in range(images):
        gt, det = [], []
        for slot in range(int(u() * 9)):
            name = pick(types)
            height = pick([40.0, 25.0, 39.9, 24.6] + [20 + 80 * u()] * 4)
            made = obj(name, slot, height=height, alpha=6 * u() - 3, truncated=pick([0.0] * 4 + [0.15, 0.2, 0.4, 0.6]),
                       occluded=pick([0, 0, 0, 1, 1, 2, 3]))
            made["location"][1] += 0.2 * u() - 0.1
            gt.append(made)
            if u() < 0.2:
                continue
            found = pick(["Car", "Pedestrian", "Cyclist"]) if u() < 0.2 or name == "DontCare" else name
            if found in ("Van", "Truck", "Person_sitting"):
                found = "Car" if found != "Person_sitting" else "Pedestrian"
            noise = pick([0.0, 0.0, 1.0, 4.0, 8.0])
            guess = obj(found, slot, round(0.6 * u() + 0.4 - noise / 20, 2), height=height + noise * (u() - 0.5),
                        shift=noise * (u() - 0.5), alpha=made["alpha"] + noise * (u() - 0.5) / 4)
            if name == "DontCare":
                guess["bbox"] = [made["bbox"][0] + 2, 102.0, made["bbox"][2] - 2, made["bbox"][3] - 2]
            det.append(guess)
        for _ in range(int(u() * 3)):  # false positives, some low
            det.append(obj(pick(["Car", "Pedestrian", "Cyclist"]), 10 + int(u() * 6), round(u(), 2),
                           height=15 + 60 * u()))
        key = f"{index:06d}"
        ground_truth[key], detections[key] = image(*gt), image(*det)
    return ground_truth, detections


# generated_set() written with write_label_folder and scored by the official devkit's evaluation
# (41 points, standard overlaps; built with g++ and Boost, run with the folders in its layout), its
# stats files averaged over positions 0, 4, ..., 40 (AP11) and 1..40 (AP40). Per (class, metric):
# AP11 easy, moderate, hard, then AP40 easy, moderate, hard, percent. Car has 28 / 111 / 146
# boxes that count, Pedestrian 8 / 23 / 29, Cyclist 7 / 28 / 41: both sides of 40.
DEVKIT_SCORES = {
    ("Car", "2D"): (9.7017, 35.5353, 39.0661, 8.1187, 34.5035, 36.5611),
    ("Car", "BEV"): (8.5489, 33.7903, 37.3649, 7.6158, 32.8019, 35.0252),
    ("Car", "3D"): (7.4891, 30.1199, 33.7732, 6.7516, 29.2920, 31.7277),
    ("Car", "AOS"): (9.5337, 35.2114, 38.7359, 7.9156, 34.1530, 36.2091),
    ("Pedestrian", "2D"): (7.0707, 10.0182, 16.5940, 2.8373, 9.4365, 16.9981),
    ("Pedestrian", "BEV"): (6.8182, 9.5592, 16.3164, 2.7679, 8.3526, 15.7359),
    ("Pedestrian", "3D"): (6.7100, 9.4622, 16.2178, 2.7381, 8.2214, 15.5814),
    ("Pedestrian", "AOS"): (7.0563, 9.9674, 16.5145, 2.8319, 9.3736, 16.9134),
    ("Cyclist", "2D"): (3.2845, 14.0005, 29.1922, 1.8065, 14.1933, 29.6607),
    ("Cyclist", "BEV"): (2.5598, 12.5179, 26.5061, 1.4079, 12.3181, 26.5089),
    ("Cyclist", "3D"): (2.5598, 12.5179, 26.5061, 1.4079, 12.3181, 26.5089),
    ("Cyclist", "AOS"): (3.2462, 13.8967, 28.9977, 1.7854, 14.0602, 29.4227),
}


def test_generated_set_equals_the_official_devkit_in_every_cell(tmp_path):
    ground_truth, detections = generated_set()
    kitti.write_label_folder(tmp_path / "label_2", ground_truth)
    kitti.write_label_folder(tmp_path / "data", detections)
    gt = kitti.read_label_folder(tmp_path / "label_2")
    det = kitti.read_label_folder(tmp_path / "data", sorted(gt), detections=True)
    result = kitti.evaluate_kitti(det, gt)
    assert result["num_ground_truth"]["Car"] == {"easy": 28, "moderate": 111, "hard": 146}
    for (name, metric), values in DEVKIT_SCORES.items():
        keys = [kitti.result_key(name, metric, k, d) for k in kitti.AP_KINDS for d in ("easy", "moderate", "hard")]
        # 4 decimals recorded from stats files of 6-decimal precisions.
        np.testing.assert_allclose([result["ap"][key] for key in keys], values, atol=2e-4, err_msg=f"{name} {metric}")


# === The command line ===

def _write_case(tmp_path):
    ground_truth = {"000000": image(obj("Car", 0, alpha=0.2), obj("Car", 1), obj("DontCare", 4)),
                    "000001": image(obj("Car", 0, alpha=-1.0))}
    detections = {"000000": image(obj("Car", 0, 0.9, alpha=0.2), obj("Car", 5, 0.95, alpha=2.0)),
                  "000001": image(obj("Car", 0, 0.8, alpha=-1.0 + math.pi / 2))}
    kitti.write_label_folder(tmp_path / "gt", ground_truth)
    kitti.write_label_folder(tmp_path / "det", detections)
    return tmp_path / "gt", tmp_path / "det"


def test_cli_prints_the_table_and_writes_json(tmp_path, capsys):
    gt, det = _write_case(tmp_path)
    out = tmp_path / "kitti.json"
    assert kitti.main([str(gt), str(det), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Car AP|R40 (overlap 2D 0.70, BEV 0.70, 3D 0.70; ground truth 3 / 3 / 3)" in printed
    values = json.loads(out.read_text())
    assert len(values) == 3 * 4 * 2 * 3
    assert set(values) == {f"{c}_{m}_{k}_{d}" for c in ("Car", "Pedestrian", "Cyclist") for m in kitti.METRICS
                           for k in ("AP11", "AP40") for d in ("easy", "moderate", "hard")}
    assert values["Car_3D_AP40_moderate"] == pytest.approx(2 / 3 / 40 * 100, abs=1e-6)
    assert values["Car_AOS_AP11_hard"] == pytest.approx(0.5 / 11 * 100, abs=1e-6)
    assert values["Pedestrian_2D_AP40_easy"] is None  # no pedestrian
    assert kitti.main([str(gt), str(det), "--classes", "Car", "--overlaps", "loose"]) == 0
    assert "Pedestrian" not in capsys.readouterr().out


def test_cli_only_detected_images(tmp_path):
    gt, det = _write_case(tmp_path)
    (det / "000000.txt").unlink()
    out = tmp_path / "kitti.json"
    assert kitti.main([str(gt), str(det), "--only-detected", "--json", str(out)]) == 0
    # Only image 000001: one car, found -> position 0 precision 1.
    assert json.loads(out.read_text())["Car_3D_AP11_easy"] == pytest.approx(100 / 11, abs=1e-6)


@pytest.mark.parametrize("mutate, message", [
    (lambda gt, det: (det / "000001.txt").write_text("Car -1 -1 0 1 2 3 60 1.5 1.6 4 1 1.6 20 0\n"),
     r"000001\.txt, line 1: a KITTI detection line has 16 fields"),
    (lambda gt, det: (gt / "000000.txt").write_text("Car 0 0 0 1 2 3 x 1.5 1.6 4 1 1.6 20 0\n"),
     r"000000\.txt, line 1: could not convert"),
    (lambda gt, det: (det / "000009.txt").write_text(""), r"detection files without ground truth .*000009\.txt"),
    (lambda gt, det: [p.unlink() for p in gt.glob("*.txt")], "holds no .txt files"),
])
def test_cli_bad_input_exits_2_with_one_message(tmp_path, capsys, mutate, message):
    gt, det = _write_case(tmp_path)
    mutate(gt, det)
    assert kitti.main([str(gt), str(det)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m eval.kitti: error: ") and len(err.splitlines()) == 1
    assert __import__("re").search(message, err), err


def test_cli_missing_folder_exits_2(tmp_path, capsys):
    gt, _ = _write_case(tmp_path)
    assert kitti.main([str(gt), str(tmp_path / "missing")]) == 2
    assert "KITTI detection folder" in capsys.readouterr().err
