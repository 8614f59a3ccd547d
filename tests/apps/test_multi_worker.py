"""Multi-worker training for real: two worker processes on 127.0.0.1, one TF_CONFIG each.

Both run the same ``train.py`` arguments with ``--strategy multi_worker``
(``MultiWorkerMirroredStrategy``, one CPU replica per worker). Each worker
records the training images it loads and its weights at the end, so that the
test can check that the workers split every global batch between them, that
they hold the same weights after the steps, that only the chief (worker 0)
writes a run folder, and that the run resumes on both.
"""

import csv
import json
import os
import pathlib
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import train
from epose.apps import training
from tests._linemod_fixture import make_linemod

# Evaluation stays on: both workers evaluate the one test image, as a real run does; BatchNorm
# trains, as in the from-scratch recipe, so both recalibrate its statistics before evaluating.
ARGS = ["--phi", "0", "--image-size", "128", "--seed", "0", "--no-color-augmentation", "--no-freeze-bn",
        "--strategy", "multi_worker", "--batch-size", "2", "--steps", "2"]
TIMEOUT_S = 600

# One worker: records the groups of training images it loads (the generator that shuffles is the
# training split's), and its weights before and after fit.
WORKER = textwrap.dedent("""
    import json, sys
    import keras, numpy as np
    import generators.common as common
    from epose.apps import training

    out, argv = sys.argv[1], sys.argv[2:]
    loaded, load = [], common.Generator.compute_inputs_targets

    def recording(self, group, *args, **kwargs):
        if self.shuffle:
            loaded.append([int(k) for k in group])
        return load(self, group, *args, **kwargs)

    common.Generator.compute_inputs_targets = recording

    class Weights(keras.callbacks.Callback):
        def on_train_begin(self, logs=None):
            self.begin = [np.array(w) for w in self.model.weights]

    weights = Weights()
    result = training.train(argv, extra_callbacks=[weights])
    end = [np.array(w) for w in result.model.training.weights]
    np.savez(out + ".npz", *end)
    change = max(float(np.max(np.abs(a - b))) for a, b in zip(end, weights.begin))
    with open(out + ".json", "w") as handle:
        json.dump({"exit_code": result.exit_code, "loaded": loaded, "change": change,
                   "replicas": result.model.training.distribute_strategy.num_replicas_in_sync}, handle)
""")


def free_ports(count):
    sockets = [socket.socket() for _ in range(count)]
    for sock in sockets:
        sock.bind(("127.0.0.1", 0))
    ports = [sock.getsockname()[1] for sock in sockets]
    for sock in sockets:
        sock.close()
    return ports


def run_workers(tmp_path, name, argv_of):
    """Starts worker 0 and worker 1 with ``argv_of(index)``; returns their records (dicts + weights)."""
    cluster = {"worker": [f"127.0.0.1:{port}" for port in free_ports(2)]}
    processes = []
    for index in range(2):
        env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3", CUDA_VISIBLE_DEVICES="",
                   TF_CONFIG=json.dumps({"cluster": cluster, "task": {"type": "worker", "index": index}}))
        out = tmp_path / f"{name}_worker{index}"
        processes.append((out, subprocess.Popen(
            [sys.executable, "-c", WORKER, str(out), *argv_of(index)], env=env, text=True,
            cwd=str(pathlib.Path(train.__file__).parent), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)))
    records = []
    try:
        for out, process in processes:
            output, _ = process.communicate(timeout=TIMEOUT_S)
            assert process.returncode == 0 and pathlib.Path(f"{out}.json").is_file(), output[-6000:]
            record = json.loads(pathlib.Path(f"{out}.json").read_text())
            with np.load(f"{out}.npz") as weights:
                record["weights"] = [weights[key] for key in weights.files]
            records.append(record)
    finally:
        for _, process in processes:
            if process.poll() is None:
                process.kill()
    return records


def history_epochs(run_dir):
    with open(run_dir / "history.csv", newline="") as handle:
        return [int(row["epoch"]) for row in csv.DictReader(handle)]


@pytest.mark.slow
def test_two_workers_split_the_batches_hold_the_same_weights_and_resume(tmp_path):
    data = tmp_path / "linemod"
    make_linemod(str(data), object_ids=(1,), num_images=6, seed=0)
    # As on two hosts with their own disks: each worker gets a folder of its own.
    folders = [tmp_path / "chief_runs", tmp_path / "worker_runs"]

    first = run_workers(tmp_path, "first", lambda index: ARGS + ["--epochs", "1", "--snapshot-path",
                                                                  str(folders[index]), "linemod", str(data),
                                                                  "--object-id", "1"])
    for record in first:
        assert record["exit_code"] == 0 and record["replicas"] == 2
        assert record["change"] > 0  # the steps trained
    # The same weights on both workers after the two steps.
    for chief_weight, worker_weight in zip(*(record["weights"] for record in first), strict=True):
        np.testing.assert_allclose(chief_weight, worker_weight, rtol=0, atol=1e-6)

    # Each worker loaded one image of each global batch of 2 (its first load only gives the dataset
    # its shapes): the two steps took 4 different images of the shuffled first pass, as a single
    # process's first two batches do.
    chief_loads, worker_loads = (record["loaded"][1:3] for record in first)
    assert first[0]["loaded"][0] == chief_loads[0] and first[1]["loaded"][0] == worker_loads[0]
    assert all(len(group) == 1 for group in chief_loads + worker_loads)
    assert len({group[0] for group in chief_loads + worker_loads}) == 4

    # Only the chief wrote a run folder.
    run = folders[0] / "object_1"
    assert training.read_state(run)["epoch"] == 1 and history_epochs(run) == [0]
    assert not folders[1].exists()

    # Both resume the chief's run (a shared folder) for a second epoch.
    second = run_workers(tmp_path, "second", lambda index: ["--resume", str(run), "--epochs", "2"])
    for record in second:
        assert record["exit_code"] == 0 and record["change"] > 0
    for chief_weight, worker_weight in zip(*(record["weights"] for record in second), strict=True):
        np.testing.assert_allclose(chief_weight, worker_weight, rtol=0, atol=1e-6)
    state = training.read_state(run)
    assert state["epoch"] == 2 and state["iterations"] == 4
    assert history_epochs(run) == [0, 1]
