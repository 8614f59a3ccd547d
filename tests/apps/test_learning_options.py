"""Training options for learning from scratch: warm-up + cosine rate, pose-loss weight, best-checkpoint ties."""

import json

import numpy as np
import pytest

from efficientpose.schedules import WarmupCosine
from epose.apps import runs
from epose.apps.training import callbacks, cli


def test_warmup_cosine_rises_linearly_then_decays_to_the_final_fraction():
    schedule = WarmupCosine(1e-3, total_steps=110, warmup_steps=10, final_fraction=0.1)
    rates = [float(schedule(step)) for step in (0, 4, 9, 10, 60, 110, 500)]
    np.testing.assert_allclose(rates[:3], [1e-4, 5e-4, 1e-3], rtol=1e-6)
    assert rates[3] == pytest.approx(1e-3)
    assert rates[4] == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))  # half way through the decay
    assert rates[5] == pytest.approx(1e-4) and rates[6] == pytest.approx(1e-4)
    assert WarmupCosine.from_config(schedule.get_config()).get_config() == schedule.get_config()


@pytest.mark.parametrize("kwargs, message", [
    (dict(peak=0.0, total_steps=10), "peak"),
    (dict(peak=1e-3, total_steps=0), "total_steps"),
    (dict(peak=1e-3, total_steps=10, warmup_steps=11), "warmup_steps"),
])
def test_warmup_cosine_refuses_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        WarmupCosine(**kwargs)


def test_cli_options_and_their_checks(tmp_path, capsys):
    args = cli.parse_args(["--lr-schedule", "cosine", "--warmup-steps", "50", "--transformation-weight", "0.1",
                           "--no-evaluation", "linemod", str(tmp_path)])
    assert (args.lr_schedule, args.warmup_steps, args.transformation_weight) == ("cosine", 50, 0.1)
    defaults = cli.parse_args(["linemod", str(tmp_path)])
    assert (defaults.lr_schedule, defaults.warmup_steps, defaults.transformation_weight) == ("plateau", 0, 0.02)
    with pytest.raises(SystemExit) as stop:
        cli.parse_args(["--warmup-steps", "5", "linemod", str(tmp_path)])
    assert stop.value.code == 2 and "--lr-schedule cosine" in capsys.readouterr().err


def test_best_checkpoint_keeps_the_later_epoch_on_a_tie(monkeypatch):
    saved = []
    monkeypatch.setattr(callbacks, "save_weights", lambda model, path: saved.append(path))
    best = callbacks.BestCheckpoint("best.h5", "ADD", "max")
    for epoch, value in enumerate([0.0, 0.0, 0.2, 0.1, 0.2]):
        best.on_epoch_end(epoch, {"ADD": value})
    assert len(saved) == 4 and best.best == 0.2  # epochs 1, 2 (tie), 3, 5 (tie); not 4
    lowest = callbacks.BestCheckpoint("best.h5", "loss", "min")
    for epoch, value in enumerate([3.0, 2.0, 2.0, 2.5]):
        lowest.on_epoch_end(epoch, {"loss": value})
    assert len(saved) == 7 and lowest.best == 2.0


def test_any_checkpoint_inside_a_run_folder_finds_the_runs_configuration(tmp_path):
    run = tmp_path / "object_08"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"model": {"phi": 0, "num_classes": 1}}))
    checkpoint = run / "checkpoints" / "epoch-0003.weights.h5"
    checkpoint.write_bytes(b"")
    assert runs.resolve_weights(checkpoint) == (checkpoint, run / "config.json")
    assert runs.resolve_weights(run / "checkpoints") == (checkpoint, run / "config.json")
    alone = tmp_path / "alone.h5"
    alone.write_bytes(b"")
    assert runs.resolve_weights(alone) == (alone, None)


def test_the_built_in_data_trains_with_the_recipe_unless_an_option_is_given(tmp_path):
    from epose.apps.training.recipe import BUILT_IN_RECIPE, recipe_flags, warmup_steps

    built_in = cli.parse_args(["--lr=5e-4", "--batch-size", "2", "linemod"])
    assert built_in.lr == 5e-4 and built_in.batch_size == 2  # given: kept
    assert built_in.recipe == {k: v for k, v in BUILT_IN_RECIPE.items() if k not in ("lr", "batch_size")}
    assert (built_in.image_size, built_in.lr_schedule, built_in.no_freeze_bn) == (256, "cosine", True)
    assert (built_in.rotation, built_in.object_id, built_in.loss_points) == ("6d", 6, "cube")
    chosen = cli.parse_args(["linemod", "--object-id", "8"])
    assert chosen.object_id == 8 and "object_id" not in chosen.recipe
    with_folder = cli.parse_args(["linemod", str(tmp_path)])
    assert with_folder.recipe == {} and with_folder.image_size is None and with_folder.lr == 1e-4
    assert not with_folder.no_freeze_bn and with_folder.lr_schedule == "plateau"
    assert with_folder.rotation == "axis_angle" and with_folder.object_id is None
    assert with_folder.loss_points == "mesh"
    # Mesh points when asked for: a given option wins over the recipe's.
    assert cli.parse_args(["--loss-points", "mesh", "linemod"]).loss_points == "mesh"
    # The subcommand's --object-id is not a top-level flag.
    assert recipe_flags(exclude=("image_size", "batch_size", "epochs")) == [
        "--lr", "0.001", "--lr-schedule", "cosine", "--no-freeze-bn", "--no-color-augmentation",
        "--rotation", "6d", "--pose-loss", "disentangled", "--rotation-augmentation", "30.0", "--rotation-weight",
        "10.0", "--loss-points", "cube"]
    # A given joint loss has no rotation term to weigh: the recipe leaves the weight at 1.
    joint = cli.parse_args(["--pose-loss", "joint", "linemod"])
    assert joint.rotation_weight == 1.0 and "rotation_weight" not in joint.recipe
    assert joint.rotation_augmentation == 30.0
    assert with_folder.pose_loss == "joint"
    assert warmup_steps(50, 40) == 100 and warmup_steps(1, 2) == 1


class _Batches:
    """A generator's face as the recalibration reads it: len() and whole_image_inputs(index, data_pass)
    -> (image, camera); the passes over the data read ``images`` in a rotated order."""

    def __init__(self, images):
        self.images = images
        self.passes = []

    def __len__(self):
        return len(self.images)

    def whole_image_inputs(self, index, data_pass=None):
        self.passes.append(data_pass)
        image = self.images[(index + (data_pass or 0)) % len(self.images)]
        return image, np.zeros((len(image), 6), np.float32)


def test_batchnorm_recalibration_moves_stale_statistics_to_the_current_features():
    import keras

    from efficientpose.layers import BatchNormalization

    image, camera = keras.Input((6, 6, 3)), keras.Input((6,))
    features = keras.layers.Conv2D(4, 3, name="conv")(image)
    norm = BatchNormalization(name="bn")
    model = keras.Model([image, camera], [keras.layers.GlobalAveragePooling2D()(norm(features)), camera])
    rng = np.random.default_rng(0)
    images = [rng.normal(3.0, 2.0, (4, 6, 6, 3)).astype(np.float32) for _ in range(5)]
    norm.moving_mean.assign(np.full(4, 50.0, np.float32))  # stale: far from any batch
    norm.moving_variance.assign(np.full(4, 1e-3, np.float32))
    recalibration = callbacks.BatchNormRecalibration(_Batches(images), batches=40, momentum=0.8)
    recalibration.set_model(model)
    recalibration.on_epoch_end(0)
    conv = keras.Model(image, features)
    values = np.concatenate([conv(x).numpy() for x in images])
    np.testing.assert_allclose(norm.moving_mean.numpy(), values.mean((0, 1, 2)), atol=0.35)
    np.testing.assert_allclose(norm.moving_variance.numpy(), values.var((0, 1, 2)), rtol=0.35)
    assert norm.momentum == 0.99  # training keeps its own momentum
    # The result depends on the batches alone, not on what the layer held before (the workers of
    # a multi-worker run each hold their own statistics at the end of an epoch).
    recalibrated = norm.moving_mean.numpy().copy(), norm.moving_variance.numpy().copy()
    norm.moving_mean.assign(np.full(4, -7.0, np.float32))
    norm.moving_variance.assign(np.full(4, 9.0, np.float32))
    recalibration.on_epoch_end(0)
    np.testing.assert_allclose(norm.moving_mean.numpy(), recalibrated[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(norm.moving_variance.numpy(), recalibrated[1], rtol=1e-6, atol=1e-6)
    # Three batches with momentum 0.5 by hand: (0.25 m0 + 0.5 m1 + m2) / (1.75) for the means; at the
    # end of epoch 2 they are the batches of pass 2 over the data, which reads images 2, 0, 1.
    exact = callbacks.BatchNormRecalibration(_Batches(images[:3]), batches=3, momentum=0.5)
    exact.set_model(model)
    exact.on_epoch_end(2)
    assert exact.generator.passes == [2, 2, 2]
    means = [conv(x).numpy().mean((0, 1, 2)) for x in images[:3]]
    np.testing.assert_allclose(norm.moving_mean.numpy(), (0.25 * means[2] + 0.5 * means[0] + means[1]) / 1.75,
                               rtol=1e-5, atol=1e-5)
    frozen = callbacks.BatchNormRecalibration(_Batches(images))
    norm.trainable = False
    frozen.set_model(model)
    before = norm.moving_mean.numpy().copy()
    frozen.on_epoch_end(0)  # frozen BatchNorm: nothing to do
    np.testing.assert_array_equal(norm.moving_mean.numpy(), before)


def test_windowed_training_recalibrates_the_evaluated_model_on_whole_images_and_hands_the_statistics_back():
    import keras

    from efficientpose.layers import BatchNormalization

    def build(side, channels=4):
        image, camera = keras.Input((side, side, 3)), keras.Input((6,))
        features = keras.layers.Conv2D(channels, 3, name="conv")(image)
        pooled = keras.layers.GlobalAveragePooling2D()(BatchNormalization(name="bn")(features))
        return keras.Model([image, camera], [pooled, camera])

    trainer, model = build(4), build(8)  # the window's size and the run's, one configuration
    rng = np.random.default_rng(1)
    trainer.get_layer("conv").kernel.assign(rng.normal(size=(3, 3, 3, 4)).astype(np.float32))
    whole = [rng.normal(1.0, 2.0, (4, 8, 8, 3)).astype(np.float32) for _ in range(3)]
    chain = [callbacks.CopyWeights(target=model),
             callbacks.BatchNormRecalibration(_Batches(whole), batches=3, momentum=0.5, target=model),
             callbacks.CopyWeights(source=model)]
    for callback in chain:
        callback.set_model(trainer)  # what fit trains
        callback.on_epoch_end(0)
    np.testing.assert_array_equal(model.get_layer("conv").kernel.numpy(), trainer.get_layer("conv").kernel.numpy())
    conv = keras.Model(model.inputs[0], model.get_layer("conv").output)
    means = [conv(x).numpy().mean((0, 1, 2)) for x in whole]
    expected = (0.25 * means[0] + 0.5 * means[1] + means[2]) / 1.75
    for recalibrated in (model, trainer):  # the statistics of whole images, in both
        np.testing.assert_allclose(recalibrated.get_layer("bn").moving_mean.numpy(), expected, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="not one configuration"):
        callbacks.copy_weights(build(4, channels=5), model)


def test_resuming_a_run_folder_older_than_the_new_options_takes_their_defaults(tmp_path):
    from epose.apps.training import resume

    run = tmp_path / "object_8"
    run.mkdir()
    saved = vars(cli.parse_args(["linemod", str(tmp_path)]))
    for newer in ("lr_schedule", "warmup_steps", "transformation_weight", "recipe"):
        saved.pop(newer)
    (run / "config.json").write_text(json.dumps({"format": runs.RUN_FORMAT, "model": {}, "arguments": saved}))
    parser = cli.build_parser()
    args = resume.resumed_arguments(parser.parse_args(["--resume", str(run)]), parser)
    assert (args.lr_schedule, args.warmup_steps, args.transformation_weight, args.recipe) == ("plateau", 0, 0.02, {})
    assert args.lr == saved["lr"] and args.dataset_type == "linemod"


def test_pose_loss_option_and_the_recipe_choice(tmp_path):
    from epose.apps.training.recipe import BUILT_IN_RECIPE

    assert cli.parse_args(["linemod", str(tmp_path)]).pose_loss == "joint"  # the original's, with a dataset
    assert cli.parse_args(["--pose-loss", "disentangled", "linemod", str(tmp_path)]).pose_loss == "disentangled"
    assert BUILT_IN_RECIPE["pose_loss"] == "disentangled"


def test_tracing_the_step_before_fit_leaves_every_variable_as_it_was():
    import keras

    from efficientpose import build_efficientpose
    from epose.apps.training.network import trace_training_step
    from epose.core import geometry
    from tests._inference_fixture import SIZE, tiny_inputs

    model = build_efficientpose(0, 1, input_size=SIZE, freeze_bn=False)
    points = geometry.cube_corners(np.array([60.0, 80.0, 100.0]), order="canonical")[None].astype(np.float32)
    model.compile(optimizer=keras.optimizers.Adam(1e-2), model_points=points, pose_loss="disentangled")
    inputs = tiny_inputs(0)
    # All anchors negative (state 0): the focal loss alone moves the weights in a real step.
    # Targets carry one more channel than the outputs (the anchor state), the transformation's
    # the axis-angle rotation, the translation, is_symmetric, the class and the state.
    anchors = model.training.outputs[0].shape[1]
    targets = [np.zeros((2, anchors, width), np.float32) for width in (1 + 1, 4 + 1, 3 + 3 + 3)]
    training = model.training

    def values(variables):
        return [variable.numpy().copy() for variable in variables]

    weights, statistics = values(training.trainable_variables), values(training.non_trainable_variables)
    trace_training_step(model, (inputs, targets))
    assert training.train_function is not None and training.optimizer.built
    assert int(training.optimizer.iterations.numpy()) == 0
    assert all(np.array_equal(a, b) for a, b in zip(weights, values(training.trainable_variables)))
    assert all(np.array_equal(a, b) for a, b in zip(statistics, values(training.non_trainable_variables)))
    moments = [v for v in training.optimizer.variables if "momentum" in v.name or "velocity" in v.name]
    assert moments and all(not np.any(slot) for slot in values(moments))  # Adam's moments still 0
    training.train_on_batch(inputs, targets)  # a real step does change them
    assert not all(np.array_equal(a, b) for a, b in zip(weights, values(training.trainable_variables)))


@pytest.mark.parametrize("form", ["anchor", "box"])
def test_depth_option_builds_the_relative_depth_with_the_datasets_mean_diameter(form, tmp_path):
    from epose.apps.training.network import create_model
    from epose.apps.training.run import create_generators
    from tests._linemod_fixture import make_linemod

    make_linemod(str(tmp_path), object_ids=(1,), num_images=4, seed=0)
    assert cli.parse_args(["linemod", str(tmp_path)]).depth == "raw"  # the original's, with a dataset
    args = cli.parse_args(["--phi", "0", "--image-size", "128", "--depth", form, "linemod", str(tmp_path),
                           "--object-id", "1"])
    generator = create_generators(args)["train"]
    model = create_model(args, generator)
    diameter = generator.get_objects_diameter_dict()[0]
    assert model.config.depth_form == form and model.config.depth_reference == pytest.approx(diameter)
    with pytest.raises(SystemExit):
        cli.parse_args(["--depth", "log", "linemod", str(tmp_path)])


def test_pose_weighting_option_reaches_the_compiled_transformation_loss(tmp_path):
    from epose.apps.training.network import compile_model, create_model
    from epose.apps.training.run import create_generators
    from tests._linemod_fixture import make_linemod

    make_linemod(str(tmp_path), object_ids=(1,), num_images=4, seed=0)
    assert cli.parse_args(["linemod", str(tmp_path)]).pose_weighting == "anchor"  # the original's
    args = cli.parse_args(["--phi", "0", "--image-size", "128", "--pose-weighting", "instance", "linemod",
                           str(tmp_path), "--object-id", "1"])
    generator = create_generators(args)["train"]
    model = create_model(args, generator)
    compile_model(model, generator, args)
    assert model.loss["transformation"].pose_weighting == "instance"
    with pytest.raises(SystemExit):
        cli.parse_args(["--pose-weighting", "object", "linemod", str(tmp_path)])


def test_drop_connect_rate_option_sets_the_backbones_stochastic_depth(tmp_path, capsys):
    import keras

    from epose.apps.training.network import create_model
    from epose.apps.training.run import create_generators
    from tests._linemod_fixture import make_linemod

    make_linemod(str(tmp_path), object_ids=(1,), num_images=4, seed=0)
    assert cli.parse_args(["linemod", str(tmp_path)]).drop_connect_rate == pytest.approx(0.2)  # the original's

    def drop_rates(rate):
        args = cli.parse_args(["--phi", "0", "--image-size", "128", "--drop-connect-rate", str(rate), "linemod",
                               str(tmp_path), "--object-id", "1"])
        model = create_model(args, create_generators(args)["train"])
        assert model.config.drop_connect_rate == pytest.approx(rate)
        return [layer.rate for layer in model.training._flatten_layers() if isinstance(layer, keras.layers.Dropout)]

    original, half = drop_rates(0.2), drop_rates(0.1)
    # B0's nine blocks with an identity shortcut, each dropped in proportion to its depth in the backbone.
    assert len(original) == 9 and max(original) < 0.2
    assert half == pytest.approx([rate / 2 for rate in original])
    assert drop_rates(0.0) == []
    for bad in ("1", "-0.1"):
        with pytest.raises(SystemExit) as stop:
            cli.parse_args(["--drop-connect-rate", bad, "linemod", str(tmp_path)])
        assert stop.value.code == 2 and "--drop-connect-rate must be a probability in [0, 1)" in capsys.readouterr().err
    from epose.core.config import ModelConfig

    with pytest.raises(ValueError, match="drop_connect_rate must be a probability in"):
        ModelConfig(drop_connect_rate=1.0)


class _Recorder:
    """Weights of a Keras model at each batch's and each epoch's end (a callback built on demand)."""

    def __init__(self):
        import keras

        recorder = self
        self.batches, self.epochs = [], []

        class Callback(keras.callbacks.Callback):
            def on_train_batch_end(self, batch, logs=None):
                recorder.batches.append(self.model.get_weights())

            def on_epoch_end(self, epoch, logs=None):
                recorder.epochs.append(self.model.get_weights())

        self.callback = Callback()


def _ema_fit(extra_callbacks, epochs=3, initial_epoch=0, model=None):
    import keras

    rng = np.random.default_rng(0)
    x = rng.standard_normal((32, 3)).astype(np.float32)
    y = x @ np.array([[1.0], [-2.0], [3.0]], np.float32)
    if model is None:
        keras.utils.set_random_seed(0)
        model = keras.Sequential([keras.Input((3,)), keras.layers.Dense(1)])
        model.compile(keras.optimizers.Adam(0.05, use_ema=True, ema_momentum=0.8), "mse")
    model.fit(x, y, batch_size=8, epochs=epochs, initial_epoch=initial_epoch, shuffle=False, verbose=0,
              callbacks=list(extra_callbacks))
    return model


def _moving_average(trained, momentum=0.8):
    """The optimizer's average after each step, from the trained weights after each step."""
    average, averages = None, []
    for weights in trained:
        average = [w.copy() for w in weights] if average is None else \
            [momentum * a + (1 - momentum) * w for a, w in zip(average, weights)]
        averages.append(average)
    return averages


def _assert_weights_close(got, want, rtol=1e-5, atol=1e-6):
    """Two lists of weight arrays, equal to within the tolerances."""
    assert len(got) == len(want)
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol)


def test_averaged_weights_are_what_an_epochs_end_sees_and_what_the_run_keeps():
    plain = _Recorder()
    _ema_fit([plain.callback])  # 3 epochs of 4 steps, the model left alone
    averages = _moving_average(plain.batches)
    ema, seen = _Recorder(), _Recorder()
    model = _ema_fit([ema.callback, callbacks.AveragedWeights(), seen.callback])
    # Training goes on from the trained weights: every step is the plain run's.
    for a, b in zip(ema.batches, plain.batches):
        _assert_weights_close(a, b, rtol=1e-6, atol=1e-7)
    # The callbacks after it (evaluation, checkpoints) see the average at each epoch's end ...
    for epoch, weights in enumerate(seen.epochs):
        _assert_weights_close(weights, averages[4 * epoch + 3])
    assert not np.allclose(seen.epochs[-1][0], plain.batches[-1][0])  # the average is not the trained weights
    # ... and the model keeps it after fit.
    _assert_weights_close(model.get_weights(), averages[-1])


def test_averaged_weights_survive_an_early_stop_and_a_resume():
    import keras

    plain = _Recorder()
    _ema_fit([plain.callback])
    averages = _moving_average(plain.batches)

    class StopAfterFirstEpoch(keras.callbacks.Callback):
        def on_epoch_end(self, epoch, logs=None):
            self.model.stop_training = True

    # Stopped after epoch 1 of 3 (a budget, Ctrl-C): fit's own finalisation would leave the trained weights.
    model = _ema_fit([callbacks.AveragedWeights(), StopAfterFirstEpoch()])
    _assert_weights_close(model.get_weights(), averages[3])
    # Its state is a resume file's (the average in the model, the trained weights in the optimizer):
    # the resumed epochs train on from the trained weights, step for step as the uninterrupted run.
    resumed = _Recorder()
    model = _ema_fit([callbacks.AveragedWeights(resumed=True), resumed.callback], epochs=3, initial_epoch=1,
                     model=model)
    for a, b in zip(resumed.batches, plain.batches[4:]):
        _assert_weights_close(a, b)
    _assert_weights_close(model.get_weights(), averages[-1])


def test_ema_option_reaches_the_optimizer_and_comes_before_the_recalibration(tmp_path, capsys):
    from epose.apps.training import network

    args = cli.parse_args(["--ema", "0.998", "--lr-schedule", "cosine", "--epochs", "2", "--steps", "5",
                           "--no-freeze-bn", "linemod", str(tmp_path)])
    optimizer = network.optimizer_of(args)
    assert optimizer.use_ema and optimizer.ema_momentum == pytest.approx(0.998)
    args.lr_schedule = "plateau"
    assert network.optimizer_of(args).use_ema
    assert not network.optimizer_of(cli.parse_args(["linemod", str(tmp_path)])).use_ema  # the original's
    with pytest.raises(SystemExit) as stop:
        cli.parse_args(["--ema", "1", "linemod", str(tmp_path)])
    assert stop.value.code == 2 and "--ema must be a momentum in [0, 1)" in capsys.readouterr().err

    config = {"monitors": {"best": "ADD", "best_mode": "max", "plateau": "loss"}, "files": {"best": "best.h5"}}
    args.evaluation = False
    made = callbacks.create_callbacks(None, None, args, tmp_path, config, None, write_files=False,
                                      train_generator=_Batches([]))
    kinds = [type(callback) for callback in made]
    assert kinds.index(callbacks.AveragedWeights) < kinds.index(callbacks.BatchNormRecalibration)
    resumed = callbacks.create_callbacks(None, None, args, tmp_path, config, {"epoch": 1}, write_files=False)
    assert next(c for c in resumed if isinstance(c, callbacks.AveragedWeights))._ema_weights_in_model
