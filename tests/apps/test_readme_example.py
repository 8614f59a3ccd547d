"""The README's "own fit" example runs as written: compile, StepDataset, EvaluateCallback."""

import numpy as np
import pytest

import efficientpose as ep
from _linemod_fixture import make_linemod
from eval import EvaluateCallback
from generators.keras_dataset import StepDataset
from generators.linemod import LinemodGenerator

IMAGE_SIZE = 128


@pytest.mark.slow
def test_readme_fit_example_trains_and_logs_add(tmp_path):
    make_linemod(tmp_path, object_ids=(1,), num_images=4)
    options = dict(phi=0, batch_size=2, image_size=IMAGE_SIZE, seed=0)
    train_generator = LinemodGenerator(tmp_path, 1, train=True, **options)
    validation_generator = LinemodGenerator(tmp_path, 1, train=False, **dict(options, batch_size=1))
    model = ep.build_efficientpose(phi=0, num_classes=1, input_size=IMAGE_SIZE)

    model.compile(model_points=train_generator.get_all_3d_model_points_array_for_loss())
    callback = EvaluateCallback(model, validation_generator, verbose=0)
    before = [w.copy() for w in model.get_weights()[-4:]]
    history = model.fit(StepDataset(train_generator), epochs=1, callbacks=[callback], verbose=0)

    assert {"loss", "ADD(-S)", "ADD", "mAP"} <= set(history.history)
    assert np.isfinite(history.history["loss"][0])
    assert 0.0 <= history.history["ADD(-S)"][0] <= 1.0
    assert any(not np.array_equal(a, b) for a, b in zip(before, model.get_weights()[-4:]))
