"""BOP datasets: the reader (generators.bop), the results CSV (eval.bop_results), the synthetic
writer's BOP layout, and train.py / evaluate.py on a BOP dataset written by the test."""

import argparse
import dataclasses
import json
import os
import warnings

import cv2
import numpy as np
import pytest
import yaml

from epose.core.geometry import axis_angle_to_matrix, bbox_from_mask, box_corners, matrix_to_axis_angle
from eval.bop_results import (BOP_CSV_HEADER, BopEstimate, estimates_of_image, format_csv, format_row, parse_csv,
                              read_bop_csv, write_bop_csv)
from eval.detections import Detections
from generators import registry
from generators.bop import BopGenerator, read_bop_models_info
from tests._linemod_fixture import fill_box, object_size, pose_at_pixel, project, write_box_ply

HEIGHT, WIDTH = 96, 128
# (split, scene) -> {image id: [(object id, visib_fract)]}; bbox_visib -1 where visib_fract is None.
LAYOUT = {
    ("train_pbr", 1): {0: [(1, 0.9), (5, 0.05)], 1: [(1, 0.1), (5, 1.0)], 2: [(5, None), (1, 0.0999)]},
    ("train_pbr", 3): {4: [(10, 0.5), (1, 0.7)]},
    ("test", 1): {0: [(1, 1.0), (10, 0.3)], 7: [(5, 0.6)]},
}
SYMMETRY_180_Z = [-1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]


def camera(scene_id, im_id):
    """A K that differs per image (BOP stores one per image)."""
    f = 150.0 + 10 * scene_id + im_id
    return np.array([[f, 0.0, 64.0 + im_id], [0.0, f + 1.0, 48.0], [0.0, 0.0, 1.0]])


def write_models(root):
    models, evals = root / "models", root / "models_eval"
    models.mkdir(parents=True)
    evals.mkdir()
    info = {}
    for object_id in (1, 5, 10):
        size = object_size(object_id)
        write_box_ply(str(models / f"obj_{object_id:06d}.ply"), size)
        info[str(object_id)] = {"diameter": float(np.linalg.norm(size)), "min_x": -size[0] / 2,
                                "min_y": -size[1] / 2, "min_z": -size[2] / 2, "size_x": size[0],
                                "size_y": size[1], "size_z": size[2]}
    info["5"]["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    info["10"]["symmetries_discrete"] = [SYMMETRY_180_Z]
    info["1"]["symmetries_discrete"] = []  # an empty list is no symmetry
    (models / "models_info.json").write_text(json.dumps(info))
    write_box_ply(str(evals / "obj_000001.ply"), object_size(1), dense=True)  # 8 + 600 points


def write_bop(root, seed=0):
    """A BOP dataset of 3 box objects under ``root``; returns {(split, scene, im, gt): (R, t, bbox_visib)}."""
    rng = np.random.default_rng(seed)
    write_models(root)
    truth = {}
    for (split, scene_id), images in LAYOUT.items():
        folder = root / split / f"{scene_id:06d}"
        for sub in ("rgb", "depth", "mask_visib"):
            (folder / sub).mkdir(parents=True)
        scene_gt, scene_camera, scene_info = {}, {}, {}
        for im_id, instances in images.items():
            K = camera(scene_id, im_id)
            image = rng.integers(0, 60, size=(HEIGHT, WIDTH, 3), dtype=np.uint8)
            gts, infos = [], []
            for gt_id, (object_id, visib) in enumerate(instances):
                R, t = pose_at_pixel(rng, 32 + 64 * gt_id, 48, K, depth_range=(900.0, 1000.0))
                size = object_size(object_id)
                own = np.zeros((HEIGHT, WIDTH), np.uint8)
                fill_box(own, project(box_corners(-size / 2, size), R, t, K), 255)
                image[own > 0] = 120 + 60 * gt_id
                cv2.imwrite(str(folder / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"), own)
                x1, y1, x2, y2 = bbox_from_mask(own)
                bbox = [-1, -1, -1, -1] if visib is None else [int(x1), int(y1), int(x2 - x1), int(y2 - y1)]
                gts.append({"cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist(), "obj_id": object_id})
                infos.append({"bbox_obj": bbox, "bbox_visib": bbox, "px_count_all": 100, "px_count_valid": 90,
                              "px_count_visib": 50, "visib_fract": 0.0 if visib is None else visib})
                truth[split, scene_id, im_id, gt_id] = (R, t, bbox)
            ext = ".jpg" if split == "train_pbr" else ".png"  # BOP's PBR images are JPEG
            cv2.imwrite(str(folder / "rgb" / f"{im_id:06d}{ext}"), image)
            cv2.imwrite(str(folder / "depth" / f"{im_id:06d}.png"), np.full((HEIGHT, WIDTH), 9000, np.uint16))
            scene_gt[str(im_id)] = gts
            scene_info[str(im_id)] = infos
            scene_camera[str(im_id)] = {"cam_K": K.ravel().tolist(), "depth_scale": 0.1}
        for name, table in (("scene_gt", scene_gt), ("scene_camera", scene_camera), ("scene_gt_info", scene_info)):
            (folder / f"{name}.json").write_text(json.dumps(table))
    targets = [{"im_id": 7, "inst_count": 1, "obj_id": 5, "scene_id": 1}]
    (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    return truth


@pytest.fixture(scope="module")
def bop_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("bop")
    return root, write_bop(root)


def generator(root, split="train_pbr", **kwargs):
    kwargs.setdefault("image_size", 128)
    kwargs.setdefault("shuffle", False)
    return BopGenerator(str(root), split, **kwargs)


# === Reading ===


def test_poses_cameras_and_boxes_value_by_value(bop_root):
    root, truth = bop_root
    with pytest.warns(UserWarning, match="below min_visibility"):
        g = generator(root, object_ids=(5, 1))
    assert g.class_to_name == {0: "obj_000005", 1: "obj_000001"}
    # Kept: visib_fract >= 0.1 with a visible box. Scene 1 image 2 keeps nothing (0.0999, and -1 boxes).
    kept = {(1, 0): [0], (1, 1): [0, 1], (3, 4): [1]}
    assert [g.image_key(i) for i in range(g.size())] == list(kept)
    for index, ((scene_id, im_id), gt_ids) in enumerate(kept.items()):
        a = g.load_annotations(index)
        np.testing.assert_array_equal(g.load_camera_matrix(index), camera(scene_id, im_id))
        objects = [LAYOUT["train_pbr", scene_id][im_id][k][0] for k in gt_ids]
        np.testing.assert_array_equal(a["object_ids"], objects)
        np.testing.assert_array_equal(a["labels"], [{5: 0, 1: 1}[o] for o in objects])
        for row, gt_id in enumerate(gt_ids):
            R, t, (x, y, w, h) = truth["train_pbr", scene_id, im_id, gt_id]
            np.testing.assert_allclose(a["rotations"][row, :3], matrix_to_axis_angle(R), atol=1e-12)
            np.testing.assert_array_equal(a["translations"][row], t)
            np.testing.assert_array_equal(a["bboxes"][row], [x, y, x + w, y + h])
            centre = camera(scene_id, im_id) @ t
            np.testing.assert_allclose(a["translations_x_y_2D"][row], centre[:2] / centre[2])
        assert g.load_image(index).shape == (HEIGHT, WIDTH, 3)
    assert g.load_depth(0).dtype == np.float32 and g.load_depth(0)[0, 0] == pytest.approx(900.0)  # 9000 x 0.1 mm


def test_the_visibility_filter_keeps_what_is_at_least_min_visibility_visible(bop_root):
    root, _ = bop_root
    counts = {}
    for threshold in (0.0, 0.0999, 0.1, 0.5, 0.95):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the skipped instances are reported
            g = generator(root, min_visibility=threshold)
        counts[threshold] = sum(len(g.load_annotations(i)["labels"]) for i in range(g.size()))
    # Visible instances: 0.9, 0.05, 0.1, 1.0, 0.0999, 0.5, 0.7 (the -1 box never counts).
    assert counts == {0.0: 7, 0.0999: 6, 0.1: 5, 0.5: 4, 0.95: 1}
    with pytest.raises(ValueError, match="min_visibility must be in"):
        generator(root, min_visibility=1.5)


def test_symmetries_from_models_info_decide_add_s(bop_root):
    root, _ = bop_root
    infos = read_bop_models_info(str(root / "models" / "models_info.json"))
    assert {i: m.symmetric for i, m in infos.items()} == {1: False, 5: True, 10: True}
    np.testing.assert_array_equal(infos[10].symmetries_discrete, np.reshape(SYMMETRY_180_Z, (1, 4, 4)))
    np.testing.assert_array_equal(infos[5].symmetries_continuous[0]["axis"], [0, 0, 1])
    assert infos[1].info.diameter == pytest.approx(np.linalg.norm(object_size(1)))
    with pytest.warns(UserWarning):
        g = generator(root, min_visibility=0.0)
    assert g.symmetric_object_ids == {5, 10}
    assert g.class_to_symmetric == {0: False, 1: True, 2: True}  # classes of objects 1, 5, 10
    flags = {int(o): bool(s) for i in range(g.size())
             for o, s in zip(g.load_annotations(i)["object_ids"], g.load_annotations(i)["rotations"][:, 3])}
    assert flags == {1: False, 5: True, 10: True}
    with pytest.warns(UserWarning):
        assert generator(root, min_visibility=0.0, symmetric=()).symmetric_object_ids == frozenset()


def test_metric_points_come_from_models_eval_where_it_has_the_object(bop_root):
    root, _ = bop_root
    with pytest.warns(UserWarning):
        g = generator(root)
    points = g.get_models_3d_points_dict()
    assert len(points[0]) == 608  # obj 1: models_eval's dense box
    assert len(points[1]) == 8  # obj 5: the models/ mesh
    np.testing.assert_allclose(g.get_bbox_3d_dict()[0], box_corners(-object_size(1) / 2, object_size(1)))


def test_scenes_targets_and_the_mask_of_the_6dof_augmentation(bop_root):
    root, truth = bop_root
    g = generator(root, "test", scene_ids=[1], targets=str(root / "test_targets_bop19.json"))
    assert [g.image_key(i) for i in range(g.size())] == [(1, 7)]
    with pytest.warns(UserWarning):
        g = generator(root, "train_pbr", scene_ids=[1], min_visibility=0.0, use_6dof_augmentation=True)
    index = [g.image_key(i) for i in range(g.size())].index((1, 1))
    mask = g.load_mask(index)
    for k in range(2):
        own = cv2.imread(str(root / "train_pbr" / "000001" / "mask_visib" / f"000001_{k:06d}.png"), 0) > 0
        assert np.all(mask[own] == k + 1)
    np.testing.assert_array_equal(g.mask_values(g.load_annotations(index)), [1, 2])
    assert sorted(np.unique(mask)) == [0, 1, 2]
    inputs, targets = g[0]  # the augmentation runs with these masks
    assert inputs[0].shape == (1, 128, 128, 3)


def test_bad_input_names_what_is_wrong(bop_root, tmp_path):
    root, _ = bop_root
    with pytest.raises(ValueError, match=r"lists \[1, 5, 10\]"):
        generator(root, object_ids=(1, 4))
    with pytest.raises(FileNotFoundError, match=r"has \['test', 'train_pbr'\]"):
        generator(root, "val")
    with pytest.raises(ValueError, match=r"which has \[1, 3\]"):
        generator(root, scene_ids=[2])
    with pytest.raises(FileNotFoundError, match="models folder"):
        generator(tmp_path, "test")


def test_the_registry_builds_both_splits(bop_root):
    root, _ = bop_root
    parser = argparse.ArgumentParser()
    registry.add_dataset_subcommands(parser, "train.py")
    args = parser.parse_args(["bop", str(root), "--object-ids", "5", "1", "--min-visibility", "0.5"])
    assert args.split == "train_pbr" and args.test_split == "test" and args.min_visibility == 0.5
    with pytest.warns(UserWarning):
        train = registry.create_generator(args, "train", image_size=128)
    test = registry.create_generator(args, "test", image_size=128)
    assert (train.split, test.split) == ("train_pbr", "test")
    assert train.class_to_name == test.class_to_name == {0: "obj_000005", 1: "obj_000001"}
    assert [test.image_key(i) for i in range(test.size())] == [(1, 0), (1, 7)]
    assert registry.DATASETS["bop"].run_name(args) == "bop"


# === The results CSV ===

ROTATION_Z_90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def test_a_row_is_exactly_what_bop_toolkit_reads():
    estimate = BopEstimate(2, 3, 5, 0.75, ROTATION_Z_90, np.array([10.5, -2.0, 300.0]), 0.125)
    assert BOP_CSV_HEADER == "scene_id,im_id,obj_id,score,R,t,time"
    assert format_row(estimate) == "2,3,5,0.75,0.0 -1.0 0.0 1.0 0.0 0.0 0.0 0.0 1.0,10.5 -2.0 300.0,0.125"
    unknown = BopEstimate(1, 0, 1, 1.0, np.eye(3), np.zeros(3))
    assert format_row(unknown).endswith(",-1.0")
    text = format_csv([estimate, unknown])
    assert text.splitlines()[0] == BOP_CSV_HEADER and text.endswith("\n") and text.count("\n") == 3
    # bop_toolkit's reader: 7 comma-separated fields, R and t space-separated.
    fields = text.splitlines()[1].split(",")
    assert len(fields) == 7 and len(fields[4].split()) == 9 and len(fields[5].split()) == 3


def test_csv_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    estimates = [BopEstimate(1, i, 5, float(rng.random()), axis_angle_to_matrix(rng.normal(size=3)),
                             rng.normal(size=3) * 500, 0.0625) for i in range(4)]
    path = write_bop_csv(tmp_path / "epose_lmo-test.csv", estimates)
    back = read_bop_csv(path)
    assert len(back) == 4
    for a, b in zip(estimates, back):
        assert (a.scene_id, a.im_id, a.obj_id, a.score, a.time) == (b.scene_id, b.im_id, b.obj_id, b.score, b.time)
        np.testing.assert_array_equal(a.R, b.R)  # repr() of a float64 reads back bit for bit
        np.testing.assert_array_equal(a.t, b.t)
    with pytest.raises(ValueError, match="line 2: 6 comma-separated fields"):
        parse_csv(BOP_CSV_HEADER + "\n1,2,3,0.5,1 0 0 0 1 0 0 0 1,1 2 3\n")


def test_estimates_of_an_image_name_objects_and_share_its_time():
    detections = Detections(boxes=np.zeros((2, 4)), scores=np.array([0.9, 0.4]), labels=np.array([1, 0]),
                            axis_angle=np.array([[0.0, 0.0, np.pi / 2], [0.0, 0.0, 0.0]]),
                            translations=np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]), scalings=None)
    rows = estimates_of_image(4, 9, detections, {0: 5, 1: 10}, seconds=0.2)
    assert [(r.scene_id, r.im_id, r.obj_id, r.score, r.time) for r in rows] == [(4, 9, 10, 0.9, 0.2),
                                                                                   (4, 9, 5, 0.4, 0.2)]
    np.testing.assert_allclose(rows[0].R, ROTATION_Z_90, atol=1e-15)
    np.testing.assert_array_equal(rows[1].t, [4.0, 5.0, 6.0])


# === The synthetic writer's BOP layout ===


def test_the_synthetic_bop_layout_holds_the_linemod_layouts_images(tmp_path):
    synthetic = pytest.importorskip("generators.synthetic")
    spec = synthetic.DatasetSpec(num_images=3, seed=1, objects=synthetic.select_objects(["duck", "torus", "lego"]),
                                 width=96, height=72, camera_K=synthetic.camera_for(96, 72))
    linemod = synthetic.generate_dataset(tmp_path / "linemod", spec)
    bop = synthetic.generate_dataset(tmp_path / "bop", dataclasses.replace(spec, layout="bop"))
    assert synthetic.read_info(bop)["layout"] == "bop" and "layout" not in synthetic.read_info(linemod)
    infos = read_bop_models_info(str(bop / "models" / "models_info.json"))
    assert {i: m.symmetric for i, m in infos.items()} == {8: True, 9: False, 10: True}
    np.testing.assert_array_equal(infos[10].symmetries_continuous[0]["axis"], [0, 1, 0])  # the torus's axis
    # The lego brick: its three quarter turns about the studs' axis (y), discrete.
    assert infos[8].symmetries_discrete.shape == (3, 4, 4) and not infos[8].symmetries_continuous
    quarter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(infos[8].symmetries_discrete[0][:3, :3], quarter, atol=1e-9)
    np.testing.assert_allclose(infos[8].symmetries_discrete[:, :3, 3], 0.0)
    for obj_id in (9, 10):
        gt_yml = yaml.safe_load((linemod / "data" / f"{obj_id:02d}" / "gt.yml").read_text())
        for split, ids_file in (("train", "train.txt"), ("test", "test.txt")):
            ids = [int(v) for v in (linemod / "data" / f"{obj_id:02d}" / ids_file).read_text().split()]
            folder = bop / split / f"{obj_id:06d}"
            scene_gt = json.loads((folder / "scene_gt.json").read_text())
            info = json.loads((folder / "scene_gt_info.json").read_text())
            camera_table = json.loads((folder / "scene_camera.json").read_text())
            assert sorted(int(k) for k in scene_gt) == ids
            for im_id in ids:
                (entry,), (gt_info,) = scene_gt[str(im_id)], info[str(im_id)]
                assert entry["cam_R_m2c"] == gt_yml[im_id][0]["cam_R_m2c"] and entry["obj_id"] == obj_id
                assert entry["cam_t_m2c"] == gt_yml[im_id][0]["cam_t_m2c"]
                np.testing.assert_allclose(np.reshape(camera_table[str(im_id)]["cam_K"], (3, 3)), spec.camera_K)
                rgb_bop = cv2.imread(str(folder / "rgb" / f"{im_id:06d}.png"))
                rgb_linemod = cv2.imread(str(linemod / "data" / f"{obj_id:02d}" / "rgb" / f"{im_id:04d}.png"))
                np.testing.assert_array_equal(rgb_bop, rgb_linemod)
                visible = cv2.imread(str(folder / "mask_visib" / f"{im_id:06d}_000000.png"), 0) > 0
                whole = cv2.imread(str(folder / "mask" / f"{im_id:06d}_000000.png"), 0) > 0
                assert gt_info["px_count_visib"] == visible.sum() and np.all(whole[visible])
                assert gt_info["px_count_all"] >= whole.sum()
                assert gt_info["visib_fract"] == pytest.approx(visible.sum() / gt_info["px_count_all"])
                x1, y1, x2, y2 = bbox_from_mask(visible)
                assert gt_info["bbox_visib"] == [x1, y1, x2 - x1, y2 - y1]
    targets = json.loads((bop / "test_targets_bop19.json").read_text())
    assert {(t["scene_id"], t["obj_id"]) for t in targets} <= {(8, 8), (9, 9), (10, 10)}
    g = BopGenerator(str(bop), "train", image_size=128, min_visibility=0.0)
    assert g.symmetric_object_ids == {8, 10} and g.size() == 6  # 2 training images of each object


# === train.py and evaluate.py ===


@pytest.mark.slow
def test_train_one_step_then_evaluate_writes_the_bop_csv(bop_root, tmp_path):
    import train
    from epose.apps.evaluate_cli import main as evaluate_main

    root, _ = bop_root
    argv = ["--phi", "0", "--image-size", "128", "--workers", "0", "--seed", "0", "--run-eagerly",
            "--no-color-augmentation", "--no-evaluation", "--epochs", "1", "--steps", "1",
            "--snapshot-path", str(tmp_path), "bop", str(root), "--split", "train_pbr", "--object-ids", "1", "5", "10"]
    assert train.main(argv) == 0
    run = tmp_path / "bop"
    assert json.loads((run / "config.json").read_text())["dataset"]["type"] == "bop"
    csv = tmp_path / "epose_synthetic-test.csv"
    code = evaluate_main(["--weights", str(run), "--score-threshold", "0.0", "--bop-csv", str(csv),
                          "--report", str(tmp_path / "report.json"),
                          "bop", str(root), "--object-ids", "1", "5", "10"])
    assert code == 0
    lines = csv.read_text().splitlines()
    assert lines[0] == BOP_CSV_HEADER and len(lines) > 1
    estimates = read_bop_csv(csv)
    assert {(e.scene_id, e.im_id) for e in estimates} <= {(1, 0), (1, 7)}
    assert {e.obj_id for e in estimates} <= {1, 5, 10}
    times = {(e.scene_id, e.im_id): e.time for e in estimates}
    assert all(e.time == times[e.scene_id, e.im_id] > 0 for e in estimates)  # one time per image
    for e in estimates:
        np.testing.assert_allclose(e.R @ e.R.T, np.eye(3), atol=1e-6)


def test_bop_csv_needs_the_bop_dataset(tmp_path, capsys):
    from epose.apps.evaluate_cli import main as evaluate_main

    os.makedirs(tmp_path / "lm")
    assert evaluate_main(["--weights", "w.h5", "--bop-csv", "x.csv", "linemod", str(tmp_path / "lm")]) == 2
    assert "--bop-csv writes BOP results and needs the bop dataset" in capsys.readouterr().err


# === inference.py ===


def test_inference_finds_scene_and_object_ids(bop_root, tmp_path):
    from epose.apps.inference import bop_output, parse_args
    from epose.apps.runs import BadInput

    root, _ = bop_root
    rgb = root / "test" / "000001" / "rgb"
    base = ["--weights", "w", "--input", str(rgb), "--output", str(tmp_path), "--bop-csv", "x.csv"]
    output = bop_output(parse_args(base), {0: "obj_000005", 1: "obj_000010"}, 2)
    assert (output.scene_id, output.object_ids) == (1, {0: 5, 1: 10})
    output = bop_output(parse_args(base + ["--bop-scene-id", "4", "--object-ids", "1,5"]), {}, 2)
    assert (output.scene_id, output.object_ids) == (4, {0: 1, 1: 5})
    with pytest.raises(BadInput, match="--object-ids"):
        bop_output(parse_args(base), {0: "duck", 1: "can"}, 2)
    with pytest.raises(BadInput, match="--bop-scene-id"):
        bop_output(parse_args(base[:3] + [str(tmp_path)] + base[4:]), {0: "obj_000001"}, 1)


@pytest.mark.slow
def test_inference_writes_the_bop_csv_of_a_scene_folder(bop_root, tmp_path):
    import inference
    from efficientpose.weights import save_weights
    from tests._inference_fixture import tiny_model

    root, _ = bop_root
    model = tiny_model(score_threshold=0.3)
    save_weights(model, tmp_path / "best.h5")
    config = {"model": model.config.to_dict(), "class_names": ["obj_000001", "obj_000005"]}
    (tmp_path / "config.json").write_text(json.dumps(config))
    scene = root / "test" / "000001"
    csv, out = tmp_path / "epose_synthetic-test.csv", tmp_path / "out"
    assert inference.main(["--weights", str(tmp_path), "--input", str(scene / "rgb"), "--camera-file",
                           str(scene / "scene_camera.json"), "--output", str(out), "--no-progress", "--no-images",
                           "--bop-csv", str(csv)]) == 0
    report = json.loads((out / "predictions.json").read_text())
    for image in report["images"]:  # each image's own K from scene_camera.json
        np.testing.assert_allclose(image["camera_matrix"], camera(1, int(image["image"][:6])))
    expected = [(1, int(image["image"][:6]), [1, 5][d["class_id"]], d["score"], image["seconds"])
                for image in report["images"] for d in image["detections"]]
    estimates = read_bop_csv(csv)
    assert expected and [(e.scene_id, e.im_id, e.obj_id, e.score, e.time) for e in estimates] == expected
    first = report["images"][0]["detections"][0]
    np.testing.assert_array_equal(estimates[0].R, first["rotation_matrix"])
    np.testing.assert_array_equal(estimates[0].t, first["translation"])


def test_the_reader_and_the_csv_import_no_tensorflow():
    import subprocess
    import sys

    code = ("import sys, generators.bop, eval.bop_results; "
            "print(sorted(m for m in ('tensorflow', 'keras') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr[-2000:]
