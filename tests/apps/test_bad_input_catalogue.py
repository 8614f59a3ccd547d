"""The catalogue of bad command lines: every command, each case a subprocess.

Each row runs one command as a user would type it and asserts the contract:
exit 2, no traceback, exactly one ``PROG: error:`` line that names the input
and holds the given fragments (what is wrong and, where there is one, what
would be right), and no file written or changed. All of them are refused
before TensorFlow is imported, so each takes about a second.

The cases that need more than a command line live beside this module, each
as a subprocess too:

* test_cli_contract.py: truncated weights and run configs, a run folder in
  use, damaged images met mid-epoch (train, debug), NaN poses (debug,
  evaluate), outputs under a file, the ONNX export with in-graph NMS and a
  lower threshold, options after the dataset subcommand, Ctrl-C of the
  synthetic writer, kills and failed resumes of a training run (slow);
* test_permissions.py: every output in a folder without write permission;
* test_kills.py: SIGKILL of a training run and of an export, then a rerun;
* test_export_leftovers.py: what killed exports leave, and the next export.
"""

import os
import pathlib

import pytest

from tests.apps.test_cli_contract import CAMERA, bad, data, env, run  # noqa: F401 (fixtures)

EXPORT = ["-m", "efficientpose.export"]
SYNTHETIC = ["-m", "generators.synthetic"]
INFERENCE = ["inference.py", "--weights", "{tmp}/w.h5", "--camera-matrix", CAMERA, "--input", "{image}",
             "--output", "{tmp}/out"]

# (id, command with {data}, {tmp} and {image} to fill in, the program in the message, fragments of the message).
CASES = [
    # === train.py ===
    ("train: no dataset", ["train.py", "--phi", "0"], "train.py", ["choose a dataset: linemod [PATH]"]),
    ("train: --phi 9", ["train.py", "--phi", "9", "linemod", "{data}"], "train.py",
     ["--phi: invalid choice: 9", "choose from 0, 1, 2"]),
    ("train: unknown option", ["train.py", "--frobnicate", "linemod", "{data}"], "train.py",
     ["unrecognized arguments: --frobnicate"]),
    ("train: --batch-size 0", ["train.py", "--batch-size", "0", "linemod", "{data}"], "train.py",
     ["--batch-size: expected an integer >= 1, got 0"]),
    ("train: --epochs 0", ["train.py", "--epochs", "0", "linemod", "{data}"], "train.py",
     ["--epochs: expected an integer >= 1, got 0"]),
    ("train: --steps 0", ["train.py", "--steps", "0", "linemod", "{data}"], "train.py",
     ["--steps: expected an integer >= 1, got 0"]),
    ("train: --image-size 200", ["train.py", "--image-size", "200", "linemod", "{data}"], "train.py",
     ["--image-size: expected a positive multiple of 128", "got 200"]),
    ("train: --lr 0", ["train.py", "--lr", "0", "linemod", "{data}"], "train.py",
     ["--lr: expected a finite number > 0, got 0.0"]),
    ("train: --lr nan", ["train.py", "--lr", "nan", "linemod", "{data}"], "train.py",
     ["--lr: expected a finite number > 0, got nan"]),
    ("train: --transformation-weight 0", ["train.py", "--transformation-weight", "0", "linemod", "{data}"],
     "train.py", ["--transformation-weight: expected a finite number > 0"]),
    ("train: --rotation-weight with the joint loss", ["train.py", "--rotation-weight", "3", "linemod", "{data}"],
     "train.py", ["--pose-loss joint has one term", "add --pose-loss disentangled or drop --rotation-weight"]),
    ("train: --rotation-weight 0", ["train.py", "--pose-loss", "disentangled", "--rotation-weight", "0", "linemod",
                                    "{data}"], "train.py", ["--rotation-weight: expected a finite number > 0"]),
    ("train: --scale-loss apart without the scale subnet", ["train.py", "--scale-loss", "apart", "linemod", "{data}"],
     "train.py", ["--scale-loss apart gives the predicted size its own loss term",
                  "add --scale-subnet or drop --scale-loss"]),
    ("train: --volume-weight -1", ["train.py", "--volume-weight", "-1", "linemod", "{data}"], "train.py",
     ["--volume-weight must be a finite number >= 0, got -1.0"]),
    ("train: --rotation-augmentation 400", ["train.py", "--rotation-augmentation", "400", "linemod", "{data}"],
     "train.py", ["--rotation-augmentation: expected an angle in degrees from 0 to 180, got 400"]),
    ("train: --mixed-precision xx", ["train.py", "--mixed-precision", "xx", "linemod", "{data}"], "train.py",
     ["--mixed-precision: invalid choice: 'xx'", "'bf16'"]),
    ("train: --num-loss-points 0", ["train.py", "--num-loss-points", "0", "linemod", "{data}"], "train.py",
     ["--num-loss-points: expected an integer >= 1, got 0"]),
    ("train: --warmup-steps without cosine", ["train.py", "--warmup-steps", "5", "linemod", "{data}"], "train.py",
     ["--warmup-steps applies to --lr-schedule cosine; add --lr-schedule cosine or drop it"]),
    ("train: --ema 1", ["train.py", "--ema", "1", "linemod", "{data}"], "train.py",
     ["--ema must be a momentum in [0, 1) (0: off), got 1", "e.g. --ema 0.998"]),
    ("train: --drop-connect-rate 1", ["train.py", "--drop-connect-rate", "1", "linemod", "{data}"], "train.py",
     ["--drop-connect-rate must be a probability in [0, 1) (0: off), got 1"]),
    ("train: --workers -1", ["train.py", "--workers", "-1", "linemod", "{data}"], "train.py",
     ["--workers must be >= 0, got -1"]),
    ("train: --score-threshold 2", ["train.py", "--score-threshold", "2", "linemod", "{data}"], "train.py",
     ["--score-threshold must be in [0, 1], got 2.0"]),
    ("train: --scale-offset -1", ["train.py", "--scale-subnet", "--scale-activation", "exp_offset", "--scale-offset",
                                  "-1", "linemod", "{data}"], "train.py", ["--scale-offset must be >= 0, got -1.0"]),
    ("train: the volume term without the scale subnet", ["train.py", "--symmetric-loss", "add_s_volume", "linemod",
                                                         "{data}"], "train.py", ["needs --scale-subnet"]),
    ("train: --one-class on linemod", ["train.py", "--one-class", "linemod", "{data}"], "train.py",
     ["--one-class applies to occlusion, not to linemod"]),
    ("train: mesh points on kitti", ["train.py", "--loss-points", "mesh", "kitti", "{tmp}/empty"], "train.py",
     ["kitti has no meshes: use --loss-points cube"]),
    ("train: a missing dataset folder", ["train.py", "linemod", "{tmp}/nowhere"], "train.py",
     ["the dataset folder", "nowhere' does not exist"]),
    ("train: a missing weights file", ["train.py", "--weights", "{tmp}/missing.h5", "linemod", "{data}"], "train.py",
     ["missing.h5': no such file (give an .h5 weights file or 'imagenet')"]),
    ("train: an empty weights file", ["train.py", "--weights", "{tmp}/w.h5", "linemod", "{data}"], "train.py",
     ["w.h5 cannot be read as HDF5 weights", "give a complete weights file"]),
    ("train: ImageNet weights of phi 5", ["train.py", "--weights", "imagenet", "--phi", "5", "linemod", "{data}"],
     "train.py", ["--weights imagenet is known here for phi [0, 1, 2], not 5"]),
    ("train: --snapshot-path is a file", ["train.py", "--snapshot-path", "{tmp}/afile", "linemod", "{data}"],
     "train.py", ["--snapshot-path", "afile is a file; give a folder"]),
    ("train: --resume of a folder without a run", ["train.py", "--resume", "{tmp}/empty"], "train.py",
     ["empty is not a run folder", "config.json does not exist"]),
    ("train: --resume with a dataset", ["train.py", "--resume", "{tmp}/empty", "linemod", "{data}"], "train.py",
     ["takes the dataset from its config.json; drop the 'linemod ...' arguments"]),
    # === evaluate.py ===
    ("evaluate: no dataset", ["evaluate.py", "--weights", "{tmp}/w.h5"], "evaluate.py", ["choose a dataset"]),
    ("evaluate: no --weights", ["evaluate.py", "linemod", "{data}", "--object-id", "1"], "evaluate.py",
     ["required: --weights"]),
    ("evaluate: unknown option", ["evaluate.py", "--weights", "{tmp}/w.h5", "--frob", "linemod", "{data}"],
     "evaluate.py", ["unrecognized arguments: --frob"]),
    ("evaluate: a missing weights file", ["evaluate.py", "--weights", "{tmp}/missing.h5", "linemod", "{data}",
                                          "--object-id", "1"], "evaluate.py",
     ["missing.h5' do not exist; give an .h5 weights file or a train.py run folder"]),
    ("evaluate: a folder without weights", ["evaluate.py", "--weights", "{tmp}/empty", "linemod", "{data}",
                                            "--object-id", "1"], "evaluate.py", ["holds no weights file"]),
    ("evaluate: a missing dataset folder", ["evaluate.py", "--weights", "{tmp}/w.h5", "linemod", "{tmp}/nowhere"],
     "evaluate.py", ["nowhere' does not exist"]),
    ("evaluate: --score-threshold 1.5", ["evaluate.py", "--weights", "{tmp}/w.h5", "--score-threshold", "1.5",
                                         "linemod", "{data}", "--object-id", "1"], "evaluate.py",
     ["--score-threshold must be in [0, 1], got 1.5"]),
    ("evaluate: --max-images 0", ["evaluate.py", "--weights", "{tmp}/w.h5", "--max-images", "0", "linemod", "{data}",
                                  "--object-id", "1"], "evaluate.py", ["--max-images: expected an integer >= 1, got 0"]),
    ("evaluate: --image-size 100", ["evaluate.py", "--weights", "{tmp}/w.h5", "--image-size", "100", "linemod",
                                    "{data}", "--object-id", "1"], "evaluate.py",
     ["image_size must be a positive multiple of 128", "got 100"]),
    ("evaluate: --plot is a folder", ["evaluate.py", "--weights", "{tmp}/w.h5", "--plot", "{tmp}/empty", "linemod",
                                      "{data}", "--object-id", "1"], "evaluate.py",
     ["--plot", "empty is a folder; give a file name", "accuracy.png"]),
    # === inference.py ===
    ("inference: no --input", ["inference.py", "--weights", "{tmp}/w.h5", "--output", "{tmp}/out"], "inference.py",
     ["required: --input"]),
    ("inference: a missing input", ["inference.py", "--weights", "{tmp}/w.h5", "--camera-matrix", CAMERA, "--input",
                                    "{tmp}/nowhere.png", "--output", "{tmp}/out"], "inference.py",
     ["Input", "nowhere.png' does not exist"]),
    ("inference: an input folder without images", ["inference.py", "--weights", "{tmp}/w.h5", "--camera-matrix",
                                                   CAMERA, "--input", "{tmp}/empty", "--output", "{tmp}/out"],
     "inference.py", ["holds no images (.png, .jpg"]),
    ("inference: three camera values", ["inference.py", "--weights", "{tmp}/w.h5", "--camera-matrix", "1,2,3",
                                        "--input", "{image}", "--output", "{tmp}/out"], "inference.py",
     ["--camera-matrix '1,2,3': expected fx,fy,cx,cy (4 values) or a 3x3 matrix (9 values), got 3 values"]),
    ("inference: no camera", ["inference.py", "--weights", "{tmp}/w.h5", "--input", "{image}", "--output",
                              "{tmp}/out"], "inference.py", ["exactly one of --camera-matrix fx,fy,cx,cy or --camera-file"]),
    ("inference: two cameras", [*INFERENCE, "--camera-file", "{tmp}/afile"], "inference.py",
     ["exactly one of --camera-matrix fx,fy,cx,cy or --camera-file"]),
    ("inference: a missing camera file", ["inference.py", "--weights", "{tmp}/w.h5", "--camera-file",
                                          "{tmp}/nowhere.yml", "--input", "{image}", "--output", "{tmp}/out"],
     "inference.py", ["Camera file", "nowhere.yml' does not exist"]),
    ("inference: a missing weights file", ["inference.py", "--weights", "{tmp}/missing.h5", "--camera-matrix", CAMERA,
                                           "--input", "{image}", "--output", "{tmp}/out"], "inference.py",
     ["missing.h5' do not exist; give an .h5 weights file, a train.py run folder or an export"]),
    ("inference: --max-frames 0", [*INFERENCE, "--max-frames", "0"], "inference.py",
     ["--max-frames: expected an integer >= 1, got 0"]),
    ("inference: --cube-size -5", [*INFERENCE, "--cube-size", "-5"], "inference.py",
     ["--cube-size: expected a finite number > 0, got -5.0"]),
    ("inference: --bop-csv is a folder", [*INFERENCE, "--bop-csv", "{tmp}/empty"], "inference.py",
     ["--bop-csv", "empty is a folder; give a file name"]),
    # === debug.py ===
    ("debug: no dataset", ["debug.py", "--out", "{tmp}/drawn"], "debug.py", ["choose a dataset"]),
    ("debug: --num-images 0", ["debug.py", "--out", "{tmp}/drawn", "--num-images", "0", "linemod", "{data}",
                               "--object-id", "1"], "debug.py", ["--num-images must be >= 1, got 0"]),
    ("debug: a missing dataset folder", ["debug.py", "--out", "{tmp}/drawn", "linemod", "{tmp}/nowhere"], "debug.py",
     ["nowhere' does not exist"]),
    ("debug: an object the dataset lacks", ["debug.py", "--out", "{tmp}/drawn", "linemod", "{data}", "--object-id",
                                            "3"], "debug.py", ["Object id 3 is not in the dataset", "has ids [1]"]),
    # === the synthetic writer ===
    ("synthetic: no --out", [*SYNTHETIC, "--num-images", "1"], "python -m generators.synthetic",
     ["required: --out"]),
    ("synthetic: --num-images 0", [*SYNTHETIC, "--out", "{tmp}/ds", "--num-images", "0"],
     "python -m generators.synthetic", ["num_images must be at least 1, got 0"]),
    ("synthetic: an unknown object", [*SYNTHETIC, "--out", "{tmp}/ds", "--num-images", "1", "--objects", "dragon"],
     "python -m generators.synthetic", ["Unknown object 'dragon'; the built-in objects are teddy (1)"]),
    ("synthetic: a missing mesh", [*SYNTHETIC, "--out", "{tmp}/ds", "--num-images", "1", "--mesh",
                                   "{tmp}/nowhere.ply"], "python -m generators.synthetic",
     ["nowhere.ply does not exist"]),
    ("synthetic: a mesh of another format", [*SYNTHETIC, "--out", "{tmp}/ds", "--num-images", "1", "--mesh",
                                             "{tmp}/afile"], "python -m generators.synthetic",
     ["afile has the suffix ''; use one of ['.obj', '.ply']"]),
    ("synthetic: --width 0", [*SYNTHETIC, "--out", "{tmp}/ds", "--num-images", "1", "--width", "0"],
     "python -m generators.synthetic", ["Image size 0x480 is too small (at least 16x16)"]),
    ("synthetic: --train-fraction 2", [*SYNTHETIC, "--out", "{tmp}/ds", "--num-images", "1", "--train-fraction", "2"],
     "python -m generators.synthetic", ["train_fraction must be in (0, 1], got 2.0"]),
    # === benchmark.py ===
    ("benchmark: no benchmark", ["benchmark.py"], "benchmark.py", ["required: benchmark"]),
    ("benchmark: an unknown benchmark", ["benchmark.py", "nope"], "benchmark.py",
     ["invalid choice: 'nope'", "'learning'"]),
    ("benchmark: an unknown runtime", ["benchmark.py", "runtime", "--runtimes", "nope"], "benchmark.py",
     ["unknown runtimes ['nope']; choose from", "'openvino-int8'"]),
    ("benchmark: gradients of a folder without a run", ["benchmark.py", "gradients", "--weights", "{tmp}/empty"],
     "benchmark.py", ["--weights", "empty is not a run folder", "config.json does not exist"]),
    ("benchmark: probe of a folder without a run", ["benchmark.py", "probe", "--weights", "{tmp}/empty"],
     "benchmark.py", ["--weights", "empty is not a run folder"]),
    ("benchmark: headfit of a folder without a run", ["benchmark.py", "headfit", "--weights", "{tmp}/empty"],
     "benchmark.py", ["--weights", "empty is not a run folder"]),
    ("benchmark: recalibration of a folder without a run", ["benchmark.py", "recalibration", "--weights",
                                                              "{tmp}/empty"],
     "benchmark.py", ["--weights", "empty is not a run folder"]),
    ("benchmark: recalibration with a bad setting", ["benchmark.py", "recalibration", "--weights", "{tmp}/empty",
                                                     "--setting", "20", "1"],
     "benchmark.py", ["--setting 20 1", "the momentum in [0, 1)"]),
    ("benchmark: learning on fewer images than it holds out", ["benchmark.py", "learning", "--images", "100",
                                                               "--out", "{tmp}/learning"],
     "python benchmark.py learning", ["--images must be more than the 200 held-out images, got 100"]),
    ("benchmark: headfit of no step", ["benchmark.py", "headfit", "--weights", "{tmp}/empty", "--steps", "0"],
     "benchmark.py", ["--steps must be >= 1, got 0"]),
]


def _files(folder: pathlib.Path) -> dict:
    """{relative path: (size, mtime_ns)} of everything under ``folder``."""
    return {str(path.relative_to(folder)): (path.stat().st_size, path.stat().st_mtime_ns)
            for path in sorted(folder.rglob("*"))}


@pytest.fixture
def work(tmp_path):
    """A file, an empty folder and an empty weights file, the inputs that the cases name."""
    folder = tmp_path / "work"
    (folder / "empty").mkdir(parents=True)
    (folder / "afile").write_text("not a folder")
    (folder / "w.h5").write_bytes(b"")
    return folder


@pytest.mark.parametrize("command, prog, fragments", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_a_bad_command_line_exits_2_with_one_message_and_writes_nothing(data, work, env, command, prog, fragments):
    image = data / "data" / "01" / "rgb" / "0000.png"
    filled = [part.format(data=data, tmp=work, image=image) for part in command]
    before, dataset_before = _files(work), _files(data)
    bad(run(env, *filled, timeout=120), prog, *fragments, alone=False)
    assert _files(work) == before
    assert _files(data) == dataset_before
    # Nothing rendered the built-in data either (the env's cache folder).
    assert not os.path.exists(env["EFFICIENTPOSE_DATA_DIR"])


def test_every_case_has_its_own_name():
    names = [case[0] for case in CASES]
    assert len(names) == len(set(names))
