"""Training crops (``generators.crop``, ``Generator(train_crop=...)``): the window, the camera, the targets."""

import numpy as np
import pytest

from epose.core.anchors import num_anchors_for_size
from epose.core.outputs import transformation_target_layout
from generators import crop
from generators.linemod import LinemodGenerator
from tests import _linemod_fixture as fixture


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("linemod")
    fixture.make_linemod(str(root), object_ids=(1, 10), num_images=8, seed=0)
    return str(root)


def test_the_window_holds_a_box_that_fits_and_stays_in_the_content():
    rng = np.random.default_rng(0)
    box = np.array([[300.0, 200.0, 380.0, 290.0]])
    for _ in range(200):
        x0, y0 = crop.crop_window(box, (384, 512), 256, rng)
        assert 0 <= x0 <= 512 - 256 and 0 <= y0 <= 384 - 256
        assert x0 <= 300 and x0 + 256 >= 380 and y0 <= 200 and y0 + 256 >= 290
    # Drawn, not fixed: the windows that hold the box are many.
    starts = {crop.crop_window(box, (384, 512), 256, rng) for _ in range(50)}
    assert len(starts) > 10


def test_a_box_larger_than_the_window_centres_it_and_an_empty_image_gets_any_window():
    rng = np.random.default_rng(1)
    assert crop.crop_window([[0.0, 10.0, 300.0, 50.0]], (384, 512), 128, rng)[0] == 150 - 64
    for _ in range(50):
        x0, y0 = crop.crop_window(np.zeros((0, 4)), (384, 512), 256, rng)
        assert 0 <= x0 <= 256 and 0 <= y0 <= 128
    # Content smaller than the window on an axis: the window starts at 0 there.
    assert crop.crop_window([[10.0, 10.0, 40.0, 40.0]], (100, 512), 128, rng)[1] == 0


def test_crop_annotations_shift_clip_and_drop_the_instances_whose_centre_leaves():
    annotations = {"bboxes": np.array([[100.0, 100.0, 180.0, 160.0], [10.0, 10.0, 60.0, 50.0]]),
                   "translations_x_y_2D": np.array([[140.0, 130.0], [35.0, 30.0]]),
                   "labels": np.array([0, 1])}
    cropped, keep = crop.crop_annotations(annotations, (64, 80), 128)
    assert keep.tolist() == [True, False]
    np.testing.assert_allclose(cropped["bboxes"][0], [36.0, 20.0, 116.0, 80.0])
    np.testing.assert_allclose(cropped["translations_x_y_2D"][0], [76.0, 50.0])
    np.testing.assert_allclose(cropped["bboxes"][1], [0.0, 0.0, 0.0, 0.0])  # clipped away
    assert annotations["bboxes"][0, 0] == 100.0  # the input is not changed


def test_shift_camera_keeps_the_back_projection_of_every_pixel():
    K = fixture.LINEMOD_K
    scale, offset = 0.8, (64, 32)
    shifted = crop.shift_camera(K, offset, scale)
    # A pixel u of the window is pixel u + x0 of the whole input: x / scale - cx must agree.
    for u in (0.0, 17.5, 255.0):
        assert (u / scale - shifted[0, 2]) == pytest.approx((u + offset[0]) / scale - K[0, 2])
        assert (u / scale - shifted[1, 2]) == pytest.approx((u + offset[1]) / scale - K[1, 2])
    assert K[0, 2] == fixture.LINEMOD_K[0, 2]  # not changed in place


def test_check_train_crop_names_the_fix():
    crop.check_train_crop(None, 512)
    crop.check_train_crop(256, 512)
    with pytest.raises(ValueError, match="multiple of 128"):
        crop.check_train_crop(200, 512)
    with pytest.raises(ValueError, match="smaller than the image size"):
        crop.check_train_crop(512, 512)


def test_a_cropped_batch_is_a_window_of_the_whole_input_with_its_camera_and_targets(dataset):
    kwargs = dict(image_size=256, shuffle=False, seed=3, batch_size=2)
    whole = LinemodGenerator(dataset, 1, **kwargs)
    cropped = LinemodGenerator(dataset, 1, train_crop=128, **kwargs)
    assert cropped.input_size == 128 and cropped.image_size == 256 and whole.input_size == 256
    (images, camera), targets = cropped[0]
    (full_images, full_camera), _ = whole[0]
    assert images.shape == (2, 128, 128, 3)
    assert targets["classification"].shape[1] == num_anchors_for_size(128) == len(cropped.anchors)
    translation = transformation_target_layout(False)["translation"]
    for b in range(2):
        scale = camera[b, 5]
        assert scale == full_camera[b, 5]
        # The window's offset, from the principal points: cx' = cx - x0 / scale.
        x0, y0 = (int(round(v)) for v in (full_camera[b, 2:4] - camera[b, 2:4]) * scale)
        np.testing.assert_array_equal(images[b], full_images[b, y0:y0 + 128, x0:x0 + 128])
        # Every positive anchor's translation is the image's own, and it projects into the window
        # where the object's centre lies, through the shifted camera.
        positive = targets["transformation"][b, :, -1] == 1
        assert positive.any()
        t = targets["transformation"][b, positive][0, translation]
        fx, fy, cx, cy = camera[b, :4]
        u, v = (t[0] * fx / t[2] + cx) * scale, (t[1] * fy / t[2] + cy) * scale
        assert 0 <= u < 128 and 0 <= v < 128
        annotations = whole.load_annotations(whole.batch_indices(0)[b])
        np.testing.assert_allclose(t, annotations["translations"][0], rtol=1e-6)
        np.testing.assert_allclose([u + x0, v + y0], annotations["translations_x_y_2D"][0] * scale, atol=1e-3)


def test_the_crop_is_seeded_and_only_the_training_input_changes(dataset):
    first = LinemodGenerator(dataset, 1, image_size=256, train_crop=128, seed=5)[1]
    again = LinemodGenerator(dataset, 1, image_size=256, train_crop=128, seed=5)[1]
    np.testing.assert_array_equal(first[0][0], again[0][0])
    np.testing.assert_array_equal(first[0][1], again[0][1])
    with pytest.raises(ValueError, match="smaller than the image size"):
        LinemodGenerator(dataset, 1, image_size=256, train_crop=256)


def test_whole_image_inputs_are_the_images_the_windows_are_cut_from(dataset):
    """The BatchNorm statistics of the model evaluated at image_size are taken on these: the same
    images and augmentation as the windows of the same batch and pass, uncut."""
    kwargs = dict(image_size=256, shuffle=True, seed=3, batch_size=2, use_6dof_augmentation=True)
    whole = LinemodGenerator(dataset, 1, **kwargs)
    cropped = LinemodGenerator(dataset, 1, train_crop=128, **kwargs)
    for data_pass in (None, 2):
        images, camera = cropped.whole_image_inputs(1, data_pass=data_pass)
        order = whole.epoch_order(data_pass or 0)
        (expected, expected_camera), _ = whole.compute_inputs_targets(
            whole.batch_group(order, 1), rng=whole.augmentation_rng(data_pass or 0, 1))
        assert images.shape == (2, 256, 256, 3)
        np.testing.assert_array_equal(images, expected)
        np.testing.assert_array_equal(camera, expected_camera)
    # Each pass has its own images and augmentations; without train_crop they are the batch's inputs.
    assert not np.array_equal(cropped.whole_image_inputs(1, data_pass=2)[0], cropped.whole_image_inputs(1)[0])
    np.testing.assert_array_equal(whole.whole_image_inputs(0)[0], whole[0][0][0])
