"""The nuScenes detection submission: fields, units and frames by hand, the token set, the CLI.

Frames of the fixture (tests/_driving_fixtures.py): camera point (x, y, z) is
ego (z + 1, -x, 1.5 - y), and ego point (X, Y, Z) is global (10 - Y, 20 + X, Z).
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from epose.core import geometry
from eval import nuscenes_submission as ns
from generators import nuscenes
from tests import _driving_fixtures as fx

CAR, BUS, PEDESTRIAN, BARRIER = (nuscenes.DETECTION_CLASSES.index(name)
                                 for name in ("car", "bus", "pedestrian", "barrier"))
# Box x (length) along camera z, y (width) along camera -x, z (height) along camera -y: heading along ego x.
HEADING_EGO_X = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
SQRT_HALF = math.sqrt(0.5)


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory):
    return fx.write_nuscenes(tmp_path_factory.mktemp("nuscenes"))


@pytest.fixture(scope="module")
def frame(dataroot):
    return nuscenes.load_dataset(dataroot, split="mini_train")["frames"][0]  # sample s1, CAM_FRONT


# === Detections -> sample results ===

def test_fields_units_and_frames_by_hand(frame):
    results = ns.sample_results(
        frame, labels=[CAR, PEDESTRIAN, BARRIER], scores=np.float32([0.9, 0.4, 0.25]),
        axis_angle=[geometry.matrix_to_axis_angle(HEADING_EGO_X), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        translations=[[-2000.0, 500.0, 20000.0], [1000.0, 0.0, 10000.0], [0.0, 0.0, 5000.0]],
        sizes=[[4000.0, 2000.0, 1500.0], [700.0, 600.0, 1800.0], [500.0, 2000.0, 1000.0]],
        class_names=nuscenes.DETECTION_CLASSES, units_per_metre=1000.0,
    )
    car, pedestrian, barrier = results
    assert list(car) == list(ns.RESULT_FIELDS)
    assert car["sample_token"] == "s1" and car["detection_name"] == "car"
    # Camera (-2, 0.5, 20) m -> ego (21, 2, 1) -> global (8, 41, 1).
    np.testing.assert_allclose(car["translation"], [8.0, 41.0, 1.0], atol=1e-9)
    assert car["size"] == [2.0, 4.0, 1.5]  # (l, w, h) mm -> (w, l, h) m
    # Heading along ego x = global y: yaw 90 deg, the annotations' own quaternion.
    np.testing.assert_allclose(car["rotation"], fx.YAW_90, atol=1e-9)
    assert car["velocity"] == [0.0, 0.0]
    assert car["attribute_name"] == "vehicle.parked" and isinstance(car["detection_score"], float)
    assert car["detection_score"] == pytest.approx(0.9)
    # Camera (1, 0, 10) -> ego (11, -1, 1.5) -> global (11, 31, 1.5). The box frame is the camera's:
    # camera x = global x, camera y = global -z, camera z = global y, a turn of -90 deg about global x.
    np.testing.assert_allclose(pedestrian["translation"], [11.0, 31.0, 1.5], atol=1e-9)
    np.testing.assert_allclose(pedestrian["rotation"], [SQRT_HALF, -SQRT_HALF, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pedestrian["size"], [0.6, 0.7, 1.8])
    assert pedestrian["attribute_name"] == "pedestrian.moving"
    # Camera (0, 0, 5) -> ego (6, 0, 1.5) -> global (10, 26, 1.5); barriers have no attribute.
    np.testing.assert_allclose(barrier["translation"], [10.0, 26.0, 1.5], atol=1e-9)
    assert barrier["attribute_name"] == "" and barrier["detection_name"] == "barrier"


def test_results_in_metres_and_in_millimetres_agree(frame):
    common = dict(labels=[BUS], scores=[0.5], axis_angle=[[0.1, -0.2, 0.3]], class_names={BUS: "bus"})
    metres = ns.sample_results(frame, translations=[[1.0, -0.5, 30.0]], sizes=[[10.0, 3.0, 3.5]], **common)
    millimetres = ns.sample_results(frame, translations=[[1000.0, -500.0, 30000.0]],
                                    sizes=[[10000.0, 3000.0, 3500.0]], units_per_metre=1000.0, **common)
    for key in ("translation", "size", "rotation"):
        np.testing.assert_allclose(metres[0][key], millimetres[0][key], atol=1e-12)
    assert metres[0]["rotation"][0] >= 0 and np.linalg.norm(metres[0]["rotation"]) == pytest.approx(1.0)


def test_a_label_without_a_detection_class_is_an_error(frame):
    with pytest.raises(ValueError, match=r"Labels \[1\] have no nuScenes detection class"):
        ns.sample_results(frame, [1], [0.5], [[0, 0, 0]], [[0, 0, 10]], [[1, 1, 1]], {0: "car", 1: "dog"})


# === The submission ===

def _result(token, score, name="car"):
    return {"sample_token": token, "translation": [1.0, 2.0, 3.0], "size": [2.0, 4.0, 1.5],
            "rotation": [1.0, 0.0, 0.0, 0.0], "velocity": [0.0, 0.0], "detection_name": name,
            "detection_score": float(score), "attribute_name": ns.DEFAULT_ATTRIBUTES[name]}


def test_every_sample_is_present_and_at_most_500_boxes_each():
    scores = np.random.default_rng(0).permutation(600) / 600.0
    submission = ns.build_submission(["s1", "s2"], [_result("s1", s) for s in scores])
    assert submission["meta"] == {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False,
                                  "use_external": False}
    assert set(submission["results"]) == {"s1", "s2"} and submission["results"]["s2"] == []
    kept = [r["detection_score"] for r in submission["results"]["s1"]]
    assert len(kept) == 500 and kept == sorted(kept, reverse=True) and min(kept) == pytest.approx(100 / 600)
    assert ns.submission_problems(submission, ["s1", "s2"]) == []
    with pytest.raises(ValueError, match="sample 's9', which is not in the evaluated split"):
        ns.build_submission(["s1"], [_result("s9", 0.5)])


def test_problems_the_devkit_would_reject(tmp_path):
    bad = _result("s1", 0.5)
    bad.update(translation=[1.0, float("nan"), 3.0], attribute_name="vehicle.flying", detection_score=1)
    submission = {"meta": dict(ns.SUBMISSION_META), "results": {"s1": [bad, _result("s2", 0.1)]}}
    problems = ns.submission_problems(submission, ["s1", "s3"])
    assert any("missing ['s3']" in p for p in problems)
    assert any("translation must be 3 finite numbers" in p for p in problems)
    assert any("attribute_name 'vehicle.flying'" in p for p in problems)
    assert any("detection_score must be a finite float, got 1" in p for p in problems)
    assert any("sample_token 's2' under the sample 's1'" in p for p in problems)
    with pytest.raises(ValueError, match="Not a valid nuScenes detection submission"):
        ns.write_submission(submission, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()
    good = ns.build_submission(["s1"], [_result("s1", 0.5)])
    path = ns.write_submission(good, tmp_path / "good.json", ["s1"])
    assert json.loads(path.read_text()) == good


# === A model on the generator (a stub model, no TensorFlow) ===

class _StubModel:
    """Returns the same detections for every image, in the prediction model's output layout."""

    def __init__(self, labels, scores, axis_angle, translations, scalings):
        count = len(labels)
        self.outputs = {
            "boxes": np.tile([[10.0, 10.0, 50.0, 50.0]], (1, count, 1)),
            "scores": np.float32([scores]), "labels": np.int32([labels]),
            "rotations": np.float64([axis_angle]) / math.pi,  # the model's rotations are axis-angle / pi
            "translations": np.float64([translations]), "scalings": np.float64([scalings]),
        }
        self.calls = 0

    def predict_on_batch(self, inputs):
        image, camera = inputs
        assert image.shape == (1, 128, 128, 3) and camera.shape == (1, 6)
        self.calls += 1
        return self.outputs


def test_predict_submission_on_the_fixture(dataroot):
    generator = nuscenes.NuScenesGenerator(dataroot, split=None, image_size=128, units_per_metre=1000.0,
                                           verbose=False)
    model = _StubModel(labels=[CAR, BUS], scores=[0.8, 0.01],
                       axis_angle=[geometry.matrix_to_axis_angle(HEADING_EGO_X), [0.0, 0.0, 0.0]],
                       translations=[[-2000.0, 500.0, 20000.0], [0.0, 0.0, 9000.0]],
                       scalings=[[-2.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    submission = ns.predict_submission(model, generator, score_threshold=0.05)
    assert model.calls == 2 and set(submission["results"]) == {"s1", "s2"}
    assert ns.submission_problems(submission, generator.sample_tokens) == []
    for token in ("s1", "s2"):  # the bus scores below the threshold
        (car,) = submission["results"][token]
        np.testing.assert_allclose(car["translation"], [8.0, 41.0, 1.0], atol=1e-6)
        # The car prior is the fixture car (l, w, h) = (4, 2, 1.5) m; the predicted scale doubles its length
        # (a negative factor mirrors the box, which keeps its extent).
        np.testing.assert_allclose(car["size"], [2.0, 8.0, 1.5], atol=1e-9)
        np.testing.assert_allclose(car["rotation"], fx.YAW_90, atol=1e-6)
    only_first = ns.predict_submission(model, generator, score_threshold=0.05, max_images=1)
    assert len(only_first["results"]["s1"]) == 1 and only_first["results"]["s2"] == []


def test_the_writer_imports_no_tensorflow():
    code = ("import sys, eval.nuscenes_submission; "
            "assert not {'tensorflow', 'keras'} & set(sys.modules), sorted(m for m in sys.modules if 'tens' in m)")
    subprocess.run([sys.executable, "-c", code], check=True)


# === evaluate.py nuscenes --submission (TensorFlow, phi 0 at 128 px) ===

def test_evaluate_cli_writes_the_submission(dataroot, tmp_path, capsys):
    import efficientpose as ep
    from efficientpose.weights import save_weights
    from epose.apps.evaluate_cli import main

    model = ep.build_efficientpose(0, len(nuscenes.DETECTION_CLASSES), input_size=128, scale_subnet=True)
    rng = np.random.default_rng(0)
    for layer in model.training.get_layer("class_net").predict:  # spread the scores over (0, 1)
        layer.bias.assign(rng.normal(0.0, 2.0, size=tuple(layer.bias.shape)).astype(np.float32))
    weights = save_weights(model, tmp_path / "weights.h5")
    out = tmp_path / "submission.json"
    code = main(["--weights", str(weights), "--scale-subnet", "--image-size", "128", "--score-threshold", "0.05",
                 "--submission", str(out), "nuscenes", str(dataroot)])
    assert code == 0, capsys.readouterr().err
    submission = json.loads(out.read_text())
    assert submission["meta"] == ns.SUBMISSION_META
    assert set(submission["results"]) == {"s2"}  # mini_val, the default evaluation split
    assert ns.submission_problems(submission, ["s2"]) == []
    results = submission["results"]["s2"]
    assert 0 < len(results) <= ns.MAX_BOXES_PER_SAMPLE
    assert all(r["detection_score"] > 0.05 for r in results)
    assert main(["--weights", str(weights), "--submission", str(out), "kitti", str(dataroot)]) == 2
    assert "--submission writes a nuScenes detection submission; kitti has none" in capsys.readouterr().err
