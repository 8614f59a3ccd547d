"""Tests of what a training run prints: the Progress callback (quiet and terminal formats) and the
TensorFlow start-up defaults of the scripts. No model is built: the callback is driven by hand
with a clock of its own, so every images/s and ETA figure is computed by hand below."""

import io
import re

import pytest

from epose.apps.startup import quiet_tensorflow_startup
from epose.apps.training.callbacks import Progress, format_duration

ANSI = re.compile(r"\x1b\[")


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


class NotATerminal(io.StringIO):
    def isatty(self):
        return False


class Terminal(io.StringIO):
    def isatty(self):
        return True


class GraphModel:
    run_eagerly = False


def _step(progress, clock, batch, seconds, loss):
    progress.on_train_batch_begin(batch)
    clock.now += seconds
    progress.on_train_batch_end(batch, {"loss": loss, "classification_loss": 0.5, "transformation_loss": 40.0})


def _run(stream, clock, epochs=3, steps=8, batch_size=4, every=None, overhead=10.0):
    """Two epochs: the first step 60 s (tracing), every other step 2 s, ``overhead`` s between epochs."""
    progress = Progress(epochs, steps, batch_size, every=every, stream=stream, clock=clock)
    progress.set_model(GraphModel())
    progress.on_train_begin()
    all_logs = []
    for epoch in range(2):
        progress.on_epoch_begin(epoch)
        for batch in range(steps):
            _step(progress, clock, batch, 60.0 if epoch == batch == 0 else 2.0, loss=1.5 - 0.1 * epoch)
        logs = {"loss": 1.5 - 0.1 * epoch}
        progress.on_epoch_end(epoch, logs)
        all_logs.append(logs)
        clock.now += overhead  # evaluation, checkpoints
    progress.on_train_end()
    return all_logs


def test_quiet_format_prints_plain_lines_every_n_steps_with_images_per_second_and_the_eta():
    stream, clock = NotATerminal(), Clock()
    logs = _run(stream, clock)
    text = stream.getvalue()
    assert not ANSI.search(text) and "\r" not in text and "\b" not in text
    lines = text.splitlines()
    # Default: 4 lines per epoch, every ceil(8 / 4) = 2 steps; the epoch's last one is its summary.
    assert lines[0] == "Training epochs 1-3: 8 steps of 4 images each; a progress line every 2 steps"
    assert lines[1].startswith("Tracing the training step") and lines[2] == (
        "First step done in 60.0 s; the speed is measured from the next step on.")
    assert len(lines) == 3 + 2 * 4
    # Epoch 1, step 2: one timed step of 2 s -> 4 / 2 = 2 images/s; 6 steps left in the epoch (12 s),
    # 2 epochs of 8 steps after it (32 s); the evaluation time is not known yet.
    assert lines[3] == ("Epoch 1/3 step 2/8  loss 1.5, classification 0.5, transformation 40  2.00 images/s  "
                        "epoch ETA 0:00:12  run ETA 0:00:44 + evaluations")
    assert lines[4].startswith("Epoch 1/3 step 4/8 ") and "epoch ETA 0:00:08  run ETA 0:00:40 + evaluations" in lines[4]
    # Its end: 60 s + 7 x 2 s = 1:14; one later epoch of 8 x 2 s (16 s), no evaluation timed yet.
    assert lines[6] == ("Epoch 1/3 done in 0:01:14  loss 1.5  2.00 images/s  run ETA 0:00:32 + evaluations")
    # Epoch 2 knows the 10 s between epochs: at step 2, 12 s + 16 s + 2 x 10 s.
    assert lines[7] == ("Epoch 2/3 step 2/8  loss 1.4, classification 0.5, transformation 40  2.00 images/s  "
                        "epoch ETA 0:00:12  run ETA 0:00:48")
    # Its end: one more epoch (16 s) and two evaluations (this one and the last one).
    assert lines[10] == "Epoch 2/3 done in 0:00:16  loss 1.4  2.00 images/s  run ETA 0:00:36"
    assert [entry["images_per_second"] for entry in logs] == [pytest.approx(2.0), pytest.approx(2.0)]


def test_quiet_format_with_an_explicit_step_interval_and_no_trace_in_the_figures():
    stream, clock = NotATerminal(), Clock()
    _run(stream, clock, steps=8, every=3)
    lines = [line for line in stream.getvalue().splitlines() if line.startswith("Epoch 1/3")]
    assert [line.split("  ")[0] for line in lines] == ["Epoch 1/3 step 3/8", "Epoch 1/3 step 6/8",
                                                      "Epoch 1/3 done in 0:01:14"]


def test_terminal_format_rewrites_one_line_per_epoch_without_colour_codes():
    stream, clock = Terminal(), Clock()
    _run(stream, clock, steps=4)
    text = stream.getvalue()
    assert not ANSI.search(text)
    assert "progress line every" not in text
    # Steps rewrite the line in place ('\r'), from the first timed one (step 2 of epoch 1); each
    # epoch ends with its summary on a line of its own.
    assert text.count("\rEpoch 1/3 step ") == 2 and text.count("\rEpoch 2/3 step ") == 3
    final = [line.split("\r")[-1].rstrip() for line in text.split("\n") if "Epoch" in line]
    assert final == ["Epoch 1/3 done in 0:01:06  loss 1.5  2.00 images/s  run ETA 0:00:16 + evaluations",
                     "Epoch 2/3 done in 0:00:08  loss 1.4  2.00 images/s  run ETA 0:00:28"]


def test_an_epoch_of_one_step_still_reports_images_per_second():
    stream, clock = NotATerminal(), Clock()
    logs = _run(stream, clock, steps=1, batch_size=2)
    # Epoch 1's only step is the traced one: 2 images in 60 s; epoch 2's step is timed on its own.
    assert logs[0]["images_per_second"] == pytest.approx(2 / 60)
    assert logs[1]["images_per_second"] == pytest.approx(2 / 2)
    assert "0.03 images/s" in stream.getvalue()


def test_format_duration_and_bad_arguments():
    assert format_duration(0) == "0:00:00"
    assert format_duration(3 * 3600 + 18 * 60 + 4.4) == "3:18:04"
    assert format_duration(None) == format_duration(float("nan")) == "--:--:--"
    with pytest.raises(ValueError, match="steps and batch_size must be >= 1"):
        Progress(1, 0, 4)
    with pytest.raises(ValueError, match="every must be >= 1"):
        Progress(1, 4, 4, every=0)


def test_tensorflow_startup_defaults_leave_a_chosen_level_alone():
    environ = {}
    assert quiet_tensorflow_startup(environ) == {"TF_CPP_MIN_LOG_LEVEL": "1"}
    assert environ == {"TF_CPP_MIN_LOG_LEVEL": "1"}
    chosen = {"TF_CPP_MIN_LOG_LEVEL": "0"}
    assert quiet_tensorflow_startup(chosen) == {} and chosen == {"TF_CPP_MIN_LOG_LEVEL": "0"}
