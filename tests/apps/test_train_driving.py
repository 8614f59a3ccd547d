"""train.py kitti / nuscenes: a two-step run on the written fixtures, then evaluate.py on its run folder."""

import json

import pytest

import train
from epose.apps.evaluate_cli import main as evaluate_main
from tests._driving_fixtures import write_kitti, write_nuscenes

WRITERS = {"kitti": write_kitti, "nuscenes": write_nuscenes}


@pytest.mark.slow
@pytest.mark.parametrize("dataset", sorted(WRITERS))
def test_driving_dataset_trains_and_evaluates_from_its_run_folder(dataset, tmp_path):
    root = WRITERS[dataset](tmp_path / dataset)
    argv = ["--phi", "0", "--epochs", "1", "--steps", "2", "--image-size", "128", "--run-eagerly", "--workers", "0",
            "--scale-subnet", "--snapshot-path", str(tmp_path / "runs"), dataset, str(root)]
    assert train.main(argv) == 0
    run = tmp_path / "runs" / dataset
    config = json.loads((run / "config.json").read_text())
    assert config["model"]["scale_subnet"] and config["arguments"]["loss_points"] == "cube"
    assert (run / config["files"]["best"]).is_file()
    report = tmp_path / "report.json"
    assert evaluate_main(["--weights", str(run), "--report", str(report), dataset, str(root)]) == 0
    result = json.loads(report.read_text())
    assert "ADD(-S)" in result["overall"]
    if dataset == "kitti":
        assert "Car" in result["kitti"]["ap_3d"]
