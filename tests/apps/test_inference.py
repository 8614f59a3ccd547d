"""inference.py and its parts: CLI smoke on generated images, camera sources, bad input, frames, cubes, drawing."""

import json

import cv2
import numpy as np
import pytest

from epose.apps import cameras, frames as frame_sources, inference as inf
from epose.apps.runs import BadInput
from epose.core import geometry
from tests._inference_fixture import CX, CY, FX, FY, NUM_CLASSES, SIZE, camera_matrix, tiny_model, write_images

CAMERA_FLAG = f"{FX},{FY},{CX},{CY}"


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A run folder: config.json (ModelConfig under "model", class names) and best weights."""
    from efficientpose.weights import save_weights

    folder = tmp_path_factory.mktemp("run")
    model = tiny_model()
    save_weights(model, folder / "best.h5")
    # The run's own cube of class 1 (a 20 x 40 x 60 box, off centre); class 0 has none. Class 0's
    # prior (what a predicted scale multiplies) is 50 x 40 x 30 mm; class 1 has none recorded,
    # as in a run written before the priors were stored.
    config = {"model": model.config.to_dict(), "class_names": ["duck", "can"],
              "dataset": {"cubes": {"1": (geometry.CUBE_SIGNS * [10.0, 20.0, 30.0] + [1.0, 2.0, 3.0]).tolist()},
                          "class_priors": {"0": [50.0, 40.0, 30.0]}}}
    (folder / "config.json").write_text(json.dumps(config))
    return folder, model


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("images")
    paths = write_images(folder)
    (folder / "0003.png").write_bytes(b"not a png")  # unreadable: skipped and counted
    return folder, paths


def _predictions(folder):
    return json.loads((folder / "predictions.json").read_text())


@pytest.fixture(scope="module")
def flag_run(run_folder, images, tmp_path_factory):
    """inference.py on the run folder with --camera-matrix; returns (output folder, exit code)."""
    import inference

    out = tmp_path_factory.mktemp("out_flag")
    code = inference.main(["--weights", str(run_folder[0]), "--input", str(images[0]), "--camera-matrix",
                           CAMERA_FLAG, "--output", str(out), "--no-progress"])
    return out, code


def test_cli_smoke_json(flag_run, run_folder, images):
    out, code = flag_run
    assert code == 0
    report = _predictions(out)
    assert report["summary"]["images"] == 3
    assert report["summary"]["skipped"] == 1 and report["summary"]["skipped_files"] == ["0003.png"]
    assert [entry["image"] for entry in report["images"]] == ["0000.png", "0001.png", "0002.png"]
    assert report["summary"]["detections"] > 0
    assert any("size" in d for entry in report["images"] for d in entry["detections"])  # class 0 is detected
    model = run_folder[1]
    # No --score-threshold: the model's own threshold is the one recorded.
    assert report["score_threshold"] == pytest.approx(model.config.score_threshold) == pytest.approx(0.3)
    for entry, path in zip(report["images"], images[1]):
        assert (out / entry["image"]).is_file()
        image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        h, w = image.shape[:2]
        assert (entry["height"], entry["width"]) == (h, w)
        assert entry["image_scale"] == pytest.approx(SIZE / max(h, w))
        # The JSON holds the Keras model's own detections, boxes in original pixels.
        import efficientpose as ep

        x, scale = ep.preprocess_image(image, image_size=SIZE)
        ref = model.predict_detections(x[None], ep.camera_parameters(camera_matrix(), scale)[None])
        keep = ref["scores"][0] > 0.3
        dets = entry["detections"]
        assert len(dets) == keep.sum()
        if not dets:
            continue
        np.testing.assert_allclose([d["score"] for d in dets], ref["scores"][0][keep], rtol=1e-6)
        np.testing.assert_allclose([d["box"] for d in dets], np.clip(ref["boxes"][0][keep] / scale, 0, [w, h, w, h]),
                                   rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose([d["translation"] for d in dets], ref["translations"][0][keep], rtol=1e-5)
        # Each pair of negative scale factors is folded into the rotation: the same posed box, at most
        # one factor negative.
        want_rotation, want_scale = geometry.fold_scale_signs(
            geometry.axis_angle_to_matrix(ref["rotations"][0][keep] * np.pi), ref["scalings"][0][keep])
        scales = np.array([d["scale"] for d in dets])
        np.testing.assert_allclose(geometry.axis_angle_to_matrix(np.array([d["axis_angle"] for d in dets])),
                                   want_rotation, atol=1e-5)
        np.testing.assert_allclose(scales, want_scale, rtol=1e-5, atol=1e-6)
        assert (np.count_nonzero(scales < 0, axis=-1) <= 1).all()
        for d in dets:
            assert d["class_name"] == ["duck", "can"][d["class_id"]]
            if d["class_id"] == 0:  # the predicted size in mm: the recorded prior times the scale's magnitude
                np.testing.assert_allclose(d["size"], np.abs(d["scale"]) * [50.0, 40.0, 30.0], rtol=1e-6)
            else:
                assert "size" not in d
            R = np.asarray(d["rotation_matrix"])
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
            x1, y1, x2, y2 = d["box"]
            assert 0 <= x1 <= x2 <= w and 0 <= y1 <= y2 <= h


def test_camera_file_and_flag_agree(flag_run, run_folder, images, tmp_path):
    import inference

    K = camera_matrix().reshape(-1).tolist()
    info = tmp_path / "info.yml"
    info.write_text("".join(f"{i}:\n  cam_K: {K}\n  depth_scale: 1.0\n" for i in range(4)))
    out = tmp_path / "out_file"
    code = inference.main(["--weights", str(run_folder[0] / "best.h5"), "--input", str(images[0]),
                           "--camera-file", str(info), "--output", str(out), "--no-progress", "--no-images"])
    assert code == 0
    by_flag, by_file = _predictions(flag_run[0]), _predictions(out)

    def untimed(records):  # each record carries its own prediction time
        return [{key: value for key, value in record.items() if key != "seconds"} for record in records]

    assert untimed(by_file["images"]) == untimed(by_flag["images"])
    assert all(record["seconds"] > 0 for record in by_file["images"])
    assert not list(out.glob("*.png"))


def test_camera_sources_parse_the_same():
    K = camera_matrix()
    np.testing.assert_allclose(cameras.parse_camera_matrix(CAMERA_FLAG), K)
    np.testing.assert_allclose(cameras.parse_camera_matrix(",".join(map(str, K.reshape(-1)))), K)


def test_camera_files(tmp_path):
    K = camera_matrix()
    other = K.copy()
    other[0, 2] = 300.0
    info = tmp_path / "info.yml"
    info.write_text(f"0:\n  cam_K: {K.reshape(-1).tolist()}\n7:\n  cam_K: {other.reshape(-1).tolist()}\n")
    source = cameras.read_camera_file(info)
    np.testing.assert_allclose(source.matrix_for("0123.png"), K)  # not in the table: first entry
    np.testing.assert_allclose(source.matrix_for("0007.png"), other)  # by the image's id
    np.testing.assert_allclose(cameras.read_camera_file(info, image_id=7).matrix_for("0000.png"), other)
    for content in ({"camera_matrix": K.tolist()}, {"camera_matrix": [FX, FY, CX, CY]},
                    {"fx": FX, "fy": FY, "cx": CX, "cy": CY}):
        path = tmp_path / "camera.json"
        path.write_text(json.dumps(content))
        np.testing.assert_allclose(cameras.read_camera_file(path).default, K)


@pytest.mark.parametrize("value", ["1,2,3", "a,b,c,d", "-5,1,1,1", "1,2,3,4,5", "nan,1,1,1"])
def test_malformed_camera_matrix_raises(value):
    with pytest.raises(BadInput, match="camera-matrix"):
        cameras.parse_camera_matrix(value)


def test_bad_inputs_exit_2(tmp_path, images, run_folder, capsys):
    import inference

    good = ["--input", str(images[0]), "--output", str(tmp_path / "o")]
    weights = str(run_folder[0])
    cases = {
        "missing weights": ["--weights", str(tmp_path / "none.h5"), "--camera-matrix", CAMERA_FLAG] + good,
        "malformed camera": ["--weights", weights, "--camera-matrix", "1,2,x"] + good,
        "no camera": ["--weights", weights] + good,
        "missing camera file": ["--weights", weights, "--camera-file", str(tmp_path / "none.yml")] + good,
        "missing input": ["--weights", weights, "--camera-matrix", CAMERA_FLAG, "--input", str(tmp_path / "x"),
                          "--output", str(tmp_path / "o")],
        "unknown option": ["--weights", weights, "--camera-matrix", CAMERA_FLAG, "--format", "bogus"] + good,
    }
    for name, argv in cases.items():
        assert inference.main(argv) == 2, name
    bare = tmp_path / "bare.h5"
    bare.write_bytes((run_folder[0] / "best.h5").read_bytes())
    assert inference.main(["--weights", str(bare), "--camera-matrix", CAMERA_FLAG] + good) == 2
    assert "--phi and --num-classes" in capsys.readouterr().err
    assert not (tmp_path / "o" / "predictions.json").exists()


def test_iter_frames_video_and_images(tmp_path):
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5, (64, 48))
    for k in range(3):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    total, frames = frame_sources.iter_frames(str(video))
    frames = list(frames)
    assert total == 3 and [name for name, _ in frames] == [f"clip_{k:06d}.jpg" for k in range(3)]
    assert all(image.shape == (48, 64, 3) for _, image in frames)
    _, limited = frame_sources.iter_frames(str(video), max_frames=2)
    assert len(list(limited)) == 2
    write_images(tmp_path / "imgs", sizes=((32, 40),))
    total, frames = frame_sources.iter_frames(str(tmp_path / "imgs" / "0000.png"))
    (name, image), = list(frames)
    assert total == 1 and name == "0000.png" and image.shape == (32, 40, 3)


def test_read_cubes(tmp_path):
    cubes = inf.read_cubes(None, NUM_CLASSES, default_size=50.0)
    assert np.ptp(cubes[1], axis=0).tolist() == [50.0, 50.0, 50.0]
    info = tmp_path / "models_info.yml"
    info.write_text("5: {diameter: 10, min_x: -1, min_y: -2, min_z: -3, size_x: 2, size_y: 4, size_z: 6}\n"
                    "9: {diameter: 10, min_x: -1, min_y: -1, min_z: -1, size_x: 2, size_y: 2, size_z: 2}\n")
    cubes = inf.read_cubes(info, NUM_CLASSES, object_ids=[9, 5])
    assert np.ptp(cubes[1], axis=0).tolist() == [2.0, 4.0, 6.0]
    assert cubes[1][0].tolist() == [-1.0, -2.0, -3.0]
    with pytest.raises(BadInput, match="Object id 4"):
        inf.read_cubes(info, NUM_CLASSES, object_ids=[4, 5])
    cubes = inf.read_cubes(None, 1, default_size=2.0)
    np.testing.assert_array_equal(cubes[0], geometry.CUBE_SIGNS)  # canonical corner order, centred


def test_read_cubes_json_in_canonical_order(tmp_path):
    path = tmp_path / "cubes.json"
    path.write_text(json.dumps({"0": {"min_x": 0, "min_y": 0, "min_z": 0, "size_x": 2, "size_y": 4, "size_z": 6},
                                "1": [2, 4, 6]}))
    cubes = inf.read_cubes(path, NUM_CLASSES)
    np.testing.assert_array_equal(cubes[0], (geometry.CUBE_SIGNS + 1) / 2 * [2, 4, 6])
    np.testing.assert_array_equal(cubes[1], geometry.CUBE_SIGNS * [1, 2, 3])
    path.write_text(json.dumps({"0": [2, -4, 6]}))
    with pytest.raises(BadInput, match="class 0"):
        inf.read_cubes(path, NUM_CLASSES)


def test_ctrl_c_writes_the_predictions_so_far_and_exits_130_with_one_line(run_folder, tmp_path):
    import os
    import pathlib
    import signal
    import subprocess
    import sys
    import time

    frames = tmp_path / "frames"
    (first,) = write_images(frames, sizes=((96, 128),))
    for k in range(1, 400):  # more frames than the run reaches before the Ctrl-C
        (frames / f"{k:04d}.png").write_bytes(first.read_bytes())
    out = tmp_path / "out"
    root = pathlib.Path(__file__).resolve().parents[2]
    process = subprocess.Popen(
        [sys.executable, "inference.py", "--weights", str(run_folder[0]), "--input", str(frames), "--camera-matrix",
         CAMERA_FLAG, "--output", str(out), "--no-progress"],
        cwd=root, env=dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True,
        # SIGINT's default action in the child, as in a terminal (a background shell may ignore it).
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 180
        while len(list(out.glob("*.png"))) < 2 and process.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert process.poll() is None, process.communicate()[1][-3000:]
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 130, err[-3000:]
    assert "Traceback" not in err
    report = _predictions(out)
    count = report["summary"]["images"]
    assert report["summary"]["interrupted"] and 2 <= count < 400 and len(report["images"]) == count
    assert err.strip().splitlines()[-1] == (f"inference.py: stopped; the predictions of the {count} images before "
                                           f"are in {out / 'predictions.json'}")


def test_a_run_folder_draws_its_own_cubes_unless_cubes_are_given(run_folder, images, tmp_path):
    common = ["--weights", str(run_folder[0]), "--input", str(images[0]), "--camera-matrix", CAMERA_FLAG,
              "--output", str(tmp_path / "o")]
    *_, cubes, _ = inf._inputs(inf.parse_args(common + ["--cube-size", "50"]))
    np.testing.assert_allclose(cubes[1], geometry.CUBE_SIGNS * [10.0, 20.0, 30.0] + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.ptp(cubes[0], axis=0), [50.0, 50.0, 50.0])  # no cube in the run: --cube-size
    path = tmp_path / "cubes.json"
    path.write_text(json.dumps({"1": [2, 4, 6]}))
    *_, given, _ = inf._inputs(inf.parse_args(common + ["--cubes", str(path)]))
    np.testing.assert_allclose(given[1], geometry.CUBE_SIGNS * [1, 2, 3])


def test_a_malformed_cube_in_a_configuration_is_refused_with_its_class():
    from epose.apps.runs import cubes_record, object_cubes

    cube = geometry.CUBE_SIGNS * [1.0, 2.0, 3.0]
    assert object_cubes({"cubes": cubes_record({2: cube})})[2].tolist() == cube.tolist()
    assert object_cubes({}) == {} and object_cubes(None) == {}
    with pytest.raises(BadInput, match="class 3"):
        object_cubes({"dataset": {"cubes": {"3": [[0.0, 0.0, 0.0]] * 7}}})


def test_a_prior_in_a_configuration_is_three_positive_extents():
    from epose.apps.runs import class_priors, priors_record

    assert class_priors({"class_priors": priors_record(np.array([[1.0, 2.0, 3.0]]))})[0].tolist() == [1.0, 2.0, 3.0]
    assert class_priors({}) == {} and class_priors(None) == {}
    with pytest.raises(BadInput, match="class 2.*3 positive"):
        class_priors({"dataset": {"class_priors": {"2": [1.0, 0.0, 3.0]}}})


def test_a_detection_is_drawn_at_the_size_its_prior_and_scale_give():
    cube = geometry.CUBE_SIGNS * [10.0, 20.0, 30.0] + [1.0, 2.0, 3.0]  # 20 x 40 x 60 mm, off centre
    np.testing.assert_allclose(inf.detection_cube(cube), cube)
    np.testing.assert_allclose(inf.detection_cube(cube, [2.0, 1.0, 0.5]), cube * [2.0, 1.0, 0.5])  # no prior
    # Trained with another object's 50 x 40 x 30 mm cube as the prior: a scale of 1 is that size.
    drawn = inf.detection_cube(cube, [1.0, 1.0, 1.0], prior=[50.0, 40.0, 30.0])
    np.testing.assert_allclose(np.ptp(drawn, axis=0), [50.0, 40.0, 30.0])
    drawn = inf.detection_cube(cube, [2.0, 0.5, -1.0], prior=[50.0, 40.0, 30.0])
    np.testing.assert_allclose(np.ptp(drawn, axis=0), [100.0, 20.0, 30.0])
    # The prior equal to the cube's own extent draws what the cube times the scale draws.
    np.testing.assert_allclose(inf.detection_cube(cube, [2.0, 1.0, 0.5], prior=[20.0, 40.0, 60.0]),
                               cube * [2.0, 1.0, 0.5])


def test_draw_detections_draws_the_scaled_cube_and_the_label():
    from eval.detections import Detections

    K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
    detections = Detections(boxes=np.array([[30.0, 30.0, 70.0, 70.0]]), scores=np.array([0.9]),
                            labels=np.array([0]), axis_angle=np.zeros((1, 3)),
                            translations=np.array([[0.0, 0.0, 1000.0]]), scalings=np.array([[2.0, 2.0, 2.0]]))
    cube = geometry.cube_corners([100.0] * 3, "canonical")  # side 100 mm, at 1 m: 10 px, scaled: 20 px
    canvas = inf.draw_detections(np.zeros((100, 100, 3), np.uint8), K, detections, {0: cube}, {0: "duck"})
    drawn = canvas.any(axis=2)
    # the near face (z = 900 mm after scaling) spans 50 +- 100 * 100 / 900 = 38.9 .. 61.1 px
    assert drawn[50, 39] and drawn[50, 61] and not drawn[50, 50]
    assert drawn[20:30, 30:60].any()  # the label above the box
    # A prior of 50 mm: the scale of 2 stands for 100 mm, half the drawn size above (near face at 950 mm).
    canvas = inf.draw_detections(np.zeros((100, 100, 3), np.uint8), K, detections, {0: cube}, {0: "duck"},
                                 priors={0: np.array([50.0, 50.0, 50.0])})
    drawn = canvas.any(axis=2)
    assert drawn[50, 45] and drawn[50, 55] and not drawn[50, 39] and not drawn[50, 61]
