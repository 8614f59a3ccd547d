"""6DoF and colour augmentation: geometry stays consistent with the image."""

import pickle

import numpy as np
import pytest

from generators import augmentation
from epose.core.geometry import axis_angle_to_matrix, bbox_from_mask, project_posed_points
from generators.linemod import LinemodGenerator
from generators.occlusion import OcclusionGenerator
from tests import _linemod_fixture as fixture


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    path = tmp_path_factory.mktemp("aug")
    fixture.make_linemod(str(path), object_ids=(1,), num_images=8, occlusion=True)
    return str(path)


def rasterized_box(corners_2d, shape=fixture.IMAGE_SHAPE):
    """The mask box the fixture would draw for these projected corners."""
    mask = np.zeros(shape, dtype=np.uint8)
    fixture.fill_box(mask, corners_2d, 255)
    return bbox_from_mask(mask)


@pytest.mark.parametrize("scale_range", [(0.7, 1.3), (1.0, 1.0)])
def test_projected_cube_stays_within_one_pixel_of_the_augmented_box(root, scale_range):
    gen = LinemodGenerator(root, 1, image_size=128, use_6dof_augmentation=True,
                           chance_no_augmentation=0.0, scale_range=scale_range)
    cube = gen.get_bbox_3d_dict()[0]
    K = gen.load_camera_matrix(0)
    errors, continuous = [], []
    for trial in range(60):
        i = trial % gen.size()
        before = gen.load_annotations(i)
        image, ann = gen.random_transform_group_entry(gen.load_image(i), gen.load_annotations(i),
                                                      gen.load_mask(i), K, np.random.default_rng(trial))
        assert len(ann["labels"]) == 1 and image.shape == (480, 640, 3) and image.dtype == np.uint8
        uv = project_posed_points(cube, axis_angle_to_matrix(ann["rotations"][0, :3]), ann["translations"][0], K)
        errors.append(np.abs(rasterized_box(uv) - ann["bboxes"][0]).max())
        continuous.append(np.abs(np.r_[uv.min(0), uv.max(0)] - ann["bboxes"][0]).max())
        centre = K @ ann["translations"][0]
        np.testing.assert_allclose(ann["translations_x_y_2D"][0], centre[:2] / centre[2], atol=1e-6)
        # The object is seen from the same direction (the ray in the object frame is kept)
        # and its distance shrinks by the zoom.
        ray_before = axis_angle_to_matrix(before["rotations"][0, :3]).T @ before["translations"][0]
        ray_after = axis_angle_to_matrix(ann["rotations"][0, :3]).T @ ann["translations"][0]
        np.testing.assert_allclose(ray_after / np.linalg.norm(ray_after), ray_before / np.linalg.norm(ray_before), atol=1e-9)
        zoom = np.linalg.norm(ray_before) / np.linalg.norm(ray_after)
        assert scale_range[0] - 1e-9 <= zoom <= scale_range[1] + 1e-9
    assert max(errors) <= 1.0
    assert max(continuous) <= 1.5  # the fixture's own rasterization adds up to ~0.5 px
    # something happened
    assert np.median(continuous) < 1.0


def test_objects_that_leave_the_image_are_dropped():
    K = fixture.LINEMOD_K
    mask = np.zeros((480, 640), dtype=np.uint8)
    mask[5:25, 600:630] = 21   # near the top-right corner: leaves the image when zoomed 1.3
    mask[230:250, 310:340] = 128  # at the principal point: stays
    image = np.zeros((480, 640, 3), dtype=np.uint8)
    rotations = np.zeros((2, 3))
    translations = np.array([[(615 - K[0, 2]) * 900 / K[0, 0], (15 - K[1, 2]) * 900 / K[1, 1], 900.0], [0, 0, 900.0]])
    out = augmentation.augment_6dof(image, mask, rotations, translations, [21, 128], K, angle=0.0, scale=1.3)
    assert out["valid"].tolist() == [False, True]
    np.testing.assert_allclose(out["translations"][1], [0, 0, 900 / 1.3])
    gone = augmentation.augment_6dof(image, mask, rotations[:1], translations[:1], [21], K, angle=0.0, scale=1.3)
    assert gone is None


def test_occlusion_augmentation_keeps_every_visible_object_consistent(root):
    # In-plane rotation only: exact for every object. (A zoom about the principal point is
    # affine, not a rigid motion: for objects far from (cx, cy) its boxes drift by ~2 px at
    # 10% zoom; the Linemod test above covers the zoom near the centre.)
    gen = OcclusionGenerator(root, image_size=128, use_6dof_augmentation=True, chance_no_augmentation=0.0,
                             scale_range=(1.0, 1.0))
    K = gen.load_camera_matrix(0)
    before = gen.load_annotations(0)
    whole = set()  # objects that no other object hides (their mask box is their projected box)
    for k, object_id in enumerate(before["object_ids"]):
        uv = project_posed_points(gen.object_models[object_id].cube, axis_angle_to_matrix(before["rotations"][k, :3]), before["translations"][k], K)
        if np.abs(rasterized_box(uv) - before["bboxes"][k]).max() == 0:
            whole.add(int(object_id))
    assert len(whole) >= 4
    for trial in range(6):
        image, ann = gen.random_transform_group_entry(gen.load_image(0), gen.load_annotations(0), gen.load_mask(0),
                                                      K, np.random.default_rng(trial))
        for k, object_id in enumerate(ann["object_ids"]):
            uv = project_posed_points(gen.object_models[object_id].cube, axis_angle_to_matrix(ann["rotations"][k, :3]), ann["translations"][k], K)
            box = rasterized_box(uv)
            # objects cut by the image border keep the visible part of their box
            inside = np.all(uv >= 0) and np.all(uv[:, 0] < 640) and np.all(uv[:, 1] < 480)
            if inside and int(object_id) in whole:
                assert np.abs(box - ann["bboxes"][k]).max() <= 1.0
            assert ann["labels"][k] == gen.object_ids_to_class_labels[object_id]




def test_colour_operations_and_randaugment():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    for name, op in augmentation.COLOR_OPERATIONS.items():
        out = op(image.copy(), 10.0, np.random.default_rng(1))
        assert out.shape == image.shape and out.dtype == np.uint8, name
    np.testing.assert_array_equal(augmentation.op_invert(image, 5, rng), 255 - image)
    assert np.all(augmentation.op_posterize(image, 30, rng) % 64 == 0)  # 2 bits left
    aug = augmentation.RandAugmentColor()
    a = aug(image, np.random.default_rng(5))
    b = pickle.loads(pickle.dumps(aug))(image, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, image)
    with pytest.raises(ValueError, match="Unknown colour operations"):
        augmentation.RandAugmentColor(operations=["shear"])
    with pytest.raises(ValueError, match="magnitude"):
        augmentation.RandAugmentColor(magnitude=(1, 40))


def test_chance_no_augmentation_leaves_images_alone(root):
    gen = LinemodGenerator(root, 1, image_size=128, use_6dof_augmentation=True, use_color_augmentation=True,
                           chance_no_augmentation=1.0)
    image, ann = gen.random_transform_group_entry(gen.load_image(0), gen.load_annotations(0), gen.load_mask(0),
                                                  gen.load_camera_matrix(0), np.random.default_rng(0))
    np.testing.assert_array_equal(image, gen.load_image(0))
    np.testing.assert_array_equal(ann["bboxes"], gen.load_annotations(0)["bboxes"])
