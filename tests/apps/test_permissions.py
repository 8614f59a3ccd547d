"""Outputs that cannot be written for lack of permission: every command says so before any work.

Each case runs a command as a subprocess whose file permissions hold even when
the suite runs as root (``tests._processes.permissions_apply``), with an output
in a folder it may read but not write. Asserted: exit 2, one ``error:`` line that
names the option, the path and the lack of permission, and nothing written.
"""

import os
import subprocess
import sys

import pytest

from tests._processes import permissions_apply
from tests.apps.test_cli_contract import CAMERA, EAGER, bad, data, env, run  # noqa: F401 (fixtures)


@pytest.fixture
def locked(tmp_path):
    """A folder that can be read and entered, not written; a read-only file inside it."""
    folder = tmp_path / "locked"
    folder.mkdir()
    (folder / "report.json").write_text("{}")
    (folder / "report.json").chmod(0o444)
    folder.chmod(0o555)
    probe = subprocess.run([sys.executable, "-c", f"open({str(folder / 'probe')!r}, 'w')"], capture_output=True,
                           preexec_fn=permissions_apply)
    if probe.returncode == 0:
        folder.chmod(0o755)
        pytest.skip("file permissions cannot be made to hold for a child process here")
    yield folder
    folder.chmod(0o755)


# (name, command with {locked}, {data} and {weights} to fill in, the program in the message, the option).
CASES = [
    ("train --snapshot-path", ["train.py", *EAGER, "--snapshot-path", "{locked}/runs", "linemod", "{data}",
                               "--object-id", "1"], "train.py", "--snapshot-path"),
    ("evaluate --report", ["evaluate.py", "--weights", "{weights}", "linemod", "{data}", "--object-id", "1",
                           "--report", "{locked}/new.json"], "evaluate.py", "--report"),
    ("evaluate --plot", ["evaluate.py", "--weights", "{weights}", "linemod", "{data}", "--object-id", "1",
                         "--plot", "{locked}/plot.png"], "evaluate.py", "--plot"),
    ("inference --output", ["inference.py", "--weights", "{weights}", "--camera-matrix", CAMERA,
                            "--input", "{data}/data/01/rgb/0000.png", "--output", "{locked}/out"],
     "inference.py", "--output"),
    ("export --output", ["-m", "efficientpose.export", "--weights", "{weights}", "--format", "onnx",
                         "--output", "{locked}/model.onnx"], "python -m efficientpose.export", "--output"),
    ("synthetic --out", ["-m", "generators.synthetic", "--out", "{locked}/ds", "--num-images", "1", "--quiet"],
     "python -m generators.synthetic", "--out"),
    ("debug --out", ["debug.py", "--out", "{locked}/drawn", "linemod", "{data}", "--object-id", "1"],
     "debug.py", "--out"),
    ("benchmark learning --out", ["benchmark.py", "learning", "--out", "{locked}/learning"], "benchmark.py", "--out"),
    ("benchmark runtime --json", ["benchmark.py", "runtime", "--json", "{locked}/runtime.json"],
     "benchmark.py", "--json"),
    ("benchmark train --json", ["benchmark.py", "train", "--json", "{locked}/train.json"], "benchmark.py", "--json"),
]


@pytest.mark.parametrize("command, prog, option", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_an_output_in_a_folder_without_write_permission_is_refused_before_any_work(
        data, locked, env, tmp_path, command, prog, option):
    weights = tmp_path / "weights.h5"  # never read: the outputs are checked first
    filled = [part.format(locked=locked, data=data, weights=weights) for part in command]
    target = next(part for part in filled if part.startswith(str(locked)))
    line = bad(run(env, *filled, preexec_fn=permissions_apply), prog, f"{option} {target}",
               f"the folder {locked} cannot be written", alone=False)
    assert "no permission" in line
    assert sorted(os.listdir(locked)) == ["report.json"]


def test_a_read_only_report_is_refused_and_kept(data, locked, env, tmp_path):
    report = locked / "report.json"
    done = run(env, "evaluate.py", "--weights", tmp_path / "weights.h5", "linemod", data, "--object-id", "1",
               "--report", report, preexec_fn=permissions_apply)
    bad(done, "evaluate.py", f"--report {report} cannot be written (no permission)", alone=False)
    assert report.read_text() == "{}"
