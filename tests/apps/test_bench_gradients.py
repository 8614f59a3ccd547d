"""benchmark.py gradients: the pose loss split into its rotation and translation parts; one tiny run, which
benchmark.py probe and headfit read as well."""

import json

import numpy as np
import pytest

from benchmarks import bench_headfit, bench_probe
from benchmarks.bench_gradients import TERMS, main, pose_loss_parts
from efficientpose.losses import TransformationLoss, transformation_target_layout
from epose.core.geometry import cube_corners

TRANSLATION = {"true": transformation_target_layout(False)["translation"], "pred": slice(3, 6)}


def _inputs(rng):
    """One image, four anchors (three positive), a 100 mm cube; axis-angle / pi rotations, translations in mm."""
    points = cube_corners([100.0, 80.0, 60.0])[None].astype(np.float32)
    rotation = rng.normal(0.0, 0.3, size=(1, 4, 3))
    translation = np.concatenate([rng.normal(0, 50, size=(1, 4, 2)), rng.uniform(500, 900, size=(1, 4, 1))], -1)
    state = np.array([[1.0, 1.0, 0.0, 1.0]])[..., None]
    y_true = np.concatenate([rotation, translation, np.zeros((1, 4, 2)), state], -1).astype(np.float32)
    y_pred = np.concatenate([rotation + rng.normal(0, 0.2, size=rotation.shape),
                             translation + rng.normal(0, 30, size=translation.shape)], -1).astype(np.float32)
    return points, y_true, y_pred


@pytest.mark.parametrize("pose_loss", ["joint", "disentangled"])
def test_the_parts_sum_to_the_loss_and_each_vanishes_when_its_prediction_is_right(pose_loss):
    points, y_true, y_pred = _inputs(np.random.default_rng(3))
    loss = TransformationLoss(points, pose_loss=pose_loss)
    rotation, translation = pose_loss_parts(loss, y_true, y_pred, TRANSLATION)
    np.testing.assert_allclose(float(rotation) + float(translation), float(loss(y_true, y_pred)), rtol=1e-5)
    assert float(rotation) > 1.0 and float(translation) > 1.0
    # The true translation: nothing left for the translation part.
    right_translation = y_pred.copy()
    right_translation[..., 3:6] = y_true[..., 3:6]
    rotation_only, none = pose_loss_parts(loss, y_true, right_translation, TRANSLATION)
    assert abs(float(none)) < 1e-3
    np.testing.assert_allclose(float(rotation_only), float(rotation), rtol=1e-5)
    # The true rotation: the rotation part is 0 (at the true translation it sees the target points).
    right_rotation = y_pred.copy()
    right_rotation[..., :3] = y_true[..., :3]
    assert abs(float(pose_loss_parts(loss, y_true, right_rotation, TRANSLATION)[0])) < 1e-3


@pytest.mark.slow
def test_a_tiny_run_gives_each_term_its_gradient_on_the_shared_layers(tmp_path, capsys):
    from epose.apps import training
    from tests._linemod_fixture import make_linemod

    make_linemod(str(tmp_path / "linemod"), object_ids=(1,), num_images=6, seed=0)
    result = training.train(["--phi", "0", "--image-size", "128", "--workers", "0", "--seed", "0", "--run-eagerly",
                             "--no-color-augmentation", "--no-evaluation", "--epochs", "1", "--steps", "1",
                             "--pose-loss", "disentangled", "--rotation-weight", "5",
                             "--snapshot-path", str(tmp_path / "runs"), "linemod", str(tmp_path / "linemod"),
                             "--object-id", "1"])
    assert result.exit_code == 0
    written = tmp_path / "gradients.json"
    for at in ("init", "last"):
        assert main(["--weights", str(result.run_dir), "--at", at, "--batches", "2", "--json", str(written)]) == 0
        figures = json.loads(written.read_text())
        assert figures["at"] == at and figures["batches"] == 2 and figures["rotation_weight"] == 5.0
        assert set(figures["terms"]) == set(TERMS)
        assert all(row["shared_gradient_norm"] > 0 for row in figures["terms"].values())
        assert sum(row["share"] for row in figures["terms"].values()) == pytest.approx(1.0)
        # The heads' own weights are not counted: the backbone and the BiFPN only.
        assert 0 < figures["shared_variables"] < len(result.model.training.trainable_variables)
    assert "gradient on shared layers" in capsys.readouterr().out

    # The probe of the same run: one feature vector of 5 levels x the BiFPN width per image.
    assert bench_probe.main(["--weights", str(result.run_dir), "--json", str(written)]) == 0
    probe = json.loads(written.read_text())
    assert (probe["train_images"], probe["test_images"], probe["feature_size"]) == (5, 1, 5 * 64)
    assert all(0.0 <= value <= 180.0 for value in probe["rotation_error_deg"].values())
    assert set(probe["translation_error"]["train"]) == {"x", "y", "z", "distance", "z_bias", "depth_slope"}
    assert probe["translation_error"]["train"]["distance"] > 0
    assert set(probe["head_rotation_distribution"]["test"]) == {"median", "within_10", "within_15", "within_30"}
    bands = probe["depth_bands"]["train"]
    assert [bands[name]["images"] for name in ("near", "middle", "far")] == [2, 2, 1]
    assert all(bands[name]["anchors"] >= 1 for name in bands)
    assert sum(level["images"] for level in probe["depth_levels"]["train"].values()) == 5
    # The predicted boxes are decoded from the model's own deltas at the positive anchors.
    reading = probe["size_reading"]["train"]["all"]
    assert reading["images"] == 5 and reading["side"] > 0 and reading["box_px"] >= 0
    assert "linear readout" in capsys.readouterr().out

    # A fresh head on the run's frozen features, the training images augmented.
    assert bench_headfit.main(["--weights", str(result.run_dir), "--at", "last", "--augment", "--steps", "3",
                               "--batch", "2", "--every", "2", "--json", str(written)]) == 0
    fit = json.loads(written.read_text())
    assert (fit["train_images"], fit["test_images"], fit["augment"]) == (5, 1, True)
    assert [row[0] for row in fit["curve"]] == [0, 2, 3]
    assert all(0.0 <= value <= 180.0 for value in fit["rotation_error_deg"].values())
    assert "a fresh rotation head" in capsys.readouterr().out
