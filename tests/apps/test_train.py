"""Tests of train.py / epose.apps.training on a tiny generated Linemod dataset.

Every run uses phi 0 at 128 px. The smoke, resume and bad-input runs are
eager (``--run-eagerly``): a few steps then cost seconds, while tracing the
training step of the full model costs about a minute on two cores. The
overfit test traces once (frozen backbone, fewer optimizer variables) and
runs 40 steps. The MirroredStrategy run is a subprocess, because logical
devices must be configured before TensorFlow initialises.
"""

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import h5py
import keras
import numpy as np
import pytest

import train
from epose.apps import training
from tests._linemod_fixture import make_linemod

BASE = ["--phi", "0", "--image-size", "128", "--workers", "0", "--seed", "0"]
FAST = BASE + ["--run-eagerly", "--no-color-augmentation"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Linemod_preprocessed layout with objects 1 and 10, 6 images each (5 train, 1 test)."""
    root = tmp_path_factory.mktemp("linemod")
    make_linemod(str(root), object_ids=(1, 10), num_images=6, seed=0)
    return str(root)


class OptimizerProbe(keras.callbacks.Callback):
    """Records the optimizer variables at train begin or end, and the epochs run."""

    def __init__(self, when):
        super().__init__()
        self.when, self.epochs, self.values, self.learning_rate = when, [], None, None

    def _record(self):
        optimizer = self.model.optimizer
        self.values = [np.array(v) for v in optimizer.variables]
        self.learning_rate = float(np.asarray(optimizer.learning_rate))

    def on_train_begin(self, logs=None):
        if self.when == "begin":
            self._record()

    def on_epoch_begin(self, epoch, logs=None):
        self.epochs.append(epoch)

    def on_train_end(self, logs=None):
        if self.when == "end":
            self._record()


@pytest.mark.slow
def test_cli_smoke_then_resume_continues_with_the_same_optimizer_state(dataset, tmp_path):
    # === Smoke: the CLI entry point, 2 steps, evaluation on ===
    argv = FAST + ["--epochs", "1", "--steps", "2", "--snapshot-path", str(tmp_path),
                   "linemod", dataset, "--object-id", "1"]
    end = OptimizerProbe("end")
    first = training.train(argv, extra_callbacks=[end])
    assert first.exit_code == 0
    run = tmp_path / "object_1"
    assert first.run_dir == run
    config = json.loads((run / "config.json").read_text())
    assert config["model"] == first.model.config.to_dict()
    assert config["model"]["input_size"] == 128 and config["dataset"]["type"] == "linemod"
    assert config["arguments"]["object_id"] == 1 and config["monitors"]["best"] == "ADD"
    # The object's own cube, which inference.py and the exports draw.
    bbox = training.create_generators(training.parse_args(FAST + ["linemod", dataset, "--object-id", "1"]))
    np.testing.assert_allclose(config["dataset"]["cubes"]["0"], bbox["train"].get_bbox_3d_dict()[0], atol=1e-5)
    state = training.read_state(run)
    assert state["epoch"] == 1 and state["iterations"] == 2
    assert (run / "checkpoints" / state["weights"]).is_file()
    assert (run / config["files"]["best"]).is_file()  # ADD is logged by the evaluation callback
    assert "ADD(-S)" in first.history and "transformation_loss" in first.history
    assert not list((run / "checkpoints").glob("tmp-*"))

    # The run folder rebuilds the model: same weights as the trained one.
    rebuilt = training.load_run_model(run, weights="last")
    for a, b in zip(rebuilt.training.weights, first.model.training.weights):
        np.testing.assert_array_equal(np.array(a), np.array(b))

    # === Resume: next epoch, same optimizer variables and learning rate ===
    begin = OptimizerProbe("begin")
    second = training.train(["--resume", str(run), "--epochs", "2"], extra_callbacks=[begin])
    assert second.exit_code == 0 and second.initial_epoch == 1
    assert begin.epochs == [1]
    assert len(begin.values) == len(end.values) > 100
    for a, b in zip(begin.values, end.values):
        np.testing.assert_array_equal(a, b)
    assert begin.values[0] == 2  # optimizer iterations
    assert begin.learning_rate == pytest.approx(end.learning_rate)
    state = training.read_state(run)
    assert state["epoch"] == 2 and state["iterations"] == 4
    assert len(list((run / "checkpoints").glob("*.weights.h5"))) == 1  # the previous epoch's file is gone
    assert len((run / "history.csv").read_text().strip().splitlines()) == 3  # header + 2 epochs

    # A finished run has nothing left to do; train.main reports success.
    assert train.main(["--resume", str(run), "--epochs", "2"]) == 0


@pytest.mark.slow
def test_nan_loss_stops_with_a_message_and_keeps_the_last_good_checkpoint(dataset, tmp_path, capsys):
    class PoisonAfterFirstEpoch(keras.callbacks.Callback):
        def on_epoch_begin(self, epoch, logs=None):
            if epoch == 1:
                for variable in self.model.trainable_variables[:1]:
                    variable.assign(np.full(variable.shape, np.nan, dtype="float32"))

    argv = FAST + ["--no-evaluation", "--epochs", "2", "--steps", "1", "--snapshot-path", str(tmp_path),
                   "linemod", dataset, "--object-id", "1"]
    result = training.train(argv, extra_callbacks=[PoisonAfterFirstEpoch()])
    assert result.exit_code == training.EXIT_NAN
    assert "loss became nan at epoch 2" in result.message
    assert "epoch-0001.weights.h5" in result.message and "--resume" in result.message
    state = training.read_state(result.run_dir)
    assert state["epoch"] == 1
    with h5py.File(result.run_dir / "checkpoints" / state["weights"], "r") as f:
        assert f.keys()  # a complete file
    assert "Training stopped" in capsys.readouterr().err


@pytest.mark.slow
def test_overfit_cuts_the_transformation_loss(dataset, tmp_path):
    """Frozen backbone, no augmentation, 5 images, 4 epochs x 10 steps at lr 1e-3 (one traced step).

    The mean transformation loss (ADD, mm) of the last epoch must be at most
    half of the first epoch's.
    """
    argv = BASE + ["--no-evaluation", "--freeze-backbone", "--no-6dof-augmentation", "--no-color-augmentation",
                   "--lr", "1e-3", "--epochs", "4", "--steps", "10", "--snapshot-path", str(tmp_path),
                   "linemod", dataset, "--object-id", "1"]
    result = training.train(argv)
    assert result.exit_code == 0
    losses = result.history["transformation_loss"]
    assert len(losses) == 4 and all(np.isfinite(losses))
    assert losses[-1] < 0.5 * losses[0], losses


MIRRORED_SCRIPT = textwrap.dedent("""
    import json, sys
    import tensorflow as tf
    cpu = tf.config.list_physical_devices("CPU")[0]
    tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
    from epose.apps import training
    result = training.train(sys.argv[1:])
    strategy = result.model.training.distribute_strategy
    print("RESULT " + json.dumps({"exit_code": result.exit_code, "replicas": strategy.num_replicas_in_sync,
                                  "loss": result.history["loss"]}))
""")


@pytest.mark.slow
def test_mirrored_strategy_over_two_logical_cpus(dataset, tmp_path):
    argv = FAST + ["--no-evaluation", "--strategy", "mirrored", "--batch-size", "2", "--epochs", "1",
                   "--steps", "2", "--snapshot-path", str(tmp_path), "linemod", dataset, "--object-id", "1"]
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    done = subprocess.run([sys.executable, "-c", MIRRORED_SCRIPT, *argv], capture_output=True, text=True,
                          timeout=240, env=env, cwd=str(pathlib.Path(train.__file__).parent))
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(lines[-1][len("RESULT "):])
    assert result["exit_code"] == 0 and result["replicas"] == 2
    assert np.isfinite(result["loss"][0])
    state = training.read_state(tmp_path / "object_1")
    assert state["epoch"] == 1 and state["iterations"] == 2


def _bad(argv, capsys):
    """Runs train.main, expecting exit code 2; returns stderr."""
    try:
        code = train.main(argv)
    except SystemExit as exit_:  # argparse's parser.error
        code = exit_.code
    assert code == 2, code
    return capsys.readouterr().err


def test_bad_inputs_exit_2_with_a_message(dataset, tmp_path, capsys):
    out = ["--snapshot-path", str(tmp_path)]
    assert "does not exist" in _bad(BASE + out + ["linemod", str(tmp_path / "nowhere")], capsys)
    err = _bad(BASE + out + ["linemod", dataset, "--object-id", "3"], capsys)
    assert "Object id 3" in err and "[1, 10]" in err
    assert "expected an integer >= 1, got 0" in _bad(BASE + out + ["--batch-size", "0", "linemod", dataset], capsys)
    assert "multiple of 128" in _bad(BASE + out + ["--image-size", "200", "linemod", dataset], capsys)
    err = _bad(BASE + out + ["--weights", str(tmp_path / "missing.h5"), "linemod", dataset], capsys)
    assert "no such file" in err
    err = _bad(BASE + out + ["--symmetric-loss", "add_s_volume", "linemod", dataset], capsys)
    assert "--scale-subnet" in err
    assert "not a run folder" in _bad(["--resume", str(tmp_path)], capsys)
    assert "choose a dataset" in _bad(BASE, capsys)
    err = _bad(BASE + out + ["--ema", "0.99", "--mixed-precision", "fp16", "linemod", dataset], capsys)
    assert "--ema 0.99 does not combine with float16" in err and "--mixed-precision bf16" in err
    assert not any(tmp_path.iterdir())  # nothing written

    # An incompatible weights file (a stem convolution of another shape): caught after the build.
    weights = tmp_path / "other.h5"
    with h5py.File(weights, "w") as f:
        group = f.create_group("stem_conv")
        group.attrs["weight_names"] = [b"stem_conv/kernel:0"]
        group.create_dataset("stem_conv/kernel:0", data=np.zeros((3, 3, 3, 48), dtype="float32"))
        f.attrs["layer_names"] = [b"stem_conv"]
    err = _bad(FAST + ["--snapshot-path", str(tmp_path / "runs"), "--weights", str(weights),
                       "linemod", dataset, "--object-id", "1"], capsys)
    assert "--weights" in err and "stem_conv" in err
    assert not (tmp_path / "runs" / "object_1" / "config.json").exists()


def test_parse_args_fills_the_dataset_defaults_and_checks_them(dataset, tmp_path, capsys):
    assert training.parse_args(["linemod", dataset]).loss_points == "mesh"
    assert training.parse_args(["--one-class", "occlusion", dataset]).loss_points == "cube"
    assert training.parse_args(["kitti", str(tmp_path)]).loss_points == "cube"
    args = training.parse_args(["nuscenes", str(tmp_path)])
    assert (args.loss_points, args.version, args.cameras) == ("cube", "v1.0-mini", ["CAM_FRONT"])
    assert "kitti has no meshes: use --loss-points cube" in _bad(
        ["--loss-points", "mesh", "kitti", str(tmp_path)], capsys)
    assert "--one-class applies to occlusion, not to linemod" in _bad(["--one-class", "linemod", dataset], capsys)
    assert "--pose-loss joint has one term: add --pose-loss disentangled" in _bad(
        ["--rotation-weight", "10", "linemod", dataset], capsys)
    args = training.parse_args(["--pose-loss", "disentangled", "--rotation-weight", "10", "linemod", dataset])
    assert args.rotation_weight == 10.0
    assert training.parse_args(["--scale-subnet", "--scale-loss", "apart", "linemod", dataset]).scale_loss == "apart"
    assert training.parse_args(["linemod", dataset]).scale_loss == "shared"
    assert "drop the 'linemod ...' arguments" in _bad(["--resume", str(tmp_path), "linemod", dataset], capsys)


def test_rotation_augmentation_sets_the_in_plane_range_of_the_training_split_only(dataset, capsys):
    default = training.create_generators(training.parse_args(BASE + ["linemod", dataset, "--object-id", "1"]))
    assert default["train"].rotation_range == (0.0, 360.0)  # the original's full circle
    narrow = training.create_generators(training.parse_args(BASE + ["--rotation-augmentation", "30", "linemod", dataset,
                                                          "--object-id", "1"]))
    assert narrow["train"].rotation_range == (-30.0, 30.0) and narrow["train"].use_6dof_augmentation
    assert not narrow["validation"].use_6dof_augmentation
    assert "from 0 to 180, got 200" in _bad(BASE + ["--rotation-augmentation", "200", "linemod", dataset], capsys)


def test_the_run_config_records_the_cube_drawn_and_the_prior_a_predicted_scale_multiplies(dataset):
    import types

    from epose.apps.runs import class_priors, object_cubes
    from epose.apps.training.run import run_config
    from epose.core.config import ModelConfig
    from tests._linemod_fixture import object_size

    # Object 10 trained with object 1's cube (the paper's swap): drawn as itself, sized by object 1's cube.
    args = training.parse_args(BASE + ["--scale-subnet", "--loss-points", "cube", "linemod", dataset,
                                       "--object-id", "10", "--loss-model-from", "1"])
    generator = training.create_generators(args)["train"]
    model = types.SimpleNamespace(config=ModelConfig(phi=0, num_classes=1, input_size=128, scale_subnet=True))
    config = json.loads(json.dumps(run_config(args, model, generator, {"best": "ADD"})))
    np.testing.assert_allclose(np.ptp(object_cubes(config)[0], axis=0), object_size(10), rtol=1e-6)
    np.testing.assert_allclose(class_priors(config)[0], object_size(1), rtol=1e-6)
    own = training.create_generators(training.parse_args(BASE + ["linemod", dataset, "--object-id", "10"]))["train"]
    np.testing.assert_allclose(class_priors(json.loads(json.dumps(run_config(
        args, model, own, {"best": "ADD"}))))[0], object_size(10), rtol=1e-6)


def test_train_crop_trains_on_windows_and_keeps_the_run_at_the_image_size(dataset, tmp_path, capsys):
    class Trainer(keras.callbacks.Callback):
        def on_train_end(self, logs=None):
            self.input_shape = tuple(self.model.inputs[0].shape)
            self.values = [np.array(v) for v in self.model.weights]

    trainer = Trainer()
    argv = ["--phi", "0", "--image-size", "256", "--train-crop", "128", "--workers", "0", "--seed", "0",
            "--run-eagerly", "--no-color-augmentation", "--no-freeze-bn", "--epochs", "1", "--steps", "2",
            "--snapshot-path", str(tmp_path), "linemod", dataset, "--object-id", "1"]
    result = training.train(argv, extra_callbacks=[trainer])
    assert result.exit_code == 0
    assert "Training on 128 px windows of the 256 px input" in capsys.readouterr().out
    # fit trained a 128 px model; the run, its evaluation and its files are the 256 px model's, same weights.
    assert trainer.input_shape[1:3] == (128, 128)
    assert result.model.config.input_size == 256
    config = json.loads((result.run_dir / "config.json").read_text())
    assert config["model"]["input_size"] == 256 and config["arguments"]["train_crop"] == 128
    assert "ADD(-S)" in result.history
    for a, b in zip(result.model.weights, trainer.values):
        np.testing.assert_array_equal(np.array(a), b)
    # The BatchNorm statistics are those of whole 256 px training images, in both models.
    train = training.create_generators(training.parse_args(argv))["train"]
    assert train.input_size == 128 and train.whole_image_inputs(0)[0].shape[1:3] == (256, 256)
    rebuilt = training.load_run_model(result.run_dir, weights="last")
    best = training.load_run_model(result.run_dir)
    assert rebuilt.config.input_size == 256
    for model in (rebuilt, best):
        for a, b in zip(model.weights, trainer.values):
            np.testing.assert_array_equal(np.array(a), b)


def test_train_crop_must_be_a_window_of_the_input(dataset, capsys):
    message = _bad(BASE + ["--train-crop", "128", "linemod", dataset], capsys)
    assert "--train-crop 128 (the input is 128 px" in message and "must be smaller than the image size" in message
    assert "Give a larger --image-size or drop --train-crop." in message
    assert "expected a positive multiple of 128" in _bad(BASE + ["--train-crop", "100", "linemod", dataset], capsys)
