"""nuScenes: box geometry, frame transforms, visibility filtering, the generator."""

import argparse
import json
import math

import numpy as np
import pytest

from epose.core import geometry
from generators import driving, nuscenes, registry
from generators import nuscenes_tables
from tests import _driving_fixtures as fx


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory):
    return fx.write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


# === Geometry (hand-computed) ===

def test_corner_order_is_the_devkits():
    corners = geometry.cube_corners([4.0, 2.0, 1.5], order="nuscenes")  # (l, w, h)
    expected = np.array([
        [2, 1, 0.75], [2, -1, 0.75], [2, -1, -0.75], [2, 1, -0.75],
        [-2, 1, 0.75], [-2, -1, 0.75], [-2, -1, -0.75], [-2, 1, -0.75],
    ])
    np.testing.assert_allclose(corners, expected)


def test_kitti_corner_order():
    corners = geometry.cube_corners([4.0, 1.5, 2.0], order="kitti")  # (l, h, w)
    np.testing.assert_allclose(corners[0], [2, 0.75, 1])
    np.testing.assert_allclose(corners[2], [-2, 0.75, -1])
    np.testing.assert_allclose(corners[4], [2, -0.75, 1])
    with pytest.raises(ValueError, match="order must be one of"):
        geometry.cube_corners([1, 1, 1], order="waymo")


def test_quaternion_and_axis_angle_round_trip():
    q = [math.cos(0.3), 0.0, 0.0, math.sin(0.3)]  # 0.6 rad about z
    R = geometry.quaternion_to_matrix(q)
    np.testing.assert_allclose(R[:2, :2], [[math.cos(0.6), -math.sin(0.6)], [math.sin(0.6), math.cos(0.6)]], atol=1e-12)
    np.testing.assert_allclose(geometry.matrix_to_quaternion(R), q, atol=1e-12)
    np.testing.assert_allclose(geometry.matrix_to_axis_angle(R), [0, 0, 0.6], atol=1e-12)
    np.testing.assert_allclose(geometry.axis_angle_to_matrix([0, 0, 0.6]), R, atol=1e-12)
    np.testing.assert_allclose(geometry.rotation_y(math.pi / 2) @ [1, 0, 0], [0, 0, -1], atol=1e-12)


def test_projection_and_clipped_box():
    K = np.array(fx.NUSCENES_K)
    uv = geometry.project_points([[1.0, -0.5, 10.0]], K)
    np.testing.assert_allclose(uv, [[90.0, 40.0]])
    # A cube whose box spans u 60..100 (half beyond the right edge at 80 of an 80-wide image).
    corners = geometry.posed_corners([2.0, 0.001, 0.5], np.eye(3), [0.0, 0.0, 10.0])  # x +-1, y +-0.0005
    corners[..., 2] = 10.0  # flatten in depth: u = 80 + 10 x
    result = geometry.project_cubes(corners[None], K, (80, 90))
    np.testing.assert_allclose(result["boxes"][0], [70.0, 45.0 - 0.005, 90.0, 45.0 + 0.005], atol=1e-9)
    np.testing.assert_allclose(result["clipped_boxes"][0][[0, 2]], [70.0, 80.0])
    assert result["inside_fraction"][0] == pytest.approx(0.5)
    behind = geometry.project_cubes(corners[None] - [0, 0, 10.05], K, (80, 90))
    assert not behind["in_front"][0] and behind["inside_fraction"][0] == 0.0


def test_box_moves_global_to_ego_to_camera():
    # Ego point (21, 2, 1) is camera (-2, 0.5, 20) (fixture docstring).
    posed = nuscenes.boxes_to_camera(
        [fx.ego_to_global((21.0, 2.0, 1.0))], [fx.YAW_90],
        {"translation": fx.EGO_TRANSLATION, "rotation": fx.YAW_90},
        {"translation": fx.CAMERA_TRANSLATION, "rotation": fx.CAMERA_ROTATION},
    )
    np.testing.assert_allclose(posed["translation"][0], [-2.0, 0.5, 20.0], atol=1e-12)
    # Heading along ego x: box x -> camera z, box y (left) -> camera -x, box z (up) -> camera -y.
    np.testing.assert_allclose(posed["rotation"][0], [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-12)


def test_box_moves_camera_to_ego_to_global():
    ego = {"translation": fx.EGO_TRANSLATION, "rotation": fx.YAW_90}
    sensor = {"translation": fx.CAMERA_TRANSLATION, "rotation": fx.CAMERA_ROTATION}
    heading = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # box x along camera z (ego x)
    posed = nuscenes.boxes_to_global([heading], [[-2.0, 0.5, 20.0]], ego, sensor)
    # Camera (-2, 0.5, 20) is ego (21, 2, 1), which is global (10 - 2, 20 + 21, 1).
    np.testing.assert_allclose(posed["translation"][0], [8.0, 41.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(posed["rotation"][0], geometry.quaternion_to_matrix(fx.YAW_90), atol=1e-12)
    back = nuscenes.boxes_to_camera(posed["translation"], geometry.matrix_to_quaternion(posed["rotation"]),
                                    ego, sensor)
    np.testing.assert_allclose(back["rotation"][0], heading, atol=1e-12)
    np.testing.assert_allclose(back["translation"][0], [-2.0, 0.5, 20.0], atol=1e-12)


# === Tables and errors ===

def test_unknown_version_and_missing_table(dataroot, tmp_path):
    with pytest.raises(ValueError, match="Unknown nuScenes version 'v2.0'"):
        nuscenes_tables.load_tables(dataroot, "v2.0")
    with pytest.raises(FileNotFoundError, match="v1.0-trainval"):
        nuscenes_tables.load_tables(dataroot, "v1.0-trainval")
    broken = fx.write_nuscenes(tmp_path / "broken")
    (broken / "v1.0-mini" / "ego_pose.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"ego_pose\.json"):
        nuscenes_tables.load_tables(broken)
    (broken / "v1.0-mini" / "ego_pose.json").write_text(json.dumps([{"token": "x"}]))
    with pytest.raises(ValueError, match=r"ego_pose\.json: record 0 .* lacks the fields \['translation', 'rotation'\]"):
        nuscenes_tables.load_tables(broken)


def test_splits_and_cameras(dataroot):
    tables = nuscenes_tables.load_tables(dataroot)
    assert nuscenes_tables.scenes_of_split(tables, "mini_val") == ["scene-0103"]
    assert nuscenes_tables.scenes_of_split(tables, None) == ["scene-0061", "scene-0103"]
    with pytest.raises(ValueError, match="belongs to v1.0-trainval"):
        nuscenes_tables.scenes_of_split(tables, "train")
    with pytest.raises(ValueError, match="absent"):
        nuscenes_tables.scenes_of_split(tables, ["scene-9999"])
    with pytest.raises(ValueError, match="Unknown nuScenes cameras \\['CAM_TOP'\\]"):
        nuscenes.camera_frames(tables, ["scene-0061"], ("CAM_TOP",))


# === Filtering ===

def test_visibility_counts_and_kept_box(dataroot):
    data = nuscenes.load_dataset(dataroot, split="mini_train", cameras=("CAM_FRONT",))
    assert len(data["frames"]) == 1
    assert data["drop_counts"] == {
        "class": 1, "visibility": 1, "num_points": 1, "behind_camera": 1, "outside_image": 1, "kept": 1,
    }
    assert data["skipped"] == {"sample": 0, "sample_data": 1, "sample_annotation": 1}
    kept = data["annotations"][0]
    assert list(kept["tokens"]) == ["ann-car_ok"]
    assert kept["labels"].tolist() == [nuscenes.DETECTION_CLASSES.index("car")]
    np.testing.assert_allclose(kept["translations"][0], [-2.0, 0.5, 20.0], atol=1e-9)
    np.testing.assert_allclose(kept["sizes"][0], [4.0, 2.0, 1.5])  # (l, w, h)
    np.testing.assert_allclose(kept["size_wlh"][0], [2.0, 4.0, 1.5])
    # Corner 0 = box (l/2, w/2, h/2) = (2, 1, 0.75) -> camera (-1, -0.75, 2) + centre.
    np.testing.assert_allclose(kept["corners"][0, 0], [-3.0, -0.25, 22.0], atol=1e-9)
    np.testing.assert_allclose(kept["corners_2d"][0, 0], [80 - 300 / 22, 45 - 25 / 22], atol=1e-9)
    np.testing.assert_allclose(kept["translations_x_y_2D"][0], [70.0, 47.5], atol=1e-9)
    x1, y1 = 80 - 300 / 18, 45 - 25 / 18
    x2, y2 = 80 - 100 / 22, 45 + 125 / 18
    np.testing.assert_allclose(kept["bboxes"][0], [x1, y1, x2, y2], atol=1e-9)
    np.testing.assert_allclose(geometry.axis_angle_to_matrix(kept["rotations"][0]),
                               [[0, -1, 0], [0, 0, -1], [1, 0, 0]], atol=1e-9)


def test_filter_rules_are_configurable(dataroot):
    loose = nuscenes.VisibilityFilter(min_visibility="v0-40", min_points=0, min_inside_fraction=0.0,
                                      box_visibility="area")
    data = nuscenes.load_dataset(dataroot, split="mini_train", box_filter=loose)
    assert data["drop_counts"] == {
        "class": 1, "visibility": 0, "num_points": 0, "behind_camera": 1, "outside_image": 0, "kept": 4,
    }
    # "none" tests nothing: the box behind the camera and the one beside the image stay.
    everything = nuscenes.VisibilityFilter(min_visibility="1", min_points=0, box_visibility="none")
    data = nuscenes.load_dataset(dataroot, split="mini_train", box_filter=everything)
    assert data["drop_counts"] == {
        "class": 1, "visibility": 0, "num_points": 0, "behind_camera": 0, "outside_image": 0, "kept": 5,
    }
    assert "ann-car_behind" in data["annotations"][0]["tokens"]
    with pytest.raises(ValueError, match="Unknown nuScenes visibility '5'"):
        nuscenes.VisibilityFilter(min_visibility="5")
    with pytest.raises(ValueError, match="min_inside_fraction"):
        nuscenes.VisibilityFilter(min_inside_fraction=1.5)
    with pytest.raises(ValueError, match=r"Unknown box_visibility 'half'; use one of \['any', 'all', 'none', 'area'\]"):
        nuscenes.VisibilityFilter(box_visibility="half")


# === The in-image rule (hand-made cubes; K: f 100 px, centre (80, 45), image 160 x 90) ===

def _cube(centre, extents):
    """(1, 8, 3) corners of an axis-aligned box (extents along camera x, y, z) in the camera frame, metres."""
    return geometry.posed_corners(np.broadcast_to(extents, 3), np.eye(3), centre)[None]


def _levels(corners):
    """{box_visibility: whether the one box is kept}."""
    kept = {}
    for level in nuscenes.BOX_VISIBILITY_LEVELS:
        outcome = nuscenes.box_in_image(corners, fx.NUSCENES_K, fx.NUSCENES_IMAGE_SIZE, level)
        kept[level] = bool(outcome["in_front"][0] and outcome["in_image"][0])
    return kept


def test_box_inside_the_image_passes_every_level():
    assert _levels(_cube([0.0, 0.0, 10.0], 2.0)) == {"any": True, "all": True, "none": True, "area": True}


def test_box_half_outside_the_image():
    # x 7..9 m, z 9..11 m: u = 80 + 100 x / z runs from 143.6 (inside) to 180 (beyond the edge at 160);
    # the projected box keeps (160 - 143.6) / (180 - 143.6) = 45 % of its area inside.
    corners = _cube([8.0, 0.0, 10.0], 2.0)
    outcome = nuscenes.box_in_image(corners, fx.NUSCENES_K, fx.NUSCENES_IMAGE_SIZE, "any")
    np.testing.assert_allclose(outcome["projection"]["inside_fraction"], [(80 - 700 / 11) / (100 - 700 / 11)])
    assert 0 < outcome["seen_corners"].sum() < 8
    assert _levels(corners) == {"any": True, "all": False, "none": True, "area": False}


def test_box_behind_and_across_the_camera():
    assert _levels(_cube([0.0, 0.0, -5.0], 2.0)) == {"any": False, "all": False, "none": True, "area": False}
    # z -0.5..1.5: the four far corners are seen (u = 80 +- 66.7, v = 45 +- 16.7 from 1.5 m), but not
    # every corner is 0.1 m in front of the camera. Corner z signs in the devkit's order: + + - - + + - -.
    across = _cube([0.0, 0.0, 0.5], [2.0, 0.5, 2.0])
    outcome = nuscenes.box_in_image(across, fx.NUSCENES_K, fx.NUSCENES_IMAGE_SIZE, "any")
    assert outcome["seen_corners"][0].tolist() == [True, True, False, False, True, True, False, False]
    assert _levels(across) == {"any": False, "all": False, "none": True, "area": False}


def test_a_corner_counts_as_seen_only_deeper_than_one_metre():
    # z 0.8..1.0: in front (> 0.1 m) and inside the image, but no corner deeper than 1 m.
    near = _cube([0.0, 0.0, 0.9], 0.2)
    assert _levels(near) == {"any": False, "all": False, "none": True, "area": True}
    assert _levels(_cube([0.0, 0.0, 1.2], 0.2)) == {"any": True, "all": True, "none": True, "area": True}


def test_seen_corners_are_strictly_inside():
    # A flat square at z = 10 whose corners project to u = 80 +- 80, v = 45 +- 45: on the image border.
    corners = np.array([[[x, y, 10.0] for x in (-8.0, 8.0) for y in (-4.5, 4.5)] * 2])
    outcome = nuscenes.box_in_image(corners, fx.NUSCENES_K, fx.NUSCENES_IMAGE_SIZE, "any")
    assert not outcome["seen_corners"].any() and not outcome["in_image"][0]


def test_label_order_is_the_devkits():
    assert nuscenes.DETECTION_CLASSES == (
        "car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
        "traffic_cone", "barrier",
    )


def test_generator_labels_and_sample_tokens(dataroot):
    generator = nuscenes.NuScenesGenerator(dataroot, split=None, image_size=128, verbose=False)
    assert generator.class_to_name[0] == "car" and generator.class_to_name[9] == "barrier"
    assert generator.load_annotations(0)["labels"].tolist() == [0]  # the car of sample S1
    assert generator.load_annotations(1)["labels"].tolist() == [2]  # the bus of sample S2
    assert generator.sample_tokens == ["s1", "s2"]
    assert nuscenes.load_dataset(dataroot, split="mini_val")["sample_tokens"] == ["s2"]


def test_category_mapping_and_priors():
    assert nuscenes.detection_name("vehicle.bus.bendy") == "bus"
    assert nuscenes.detection_name("human.pedestrian.stroller") is None
    assert len(nuscenes.DETECTION_CLASSES) == 10
    assert set(nuscenes.CATEGORY_TO_DETECTION.values()) == set(nuscenes.DETECTION_CLASSES)
    priors = driving.class_size_priors([[4, 2, 1.5], [6, 2, 2.5], [1, 1, 1]], [0, 0, 2], 3)
    np.testing.assert_allclose(priors[0], [5, 2, 2])
    assert np.isnan(priors[1]).all()
    filled = driving.prior_sizes([[4, 2, 1.5], [6, 2, 2.5]], [0, 0], 2)
    np.testing.assert_allclose(filled[1], [5, 2, 2])


# === The generator ===

def test_generator_hooks_and_batch(dataroot, capsys):
    generator = nuscenes.NuScenesGenerator(
        dataroot, split=None, cameras=("CAM_FRONT",), image_size=128, shuffle=False, seed=0,
        scale_targets=True,
    )
    report = capsys.readouterr().out
    assert "kept 2 of" in report and "visibility" in report and "sample_annotation: 1" in report
    assert generator.size() == 2 and generator.num_classes() == 10
    assert generator.drop_counts["kept"] == 2
    assert generator.translation_scale_norm == pytest.approx(10.0)
    car, bus = nuscenes.DETECTION_CLASSES.index("car"), nuscenes.DETECTION_CLASSES.index("bus")
    np.testing.assert_allclose(generator.get_class_priors()[car], [4.0, 2.0, 1.5])
    np.testing.assert_allclose(generator.get_class_priors()[bus], [10.0, 3.0, 3.5])
    annotations = generator.load_annotations(0)
    assert annotations["rotations"].shape == (1, 5) and annotations["rotations"][0, 4] == car
    np.testing.assert_allclose(annotations["scales"], [[1.0, 1.0, 1.0]])
    image = generator.load_image(0)
    assert image.shape == (90, 160, 3) and image.dtype == np.uint8
    mask = generator.load_mask(0)
    assert mask.shape == (90, 160) and set(np.unique(mask)) == {0, 1}
    np.testing.assert_allclose(generator.load_camera_matrix(0), fx.NUSCENES_K)
    (images, camera), targets = generator[0]
    assert images.shape == (1, 128, 128, 3)
    np.testing.assert_allclose(camera[0, 4], 10.0)
    assert targets["transformation"].shape[-1] == 12
    assert (targets["classification"][0, :, -1] == 1).any()


def test_generator_in_millimetres(dataroot):
    generator = nuscenes.NuScenesGenerator(
        dataroot, split="mini_val", units_per_metre=1000.0, image_size=128, verbose=False,
        classes=("bus", "car"),
    )
    assert generator.translation_scale_norm == pytest.approx(10000.0)
    np.testing.assert_allclose(generator.load_annotations(0)["translations"][0], [0.0, -250.0, 30000.0], atol=1e-6)
    with pytest.raises(ValueError, match="points must be 'cube'"):
        nuscenes.NuScenesGenerator(dataroot, split="mini_val", verbose=False, points="mesh")
    with pytest.raises(ValueError, match="Unknown nuScenes detection classes \\['dog'\\]"):
        nuscenes.NuScenesGenerator(dataroot, split="mini_val", verbose=False, classes=("dog",))


def test_box_visibility_option_of_the_subcommand(dataroot):
    parser = argparse.ArgumentParser(prog="test")
    registry.add_dataset_subcommands(parser, "test")
    assert parser.parse_args(["nuscenes", str(dataroot)]).box_visibility == "any"
    args = parser.parse_args(["nuscenes", str(dataroot), "--box-visibility", "none", "--val-split", "mini_train",
                              "--min-visibility", "1"])
    generator = registry.create_generator(args, "test", image_size=128, points="cube", verbose=False)
    assert generator.box_filter.box_visibility == "none"
    assert generator.drop_counts["behind_camera"] == 0 and generator.drop_counts["outside_image"] == 0
    with pytest.raises(SystemExit):
        parser.parse_args(["nuscenes", str(dataroot), "--box-visibility", "half"])
