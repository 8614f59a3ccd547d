"""KITTI: label and calib files, poses, difficulty, 3D IoU, the generator."""

import math

import numpy as np
import pytest

from eval import kitti as kitti_eval
from epose.core import geometry
from generators import kitti
from tests import _driving_fixtures as fx


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return fx.write_kitti(tmp_path_factory.mktemp("kitti"))


# === 3D IoU of hand-made pairs: (x, y, z, h, w, l, rotation_y) ===

CAR = np.array([1.0, 1.5, 20.0, 1.5, 1.6, 4.0, 0.3])


def test_iou_identical_and_disjoint():
    assert kitti_eval.box3d_iou(CAR, CAR) == pytest.approx(1.0)
    far = CAR + [10.0, 0, 0, 0, 0, 0, 0]
    assert kitti_eval.box3d_iou(CAR, far) == 0.0
    above = CAR - [0, 1.5, 0, 0, 0, 0, 0]  # spans y 0..-1.5 above the first's 0..1.5: touching only
    assert kitti_eval.box3d_iou(CAR, above) == 0.0


def test_iou_half_shifted_is_one_third():
    # Shift by l/2 along the box's own length axis (camera x turned by rotation_y).
    ry = CAR[6]
    along = CAR + [2.0 * math.cos(ry), 0, -2.0 * math.sin(ry), 0, 0, 0, 0]
    assert kitti_eval.box3d_iou(CAR, along) == pytest.approx(1 / 3)
    lifted = CAR - [0, 0.75, 0, 0, 0, 0, 0]  # half the height
    assert kitti_eval.box3d_iou(CAR, lifted) == pytest.approx(1 / 3)


def test_iou_square_footprint_turned_90_degrees_is_identical():
    square = np.array([0.0, 1.0, 10.0, 1.0, 2.0, 2.0, 0.0])
    turned = square + [0, 0, 0, 0, 0, 0, math.pi / 2]
    assert kitti_eval.box3d_iou(square, turned) == pytest.approx(1.0)
    # 45 degrees: the octagon shared by two 2 x 2 squares has area 8 (sqrt 2 - 1).
    diagonal = square + [0, 0, 0, 0, 0, 0, math.pi / 4]
    shared = 8 * (math.sqrt(2) - 1)
    assert kitti_eval.box3d_iou(square, diagonal) == pytest.approx(shared / (8 - shared))
    np.testing.assert_allclose(kitti_eval.box3d_iou_matrix([square, CAR], [square]), [[1.0], [0.0]])


# The devkit's AP (thresholds, ignoring, DontCare, AOS, the CLI): test_kitti_official.py.

def test_difficulty_levels():
    levels = kitti_eval.difficulty_levels([50, 30, 30, 50, 20], [0, 1, 2, 3, 0], [0.0, 0.2, 0.45, 0.0, 0.0])
    assert levels.tolist() == [0, 1, 2, -1, -1]


# === Files ===

def test_malformed_label_line_names_file_and_line(tmp_path):
    path = tmp_path / "000007.txt"
    path.write_text(fx.KITTI_LABELS["000001"][0] + "\nCar 0.0 0 0.0 1 2 3 4 1.5 1.6\n")
    with pytest.raises(ValueError, match=r"000007\.txt, line 2: a KITTI label line has 15 fields"):
        kitti.read_label_file(path)
    path.write_text("Car 0.0 zero 0.0 1 2 3 4 1.5 1.6 4.0 1 1 10 0\n")
    with pytest.raises(ValueError, match=r"000007\.txt, line 1"):
        kitti.read_label_file(path)
    with pytest.raises(FileNotFoundError, match="000008.txt"):
        kitti.read_label_file(tmp_path / "000008.txt")
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: 1 2 3\n")
    with pytest.raises(ValueError, match=r"calib\.txt: needs a line 'P2:'"):
        kitti.read_calib_file(calib)


def test_splits(root):
    assert kitti.split_ids(root, "train") == ("training", ["000000", "000001"])
    assert kitti.split_ids(root, "training")[1] == ["000000", "000001", "000002"]
    assert kitti.split_ids(root, [2]) == ("training", ["000002"])
    with pytest.raises(FileNotFoundError, match="trainval.txt"):
        kitti.split_ids(root, "trainval")
    labels = kitti.read_label_dir(root / "training" / "label_2", ["000001", "000099"])
    assert labels["000001"]["name"].tolist() == ["Car"] and len(labels["000099"]["name"]) == 0


# === Poses (hand-computed) ===

def test_frame_annotations_centre_corners_and_counts(root):
    objects = kitti.read_label_file(root / "training" / "label_2" / "000000.txt")
    result = kitti.frame_annotations(objects, fx.KITTI_P2, fx.KITTI_IMAGE_SIZE)
    assert result["counts"] == {"dontcare": 1, "class": 1, "difficulty": 1, "behind_camera": 0, "kept": 3}
    a = result["annotations"]
    assert a["labels"].tolist() == [0, 1, 2] and a["difficulty"].tolist() == [0, 1, 2]
    # Car: bottom centre (1, 1.5, 20), h 1.5 -> centre (1, 0.75, 20) + camera offset (0.06, 0, 0).
    np.testing.assert_allclose(a["translations"][0], [1.06, 0.75, 20.0], atol=1e-9)
    # Projecting with K equals projecting the rectified point with P2: (2742, 1525, 20) / 20.
    np.testing.assert_allclose(a["translations_x_y_2D"][0], [137.1, 76.25], atol=1e-9)
    np.testing.assert_allclose(a["sizes"][0], [4.0, 1.5, 1.6])  # (l, h, w)
    np.testing.assert_allclose(geometry.axis_angle_to_matrix(a["rotations"][0]), geometry.rotation_y(0.3), atol=1e-9)
    # Corner 0 = (l/2, h/2, w/2) turned by 0.3 about y: bottom face, front-right.
    c, s = math.cos(0.3), math.sin(0.3)
    expected = np.array([1.06 + 2 * c + 0.8 * s, 0.75 + 0.75, 20.0 - 2 * s + 0.8 * c])
    np.testing.assert_allclose(a["corners"][0, 0], expected, atol=1e-9)
    location = kitti.camera_centre_to_location(a["translations"][:1], a["dimensions"][:1], [0.06, 0, 0])
    np.testing.assert_allclose(location[0], [1.0, 1.5, 20.0], atol=1e-9)
    back = kitti.poses_to_objects(a["labels"], np.ones(3), a["rotations"], a["translations"] * 1000,
                                  a["sizes"] * 1000, kitti.DEFAULT_CLASSES, [0.06, 0, 0], units_per_metre=1000)
    keep = [0, 1, 2]
    np.testing.assert_allclose(back["location"], objects["location"][keep], atol=1e-9)
    np.testing.assert_allclose(back["dimensions"], objects["dimensions"][keep], atol=1e-9)
    np.testing.assert_allclose(back["rotation_y"], objects["rotation_y"][keep], atol=1e-9)
    assert back["name"].tolist() == ["Car", "Pedestrian", "Cyclist"]
    easy_only = kitti.frame_annotations(objects, fx.KITTI_P2, fx.KITTI_IMAGE_SIZE, max_difficulty="easy")
    assert easy_only["counts"]["kept"] == 1 and easy_only["counts"]["difficulty"] == 3


# === The generator ===

def test_generator(root, capsys):
    generator = kitti.KittiGenerator(root, split="train", image_size=128, shuffle=False, seed=0)
    assert "kept 4 of 7 label boxes" in capsys.readouterr().out
    assert generator.size() == 2 and generator.num_classes() == 3
    assert generator.drop_counts == {"dontcare": 1, "class": 1, "difficulty": 1, "behind_camera": 0, "kept": 4}
    # Car prior: the mean of (4, 1.5, 1.6) and (3.9, 1.4, 1.7), (l, h, w).
    np.testing.assert_allclose(generator.get_class_priors()[0], [3.95, 1.45, 1.65])
    np.testing.assert_allclose(generator.load_camera_matrix(1), np.array(fx.KITTI_P2)[:, :3])
    assert generator.load_image(0).shape == (100, 200, 3)
    annotations = generator.load_annotations(0)
    assert annotations["rotations"].shape == (3, 5)
    (images, camera), targets = generator[0]
    assert images.shape == (1, 128, 128, 3) and camera[0, 4] == pytest.approx(10.0)
    assert targets["transformation"].shape[-1] == 9
    with pytest.raises(ValueError, match="'testing' has no labels"):
        kitti.KittiGenerator(root, split="testing", verbose=False)
    with pytest.raises(ValueError, match="Unknown or non-object KITTI classes \\['Bus'\\]"):
        kitti.KittiGenerator(root, split="train", classes=("Car", "Bus"), verbose=False)


def test_ground_truth_evaluates_against_itself(root):
    generator = kitti.KittiGenerator(root, split="training", verbose=False, image_size=128)
    predictions = [dict(objects, score=np.ones(len(objects["name"]))) for objects in generator.ground_truth]
    result = kitti_eval.evaluate_kitti(predictions, generator.ground_truth)
    # Every box found at full precision, but with 1 or 2 boxes the devkit has only 1 or 2
    # thresholds: positions 0 (and 1) of the curve hold precision 1, the rest 0.
    assert result["num_ground_truth"]["Car"]["easy"] == 2
    for metric in kitti_eval.BOX_METRICS:
        np.testing.assert_array_equal(result["curves"]["Car"][metric]["easy"][:3], [1.0, 1.0, 0.0])
        assert result["ap"][f"Car_{metric}_AP40_easy"] == pytest.approx(1 / 40 * 100)  # position 1
        assert result["ap"][f"Car_{metric}_AP11_easy"] == pytest.approx(1 / 11 * 100)
    assert result["ap_3d"]["Pedestrian"]["moderate"] == pytest.approx(1 / 40 * 100)
    assert result["ap_3d"]["Cyclist"]["hard"] == 0.0  # one box: only position 0, which AP|R40 leaves out
    assert result["ap"]["Cyclist_3D_AP11_hard"] == pytest.approx(1 / 11 * 100)
    assert math.isnan(result["ap_3d"]["Cyclist"]["easy"])
    # The DontCare line, used here as a detection, has the devkit's invalid alpha -10: no AOS at all.
    assert not result["evaluated"]["Car"]["AOS"] and math.isnan(result["ap"]["Car_AOS_AP11_easy"])


class _OneCarModel:
    """A stand-in prediction model: one car at the fixture's first car pose, on every image."""

    def predict_on_batch(self, inputs):
        boxes = np.array([[[10.0, 20.0, 30.0, 40.0]]])  # network-input pixels
        rotations = np.array([[[0.0, 0.3 / math.pi, 0.0]]])  # axis-angle / pi: rotation_y 0.3
        translations = np.array([[[1.06, 0.75, 20.0]]])  # cube centre in camera 2's frame, m
        return [boxes, np.array([[0.9]]), np.array([[0]]), rotations, translations]


def test_evaluate_generator_writes_devkit_label_files(root, tmp_path):
    generator = kitti.KittiGenerator(root, split="training", verbose=False, image_size=128, shuffle=False)
    result = kitti_eval.evaluate_generator(_OneCarModel(), generator, score_threshold=0.5,
                                           label_dir=tmp_path / "data")
    assert result["num_ground_truth"]["Car"]["easy"] == 2 and "Car_3D_AP40_easy" in result["ap"]
    written = kitti_eval.read_label_folder(tmp_path / "data", detections=True)
    assert sorted(written) == ["000000", "000001", "000002"]
    car = {key: value[0] for key, value in written["000000"].items()}
    assert car["name"] == "Car" and car["score"] == pytest.approx(0.9)
    # Image scale 128 / 200: the box back in image pixels; the centre back to the bottom face.
    np.testing.assert_allclose(car["bbox"], np.array([10.0, 20.0, 30.0, 40.0]) / 0.64, atol=1e-6)
    np.testing.assert_allclose(car["location"][[0, 2]], [1.0, 20.0], atol=1e-6)
    assert car["location"][1] == pytest.approx(0.75 + generator.get_class_priors()[0][1] / 2, abs=1e-6)
    assert car["rotation_y"] == pytest.approx(0.3, abs=1e-6)


def test_the_evaluation_and_the_kitti_figures_share_one_pass_over_the_images(root):
    from eval.evaluate import evaluate

    class Counting(_OneCarModel):
        calls = 0

        def predict_on_batch(self, inputs):
            Counting.calls += 1
            return super().predict_on_batch(inputs)

    generator = kitti.KittiGenerator(root, split="training", verbose=False, image_size=128, shuffle=False)
    collect = kitti_eval.KittiDetections(generator)
    result = evaluate(Counting(), generator, score_threshold=0.5, per_image=[collect])
    assert Counting.calls == generator.size() == 3 and sorted(collect.predictions) == [0, 1, 2]
    assert "ADD(-S)" in result["overall"]
    alone = kitti_eval.evaluate_generator(_OneCarModel(), generator, score_threshold=0.5)
    assert collect.evaluate()["ap"] == alone["ap"]
