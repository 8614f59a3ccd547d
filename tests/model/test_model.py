"""The graph: builds for every phi, anchors, translation, NMS, serialization, bad arguments."""

import math

import keras
import numpy as np
import pytest
import tensorflow as tf

import efficientpose as ep
from epose.core.anchors import (
    anchors_for_shape,
    assign_anchors,
    bbox_transform,
    bbox_transform_inv,
    generate_anchors,
    num_anchors_for_size,
    translation_transform,
)
from efficientpose.layers import (
    AnchorDepth,
    BatchNormalization,
    BoxDepth,
    CalculateTxTy,
    FilterDetections,
    RegressBoxes,
    RegressTranslation,
    ScaleActivation,
)

CAMERA = np.array([572.4114, 573.57043, 325.2611, 242.04899, 1000.0, 0.2], np.float32)


def _inputs(size, batch=1, seed=0):
    rng = np.random.default_rng(seed)
    image = rng.standard_normal((batch, size, size, 3)).astype(np.float32)
    return image, np.tile(CAMERA, (batch, 1))


@pytest.fixture(scope="module")
def tiny_scale_model():
    return ep.build_efficientpose(0, 2, scale_subnet=True, scale_activation="exp_offset", input_size=128,
                                  score_threshold=0.0)


# === Per-phi builds ===

@pytest.mark.parametrize("phi", [0, 1, 2, pytest.param(3, marks=pytest.mark.slow),
                                 pytest.param(4, marks=pytest.mark.slow), pytest.param(5, marks=pytest.mark.slow),
                                 pytest.param(6, marks=pytest.mark.slow)])
def test_build_every_phi_has_original_sizes_and_anchor_counts(phi):
    row = ep.PHI_TABLE[phi]
    model = ep.build_efficientpose(phi, 3, scale_subnet=True)
    size = row["input_size"]
    assert model.training.inputs[0].shape[1:] == (size, size, 3)
    levels = [math.ceil(size / 2**level) for level in range(3, 8)]
    expected = 9 * sum(n * n for n in levels)
    assert num_anchors_for_size(size) == expected
    classification, regression, transformation = model.training.outputs
    assert classification.shape[1:] == (expected, 3)
    assert regression.shape[1:] == (expected, 4)
    assert transformation.shape[1:] == (expected, 9)
    assert model.training.get_layer("box_net").width == row["bifpn_width"]
    assert model.training.get_layer("rotation_net").iteration_steps == row["iteration_steps"]
    cells = {layer.name.split(".")[1] for layer in model.training.layers if layer.name.startswith("fpn_cells.")}
    assert len(cells) == row["bifpn_depth"]
    keras.backend.clear_session()


def test_phi0_matches_the_original_weight_and_parameter_counts():
    # meta.json of the reference fixtures: 824 / 1045 weight arrays, 3,943,316 / 3,986,429 parameters.
    plain = ep.build_efficientpose(0, 1)
    assert len(plain.training.weights) == 824
    assert plain.training.count_params() == 3943316
    epose = ep.build_efficientpose(0, 1, scale_subnet=True, norm="batch")
    assert len(epose.training.weights) == 1045
    assert epose.training.count_params() == 3986429
    names = {layer.name for layer in plain.training.layers}
    assert {"fpn_cells.cell_0.fnode0.add", "resample_p6.conv2d", "block7a_project_bn", "rotation_net"} <= names


def test_training_outputs_are_named_as_the_original():
    model = ep.build_efficientpose(0, 1, input_size=128)
    assert list(model.training.output_names) == ["classification", "regression", "transformation"]
    assert model.prediction_output_names == ("boxes", "scores", "labels", "rotations", "translations")


# === Anchors and regressions ===

def test_anchors_hand_computed():
    reference = generate_anchors(32)
    np.testing.assert_allclose(reference[0], [-16, -16, 16, 16])
    w = math.sqrt(32 * 32 / 0.5)
    np.testing.assert_allclose(reference[1], [-w / 2, -w * 0.25, w / 2, w * 0.25])
    anchors, translation = anchors_for_shape((512, 512))
    np.testing.assert_allclose(anchors[0], [-12, -12, 20, 20])  # centre (4, 4), stride 8
    np.testing.assert_allclose(translation[0], [4, 4, 8])
    np.testing.assert_allclose(translation[9], [12, 4, 8])  # next cell to the right
    np.testing.assert_allclose(translation[-1], [448, 448, 128])
    side = 512 * 2 ** (2 / 3)
    np.testing.assert_allclose(anchors[-1], [448 - side / 2 / math.sqrt(2), 448 - side * math.sqrt(2) / 2,
                                             448 + side / 2 / math.sqrt(2), 448 + side * math.sqrt(2) / 2], rtol=1e-5)
    assert len(anchors) == 49104


def test_box_deltas_round_trip_through_the_layer():
    anchors, _ = anchors_for_shape((128, 128))
    rng = np.random.default_rng(1)
    centres = rng.uniform(10, 100, (len(anchors), 2))
    sizes = rng.uniform(5, 60, (len(anchors), 2))
    boxes = np.concatenate([centres - sizes / 2, centres + sizes / 2], axis=1)
    deltas = bbox_transform(anchors, boxes).astype(np.float32)
    decoded = np.asarray(RegressBoxes(128)(deltas[None]))[0]
    np.testing.assert_allclose(decoded, boxes, atol=1e-3)
    np.testing.assert_allclose(bbox_transform_inv(anchors, deltas), boxes, atol=1e-3)


def test_the_decoding_layers_keep_each_column_to_its_own_formula():
    """Each output column comes from its own inputs only, in float32, non-finite values included: a
    delta that overflows (tw = inf) widens its box to -inf / inf in x and leaves y as it is."""
    size = 128
    anchors, translation_anchors = (a.astype(np.float32) for a in anchors_for_shape((size, size)))
    rng = np.random.default_rng(2)
    deltas = rng.standard_normal((1, len(anchors), 4)).astype(np.float32)
    deltas[0, :3] = [[0.5, -0.25, 0.0, 0.0], [0.0, 0.0, 0.0, np.inf], [np.nan, 0.0, 0.0, 0.0]]
    boxes = np.asarray(RegressBoxes(size)(deltas))[0]
    wa, ha = anchors[:, 2] - anchors[:, 0], anchors[:, 3] - anchors[:, 1]
    cx = deltas[0, :, 1] * wa + (anchors[:, 0] + anchors[:, 2]) / np.float32(2)
    cy = deltas[0, :, 0] * ha + (anchors[:, 1] + anchors[:, 3]) / np.float32(2)
    w, h = np.exp(deltas[0, :, 3]) * wa, np.exp(deltas[0, :, 2]) * ha
    expected = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=-1)
    np.testing.assert_array_equal(boxes[:3], expected[:3])  # exp(0) = 1: exact
    # TensorFlow's exp and numpy's may differ in the last bit, which x1 = cx - w / 2 near 0 px makes a larger
    # relative difference: compared within a thousandth of a pixel.
    np.testing.assert_allclose(boxes, expected, rtol=1e-6, atol=1e-3)
    assert np.isneginf(boxes[1, 0]) and np.isposinf(boxes[1, 2]) and np.isfinite(boxes[1, [1, 3]]).all()
    assert np.isnan(boxes[2, [1, 3]]).all() and np.isfinite(boxes[2, [0, 2]]).all()

    raw = rng.standard_normal((1, len(anchors), 3)).astype(np.float32)
    raw[0, :2] = [[np.inf, 0.5, 0.8], [0.5, -0.25, np.nan]]
    xy_tz = np.asarray(RegressTranslation(size)(raw))[0]
    stride = translation_anchors[:, 2]
    np.testing.assert_array_equal(xy_tz, np.stack([translation_anchors[:, 0] + raw[0, :, 0] * stride,
                                                   translation_anchors[:, 1] + raw[0, :, 1] * stride, raw[0, :, 2]], -1))
    camera = np.array([[600.0, 500.0, 20.0, 5.0, 1000.0, 0.5]], np.float32)
    t = np.asarray(CalculateTxTy()([xy_tz[None], camera]))[0]
    fx, fy, cx0, cy0, norm, scale = camera[0]
    tz = xy_tz[:, 2] * norm
    np.testing.assert_array_equal(t, np.stack([(xy_tz[:, 0] / scale - cx0) * tz / fx,
                                               (xy_tz[:, 1] / scale - cy0) * tz / fy, tz], -1))
    assert np.isposinf(t[0, 0]) and np.isfinite(t[0, 1:]).all() and np.isnan(t[1]).all()


def test_translation_formula_hand_computed():
    size = 128
    _, translation_anchors = anchors_for_shape((size, size))
    raw = np.zeros((1, len(translation_anchors), 3), np.float32)
    raw[0, 0] = [0.5, -0.25, 0.8]  # anchor (4, 4) stride 8 -> centre (8, 2), tz 0.8 m
    xy_tz = np.asarray(RegressTranslation(size)(raw))
    np.testing.assert_allclose(xy_tz[0, 0], [8.0, 2.0, 0.8])
    camera = np.array([[600.0, 500.0, 20.0, 5.0, 1000.0, 0.5]], np.float32)
    t = np.asarray(CalculateTxTy()([xy_tz, camera]))[0, 0]
    tz = 800.0
    np.testing.assert_allclose(t, [(8.0 / 0.5 - 20.0) * tz / 600.0, (2.0 / 0.5 - 5.0) * tz / 500.0, tz], rtol=1e-6)
    # translation_transform is the inverse of the regression for the (dx, dy) part.
    target = translation_transform(translation_anchors[:1], np.array([[8.0, 2.0, 800.0]]))
    np.testing.assert_allclose(target, [[0.5, -0.25, 800.0]])


def test_anchor_depth_is_the_depth_at_which_the_reference_size_fills_the_anchor_times_the_factor():
    size, reference = 128, 150.0
    anchors, _ = anchors_for_shape((size, size))
    sides = np.sqrt((anchors[:, 2] - anchors[:, 0]) * (anchors[:, 3] - anchors[:, 1]))
    first, larger = 0, int(np.argmax(sides))  # a P3 anchor, and one of the largest P7 anchors
    raw = np.zeros((1, len(anchors), 3), np.float32)
    raw[0, :, :2] = [0.5, -0.25]
    raw[0, first, 2], raw[0, larger, 2] = np.log(0.5), np.log(0.5)
    camera = np.array([[600.0, 500.0, 20.0, 5.0, 1000.0, 0.5]], np.float32)
    depth = np.asarray(AnchorDepth(size, reference)([raw, camera]))
    np.testing.assert_array_equal(depth[..., :2], raw[..., :2])  # the 2D offsets pass through
    t = np.asarray(CalculateTxTy()([RegressTranslation(size)(depth), camera]))[0]
    focal = 600.0 * 0.5  # network-input pixels
    for anchor in (first, larger):
        # An object of the reference size at this depth looks twice the anchor's side.
        np.testing.assert_allclose(focal * reference / t[anchor, 2], 2 * sides[anchor], rtol=1e-5)
    # The same output at a four times larger anchor is a four times nearer object.
    np.testing.assert_allclose(t[first, 2] / t[larger, 2], sides[larger] / sides[first], rtol=1e-5)
    # A diverging head gives a large depth, not inf or NaN.
    raw[0, first, 2] = 1e4
    assert np.isfinite(np.asarray(AnchorDepth(size, reference)([raw, camera]))).all()


def test_box_depth_is_the_anchor_depth_of_the_predicted_box_and_trains_the_depth_head_only():
    size, reference = 128, 150.0
    anchors, _ = anchors_for_shape((size, size))
    rng = np.random.default_rng(0)
    raw = rng.normal(0.0, 0.3, (1, len(anchors), 3)).astype(np.float32)
    deltas = rng.normal(0.0, 0.3, (1, len(anchors), 4)).astype(np.float32)
    camera = np.array([[600.0, 500.0, 20.0, 5.0, 1000.0, 0.5]], np.float32)
    depth = np.asarray(BoxDepth(size, reference)([raw, camera, deltas]))
    np.testing.assert_array_equal(depth[..., :2], raw[..., :2])
    # The object of the reference size at raw_z = 0 fills the predicted box (side sqrt(w * h)).
    boxes = np.asarray(RegressBoxes(size)(deltas))[0]
    sides = np.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
    t = np.asarray(CalculateTxTy()([RegressTranslation(size)(depth), camera]))[0]
    np.testing.assert_allclose(600.0 * 0.5 * reference * np.exp(raw[0, :, 2]) / t[:, 2], sides, rtol=1e-4)
    # With the deltas at zero the predicted box is the anchor: the anchor form's depth.
    np.testing.assert_allclose(
        np.asarray(BoxDepth(size, reference)([raw, camera, np.zeros_like(deltas)])),
        np.asarray(AnchorDepth(size, reference)([raw, camera])), rtol=1e-6)
    # The depth's gradient reaches the depth head's value, never the box deltas.
    raw_t, deltas_t = tf.Variable(raw), tf.Variable(deltas)
    with tf.GradientTape() as tape:
        total = tf.reduce_sum(BoxDepth(size, reference)([raw_t, camera, deltas_t])[..., 2])
    grad_raw, grad_deltas = tape.gradient(total, [raw_t, deltas_t])
    assert np.abs(np.asarray(grad_raw)[..., 2]).min() > 0
    assert grad_deltas is None or not np.asarray(grad_deltas).any()


@pytest.mark.parametrize("form", ["anchor", "box"])
def test_the_relative_depths_add_no_weights_and_the_raw_form_is_the_originals_graph(form):
    raw = ep.build_efficientpose(0, 1, input_size=128)
    relative = ep.build_efficientpose(0, 1, input_size=128, depth_form=form, depth_reference=90.0)
    assert "translation_depth" not in [layer.name for layer in raw.layers]
    assert type(relative.get_layer("translation_depth")) is {"anchor": AnchorDepth, "box": BoxDepth}[form]
    assert relative.get_layer("translation_depth").depth_reference == 90.0
    # The same weight file fits: Keras stores weights by their path, which the form does not change.
    assert {w.path: w.shape for w in raw.weights} == {w.path: w.shape for w in relative.weights}
    assert relative.config.to_dict()["depth_form"] == form


def test_anchor_assignment_rules():
    anchors = np.array([[0, 0, 10, 10], [0, 0, 9, 10], [20, 20, 30, 30], [50, 50, 60, 60]], float)
    gt = np.array([[0, 0, 10, 10], [22, 22, 36, 36]], float)
    result = assign_anchors(anchors, gt)
    assert result["positive"].tolist() == [True, True, True, False]  # [2] is gt 1's best anchor
    assert result["argmax"][:3].tolist() == [0, 0, 1]
    assert not result["ignore"].any()


# === Prediction model and NMS ===

def _filter(boxes, scores, **kwargs):
    layer = FilterDetections(**kwargs)
    boxes = np.asarray(boxes, np.float32)[None]
    scores = np.asarray(scores, np.float32)[None]
    rotation = np.arange(len(boxes[0]) * 3, dtype=np.float32).reshape(1, -1, 3)
    return [np.asarray(o)[0] for o in layer([boxes, scores, rotation])]


def test_nms_suppresses_overlaps_within_a_class_only():
    boxes = [[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 10]]
    scores = [[0.9, 0.0], [0.8, 0.0], [0.7, 0.0], [0.0, 0.6]]
    out_boxes, out_scores, labels, rotation = _filter(boxes, scores, score_threshold=0.5, max_detections=5)
    np.testing.assert_allclose(out_scores, [0.9, 0.7, 0.6, -1, -1])
    assert labels.tolist() == [0, 0, 1, -1, -1]
    np.testing.assert_allclose(out_boxes[2], [0, 0, 10, 10])
    np.testing.assert_allclose(rotation[1], [6, 7, 8])  # gathered from anchor 2
    assert (rotation[3:] == -1).all()


def test_nms_threshold_max_detections_and_class_agnostic_filter():
    boxes = [[i * 20, 0, i * 20 + 10, 10] for i in range(6)]
    scores = [[0.9 - 0.1 * i] for i in range(6)]
    _, out_scores, _, _ = _filter(boxes, scores, score_threshold=0.45, max_detections=3)
    np.testing.assert_allclose(out_scores, [0.9, 0.8, 0.7])
    boxes = [[0, 0, 10, 10], [0, 0, 10, 10]]
    scores = [[0.9, 0.1], [0.2, 0.8]]
    _, out_scores, labels, _ = _filter(boxes, scores, class_specific_filter=False, score_threshold=0.5,
                                       max_detections=2)
    np.testing.assert_allclose(out_scores, [0.9, -1])
    assert labels.tolist() == [0, -1]


def test_prediction_model_outputs_and_scale_activation(tiny_scale_model):
    image, camera = _inputs(128, batch=2)
    result = tiny_scale_model.predict_detections(image, camera)
    assert list(result) == ["boxes", "scores", "labels", "rotations", "translations", "scalings"]
    assert result["boxes"].shape == (2, 100, 4) and result["scalings"].shape == (2, 100, 3)
    valid = result["scores"] >= 0
    assert valid.any()
    assert (result["scalings"][valid] >= 0.2).all()  # exp(raw) + 0.2
    assert (result["boxes"][valid] >= 0).all() and (result["boxes"][valid] <= 127).all()
    # The model is a pure function of its inputs: a second call (and a retrace) gives the same result.
    again = tiny_scale_model.predict_detections(image, camera)
    np.testing.assert_array_equal(again["scores"], result["scores"])
    first = tiny_scale_model.prediction([image[:1], camera[:1]])
    np.testing.assert_allclose(np.asarray(first[1])[0], result["scores"][0], atol=1e-5)


def test_transformation_concatenates_rotation_scaling_translation(tiny_scale_model):
    image, camera = _inputs(128)
    training = tiny_scale_model.training
    _, _, transformation = training([image, camera])
    rotation = keras.Model(training.inputs, training.get_layer("rotation").output)([image, camera])
    scaling = keras.Model(training.inputs, training.get_layer("scaling").output)([image, camera])
    translation = keras.Model(training.inputs, training.get_layer("translation").output)([image, camera])
    expected = np.concatenate([np.asarray(rotation), np.asarray(scaling), np.asarray(translation)], axis=-1)
    np.testing.assert_allclose(np.asarray(transformation), expected, rtol=1e-6)
    raw = keras.Model(training.inputs, training.get_layer("scaling_raw").output)([image, camera])
    np.testing.assert_allclose(np.asarray(scaling), np.exp(np.asarray(raw)) + 0.2, rtol=1e-5)


# === Serialization ===

@pytest.mark.slow
def test_prediction_view_saves_and_loads_without_custom_objects(tiny_scale_model, tmp_path):
    # The whole model's round trip is in test_model_task.py.
    image, camera = _inputs(128)
    path = tmp_path / "prediction.keras"
    tiny_scale_model.prediction.save(path)
    loaded = keras.saving.load_model(path)
    for a, b in zip(tiny_scale_model.predict([image, camera], verbose=0), loaded.predict([image, camera], verbose=0)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("layer", [
    RegressBoxes(256), RegressTranslation(128), CalculateTxTy(), ScaleActivation("exp_offset", 0.3),
    AnchorDepth(128, 155.0), BoxDepth(256, 90.0),
    FilterDetections(score_threshold=0.3, max_detections=7, nms_threshold=0.4, class_specific_filter=False),
])
def test_custom_layers_round_trip_their_config(layer):
    config = keras.saving.serialize_keras_object(layer)
    clone = keras.saving.deserialize_keras_object(config)
    assert type(clone) is type(layer)
    assert clone.get_config() == layer.get_config()


# === Bad arguments ===

@pytest.mark.parametrize("kwargs, message", [
    (dict(phi=7, num_classes=1), "phi must be one of"),
    (dict(phi=0, num_classes=0), "num_classes must be an integer >= 1"),
    (dict(phi=0, num_classes=1, norm="layer"), "norm must be one of"),
    (dict(phi=0, num_classes=1, scale_activation="softplus"), "scale_activation must be one of"),
    (dict(phi=0, num_classes=1, input_size=300), "multiple of 128"),
    (dict(phi=0, num_classes=1, depth_form="log"), "depth_form must be one of"),
    (dict(phi=0, num_classes=1, depth_form="anchor", depth_reference=0.0), "depth_reference must be > 0"),
])
def test_bad_model_arguments_name_the_value(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ep.build_efficientpose(**kwargs)


def test_unknown_override_is_rejected():
    with pytest.raises(KeyError, match="nms_treshold"):
        ep.build_efficientpose(0, 1, nms_treshold=0.3)


def test_preprocessing_rejects_bad_images_and_cameras():
    with pytest.raises(ValueError, match=r"HxWx3.*\(48, 64\)"):
        ep.preprocess_image(np.zeros((48, 64), np.uint8), 0)
    with pytest.raises(ValueError, match="phi must be one of"):
        ep.preprocess_image(np.zeros((48, 64, 3), np.uint8), 9)
    with pytest.raises(ValueError, match=r"3x3.*\(3, 4\)"):
        ep.camera_parameters(np.zeros((3, 4)), 1.0)


def test_preprocess_image_pads_and_scales():
    image = np.full((60, 120, 3), 255, np.uint8)
    network_input, scale = ep.preprocess_image(image, 0, image_size=128)
    assert scale == pytest.approx(128 / 120)
    assert network_input.shape == (128, 128, 3)
    np.testing.assert_allclose(network_input[0, 0], (1 - np.array([0.485, 0.456, 0.406])) / [0.229, 0.224, 0.225],
                               rtol=1e-5)
    assert (network_input[64:] == 0).all()
    np.testing.assert_allclose(ep.camera_parameters(np.array([[500, 0, 60], [0, 510, 30], [0, 0, 1]]), scale),
                               [500, 510, 60, 30, 1000, 128 / 120], rtol=1e-6)


@pytest.mark.parametrize("shape, dtype", [((480, 640, 3), np.uint8), ((97, 41, 3), np.uint8), ((50, 70, 3), np.float64)])
def test_preprocess_image_is_the_originals_resize_then_normalisation(shape, dtype):
    import cv2

    image = np.random.default_rng(1).uniform(0, 255, shape).astype(dtype)
    network_input, scale = ep.preprocess_image(image, 0, image_size=128)
    height, width = shape[:2]
    # The original: cv2 bilinear resize of the longer side, then / 255, - mean, / std, zero padding.
    size = (128, int(width * 128 / height)) if height > width else (int(height * 128 / width), 128)
    expected = cv2.resize(image, size[::-1]).astype(np.float32) / 255.0
    expected = (expected - np.float32([0.485, 0.456, 0.406])) / np.float32([0.229, 0.224, 0.225])
    assert network_input.dtype == np.float32 and scale == pytest.approx(128 / max(height, width))
    np.testing.assert_allclose(network_input[:size[0], :size[1]], expected, rtol=0, atol=2e-6)
    assert not network_input[size[0]:].any() and not network_input[:, size[1]:].any()


@pytest.mark.slow
def test_outputs_stay_float32_under_mixed_precision():
    keras.mixed_precision.set_global_policy("mixed_float16")
    try:
        model = ep.build_efficientpose(0, 2, input_size=128, score_threshold=0.0, scale_subnet=True)
    finally:
        keras.mixed_precision.set_global_policy("float32")
    assert [o.dtype for o in model.training.outputs] == ["float32"] * 3
    assert model.training.get_layer("box_net").compute_dtype == "float16"
    result = model.predict_detections(*_inputs(128))
    assert result["translations"].dtype == np.float32 and result["labels"].dtype == np.int32


def test_fused_batch_norm_trains_as_keras_batch_norm():
    x = np.random.default_rng(5).normal(2.0, 3.0, (2, 6, 5, 8)).astype(np.float32)
    ours, reference = BatchNormalization(momentum=0.9, epsilon=1e-4), keras.layers.BatchNormalization(
        momentum=0.9, epsilon=1e-4)
    for layer in (ours, reference):
        layer.build(x.shape)
        layer.gamma.assign(np.linspace(0.5, 2.0, 8).astype(np.float32))
        layer.beta.assign(np.linspace(-1.0, 1.0, 8).astype(np.float32))
    np.testing.assert_allclose(np.asarray(ours(x, training=True)), np.asarray(reference(x, training=True)),
                               atol=1e-4)
    np.testing.assert_allclose(ours.moving_mean.numpy(), reference.moving_mean.numpy(), rtol=1e-5)
    np.testing.assert_allclose(ours.moving_variance.numpy(), reference.moving_variance.numpy(), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(ours(x, training=False)), np.asarray(reference(x, training=False)),
                               atol=1e-5)
    frozen_mean = ours.moving_mean.numpy()
    ours.trainable = False  # freeze_bn: inference statistics even in training
    np.testing.assert_allclose(np.asarray(ours(x, training=True)), np.asarray(reference(x, training=False)),
                               atol=1e-5)
    np.testing.assert_array_equal(ours.moving_mean.numpy(), frozen_mean)
