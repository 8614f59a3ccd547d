"""EfficientPoseModel as one Keras object: predict, prediction views, compile defaults, the .keras round trip."""

import io
import zipfile

import h5py
import keras
import numpy as np
import pytest

import efficientpose as ep
from efficientpose.losses import (
    DEFAULT_LOSS_WEIGHTS,
    ORIGINAL_FOCAL_GAMMA,
    FocalLoss,
    TransformationLoss,
    build_losses,
)
from efficientpose.model import ORIGINAL_CLIPNORM, ORIGINAL_LEARNING_RATE
from epose.core.anchors import num_anchors_for_size
from epose.core.geometry import cube_corners
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD, INFERENCE_SCORE_THRESHOLD, PREDICTION_OUTPUTS
from tests._inference_fixture import NUM_CLASSES, SIZE, tiny_inputs, tiny_model

POINTS = np.stack([cube_corners([50.0, 60.0, 70.0], order="canonical"),
                   cube_corners([90.0, 40.0, 30.0], order="canonical")]).astype(np.float32)


@pytest.fixture(scope="module")
def model():
    """Phi 0 at 128 px, 2 classes, scale subnet, spread scores, the inference threshold (0.5)."""
    return tiny_model(score_threshold=INFERENCE_SCORE_THRESHOLD)


@pytest.fixture(scope="module")
def inputs():
    return tiny_inputs(4)


def _count(scores):
    return int((np.asarray(scores) >= 0).sum())


@pytest.mark.slow
def test_predict_returns_the_filtered_detections(model, inputs):
    outputs = model.predict(list(inputs), verbose=0)
    assert isinstance(outputs, list) and len(outputs) == len(PREDICTION_OUTPUTS)
    shapes = [(2, 100, 4), (2, 100), (2, 100), (2, 100, 3), (2, 100, 3), (2, 100, 3)]
    assert [o.shape for o in outputs] == shapes
    scores = outputs[1]
    kept = scores >= 0
    assert kept.any() and (scores[kept] > INFERENCE_SCORE_THRESHOLD).all()
    assert (scores[~kept] == -1).all() and (outputs[2][~kept] == -1).all()
    # The same detections by name, and from predict_on_batch.
    by_name = model.predict_detections(*inputs)
    assert tuple(by_name) == model.prediction_output_names == PREDICTION_OUTPUTS
    for name, output, batch in zip(PREDICTION_OUTPUTS, outputs, model.predict_on_batch(list(inputs))):
        np.testing.assert_array_equal(by_name[name], output, err_msg=name)
        np.testing.assert_array_equal(np.asarray(batch), output, err_msg=name)
    # Calling the model gives the training outputs, for fit and evaluate.
    classification, regression, transformation = model(list(inputs))
    assert classification.shape == (2, num_anchors_for_size(SIZE), NUM_CLASSES)
    assert transformation.shape[-1] == 9 and regression.shape[-1] == 4


@pytest.mark.slow
def test_a_lower_threshold_view_keeps_at_least_the_default_detections(model, inputs):
    default = model.predict_detections(*inputs)
    view = model.prediction_view(EVALUATION_SCORE_THRESHOLD)
    assert model.prediction_view(EVALUATION_SCORE_THRESHOLD) is view and model.prediction is model.prediction_view()
    lower = dict(zip(PREDICTION_OUTPUTS, view.predict_on_batch(list(inputs))))
    assert _count(lower["scores"]) >= _count(default["scores"]) > 0
    # Below the 100-detection cap the spread scores reach below 0.5.
    many = {threshold: model.prediction_view(threshold, max_detections=1000).predict_on_batch(list(inputs))[1]
            for threshold in (EVALUATION_SCORE_THRESHOLD, INFERENCE_SCORE_THRESHOLD)}
    assert _count(many[EVALUATION_SCORE_THRESHOLD]) > _count(many[INFERENCE_SCORE_THRESHOLD]) > 0
    by_argument = model.predict_detections(*inputs, score_threshold=EVALUATION_SCORE_THRESHOLD)
    np.testing.assert_array_equal(by_argument["scores"], lower["scores"])
    # Every view runs on this model's variables.
    assert {id(v) for v in view.weights} == {id(v) for v in model.weights}
    with pytest.raises(ValueError, match="score_threshold must be in"):
        model.prediction_view(1.5)


def test_training_view_and_config(model):
    assert model.training is model
    assert list(model.output_names) == ["classification", "regression", "transformation"]
    assert model.config.input_size == SIZE and model.config.scale_subnet
    assert ep.EfficientPose is ep.EfficientPoseModel and isinstance(model, keras.Model)
    assert model.get_config() == {"model_config": model.config.to_dict(), "name": "efficientpose"}


def test_compile_defaults_are_the_originals(model):
    model.compile(model_points=POINTS)
    assert isinstance(model.loss["classification"], FocalLoss)
    assert model.loss["classification"].gamma == ORIGINAL_FOCAL_GAMMA == 1.5
    transformation = model.loss["transformation"]
    assert isinstance(transformation, TransformationLoss) and transformation.scale_subnet
    np.testing.assert_array_equal(transformation.model_points, POINTS)
    assert model.get_compile_config()["loss_weights"] == DEFAULT_LOSS_WEIGHTS
    assert DEFAULT_LOSS_WEIGHTS == {"classification": 1.0, "regression": 1.0, "transformation": 0.02}
    assert isinstance(model.optimizer, keras.optimizers.Adam)
    assert float(model.optimizer.learning_rate) == pytest.approx(ORIGINAL_LEARNING_RATE)
    assert model.optimizer.clipnorm == ORIGINAL_CLIPNORM == 0.001


def test_compile_needs_model_points_or_a_loss(model):
    with pytest.raises(ValueError, match=r"pass model_points=.*get_all_3d_model_points_array_for_loss.*loss="):
        model.compile()
    with pytest.raises(ValueError, match="both loss= and model_points="):
        model.compile(loss=build_losses(POINTS, scale_subnet=True), model_points=POINTS)
    model.compile(optimizer="sgd", loss=build_losses(POINTS, scale_subnet=True, focal_gamma=2.0),
                  loss_weights={"classification": 1.0, "regression": 2.0, "transformation": 0.5})
    assert model.loss["classification"].gamma == 2.0
    assert model.get_compile_config()["loss_weights"]["regression"] == 2.0


@pytest.mark.slow
def test_keras_file_rebuilds_the_model_alone(model, inputs, tmp_path):
    model.compile(model_points=POINTS)
    model.optimizer.build(model.trainable_variables)  # saved with its (zero) state, as after training
    path = tmp_path / "model.keras"
    model.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.keras"]  # no config.json beside it
    with zipfile.ZipFile(path) as archive:
        with h5py.File(io.BytesIO(archive.read("model.weights.h5")), "r") as weights:
            arrays = []
            weights["layers"].visititems(lambda name, item: arrays.append(name) if isinstance(item, h5py.Dataset)
                                         else None)
    assert len(arrays) == len(model.weights)  # each weight once: the views are not saved

    loaded = keras.saving.load_model(path)
    assert type(loaded) is ep.EfficientPoseModel and loaded.config == model.config
    for ours, theirs in zip(model.predict(list(inputs), verbose=0), loaded.predict(list(inputs), verbose=0)):
        np.testing.assert_array_equal(ours, theirs)
    assert loaded.loss["classification"].gamma == ORIGINAL_FOCAL_GAMMA
    assert loaded.get_compile_config()["loss_weights"] == DEFAULT_LOSS_WEIGHTS
