"""evaluate() and EvaluateCallback end to end, with a fixed-output model and an in-memory generator.

Scaffolding: the model returns known detections (boxes derived from the camera
input's image scale), the generator is the original's interface in memory. The
metrics computed through them are the real ones and are checked by hand.
"""

import json
import math
import os
import warnings

import cv2
import keras
import numpy as np
import pytest

from epose.core.geometry import axis_angle_to_matrix
from epose.core.preprocessing import camera_parameters, preprocess_image
from eval import evaluate, interpret_outputs
from eval.callback import EvaluateCallback

INPUT_SIZE = 64
IMAGE_HW = (96, 128)  # preprocessing scale 64 / 128 = 0.5
K = np.array([[572.4114, 0.0, 64.0], [0.0, 573.57043, 48.0], [0.0, 0.0, 1.0]])

RNG = np.random.default_rng(0)
BOX_POINTS = RNG.uniform(-1, 1, size=(60, 3)) * [30.0, 20.0, 10.0]  # class 0, not symmetric
_ANGLES = np.radians(np.arange(0, 360, 45))
CAN_POINTS = np.concatenate([  # class 1: a cylinder, symmetric under 45 degree turns about z
    np.column_stack([30 * np.cos(_ANGLES), 30 * np.sin(_ANGLES), np.full(8, z)]) for z in (-30.0, 0.0, 30.0)
])
GT = {  # per image, identical in every image
    "labels": np.array([0, 1]),
    "bboxes": np.array([[10.0, 10.0, 50.0, 40.0], [60.0, 20.0, 100.0, 70.0]]),
    "rotations": np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]),
    "translations": np.array([[0.0, 0.0, 1000.0], [80.0, 0.0, 1000.0]]),
}
DIAMETERS = {0: 100.0, 1: 84.85}


class InMemoryGenerator:
    """The original generator's interface over fixed annotations."""

    def __init__(self, num_images=2, symmetric_route="objects", annotations=None):
        self.num_images = num_images
        self.annotations = annotations or GT
        self.translation_scale_norm = 1000.0
        if symmetric_route == "objects":
            self.symmetric_objects = {"can", 7}
            self.class_labels_to_object_ids = {0: 3, 1: 7}

    def size(self):
        return self.num_images

    def num_classes(self):
        return 2

    def has_label(self, label):
        return label in (0, 1)

    def label_to_name(self, label):
        return ("box", "can")[label]

    def load_image(self, index):
        image = np.zeros(IMAGE_HW + (3,), dtype=np.uint8)
        image[:, :, 0] = 40 * index
        return image

    def load_annotations(self, index):
        return {key: value.copy() for key, value in self.annotations.items()}

    def load_camera_matrix(self, index):
        return K.copy()

    def get_models_3d_points_dict(self):
        return {0: BOX_POINTS, 1: CAN_POINTS}

    def get_objects_diameter_dict(self):
        return dict(DIAMETERS)

    def preprocess_image(self, image):
        return preprocess_image(image, image_size=INPUT_SIZE)

    def get_camera_parameter_input(self, camera_matrix, scale, translation_scale_norm):
        return camera_parameters(camera_matrix, scale, translation_scale_norm)


class MinimalGenerator(InMemoryGenerator):
    """Only the required methods: no preprocessing, diameters, cubes or symmetric set.

    Symmetric flags come in the original's 5-column rotations instead.
    """

    preprocess_image = None
    get_camera_parameter_input = None
    get_objects_diameter_dict = None

    def __init__(self):
        annotations = dict(GT)
        annotations["rotations"] = np.column_stack([GT["rotations"], [0.0, 1.0], [0.0, 1.0]])
        super().__init__(symmetric_route="flags", annotations=annotations)


class FixedDetections(keras.layers.Layer):
    """Returns fixed detections; boxes given in original pixels, times camera[:, 5]."""

    def __init__(self, boxes, scores, labels, rotations, translations, scalings=None, as_dict=False, **kw):
        super().__init__(**kw)
        self.values = {
            "boxes": np.asarray(boxes, np.float32), "scores": np.asarray(scores, np.float32),
            "labels": np.asarray(labels, np.int32), "rotations": np.asarray(rotations, np.float32),
            "translations": np.asarray(translations, np.float32),
        }
        if scalings is not None:
            self.values["scalings"] = np.asarray(scalings, np.float32)
        self.as_dict = as_dict

    def call(self, image, camera):
        batch = keras.ops.shape(image)[0]
        out = {}
        for name, value in self.values.items():
            tensor = keras.ops.convert_to_tensor(value)[None]
            out[name] = keras.ops.repeat(tensor, batch, axis=0)
        out["boxes"] = out["boxes"] * camera[:, 5][:, None, None]
        if self.as_dict:
            return out
        names = ["boxes", "scores", "labels", "rotations", "translations"] + (
            ["scalings"] if "scalings" in out else [])
        return [out[name] for name in names]


def fixed_model(**kw):
    image = keras.Input((INPUT_SIZE, INPUT_SIZE, 3))
    camera = keras.Input((6,))
    return keras.Model([image, camera], FixedDetections(**kw)(image, camera))


def detections(scale_box=1.0, scalings=None, as_dict=False):
    """Class 0: right rotation, 3-4-0 mm off; a duplicate of it at score 0.3; class 1 turned
    45 degrees about its axis; one padding entry."""
    can_rotation = axis_angle_to_matrix(GT["rotations"][1]) @ axis_angle_to_matrix([0, 0, np.pi / 4])
    can_vector = cv2.Rodrigues(can_rotation)[0].ravel()
    rotations = np.stack([GT["rotations"][0], GT["rotations"][0], can_vector, np.zeros(3)]) / np.pi
    translations = np.stack([GT["translations"][0] + [3.0, 4.0, 0.0], GT["translations"][0],
                             GT["translations"][1], np.zeros(3)])
    boxes = np.concatenate([GT["bboxes"][[0, 0, 1]], [[0, 0, 0, 0]]]) * scale_box
    return fixed_model(boxes=boxes, scores=[0.9, 0.3, 0.8, -1.0], labels=[0, 0, 1, -1],
                       rotations=rotations, translations=translations, scalings=scalings,
                       as_dict=as_dict)


@pytest.fixture(scope="module")
def model():
    return detections()


def test_evaluate_gives_the_hand_computed_metrics(model, tmp_path):
    result = evaluate(model, InMemoryGenerator(), save_path=str(tmp_path / "images"),
                      report_path=str(tmp_path / "report.json"), plot_path=str(tmp_path / "plot.png"))
    box, can, overall = result["per_class"][0], result["per_class"][1], result["overall"]
    assert box["num_annotations"] == 2 and box["num_detections"] == 4 and box["num_matched"] == 2
    assert box["mean_ADD_error"] == pytest.approx(5.0, abs=1e-4)  # 3-4-0 offset (float32 outputs)
    assert box["mean_translation_error"] == pytest.approx(5.0, abs=1e-4)
    assert box["mean_rotation_error"] == pytest.approx(0.0, abs=1e-3)
    assert box["ADD"] == box["ADD(-S)"] == box["5cm_5deg"] == 1.0
    assert box["mAP"] == pytest.approx(1.0)  # both 0.9s match, the 0.3 duplicates come last
    # 5 mm at 1 m is about 572 * 5 / 1000 = 2.9 px.
    assert box["mean_projection_error"] == pytest.approx(2.86, abs=0.05) and box["2D_projection"] == 1.0
    assert can["symmetric"] and not box["symmetric"]
    assert can["mean_ADD-S_error"] == pytest.approx(0.0, abs=1e-3)
    assert can["mean_ADD_error"] == pytest.approx(2 * 30 * np.sin(np.pi / 8), abs=1e-3)
    assert can["ADD"] == 0.0 and can["ADD-S"] == 1.0 and can["ADD(-S)"] == 1.0
    assert can["mean_rotation_error"] == pytest.approx(45.0, abs=1e-3) and can["5cm_5deg"] == 0.0
    assert overall["ADD(-S)"] == 1.0 and overall["ADD"] == pytest.approx(0.5)
    assert overall["5cm_5deg"] == pytest.approx(0.5) and overall["mAP"] == pytest.approx(1.0)
    assert overall["AUC_ADD(-S)"] == pytest.approx(((1 - 5.0 / 10.0) + 1.0) / 2, abs=1e-4)
    assert result["settings"]["num_images"] == 2 and not result["settings"]["predicted_scale"]
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["overall"]["ADD(-S)"] == 1.0 and report["per_class"]["1"]["name"] == "can"
    plot = cv2.imread(str(tmp_path / "plot.png"))
    assert plot is not None and plot.shape[2] == 3 and (plot < 255).any()
    drawn = sorted(os.listdir(tmp_path / "images"))
    assert drawn == ["0.png", "1.png"]
    image = cv2.imread(str(tmp_path / "images" / "0.png"))
    assert image.shape == IMAGE_HW + (3,) and (image[:, :, 1] == 200).any()  # a green cube


def test_boxes_are_divided_by_the_image_scale(model):
    # Boxes left in network-input pixels (half size) no longer overlap: nothing matches.
    wrong = detections(scale_box=0.5)
    result = evaluate(wrong, InMemoryGenerator(num_images=1))
    assert result["overall"]["num_matched"] == 0 and result["overall"]["ADD(-S)"] == 0.0


def test_scalings_output_and_dict_outputs():
    # Predicted scale 2 on the box class: the predicted points are the prior doubled.
    scalings = np.array([[2.0, 2.0, 2.0]] + [[1.0, 1.0, 1.0]] * 3)
    result = evaluate(detections(scalings=scalings, as_dict=True), InMemoryGenerator(num_images=1))
    R = axis_angle_to_matrix(GT["rotations"][0])
    pred = (2 * BOX_POINTS) @ R.T + GT["translations"][0] + [3, 4, 0]
    gt = BOX_POINTS @ R.T + GT["translations"][0]
    expected = np.linalg.norm(pred - gt, axis=1).mean()
    assert result["per_class"][0]["mean_ADD_error"] == pytest.approx(expected, abs=1e-3)
    assert result["settings"]["predicted_scale"]
    assert result["per_class"][1]["mean_ADD-S_error"] == pytest.approx(0.0, abs=1e-3)


def test_minimal_generator_uses_fallbacks(model):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # the flags give the symmetry: no warning
        result = evaluate(model, MinimalGenerator(), max_images=1)
    can = result["per_class"][1]
    assert can["symmetric"] and can["ADD(-S)"] == 1.0  # from the rotations[:, -2] flags
    # Diameter computed from the points: the cylinder's 60 x 60 cross-section diagonal.
    assert can["diameter"] == pytest.approx(math.hypot(60.0, 60.0))
    assert result["settings"]["num_images"] == 1


def test_symmetric_override_and_missing_symmetry_warns(model):
    generator = InMemoryGenerator(num_images=1, symmetric_route="none")
    with pytest.warns(UserWarning, match="symmetric"):
        result = evaluate(model, generator)
    assert result["per_class"][1]["ADD(-S)"] == 0.0
    forced = evaluate(model, generator, symmetric_classes=["can"])
    assert forced["per_class"][1]["ADD(-S)"] == 1.0


def test_uninterpretable_outputs_and_generators_raise():
    with pytest.raises(ValueError, match=r"returned 4 outputs; expected a list \[boxes"):
        interpret_outputs([np.zeros((1, 2, 4))] * 4)
    with pytest.raises(ValueError, match=r"lacks \['translations'\]"):
        interpret_outputs({"boxes": 0, "scores": 0, "labels": 0, "rotations": 0})
    with pytest.raises(ValueError, match="have shapes"):
        interpret_outputs([np.zeros((1, 2, 4)), np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 2, 3)),
                           np.zeros((1, 2, 3))])
    with pytest.raises(ValueError, match="returned a ndarray"):
        interpret_outputs(np.zeros((1, 2, 4)))

    class NoImages:
        def size(self):
            return 1

    with pytest.raises(TypeError, match="lacks .*load_image"):
        evaluate(None, NoImages())


def test_callback_adds_metrics_to_logs_every_k_epochs_and_to_tensorboard(model, tmp_path):
    callback = EvaluateCallback(model, InMemoryGenerator(num_images=1), every=2,
                                tensorboard_dir=str(tmp_path / "tb"), verbose=0)
    logs = {"loss": 1.0}
    callback.on_epoch_end(0, logs)
    assert "ADD(-S)" not in logs
    callback.on_epoch_end(1, logs)
    for key in ("ADD", "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "mAP", "AUC_ADD-S",
                "AUC_ADD(-S)", "mean_translation_error", "std_rotation_error", "mean_ADD(-S)_error"):
        assert isinstance(logs[key], float), key
    assert logs["ADD(-S)"] == 1.0 and logs["loss"] == 1.0
    callback.on_train_end()
    import tensorflow as tf

    files = [name for name in os.listdir(tmp_path / "tb") if name.startswith("events.out.tfevents")]
    assert len(files) == 1
    scalars = {}
    for event in tf.compat.v1.train.summary_iterator(str(tmp_path / "tb" / files[0])):
        for value in event.summary.value:
            assert value.metadata.plugin_data.plugin_name == "scalars"
            scalars[value.tag] = (event.step, float(tf.make_ndarray(value.tensor)))
    assert scalars["ADD(-S)"] == (1, 1.0) and scalars["ADD"] == (1, pytest.approx(0.5))
    with pytest.raises(ValueError, match="every must be an int >= 1"):
        EvaluateCallback(model, InMemoryGenerator(), every=0)


def test_callback_drives_model_checkpoint_on_add_s(model, tmp_path):
    inputs = keras.Input((2,))
    trainee = keras.Model(inputs, keras.layers.Dense(1)(inputs))
    trainee.compile(optimizer="sgd", loss="mse")
    path = str(tmp_path / "best.weights.h5")
    callbacks = [
        EvaluateCallback(model, InMemoryGenerator(num_images=1), verbose=0),
        keras.callbacks.ModelCheckpoint(path, monitor="ADD(-S)", mode="max", save_best_only=True,
                                        save_weights_only=True),
    ]
    history = trainee.fit(np.zeros((4, 2)), np.zeros((4, 1)), epochs=2, verbose=0, callbacks=callbacks)
    assert os.path.isfile(path)
    assert history.history["ADD(-S)"] == [1.0, 1.0]
