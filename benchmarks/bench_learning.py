"""Does training learn poses? A seeded learning benchmark on the built-in synthetic data.

Each variant is a combination of ``train.py`` flags. It trains from random
weights on a synthetic Linemod dataset of one object (the lego brick, id 8),
rendered once with a fixed seed, for a budget of ``--minutes`` of training
time, evaluating the held-out images after every epoch (a learning curve).
A short probe first measures the step time, so that the warm-up + cosine
schedule spans the budget; the run stops at the budget in any case.

Written to ``--out``: ``learning.json`` (held-out figures per variant, the
curve, the exact ``train.py`` command) and ``learning.png`` (the curves).

    python benchmark.py learning [--minutes 30] [--variant base ...] [--out DIR] [--full]

The CPU protocol trains at 256 px, batch 4, on 160 training images (40
held out); ``--full`` is the 512 px protocol for a GPU (800 / 200 images,
batch 8).
"""

from __future__ import annotations

import argparse
import json
import math
import gc
import os
import pathlib
import shlex
import statistics
import sys
import tempfile
import time

import keras

from epose.apps.training import train
from epose.apps.training.recipe import recipe_flags, warmup_steps

PROTOCOLS = {
    "cpu": dict(image_size=256, batch_size=4, num_images=200),
    "full": dict(image_size=512, batch_size=8, num_images=1000),
}
OBJECT = ("lego", 8)
# train.py's from-scratch recipe; the protocol sets the image and batch size and the length.
RECIPE = recipe_flags(exclude=("image_size", "batch_size", "epochs"))
VARIANTS = {
    "base": dict(flags=RECIPE + ["--loss-points", "mesh"], paper=None,
                 what="the recipe, mesh points in the loss"),
    "cube": dict(flags=RECIPE + ["--loss-points", "cube"], paper=0.91,
                 what="the recipe, the 8 cube corners in the loss (ePose)"),
    "scale": dict(flags=RECIPE + ["--loss-points", "cube", "--scale-subnet", "--norm", "batch"], paper=0.83,
                  what="the recipe with ePose's scale subnet (learned size)"),
    "original": dict(flags=["--loss-points", "mesh"], paper=None,
                     what="the original's optimisation (Adam 1e-4, frozen BatchNorm, plateau) at this protocol"),
}
PROBE_STEPS = 8


def dataset(out: pathlib.Path, protocol: dict, seed: int) -> pathlib.Path:
    """The held-out protocol's dataset, rendered once into ``out/data``."""
    from generators import synthetic

    spec = synthetic.DatasetSpec(scene="linemod", objects=synthetic.select_objects([OBJECT[0]]),
                                 num_images=protocol["num_images"], seed=seed)
    path = out / "data" / f"linemod_{OBJECT[0]}_{protocol['num_images']}_seed{seed}"
    if synthetic.read_info(path) != spec.describe():
        synthetic.generate_dataset(path, spec, overwrite=path.exists())
    return path


class Clock(keras.callbacks.Callback):
    """Training time (evaluation and the first, tracing step excluded), the budget stop and the curve."""

    def __init__(self, budget_s=math.inf):
        super().__init__()
        self.budget_s, self.train_s, self.steps, self.step_s, self.curve = budget_s, 0.0, 0, [], []

    def on_train_batch_begin(self, batch, logs=None):
        self.began = time.perf_counter()

    def on_train_batch_end(self, batch, logs=None):
        seconds = time.perf_counter() - self.began
        self.step_s.append(seconds)
        self.steps += 1
        # The first step traces the graph: compile time, not training time.
        self.train_s += seconds if self.steps > 1 else 0.0
        if self.train_s >= self.budget_s:
            self.model.stop_training = True

    def on_epoch_end(self, epoch, logs=None):
        if logs and "ADD(-S)" in logs:
            self.curve.append([self.steps, float(logs["ADD(-S)"]), round(self.train_s / 60.0, 2)])
        self.last_logs = dict(logs or {})


def _argv(flags, protocol, data, seed, epochs, steps, run_dir):
    return (["--phi", "0", "--image-size", str(protocol["image_size"]), "--batch-size", str(protocol["batch_size"]),
             "--seed", str(seed), "--epochs", str(epochs), "--steps", str(steps), "--snapshot-path", str(run_dir),
             "--tensorboard-dir", "", "--workers", "1"]
            + flags + ["linemod", str(data), "--object-id", str(OBJECT[1])])


def step_seconds(flags, protocol, data, seed) -> float:
    """Median seconds of a training step of this variant, after its first (traced) steps."""
    clock = Clock()
    with tempfile.TemporaryDirectory(prefix="bench-learning-probe-") as work:
        argv = _argv(flags + ["--no-evaluation", "--no-snapshots"], protocol, data, seed, 1, PROBE_STEPS, work)
        train(argv, extra_callbacks=[clock])
    return statistics.median(clock.step_s[2:])


def training_images(data: pathlib.Path) -> int:
    """Images in the training split of the object's folder."""
    return len((data / "data" / f"{OBJECT[1]:02d}" / "train.txt").read_text().split())


def _figures(logs, clock, minutes) -> dict:
    def value(key):
        number = logs.get(key)
        return None if number is None or not math.isfinite(float(number)) else float(number)

    return {"ADD(-S)": value("ADD(-S)"), "ADD": value("ADD"), "ADD-S": value("ADD-S"), "mAP": value("mAP"),
            "translation_error_mm": value("mean_translation_error"),
            "rotation_error_deg": value("mean_rotation_error"),
            # The evaluation does not yet report size errors or volume ratios.
            "size_error_percent": None, "volume_ratio_symmetric": None,
            "steps": clock.steps, "minutes": round(clock.train_s / 60.0, 2), "budget_minutes": minutes,
            "curve": [point[:2] for point in clock.curve], "curve_minutes": [point[2] for point in clock.curve]}


def run_variant(name, protocol, data, seed, minutes, out) -> dict:
    """Probes the step time, trains for the budget, returns the held-out figures."""
    flags = VARIANTS[name]["flags"]
    probe = step_seconds(flags, protocol, data, seed)
    gc.collect()
    keras.backend.clear_session()
    steps_per_epoch = training_images(data) // protocol["batch_size"]
    total = max(int(minutes * 60.0 / probe), steps_per_epoch)
    epochs = max(1, math.ceil(total / steps_per_epoch))
    if "cosine" in flags:
        flags = flags + ["--warmup-steps", str(warmup_steps(epochs, steps_per_epoch))]
    argv = _argv(flags, protocol, data, seed, epochs, steps_per_epoch, out / "runs" / name)
    print(f"[{name}] step {probe:.2f} s -> {epochs} epochs x {steps_per_epoch} steps: "
          f"{shlex.join(['python', 'train.py', *argv])}", flush=True)
    clock = Clock(budget_s=minutes * 60.0)
    result = train(argv, extra_callbacks=[clock])
    figures = _figures(clock.last_logs, clock, minutes)
    figures.update(command=shlex.join(["python", "train.py", *argv]), probe_step_seconds=round(probe, 3),
                   paper_ADD_S=VARIANTS[name]["paper"], what=VARIANTS[name]["what"], exit_code=result.exit_code)
    return figures


def plot(results: dict, path: pathlib.Path) -> None:
    """The learning curves (held-out ADD(-S) against training steps) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot

    figure, axis = pyplot.subplots(figsize=(7, 4), dpi=100)
    for name, figures in results.items():
        steps = [point[0] for point in figures["curve"]]
        axis.plot(steps, [point[1] for point in figures["curve"]], marker=".", label=name)
    axis.set_xlabel("training steps")
    axis.set_ylabel("held-out ADD(-S)")
    axis.set_ylim(0.0, 1.0)
    axis.grid(alpha=0.3)
    axis.legend()
    axis.set_title("Learning from scratch on the synthetic lego brick")
    figure.tight_layout()
    figure.savefig(path)
    pyplot.close(figure)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python benchmark.py learning", description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="training budget per variant (default 30)")
    parser.add_argument("--variant", action="append", choices=sorted(VARIANTS), default=None,
                        help="variant to run (repeatable; default: base)")
    parser.add_argument("--out", default="benchmark_results/learning", help="output folder")
    parser.add_argument("--full", action="store_true", help="the 512 px protocol (for a GPU)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data, the weights and the order")
    args = parser.parse_args(argv)
    if not args.minutes > 0:
        parser.error(f"--minutes must be > 0, got {args.minutes}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    protocol = dict(PROTOCOLS["full" if args.full else "cpu"], name="full" if args.full else "cpu")
    data = dataset(out, protocol, args.seed)
    report_path = out / "learning.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {"variants": {}}
    for name in args.variant or ["base"]:
        report["variants"][name] = dict(run_variant(name, protocol, data, args.seed, args.minutes, out),
                                        protocol=protocol, seed=args.seed, cpus=os.cpu_count())
        report_path.write_text(json.dumps(report, indent=2))
        plot(report["variants"], out / "learning.png")
        figures = report["variants"][name]
        print(f"[{name}] held-out ADD(-S) {figures['ADD(-S)']} after {figures['steps']} steps "
              f"({figures['minutes']} min); written {report_path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
