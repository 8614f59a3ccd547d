"""Real kills (SIGKILL) of a running training, then a rerun: no partial file, at most the unfinished epoch lost.

The other contract tests write the leftovers a kill leaves by hand; here the
process is killed for real, at the end of an epoch, where the checkpoint,
``state.json``, the best checkpoint and ``history.csv`` are written one after
the other.
"""

import json
import signal
import subprocess
import sys
import time

import pytest

from tests.apps.test_cli_contract import EAGER, PROJECT_ROOT, data, env, run  # noqa: F401 (fixtures)


def _finished_epochs(run_dir) -> int:
    try:
        return json.loads((run_dir / "checkpoints" / "state.json").read_text())["epoch"]
    except (OSError, ValueError, KeyError):  # not written yet, or being replaced
        return 0


def _leftovers(run_dir) -> list:
    """Files a killed writer leaves: temporaries, partial checkpoints, the lock."""
    names = [path.relative_to(run_dir).as_posix() for path in run_dir.rglob("*")]
    return [name for name in names
            if ".tmp" in name or name.split("/")[-1].startswith("tmp-") or name.endswith((".lock", ".old"))]


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.0, 0.4])
def test_a_killed_training_resumes_without_partial_files_or_duplicate_rows(data, tmp_path, env, delay_s):
    runs = tmp_path / "runs"
    run_dir = runs / "object_1"
    process = subprocess.Popen(
        [sys.executable, "train.py", *EAGER, "--epochs", "40", "--steps", "1", "--snapshot-path", str(runs),
         "linemod", str(data), "--object-id", "1"],
        cwd=PROJECT_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 240
        # Killed just after the second epoch's state is written (delay 0: while the best checkpoint and
        # history.csv are still being written) or a little later (inside the third epoch).
        while _finished_epochs(run_dir) < 2 and process.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        time.sleep(delay_s)
        assert process.poll() is None, process.stderr.read()[-3000:]
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    finished = _finished_epochs(run_dir)
    assert finished >= 2

    done = run(env, "train.py", "--resume", run_dir, "--epochs", str(finished + 1))
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert _leftovers(run_dir) == []
    rows = (run_dir / "history.csv").read_text().splitlines()
    # One row per epoch, in order, each with every column: none lost but the unfinished one, none twice.
    assert [row.split(",")[0] for row in rows[1:]] == [str(epoch) for epoch in range(finished + 1)]
    assert len({row.count(",") for row in rows}) == 1
    state = json.loads((run_dir / "checkpoints" / "state.json").read_text())
    assert state["epoch"] == finished + 1
    assert sorted(path.name for path in (run_dir / "checkpoints").iterdir()) == [state["weights"], "state.json"]
