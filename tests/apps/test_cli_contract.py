"""The command-line contract of every script, each case a subprocess: exit code, message, files afterwards.

Bad input: exit 2 and one message naming the input, what is wrong and what
would be right; Ctrl-C: exit 130 and one line; options before and after the
dataset subcommand. Most cases fail before TensorFlow loads (about a second
each); the ones that load it (about 10 s each) are few, and the runs that
train or build a model are marked slow.
"""

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from tests._linemod_fixture import make_linemod
from tests._processes import dead_pid, owned_lock

PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[2]
CAMERA = "572.4114,573.57043,325.2611,242.04899"
EAGER = ["--phi", "0", "--image-size", "128", "--workers", "0", "--seed", "0", "--run-eagerly",
         "--no-color-augmentation", "--no-evaluation", "--tensorboard-dir", ""]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Linemod_preprocessed layout, object 1, 4 images (3 train, 1 test)."""
    root = tmp_path_factory.mktemp("linemod")
    make_linemod(str(root), object_ids=(1,), num_images=4, seed=0)
    return root


@pytest.fixture
def env(tmp_path):
    # The built-in dataset's cache is never the user's: nothing here may render it.
    return dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3", EFFICIENTPOSE_DATA_DIR=str(tmp_path / "cache"))


def run(env, *command, timeout=300, preexec_fn=None):
    """subprocess.run of ``python *command`` in the project root (``preexec_fn`` as subprocess's)."""
    return subprocess.run([sys.executable, *map(str, command)], cwd=PROJECT_ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout, preexec_fn=preexec_fn)


def bad(done, prog, *fragments, alone=True):
    """Asserts exit 2, no traceback, and one ``PROG[ SUBCOMMAND]: error:`` line holding every fragment; returns it.

    ``alone``: that line is all of stderr (not for argparse's errors, which print the usage
    first, nor where TensorFlow loads and may log).
    """
    assert done.returncode == 2, done.stdout[-2000:] + done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    # argparse names a subcommand's parser "PROG SUBCOMMAND" in its errors.
    errors = [line for line in done.stderr.splitlines() if line.startswith(prog) and ": error: " in line]
    assert len(errors) == 1, done.stderr
    if alone:
        assert done.stderr.strip() == errors[0], done.stderr
    for fragment in fragments:
        assert fragment in errors[0], errors[0]
    return errors[0]


def _ctrl_c_as_in_a_terminal():
    """In the child: SIGINT's default action. A test suite started in the background of a
    non-interactive shell inherits SIGINT ignored, and a child would then never see the Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


# === debug.py ===


def test_debug_options_after_the_dataset_and_bad_outputs(data, tmp_path, env):
    out = tmp_path / "out"
    done = run(env, "debug.py", "linemod", data, "--object-id", "1", "--out", out, "--num-images", "1",
               "--draw-class-names")
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(p.name for p in out.iterdir()) == ["0000_augmented.png", "0000_loaded.png"]

    taken = tmp_path / "taken.png"
    taken.write_bytes(b"keep")
    bad(run(env, "debug.py", "--out", taken, "linemod", data, "--object-id", "1"), "debug.py",
        f"--out {taken} is a file; give a folder")
    assert taken.read_bytes() == b"keep"


def test_debug_skips_and_counts_an_unreadable_image_and_refuses_a_split_of_none(data, tmp_path, env):
    damaged = tmp_path / "damaged"
    shutil.copytree(data, damaged)
    rgb = damaged / "data" / "01" / "rgb"
    (rgb / "0000.png").write_bytes(b"not a png")  # read only when drawn: after the generator is built
    out = tmp_path / "out"
    done = run(env, "debug.py", "--out", out, "--num-images", "1", "linemod", damaged, "--object-id", "1")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-3000:]
    assert "skipped image 0: Cannot read the image" in done.stderr and "0000.png" in done.stderr, done.stderr
    assert "1 of 3 images skipped" in done.stderr, done.stderr
    assert "Wrote 2 images" in done.stdout and "skipped 1 unreadable images" in done.stdout, done.stdout
    assert sorted(p.name for p in out.iterdir()) == ["0001_augmented.png", "0001_loaded.png"]  # the next one

    for image in rgb.iterdir():
        image.write_bytes(b"not a png")
    bad(run(env, "debug.py", "--out", tmp_path / "none", "linemod", damaged, "--object-id", "1"), "debug.py",
        "none of the 3 images can be read", "Cannot read the image", "replace it", alone=False)


# === evaluate.py and inference.py (checked before TensorFlow loads) ===


def test_evaluate_refuses_bad_values_and_outputs_before_any_work(data, tmp_path, env):
    weights = tmp_path / "w.h5"
    bad(run(env, "evaluate.py", "--weights", weights, "linemod", data, "--object-id", "1", "--max-images", "-1"),
        "evaluate.py", "--max-images: expected an integer >= 1, got -1", alone=False)
    # The README's order: options after the dataset subcommand.
    bad(run(env, "evaluate.py", "--weights", weights, "linemod", data, "--object-id", "1", "--report", tmp_path),
        "evaluate.py", f"--report {tmp_path} is a folder; give a file name", "report.json")
    bad(run(env, "evaluate.py", "linemod", data, "--object-id", "1"), "evaluate.py",
        "required: --weights", alone=False)


def test_inference_refuses_a_file_as_output_and_negative_frames(data, tmp_path, env):
    taken = tmp_path / "predictions.json"
    taken.write_text("{}")
    image = data / "data" / "01" / "rgb" / "0000.png"
    common = ["--weights", tmp_path / "w.h5", "--camera-matrix", CAMERA, "--input", image]
    bad(run(env, "inference.py", *common, "--output", taken), "inference.py",
        f"--output {taken} is a file; give a folder")
    bad(run(env, "inference.py", *common, "--output", tmp_path / "o", "--max-frames", "-1"), "inference.py",
        "--max-frames: expected an integer >= 1, got -1", alone=False)
    assert taken.read_text() == "{}" and not (tmp_path / "o").exists()


def test_benchmark_lists_its_benchmarks(env):
    done = run(env, "benchmark.py", "-h")
    assert done.returncode == 0 and "learning" in done.stdout and "own options" in done.stdout, done.stderr
    bad(run(env, "benchmark.py", "nope"), "benchmark.py", "invalid choice: 'nope'", alone=False)


# === The synthetic writer ===


def test_synthetic_writer_interrupted_leaves_nothing_and_clears_a_dead_writers_folder(tmp_path, env):
    dead = tmp_path / "ds.tmp-dead"
    (dead / "data").mkdir(parents=True)
    owned_lock(tmp_path / ".ds.tmp-dead.owner", dead_pid())  # the record beside the folder, as a writer leaves it
    command = [sys.executable, "-m", "generators.synthetic", "--out", str(tmp_path / "ds"), "--num-images", "500",
               "--objects", "duck", "--width", "160", "--height", "120", "--quiet"]
    process = subprocess.Popen(command, cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, preexec_fn=_ctrl_c_as_in_a_terminal)
    try:
        deadline = time.time() + 60
        while not list(tmp_path.glob("ds.tmp-*/data/09/rgb/0001.png")) and time.time() < deadline:
            time.sleep(0.05)
        assert not dead.exists()  # removed before the new run started
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    # pybullet itself prints its build time when it loads.
    lines = [line for line in err.splitlines() if line and not line.startswith("pybullet build time")]
    assert process.returncode == 130 and lines == ["python -m generators.synthetic: stopped (interrupted)"], err
    assert list(tmp_path.iterdir()) == []

    a_file = tmp_path / "file"
    a_file.write_text("x")
    done = run(env, "-m", "generators.synthetic", "--out", a_file / "ds", "--num-images", "1", "--quiet")
    bad(done, "python -m generators.synthetic", f"{a_file} is a file, not a folder")


# === train.py ===


def test_train_refuses_a_folder_in_use_and_names_its_process(data, tmp_path, env):
    run_dir = tmp_path / "runs" / "object_1"
    run_dir.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        lock = {"pid": holder.pid, "host": socket.gethostname(), "started": "2026-01-01 00:00:00"}
        (run_dir / ".lock").write_text(json.dumps(lock))
        # Options after the dataset subcommand too (--epochs, --one-class of the README's occlusion command).
        done = run(env, "train.py", *EAGER, "--snapshot-path", tmp_path / "runs", "linemod", data, "--object-id", "1",
                   "--epochs", "1")
        bad(done, "train.py", f"in use by process {holder.pid} on {socket.gethostname()}", "--snapshot-path",
            alone=False)
        assert json.loads((run_dir / ".lock").read_text()) == lock and sorted(os.listdir(run_dir)) == [".lock"]
    finally:
        holder.kill()
        holder.wait()


def test_train_skips_and_counts_an_image_damaged_after_the_build_and_finishes_its_epoch(data, tmp_path, env):
    damaged = tmp_path / "damaged"
    shutil.copytree(data, damaged)
    # Found readable when the generator is built, damaged before the first batch is read (as a
    # file cut off on a network disk would be): the images are read only when a batch is made.
    image = damaged / "data" / "01" / "rgb" / "0000.png"
    image.write_bytes(image.read_bytes()[:64])
    done = run(env, "train.py", *EAGER, "--snapshot-path", tmp_path / "runs", "--batch-size", "1", "--steps", "3",
               "--epochs", "1", "linemod", damaged, "--object-id", "1")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stdout[-2000:] + done.stderr[-3000:]
    assert "skipped image 0" in done.stderr and str(image) in done.stderr, done.stderr[-3000:]
    history = (tmp_path / "runs" / "object_1" / "history.csv").read_text().splitlines()
    assert len(history) == 2 and history[1].startswith("0,"), history


def test_train_and_export_refuse_outputs_they_cannot_write_before_any_work(data, tmp_path, env):
    a_file = tmp_path / "a_file"
    a_file.write_text("keep")
    done = run(env, "train.py", *EAGER, "--snapshot-path", a_file / "runs", "linemod", data, "--object-id", "1")
    bad(done, "train.py", f"--snapshot-path {a_file / 'runs'}", alone=False)
    done = run(env, "-m", "efficientpose.export", "--weights", tmp_path / "none.h5", "--format", "onnx",
               "--output", a_file / "model.onnx")
    bad(done, "python -m efficientpose.export", f"--output {a_file / 'model.onnx'}", "is a file, not a folder",
        alone=False)
    assert a_file.read_text() == "keep" and sorted(os.listdir(tmp_path)) == ["a_file"]


def test_history_trimmed_to_the_state_and_leftovers_removed(tmp_path):
    from epose.apps.training import cli as train_cli
    from epose.apps.training.resume import remove_leftovers, trim_history

    history = tmp_path / "history.csv"
    history.write_text("epoch,loss\n0,3.0\n1,2.0\n1,1.5\n2,1.0\n3,0.")  # a repeated epoch, a row of an
    trim_history(history, 3)  # unrecorded epoch and a row cut off by a kill
    assert history.read_text() == "epoch,loss\n0,3.0\n1,1.5\n2,1.0\n"
    trim_history(history, 0)
    assert not history.exists()

    checkpoints = tmp_path / "checkpoints"
    checkpoints.mkdir()
    for name in ("tmp-x1.weights.h5", "epoch-0002.weights.h5", "epoch-0003.weights.h5", ".state.json.ab.tmp"):
        (checkpoints / name).write_bytes(b"partial")
    (tmp_path / ".config.json.cd.tmp").write_text("{")
    remove_leftovers(tmp_path, {"epoch": 2, "weights": "epoch-0002.weights.h5"})
    assert sorted(os.listdir(checkpoints)) == ["epoch-0002.weights.h5"] and not list(tmp_path.glob(".*.tmp"))

    args = train_cli.parse_args(["--snapshot-path", str(tmp_path), "occlusion", str(tmp_path), "--one-class",
                                 "--loss-points", "cube", "--epochs", "2"])
    assert args.one_class and args.loss_points == "cube" and args.epochs == 2


@pytest.mark.slow
def test_train_kill_leftovers_failed_resumes_and_ctrl_c(data, tmp_path, env):
    runs = tmp_path / "runs"
    run_dir = runs / "object_1"
    done = run(env, "train.py", *EAGER, "--epochs", "1", "--steps", "1", "--snapshot-path", runs,
               "linemod", data, "--object-id", "1")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    config = (run_dir / "config.json").read_bytes()
    state = (run_dir / "checkpoints" / "state.json").read_text()

    # What a kill during epoch 2 leaves: a partial checkpoint, an epoch file state.json does not
    # name, a temporary file, a glued history row, and the dead process's lock.
    (run_dir / "checkpoints" / "tmp-abc.weights.h5").write_bytes(b"\x89HDF partial")
    (run_dir / "checkpoints" / "epoch-0002.weights.h5").write_bytes(b"\x89HDF partial")
    (run_dir / ".config.json.xy.tmp").write_text("{")
    with open(run_dir / "history.csv", "a", encoding="utf-8") as stream:
        stream.write("1,0.5,0.")
    (run_dir / ".lock").write_text(json.dumps({"pid": dead_pid(), "host": socket.gethostname()}))

    # A refused value, then a damaged state: exit 2, config.json as it was.
    bad(run(env, "train.py", "--resume", run_dir, "--workers", "-1"), "train.py", "--workers must be >= 0",
        alone=False)
    (run_dir / "checkpoints" / "state.json").write_text(state[: len(state) // 2])
    bad(run(env, "train.py", "--resume", run_dir), "train.py", f"--resume {run_dir}: not valid JSON", "state.json",
        alone=False)
    assert (run_dir / "config.json").read_bytes() == config
    (run_dir / "checkpoints" / "state.json").write_text(state)
    # A checkpoint truncated by a full disk: named before the data and the model are built.
    checkpoint = run_dir / "checkpoints" / json.loads(state)["weights"]
    whole = checkpoint.read_bytes()
    checkpoint.write_bytes(whole[: len(whole) // 2])
    bad(run(env, "train.py", "--resume", run_dir), "train.py", f"--resume {run_dir}: the checkpoint checkpoints/"
        f"{checkpoint.name}", "cannot be read as HDF5 weights", alone=False)
    assert (run_dir / "config.json").read_bytes() == config
    checkpoint.write_bytes(whole)

    done = run(env, "train.py", "--resume", run_dir, "--epochs", "2")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    rows = (run_dir / "history.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in rows] == ["epoch", "0", "1"] and rows[0].count(",") == rows[2].count(",")
    assert sorted(os.listdir(run_dir / "checkpoints")) == ["epoch-0002.weights.h5", "state.json"]
    assert not (run_dir / ".lock").exists() and not list(run_dir.glob(".*.tmp"))
    assert json.loads((run_dir / "config.json").read_text())["arguments"]["epochs"] == 2
    config = (run_dir / "config.json").read_bytes()

    # Ctrl-C in the middle of a resumed run: exit 130, one line saying how to resume, config.json kept.
    process = subprocess.Popen([sys.executable, "train.py", "--resume", str(run_dir), "--epochs", "50"],
                               cwd=PROJECT_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=_ctrl_c_as_in_a_terminal)
    try:
        for line in process.stdout:
            if line.startswith("Training epochs"):  # the epoch has begun, its step not yet ended
                break
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 130, err[-3000:]
    assert err.strip().splitlines()[-1] == f"train.py: stopped; resume with python train.py --resume {run_dir}"
    assert "Traceback" not in err and not (run_dir / ".lock").exists()
    assert (run_dir / "config.json").read_bytes() == config


def _truncated_h5(folder):
    import h5py
    import numpy as np

    whole = folder / "whole.h5"
    with h5py.File(whole, "w") as stream:
        stream["stem_conv"] = np.zeros(100_000)
    truncated = folder / "truncated.h5"
    truncated.write_bytes(whole.read_bytes()[:200_000])
    whole.unlink()
    return truncated


def test_truncated_weights_name_the_file_before_a_model_is_built(data, tmp_path, env):
    truncated = _truncated_h5(tmp_path)
    model = ["--weights", truncated, "--phi", "0", "--num-classes", "1"]
    done = run(env, "evaluate.py", "--weights", truncated, "--phi", "0", "--image-size", "128",
               "linemod", data, "--object-id", "1")
    bad(done, "evaluate.py", f"--weights {truncated}", "truncated file", "give a complete weights file", alone=False)
    done = run(env, "train.py", *EAGER, "--snapshot-path", tmp_path / "runs", "--weights", truncated,
               "linemod", data, "--object-id", "1")
    bad(done, "train.py", f"--weights {truncated}", "truncated file", "give a complete weights file", alone=False)
    assert "Creating the generators" not in done.stdout  # refused before any data is read
    image = data / "data" / "01" / "rgb" / "0000.png"
    done = run(env, "inference.py", *model, "--camera-matrix", CAMERA, "--input", image, "--output", tmp_path / "o")
    bad(done, "inference.py", f"--weights {truncated}", "truncated file", alone=False)
    done = run(env, "-m", "efficientpose.export", *model, "--format", "onnx", "--output", tmp_path / "m.onnx")
    bad(done, "python -m efficientpose.export", f"--weights {truncated}", "truncated file", alone=False)
    # Nothing written: no run folder, no predictions, no export.
    assert sorted(os.listdir(tmp_path)) == ["truncated.h5"]


def test_export_refuses_batch_size_0_which_meant_dynamic(tmp_path, env):
    done = run(env, "-m", "efficientpose.export", "--weights", tmp_path / "w.h5", "--format", "onnx",
               "--batch-size", "0", "--output", tmp_path / "m.onnx")
    bad(done, "python -m efficientpose.export", "--batch-size: expected an integer >= 1, got 0", alone=False)
    assert list(tmp_path.iterdir()) == []


def test_the_readme_options_after_the_dataset_parse_and_help_says_so(data, tmp_path, env):
    # The README's occlusion command with --one-class after the dataset: no "unrecognized arguments".
    done = run(env, "train.py", "--phi", "0", "occlusion", tmp_path / "no_occlusion", "--one-class")
    bad(done, "train.py", f"{tmp_path / 'no_occlusion'}", "does not exist", alone=False)
    assert "unrecognized arguments" not in done.stderr
    for script in ("train.py", "evaluate.py"):
        done = run(env, script, "linemod", "-h")
        assert done.returncode == 0 and "before or after the dataset" in done.stdout, done.stderr[-2000:]


# === Issue 12 gaps: damaged run config, in-graph NMS threshold, NaN poses, outputs under a file ===


def test_a_truncated_config_json_in_a_run_folder_is_named_before_a_model_is_built(data, tmp_path, env):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text('{"format": "epose-keras-run", "model": {"phi": 0, "num_cl')
    (run_dir / "phi_0_best.h5").write_bytes(b"never read")  # a name resolve_weights looks for
    config = run_dir / "config.json"
    done = run(env, "evaluate.py", "--weights", run_dir, "linemod", data, "--object-id", "1")
    bad(done, "evaluate.py", str(config), "is not valid JSON", "--config", alone=False)
    assert "Evaluating" not in done.stdout
    image = data / "data" / "01" / "rgb" / "0000.png"
    done = run(env, "inference.py", "--weights", run_dir, "--camera-matrix", CAMERA, "--input", image,
               "--output", tmp_path / "o")
    bad(done, "inference.py", str(config), "is not valid JSON", "--config", alone=False)
    done = run(env, "-m", "efficientpose.export", "--weights", run_dir, "--format", "onnx",
               "--output", tmp_path / "m.onnx")
    bad(done, "python -m efficientpose.export", str(config), "is not valid JSON", "--config", alone=False)
    # Nothing written, the run folder as it was.
    assert sorted(os.listdir(tmp_path)) == ["run"] and sorted(os.listdir(run_dir)) == ["config.json", "phi_0_best.h5"]


def _onnx_with_graph_nms(path, score_threshold):
    """The smallest ONNX file carrying an export's metadata: in-graph NMS at ``score_threshold``, no graph."""
    import onnx

    from epose.apps.detection_filter import DEFAULT_FILTER
    from epose.apps.export_format import METADATA_KEY

    metadata = {"format": "onnx", "nms": "graph", "precision": "f32", "class_names": {"0": "ape"}, "cubes": {},
                "image_size": 128, "outputs": ["boxes", "scores", "labels", "rotations", "translations"],
                "filter": dict(DEFAULT_FILTER, score_threshold=score_threshold), "model_config": None}
    model = onnx.helper.make_model(onnx.helper.make_graph([], "epose", [], []))
    onnx.helper.set_model_props(model, {METADATA_KEY: json.dumps(metadata)})
    onnx.save(model, str(path))
    return path


def test_an_onnx_export_with_graph_nms_refuses_a_lower_score_threshold(data, tmp_path, env):
    pytest.importorskip("onnx")
    from epose.apps.runtime import ExportedModel, LowerThresholdError

    exported = _onnx_with_graph_nms(tmp_path / "m.onnx", 0.5)
    advice = "Export again with --score-threshold 0.1, or with --nms numpy"
    with pytest.raises(LowerThresholdError, match=r"filters its detections in the graph at score 0.5.*" + advice):
        ExportedModel(exported, score_threshold=0.1)
    image = data / "data" / "01" / "rgb" / "0000.png"
    done = run(env, "inference.py", "--weights", exported, "--camera-matrix", CAMERA, "--input", image,
               "--output", tmp_path / "o", "--score-threshold", "0.1")
    bad(done, "inference.py", f"{exported} filters its detections in the graph at score 0.5",
        "a lower score threshold (0.1) cannot bring back", advice, "a threshold of at least 0.5", alone=False)
    assert sorted(os.listdir(tmp_path)) == ["m.onnx"]


def test_a_nan_pose_is_skipped_and_counted_by_debug_and_evaluate(data, tmp_path, env):
    from tests.data.test_bad_input import _edit_yaml

    spoiled = tmp_path / "spoiled"
    shutil.copytree(data, spoiled)
    scene = spoiled / "data" / "01"

    def spoil(gt):
        for image_id in (1, 3):  # one train image (0, 1, 2) and the only test image (3)
            gt[image_id][0]["cam_t_m2c"][2] = float("nan")

    _edit_yaml(scene / "gt.yml", spoil)
    reason = "(NaN or infinite cam_R_m2c / cam_t_m2c in gt.yml)"
    out = tmp_path / "out"
    done = run(env, "debug.py", "--out", out, "linemod", spoiled, "--object-id", "1")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-3000:]
    assert f"skipped 1 of 3 images of {scene} {reason}, e.g. image ids [1]" in done.stderr, done.stderr
    # The two others drawn (generator indices 0 and 1: image ids 0 and 2), nothing of the NaN pose.
    assert "Wrote 4 images" in done.stdout and len(list(out.iterdir())) == 4, done.stdout

    weights = _truncated_h5(tmp_path)
    done = run(env, "evaluate.py", "--weights", weights, "--phi", "0", "linemod", spoiled, "--object-id", "1")
    bad(done, "evaluate.py", f"No usable image in {scene / 'test.txt'}", "NaN or infinite cam_R_m2c", alone=False)
    assert f"skipped 1 of 1 images of {scene} {reason}, e.g. image ids [3]" in done.stderr, done.stderr
    # With a second test image the NaN one is left out and counted before the model is loaded.
    (scene / "test.txt").write_text("0002\n0003\n")
    done = run(env, "evaluate.py", "--weights", weights, "--phi", "0", "linemod", spoiled, "--object-id", "1")
    assert f"skipped 1 of 2 images of {scene} {reason}, e.g. image ids [3]" in done.stderr, done.stderr
    bad(done, "evaluate.py", f"--weights {weights}", "truncated file", alone=False)  # the model comes next


def test_evaluate_refuses_every_output_under_a_file_before_any_work(data, tmp_path, env):
    from epose.apps.evaluate_cli import OUTPUTS

    taken = tmp_path / "taken"
    taken.write_bytes(b"keep")
    folder = tmp_path / "dataset"  # the dataset folder is checked to exist, and read only after the outputs
    folder.mkdir()
    linemod = ["linemod", data, "--object-id", "1"]
    datasets = {"--submission": ["nuscenes", folder], "--bop-csv": ["bop", folder], "--kitti-labels": ["kitti", folder]}
    for _, option, example in OUTPUTS:
        target = taken / (example or "out")
        done = run(env, "evaluate.py", "--weights", tmp_path / "w.h5", *datasets.get(option, linemod), option, target)
        bad(done, "evaluate.py", f"{option} {target}: {taken} is a file, not a folder; give a path under a folder")
    assert taken.read_bytes() == b"keep" and sorted(os.listdir(tmp_path)) == ["dataset", "taken"]
    assert not os.listdir(folder)
