"""Anchor targets of the common Generator on a hand-made case (an in-memory dataset)."""

import math

import numpy as np
import pytest

from epose.core.anchors import anchors_for_shape
from epose.core.geometry import axis_angle_to_matrix
from epose.core.meshes import ModelInfo
from epose.core.outputs import transformation_target_layout
from generators.common import Generator, ObjectModel, empty_annotations
from generators.targets import transformation_targets


class OneBoxGenerator(Generator):
    """A 128x128 image (scale 1 at image_size 128) with one box exactly on an anchor."""

    def __init__(self, box, height=128, points="cube", **kwargs):
        self.height = height
        size = np.array([40.0, 50.0, 60.0])
        self.box = np.asarray(box, dtype=np.float64)
        self.class_to_name = {0: "first", 1: "second"}
        self.class_labels_to_object_ids = {0: 3, 1: 7}
        self.class_object_ids = {0: (3,), 1: (7,)}
        self.symmetric_object_ids = frozenset({7})
        self.object_models = {
            3: ObjectModel(3, "first", ModelInfo(90.0, -size / 2, size), None),
            7: ObjectModel(7, "second", ModelInfo(80.0, -size / 4, size / 2), None),
        }
        super().__init__(image_size=128, shuffle=False, points=points, **kwargs)

    def size(self):
        return 1

    def load_image(self, i):
        return np.full((self.height, 128, 3), 128, dtype=np.uint8)

    def load_mask(self, i):
        return np.zeros((self.height, 128), dtype=np.uint8)

    def load_camera_matrix(self, i):
        return np.array([[500.0, 0, 64], [0, 500.0, 64], [0, 0, 1]])

    def load_annotations(self, i):
        R = axis_angle_to_matrix([0.0, 0.0, math.pi / 2])
        return self.instance_annotations([7], [R], [[10.0, -20.0, 800.0]], [self.box], self.load_camera_matrix(i))


def test_box_on_an_anchor_gives_hand_computed_targets():
    anchors, _ = anchors_for_shape((128, 128))
    # Level P3 (stride 8), location row 3, col 3: centre (28, 28); shape 0 = 32 x 32.
    index = (3 * 16 + 3) * 9
    np.testing.assert_allclose(anchors[index], [12, 12, 44, 44])
    gen = OneBoxGenerator(anchors[index], scale_targets=True)
    (images, camera), targets = gen[0]
    np.testing.assert_allclose(camera[0], [500, 500, 64, 64, 1000, 1])
    cls, reg, tra = targets["classification"][0], targets["regression"][0], targets["transformation"][0]
    assert cls.shape == (anchors.shape[0], 3) and tra.shape == (anchors.shape[0], 12)
    # The exact anchor is foreground with class 1 (object 7), box deltas 0.
    assert cls[index].tolist() == [0, 1, 1] and reg[index, -1] == 1
    np.testing.assert_allclose(reg[index, :4], 0.0, atol=1e-6)
    # rotation / pi, scale (instance is its own prior: 1), translation mm, symmetric, class, state.
    np.testing.assert_allclose(tra[index], [0, 0, 0.5, 1, 1, 1, 10, -20, 800, 1, 1, 1], atol=1e-6)
    # States agree across the three outputs; foreground anchors all have IoU >= 0.5 or are the best one.
    for out in (reg, tra):
        np.testing.assert_array_equal(out[:, -1], cls[:, -1])
    positive = cls[:, -1] == 1
    assert positive.sum() >= 1 and np.all(cls[positive, 1] == 1) and np.all(cls[~positive, :2] == 0)
    assert set(np.unique(cls[:, -1]).tolist()) <= {-1.0, 0.0, 1.0}
    layout = transformation_target_layout(gen.scale_targets)
    assert layout == {"rotation": slice(0, 3), "scale": slice(3, 6), "translation": slice(6, 9),
                      "is_symmetric": slice(9, 10), "class_id": slice(10, 11), "anchor_state": slice(11, 12)}


def test_without_scale_targets_the_original_layout():
    anchors, _ = anchors_for_shape((128, 128))
    index = (3 * 16 + 3) * 9
    gen = OneBoxGenerator(anchors[index])
    _, targets = gen[0]
    np.testing.assert_allclose(targets["transformation"][0, index], [0, 0, 0.5, 10, -20, 800, 1, 1, 1], atol=1e-6)
    assert gen.get_class_priors().tolist() == [[40, 50, 60], [20, 25, 30]]
    assert gen.get_all_3d_model_points_array_for_loss().shape == (2, 8, 3)
    assert gen.is_symmetric_object(7) and gen.class_to_symmetric == {0: False, 1: True}


def test_padding_anchors_and_empty_images():
    anchors, _ = anchors_for_shape((128, 128))
    index = (3 * 16 + 3) * 9
    centres_y = (anchors[:, 1] + anchors[:, 3]) / 2
    # The original rule: only centres outside the network input are ignored (none here).
    _, targets = OneBoxGenerator(anchors[index], height=64)[0]
    assert not np.any((targets["classification"][0, :, -1] == -1) & (centres_y >= 64) & (centres_y < 100))
    # ignore_padding_anchors: a 128 x 64 image leaves rows 64..127 as padding.
    _, targets = OneBoxGenerator(anchors[index], height=64, ignore_padding_anchors=True)[0]
    state = targets["classification"][0, :, -1]
    np.testing.assert_array_equal(state[centres_y >= 64], -1)
    assert state[index] == 1

    class Empty(OneBoxGenerator):
        def load_annotations(self, i):
            return empty_annotations()

    _, targets = Empty(anchors[index])[0]
    assert np.all(targets["classification"] == 0) and np.all(targets["transformation"] == 0)


def test_argument_checks():
    anchors, _ = anchors_for_shape((128, 128))
    with pytest.raises(ValueError, match="batch_size"):
        OneBoxGenerator(anchors[0], batch_size=0)
    with pytest.raises(ValueError, match="points must be one of"):
        OneBoxGenerator(anchors[0], points="vertices")
    with pytest.raises(ValueError, match="needs one mesh per class"):
        OneBoxGenerator(anchors[0], points="mesh")  # these models have no mesh
    with pytest.raises(ValueError, match="scale_range"):
        OneBoxGenerator(anchors[0], scale_range=(1.3, 0.7))


def test_transformation_target_rows_follow_the_shared_layout():
    annotations = {
        "rotations": np.array([[math.pi / 2, 0.0, -math.pi, 1.0, 4.0]]),
        "translations": np.array([[10.0, -20.0, 800.0]]),
        "scales": np.array([[1.5, 1.0, 0.5]]),
    }
    # rotation / pi, translation, is_symmetric, class id.
    np.testing.assert_allclose(transformation_targets(annotations), [[0.5, 0.0, -1.0, 10.0, -20.0, 800.0, 1.0, 4.0]])
    with_scale = transformation_targets(annotations, scale_targets=True)
    layout = transformation_target_layout(scale_targets=True)
    np.testing.assert_allclose(with_scale[0, layout["scale"]], [1.5, 1.0, 0.5])
    np.testing.assert_allclose(with_scale[0, layout["translation"]], [10.0, -20.0, 800.0])
    assert with_scale.shape == (1, layout["anchor_state"].start)
    empty = {"rotations": np.zeros((0, 5)), "translations": np.zeros((0, 3)), "scales": np.zeros((0, 3))}
    assert transformation_targets(empty, scale_targets=True).shape == (0, 11)
