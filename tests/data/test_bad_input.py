"""Bad input: errors that name the file and id, or skipped images counted with a warning."""

import os
import shutil

import numpy as np
import pytest
import yaml

from generators.linemod import LinemodGenerator
from generators.occlusion import OcclusionGenerator
from tests import _linemod_fixture as fixture


@pytest.fixture
def root(tmp_path):
    fixture.make_linemod(str(tmp_path), object_ids=(1, 10), num_images=8, occlusion=True)
    return str(tmp_path)


def _edit_yaml(path, change):
    with open(path) as handle:
        content = yaml.safe_load(handle)
    change(content)
    with open(path, "w") as handle:
        yaml.safe_dump(content, handle)


def test_missing_folders_and_files(root, tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        LinemodGenerator(str(tmp_path / "nowhere"), 1)
    shutil.rmtree(os.path.join(root, "models"))
    with pytest.raises(FileNotFoundError, match="models"):
        LinemodGenerator(root, 1)


def test_missing_split_gt_and_ply(root):
    os.remove(os.path.join(root, "data", "01", "train.txt"))
    with pytest.raises(FileNotFoundError, match=r"01.train\.txt"):
        LinemodGenerator(root, 1)
    os.remove(os.path.join(root, "data", "10", "gt.yml"))
    with pytest.raises(FileNotFoundError, match=r"10.gt\.yml"):
        LinemodGenerator(root, 10)
    os.remove(os.path.join(root, "models", "obj_05.ply"))
    with pytest.raises(FileNotFoundError, match=r"obj_05\.ply \(object id 5\)"):
        OcclusionGenerator(root)


def test_object_id_the_dataset_lacks(root):
    with pytest.raises(ValueError, match=r"Object id 4 is not in the dataset.*\[1, 2, 10\]"):
        LinemodGenerator(root, 4)


def test_corrupt_ply_names_file_and_id(root):
    with open(os.path.join(root, "models", "obj_10.ply"), "wb") as handle:
        handle.write(b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n")
    with pytest.raises(ValueError, match=r"obj_10\.ply \(object id 10\)"):
        LinemodGenerator(root, 10)


def test_images_without_gt_or_with_empty_mask_are_skipped_and_counted(root):
    scene = os.path.join(root, "data", "01")
    _edit_yaml(os.path.join(scene, "gt.yml"), lambda gt: gt.pop(1))
    _edit_yaml(os.path.join(scene, "gt.yml"), lambda gt: gt[2][0].update(obj_id=9))
    import cv2
    cv2.imwrite(os.path.join(scene, "mask", "0004.png"), np.zeros((480, 640, 3), dtype=np.uint8))
    os.remove(os.path.join(scene, "rgb", "0005.png"))
    with pytest.warns(UserWarning, match="skipped 1 of 6 images") as record:
        gen = LinemodGenerator(root, 1, image_size=128)
    assert gen.size() == 2 and [e.image_id for e in gen.examples] == [0, 6]
    assert gen.skipped == {
        "rgb file missing": [5],
        "no gt.yml entry": [1],
        "no gt.yml entry for object ids (1,)": [2],
        "empty mask for object 1": [4],
    }
    assert len(record) == 4
    # every remaining image has correct, non-empty targets
    for i in range(gen.size()):
        _, targets = gen[i]
        assert (targets["classification"][0, :, -1] == 1).sum() >= 1


def test_no_usable_image_is_an_error(root):
    scene = os.path.join(root, "data", "01")
    _edit_yaml(os.path.join(scene, "gt.yml"), lambda gt: [e.update(obj_id=9) for v in gt.values() for e in v])
    with pytest.warns(UserWarning), pytest.raises(ValueError, match="No usable image"):
        LinemodGenerator(root, 1)


def test_occlusion_without_valid_poses(root):
    shutil.rmtree(os.path.join(root, "data", "02", "valid_poses", "glue"))
    with pytest.raises(FileNotFoundError, match=r"valid_poses.glue.*object id 11"):
        OcclusionGenerator(root)
    with pytest.raises(ValueError, match="subset of the Occlusion objects"):
        OcclusionGenerator(root, object_ids=(1, 2))


def test_bad_arguments(root):
    with pytest.raises(ValueError, match="multiple of 128"):
        LinemodGenerator(root, 1, image_size=300)
    with pytest.raises(ValueError, match="batch_size"):
        LinemodGenerator(root, 1, batch_size=0)
    with pytest.raises(ValueError, match="loss_model_from=13"):
        LinemodGenerator(root, 1, loss_model_from=13)


def test_non_finite_or_non_rotation_poses_are_skipped_when_the_generator_is_built(root):
    scene = os.path.join(root, "data", "01")

    def spoil(gt):
        gt[0][0]["cam_t_m2c"][2] = float("nan")
        gt[1][0]["cam_R_m2c"] = [2.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]  # a stretch, not a rotation
        gt[6][0]["cam_t_m2c"] = [0.0, 0.0, -500.0]

    _edit_yaml(os.path.join(scene, "gt.yml"), spoil)
    _edit_yaml(os.path.join(scene, "info.yml"), lambda info: info[4]["cam_K"].__setitem__(0, float("inf")))
    with pytest.warns(UserWarning, match="skipped 1 of 6 images") as record:
        gen = LinemodGenerator(root, 1, image_size=128)
    assert gen.skipped == {
        "NaN or infinite cam_R_m2c / cam_t_m2c in gt.yml": [0],
        "cam_R_m2c is not a rotation matrix in gt.yml": [1],
        "cam_t_m2c with the object behind the camera (z <= 0) in gt.yml": [6],
        "cam_K not finite or without positive focal lengths in info.yml": [4],
    }
    assert len(record) == 4 and [e.image_id for e in gen.examples] == [2, 5]


def test_an_image_damaged_after_the_build_is_skipped_counted_and_replaced(root):
    import warnings

    gen = LinemodGenerator(root, 1, image_size=128, batch_size=2, shuffle=False)
    damaged = gen.examples[1].image_path
    with open(damaged, "wb") as handle:
        handle.write(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.warns(UserWarning, match=r"skipped image 1: Cannot read the image .*0001\.png.*1 of 6 images"):
        inputs, targets = gen.compute_inputs_targets([0, 1])
    assert inputs[0].shape[0] == 2 and gen.unreadable.keys() == {1}
    # Known from now on: no second warning, and its place is taken by the next readable image.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        images, _, used = gen.load_readable_group([1, 5])
    assert used == [2, 5] and len(images) == 2
    for example in gen.examples:
        os.remove(example.image_path)
    with pytest.raises(OSError, match="none of the 6 images can be read"):
        with pytest.warns(UserWarning):
            gen.load_readable_group([0])
