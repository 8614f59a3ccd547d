"""LinemodGenerator and OcclusionGenerator on generated datasets (tests/_linemod_fixture.py)."""

import pickle

import numpy as np
import pytest

from epose.core import datasets, meshes
from epose.core.geometry import axis_angle_to_matrix, project_posed_points
from epose.core.outputs import transformation_target_layout
from generators.linemod import LineModGenerator, LinemodGenerator
from generators.occlusion import OcclusionGenerator
from tests import _linemod_fixture as fixture

INVALID = frozenset({(5, 0), (9, 4)})  # (object, image) left out of valid_poses


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("linemod")
    poses = fixture.make_linemod(str(root), object_ids=(1, 10), num_images=8, dense=(1,),
                                 occlusion=True, invalid=INVALID)
    return str(root), poses


def test_linemod_reads_split_poses_and_boxes(dataset):
    root, poses = dataset
    gen = LinemodGenerator(root, 1, image_size=128, shuffle=False)
    assert LineModGenerator is LinemodGenerator
    assert gen.size() == 6 and len(gen) == 6  # train.txt: ids 0, 1, 2, 4, 5, 6
    assert [e.image_id for e in gen.examples] == [0, 1, 2, 4, 5, 6]
    assert gen.num_classes() == 1 and gen.label_to_name(0) == "ape"
    cube = gen.get_bbox_3d_dict()[0]
    np.testing.assert_allclose(cube.max(0) - cube.min(0), fixture.object_size(1))
    for i, example in enumerate(gen.examples):
        ann = gen.load_annotations(i)
        obj_id, R, t = poses[1][example.image_id][0]
        assert ann["rotations"].shape == (1, 5) and ann["labels"].tolist() == [0]
        np.testing.assert_allclose(axis_angle_to_matrix(ann["rotations"][0, :3]), R, atol=1e-6)
        np.testing.assert_allclose(ann["translations"][0], t)
        np.testing.assert_allclose(gen.load_camera_matrix(i), fixture.LINEMOD_K)
        uv = project_posed_points(cube, axis_angle_to_matrix(ann["rotations"][0, :3]), t, fixture.LINEMOD_K)
        np.testing.assert_allclose(ann["bboxes"][0], np.r_[uv.min(0), uv.max(0)], atol=1.0)
        centre = fixture.LINEMOD_K @ t
        np.testing.assert_allclose(ann["translations_x_y_2D"][0], centre[:2] / centre[2])
        np.testing.assert_allclose(ann["sizes"][0], fixture.object_size(1))
        np.testing.assert_allclose(ann["scales"][0], 1.0)
        assert gen.load_image(i).dtype == np.uint8 and gen.load_image(i).shape == (480, 640, 3)
        assert gen.load_mask(i).shape == (480, 640)
    test = LinemodGenerator(root, 1, train=False, image_size=128)
    assert sorted(e.image_id for e in test.examples) == [3, 7]


def test_symmetric_table_and_parameter(dataset):
    root, _ = dataset
    eggbox = LinemodGenerator(root, 10, image_size=128)
    assert eggbox.is_symmetric_object(10) and eggbox.is_symmetric_object("eggbox")
    assert eggbox.load_annotations(0)["rotations"][0, 3] == 1.0
    assert datasets.symmetric_object_ids("linemod") == {3, 7, 10, 11}
    assert datasets.symmetric_object_ids("linemod", "efficientpose") == {10, 11}
    none = LinemodGenerator(root, 10, image_size=128, symmetric=())
    assert not none.is_symmetric_object(10) and none.load_annotations(0)["rotations"][0, 3] == 0.0
    with pytest.raises(ValueError, match="symmetry convention"):
        LinemodGenerator(root, 10, image_size=128, symmetric="sometimes")


def test_batches_layout_and_determinism(dataset):
    root, _ = dataset
    kwargs = dict(image_size=128, batch_size=4, seed=7, use_6dof_augmentation=True, use_color_augmentation=True)
    gen = LinemodGenerator(root, 1, **kwargs)
    (images, camera), targets = gen[0]
    num_anchors = gen.anchors.shape[0]
    assert images.shape == (4, 128, 128, 3) and images.dtype == np.float32
    assert camera.shape == (4, 6) and camera.dtype == np.float32
    np.testing.assert_allclose(camera[:, 4], 1000.0)
    np.testing.assert_allclose(camera[:, 5], 0.2)
    assert targets["classification"].shape == (4, num_anchors, 2)
    assert targets["regression"].shape == (4, num_anchors, 5)
    assert targets["transformation"].shape == (4, num_anchors, 9)
    assert all(v.dtype == np.float32 for v in targets.values())
    assert len(gen) == 2  # 6 images, batches of 4: the last one wraps around
    again = LinemodGenerator(root, 1, **kwargs)[0]
    np.testing.assert_array_equal(again[0][0], images)
    np.testing.assert_array_equal(again[1]["transformation"], targets["transformation"])
    # Picklable for multiprocessing workers, and the copy yields the same batch.
    clone = pickle.loads(pickle.dumps(gen))
    np.testing.assert_array_equal(clone[1][0][0], gen[1][0][0])
    # on_epoch_end reshuffles (seeded) and draws new augmentations.
    order = list(gen._order)
    gen.on_epoch_end()
    assert sorted(gen._order) == sorted(order) and list(gen._order) != order
    assert not np.array_equal(gen[0][0][0], images)


def test_scale_targets_columns(dataset):
    root, _ = dataset
    gen = LinemodGenerator(root, 1, image_size=128, scale_targets=True, shuffle=False,
                           use_6dof_augmentation=True, seed=0)
    layout = transformation_target_layout(gen.scale_targets)
    assert gen.transformation_width == 12 and layout["scale"] == slice(3, 6) and layout["anchor_state"] == slice(11, 12)
    _, targets = gen[0]
    positive = targets["transformation"][0, :, -1] == 1
    assert positive.any()
    np.testing.assert_allclose(targets["transformation"][0, positive, 3:6], 1.0)


def test_occlusion_reads_valid_instances_and_masks(dataset):
    root, poses = dataset
    gen = OcclusionGenerator(root, image_size=128, shuffle=False)
    assert gen.num_classes() == 8 and gen.size() == 6
    assert [gen.label_to_name(k) for k in range(8)] == [datasets.object_name(i) for i in datasets.OCCLUSION_OBJECT_IDS]
    for i, example in enumerate(gen.examples):
        ann = gen.load_annotations(i)
        expected = [o for o in datasets.OCCLUSION_OBJECT_IDS if (o, example.image_id) not in INVALID]
        assert ann["object_ids"].tolist() == expected
        assert ann["labels"].tolist() == [datasets.OCCLUSION_OBJECT_IDS.index(o) for o in expected]
        assert ann["rotations"][:, 3].tolist() == [float(o in (10, 11)) for o in expected]
        truth = {o: (R, t) for o, R, t in poses[2][example.image_id]}
        for k, object_id in enumerate(expected):
            R, t = truth[object_id]
            uv = project_posed_points(gen.object_models[object_id].cube, R, t, fixture.LINEMOD_K)
            np.testing.assert_allclose(ann["bboxes"][k], np.r_[uv.min(0), uv.max(0)], atol=1.0)
        values = gen.mask_values(ann)
        assert values == [datasets.OCCLUSION_MASK_VALUES[o] for o in expected]
    assert gen.get_all_3d_model_points_array_for_loss().shape == (8, 500, 3)
    (images, camera), targets = gen[0]
    assert targets["classification"].shape[-1] == 9 and targets["transformation"].shape[-1] == 9


def test_occlusion_one_class_uses_the_average_cube(dataset):
    root, _ = dataset
    gen = OcclusionGenerator(root, image_size=128, one_class=True, points="cube", scale_targets=True, shuffle=False)
    sizes = np.array([fixture.object_size(i) for i in datasets.OCCLUSION_OBJECT_IDS])
    assert gen.num_classes() == 1
    np.testing.assert_allclose(gen.get_class_priors()[0], sizes.mean(0))
    points = gen.get_all_3d_model_points_array_for_loss()
    assert points.shape == (1, 8, 3)
    np.testing.assert_allclose(points[0].max(0) - points[0].min(0), sizes.mean(0), rtol=1e-6)
    diameters = [np.linalg.norm(s) for s in sizes]
    assert gen.get_objects_diameter_dict()[0] == pytest.approx(np.mean(diameters))
    ann = gen.load_annotations(1)
    assert set(ann["labels"].tolist()) == {0}
    # target points = prior points * scale: each instance's own cube.
    for k, object_id in enumerate(ann["object_ids"]):
        np.testing.assert_allclose(points[0] * ann["scales"][k], gen.object_models[object_id].cube, atol=1e-4)
    assert ann["rotations"][:, 3].tolist() == [float(o in (10, 11)) for o in ann["object_ids"]]
    _, targets = gen[1]
    positive = targets["transformation"][0, :, -1] == 1
    scales = targets["transformation"][0, positive, 3:6]
    assert not np.allclose(scales, 1.0) and np.all(scales > 0.5)
    with pytest.raises(ValueError, match="points='cube'"):
        OcclusionGenerator(root, image_size=128, one_class=True, points="mesh")
    # ePose's "without the symmetric objects": a subset of the objects.
    subset = OcclusionGenerator(root, image_size=128, one_class=True, points="cube", object_ids=(1, 5, 6, 8, 9, 12))
    assert all(o not in (10, 11) for i in range(subset.size()) for o in subset.load_annotations(i)["object_ids"])


def test_loss_points_mesh_cube_and_swap(dataset):
    root, _ = dataset
    dense = LinemodGenerator(root, 1, image_size=128)  # ~608 vertices: evenly subsampled
    pts = dense.get_all_3d_model_points_array_for_loss()
    assert pts.shape == (1, 500, 3) and pts.dtype == np.float32
    assert not np.any(np.all(pts[0] == 0, axis=1))
    distinct = np.arange(3 * 608, dtype=np.float32).reshape(608, 3)
    assert len(np.unique(meshes.sample_points(distinct, 500), axis=0)) == 500  # distinct vertices, spread evenly
    np.testing.assert_allclose(meshes.sample_points(distinct, 500).mean(0), distinct.mean(0), rtol=0.01)
    sparse = LinemodGenerator(root, 10, image_size=128, num_points=500)  # 8 vertices: repeated, no zeros
    pts = sparse.get_all_3d_model_points_array_for_loss()[0]
    assert pts.shape == (500, 3) and not np.any(np.all(pts == 0, axis=1))
    _, counts = np.unique(pts, axis=0, return_counts=True)
    assert len(counts) == 8 and counts.max() - counts.min() <= 1
    np.testing.assert_allclose(pts.mean(0), 0.0, atol=0.1)  # no bias towards any corner
    cube = LinemodGenerator(root, 10, image_size=128, points="cube")
    np.testing.assert_allclose(cube.get_all_3d_model_points_array_for_loss()[0], cube.get_bbox_3d_dict()[0])
    # The swap experiment: object 10 trained with object 1's cube as loss points and prior.
    swap = LinemodGenerator(root, 10, image_size=128, points="cube", loss_model_from=1, scale_targets=True)
    np.testing.assert_allclose(swap.get_all_3d_model_points_array_for_loss()[0], swap.object_models[1].cube)
    np.testing.assert_allclose(swap.get_class_priors()[0], fixture.object_size(1))
    np.testing.assert_allclose(swap.load_annotations(0)["scales"][0], fixture.object_size(10) / fixture.object_size(1))
    # The evaluation scores object 10's own mesh: its instance scales become factors of that mesh, 1.
    from eval.generator_view import GeneratorView

    np.testing.assert_allclose(GeneratorView(swap).annotations(swap.load_annotations(0)).scales, 1.0, rtol=1e-6)
    mesh_swap = LinemodGenerator(root, 10, image_size=128, loss_model_from=1)
    np.testing.assert_allclose(mesh_swap.get_all_3d_model_points_array_for_loss(), pts_of(dense))
    with pytest.raises(ValueError, match="loss_model_from=4"):
        LinemodGenerator(root, 10, image_size=128, loss_model_from=4)


def pts_of(gen):
    return gen.get_all_3d_model_points_array_for_loss()


def test_models_info_written_and_read_in_one_module(tmp_path):
    vertices = np.array([[-20.0, -30.0, -50.0], [20.0, 30.0, 50.0], [0.0, 0.0, 0.0]])
    meshes.write_models_info(tmp_path / "models_info.yml", {4: meshes.model_info(vertices)})
    info = meshes.read_models_info(tmp_path / "models_info.yml")[4]
    assert info.diameter == pytest.approx(np.sqrt(40**2 + 60**2 + 100**2))
    np.testing.assert_allclose(info.minimum, [-20, -30, -50])
    np.testing.assert_allclose(info.size, [40, 60, 100])
    # Canonical corner order: corner 1 is +x of corner 0, corner 4 is +z of corner 0.
    np.testing.assert_allclose(info.cube[[0, 1, 4]], [[-20, -30, -50], [20, -30, -50], [-20, -30, 50]])
