"""evaluate.py: the CLI on generated Linemod and KITTI datasets, with the report checked."""

import json

import numpy as np
import pytest

import efficientpose as ep
from efficientpose.weights import save_weights
from epose.apps.evaluate_cli import build_parser, create_test_generator, main
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from tests._driving_fixtures import write_kitti
from tests._linemod_fixture import make_linemod


@pytest.fixture(scope="module")
def linemod_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("linemod")
    make_linemod(str(root), object_ids=(1, 10), num_images=6, seed=0)
    return root


def _weights(tmp_path, num_classes, **kwargs):
    model = ep.build_efficientpose(0, num_classes, input_size=128, **kwargs)
    rng = np.random.default_rng(0)
    for layer in model.training.get_layer("class_net").predict:  # spread the scores over (0, 1)
        layer.bias.assign(rng.normal(0.0, 2.0, size=tuple(layer.bias.shape)).astype(np.float32))
    return save_weights(model, tmp_path / "weights.h5")


def test_linemod_evaluation_writes_every_metric(linemod_root, tmp_path):
    weights = _weights(tmp_path, 1)
    report = tmp_path / "report.json"
    images = tmp_path / "images"
    code = main(["--weights", weights, "--phi", "0", "--image-size", "128", "--score-threshold", "0.05",
                 "--report", str(report), "--validation-image-save-path", str(images),
                 "linemod", str(linemod_root), "--object-id", "1"])
    assert code == 0
    result = json.loads(report.read_text())
    for key in ("ADD", "ADD-S", "ADD(-S)", "5cm_5deg", "2D_projection", "mAP"):
        assert key in result["overall"]
        value = result["overall"][key]
        assert value is None or 0.0 <= value <= 1.0
    assert result["per_class"]
    assert any(images.glob("*.png"))


@pytest.mark.slow
def test_kitti_evaluation_reports_3d_ap(tmp_path):
    root = write_kitti(tmp_path / "kitti")
    weights = _weights(tmp_path, 3, scale_subnet=True)
    report = tmp_path / "kitti.json"
    code = main(["--weights", weights, "--scale-subnet", "--image-size", "128", "--score-threshold", "0.05",
                 "--report", str(report), "kitti", str(root)])
    assert code == 0
    result = json.loads(report.read_text())
    assert set(result["kitti"]["ap_3d"]) == {"Car", "Pedestrian", "Cyclist"}
    assert "overall" in result


@pytest.mark.parametrize("argv, message", [
    (["--weights", "nope.h5", "linemod"], "do not exist"),
    (["--weights", "{weights}", "linemod", "{missing}"], "does not exist"),
    (["--weights", "{weights}", "--phi", "1", "--image-size", "128", "linemod", "{root}", "--object-id", "1"],
     "does not fit the model built (phi 1"),
    # The way out that a command line has (the library's skip_mismatch=True is no option here).
    (["--weights", "{weights}", "--phi", "1", "--image-size", "128", "linemod", "{root}", "--object-id", "1"],
     "give the options the file was trained with (--phi, --num-classes, --scale-subnet, --norm), or its run folder"),
    (["--weights", "{weights}", "--image-size", "128", "linemod", "{root}", "--object-id", "4"], "4"),
])
def test_bad_input_exits_2(argv, message, linemod_root, tmp_path, capsys):
    weights = _weights(tmp_path, 1)
    argv = [a.format(weights=weights, missing=tmp_path / "missing", root=linemod_root) for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_evaluation_sees_every_detection_the_metrics_need_by_default():
    args = build_parser().parse_args(["--weights", "w.h5", "linemod"])
    assert args.score_threshold == EVALUATION_SCORE_THRESHOLD == 0.05


def test_the_test_generator_takes_the_runs_loss_points(linemod_root, tmp_path):
    make_linemod(str(tmp_path), object_ids=(1,), num_images=4, occlusion=True)
    args = build_parser().parse_args(["--weights", "w.h5", "occlusion", str(tmp_path)])
    saved = {"arguments": {"one_class": True, "loss_points": "cube", "image_size": 128, "phi": 0}}
    generator = create_test_generator(args, saved)
    assert args.one_class and generator.num_classes() == 1 and generator.points == "cube"
    assert generator.image_size == 128 and not generator.train and not generator.shuffle
    args = build_parser().parse_args(["--weights", "w.h5", "--image-size", "128", "linemod", str(linemod_root),
                                      "--object-id", "1"])
    assert create_test_generator(args, None).points == "mesh"


def test_no_dataset_exits_2_naming_them(capsys):
    assert main(["--weights", "w.h5"]) == 2
    assert "choose a dataset: linemod [PATH] | occlusion PATH | nuscenes DATAROOT | kitti ROOT | bop PATH" in capsys.readouterr().err


def test_a_run_folder_evaluated_on_another_object_is_refused_naming_both(linemod_root, tmp_path, capsys):
    from generators.linemod import LinemodGenerator

    folder = tmp_path / "run"
    folder.mkdir()
    model = ep.build_efficientpose(0, 1, input_size=128)
    save_weights(model, folder / "best.h5")
    trained = LinemodGenerator(str(linemod_root), 1, image_size=128).class_to_name
    other = LinemodGenerator(str(linemod_root), 10, image_size=128).class_to_name
    (folder / "config.json").write_text(json.dumps({"model": model.config.to_dict(),
                                                    "dataset": {"class_to_name": trained}}))
    report = tmp_path / "report.json"
    assert main(["--weights", str(folder), "--report", str(report), "linemod", str(linemod_root),
                 "--object-id", "10"]) == 2
    err = capsys.readouterr().err
    assert f"trained with the classes {dict(trained)}" in err and f"the dataset gives {dict(other)}" in err
    assert not report.exists()
