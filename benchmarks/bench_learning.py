"""Does training learn poses? A seeded learning benchmark on the built-in synthetic data.

Each variant is a combination of ``train.py`` flags. It trains from random
weights on a synthetic Linemod dataset of one object (the bunny, id 6, an
asymmetric shape), rendered once with a fixed seed, for a budget of ``--minutes`` of training
time, evaluating the held-out images after every epoch (a learning curve).
A short probe first measures the step time, so that the warm-up + cosine
schedule spans the budget (``--steps N`` fixes its length instead, the same on
every machine); the run stops at the budget in any case.

Written to ``--out``: ``learning.json`` (held-out figures per variant, the
curve, the exact ``train.py`` command), ``learning.png`` (the curves) and, where a variant learns
the size, ``learning_volume_ratio.png`` (the median predicted / true volume at each evaluation).

    python benchmark.py learning [--minutes 30] [--steps N] [--variant base ...] [--recipe current|full_circle]
        [--images N] [--image-size PX] [--batch-size N] [--out DIR] [--full]

The CPU protocol trains at 256 px, batch 4, on 800 training images (200
held out); ``--full`` is the 512 px protocol for a GPU (1600 / 400 images,
batch 8). ``--images N`` renders N images instead, the held-out ones as many;
``--image-size PX`` trains and evaluates at another input size on the same images,
``--batch-size N`` trains with N images a step.
"""

from __future__ import annotations

import argparse
import json
import math
import gc
import os
import pathlib
import shlex
import shutil
import statistics
import sys
import tempfile

from epose.apps.training.recipe import BUILT_IN_RECIPE, FULL_CIRCLE_DEFAULTS, recipe_flags, warmup_steps
from epose.core.cli import check_output_file, check_output_folder
from epose.core.files import write_atomically
from generators.synthetic.spec import DatasetSpec, train_count
from eval.plots import plot_learning_curves

PROTOCOLS = {
    "cpu": dict(image_size=256, batch_size=4, num_images=1000, occlusion_images=400),
    "full": dict(image_size=512, batch_size=8, num_images=2000, occlusion_images=1000),
}
# The most steps between two evaluations (an epoch): one pass over the training images of each
# protocol's bunny data, so that --images N keeps the learning curve's points and the schedule's
# rounding to whole epochs.
EPOCH_STEPS = 200
# The synthetic writer's default share of training images; a protocol's held-out images are the
# rest of its num_images, and stay as many when --images renders more.
TRAIN_FRACTION = DatasetSpec.train_fraction
OBJECT = ("bunny", 6)
# The memorize variant's training images (the first of the base variant's) and its test split.
MEMORIZE_IMAGES = 16
# The clean scene: the bunny alone (no distractors, so no occluders) and never cut by the image border;
# the backgrounds, lights, shadows, blur and noise as in the base data.
CLEAN_SCENE = dict(max_distractors=0, truncation_probability=0.0)
# The swapped variant trains the bunny with this object's cube corners in the loss.
PARTNER = ("duck", 9)
# Occlusion objects without the symmetric ones of the built-in data: the lego brick (8) and
# eggbox's and glue's slots, the torus (10) and the ball (11).
ASYMMETRIC_OCCLUSION_IDS = ["1", "5", "6", "9", "12"]
# The recipes a variant is trained with (``--recipe``), by the recipe options each leaves at train.py's
# defaults: "current" is train.py's from-scratch recipe; "full_circle" is that recipe with the original's
# full-circle in-plane turn and the rotation term weighed 1, the recipe of the figures measured before
# the fourth session of 2026-12-21. The protocol sets the image and batch size and the length.
RECIPES = {"current": (), "full_circle": FULL_CIRCLE_DEFAULTS}
PROTOCOL_OPTIONS = ("image_size", "batch_size", "epochs")
SCALE = ["--scale-subnet", "--norm", "batch", "--loss-points", "cube"]
ONE_CLASS = SCALE + ["--one-class"]
# Each variant: train.py flags beside the recipe's (``recipe=False``: none of the recipe's), the
# dataset ("linemod": the bunny; "swapped": the same images with the partner's model beside;
# "occlusion": every object in every image), flags after the dataset subcommand, the paper's ADD(-S)
# (ePose, Table 1) and what it is.
VARIANTS = {
    "base": dict(flags=[], paper=None,
                 what="the recipe as train.py runs it on the built-in data (6D rotation, disentangled pose loss, "
                      "in-plane turn within +-30 degrees, rotation term weighed 10, the 8 cube corners in the loss)"),
    # The recipe with the original's loss points: the figures of docs/RESULTS.md measured with mesh
    # points in the loss repeat with it.
    "mesh": dict(flags=["--loss-points", "mesh"], paper=None,
                 what="the recipe with the original's mesh points in the loss"),
    "joint": dict(flags=["--loss-points", "mesh", "--pose-loss", "joint"], paper=None,
                  what="the recipe with the original's joint point loss of the pose, mesh points in the loss"),
    # From random weights the translation term dominates the gradient on the shared layers
    # (python benchmark.py gradients; docs/RESULTS.md): the rotation term weighed 10 times, as the
    # current recipe does; a change with --recipe full_circle only.
    "rotation_weight_10": dict(flags=["--loss-points", "mesh", "--rotation-weight", "10"], paper=None,
                               what="the recipe with the rotation term of the pose loss weighed 10 times"),
    "axis_angle": dict(flags=["--loss-points", "mesh", "--rotation", "axis_angle"], paper=None,
                       what="the recipe with the original's axis-angle rotation, mesh points in the loss"),
    # The held-out images turn at most 30 degrees about the optical axis; the original's 6DoF
    # augmentation turns the training images by any angle, a wider space of rotations to learn.
    # The current recipe turns them within +-30 degrees too; a change with --recipe full_circle only.
    "rotation_30": dict(flags=["--loss-points", "mesh", "--rotation-augmentation", "30"], paper=None,
                        what="the recipe, the 6DoF augmentation's in-plane turn within +-30 degrees"),
    # A head shared by the pyramid levels sees an object at one level as a twice as large one at the
    # next: the depth as a log-factor of each anchor's own depth, as the box deltas are anchor-relative.
    "anchor_depth": dict(flags=["--loss-points", "mesh", "--depth", "anchor"], paper=None,
                         what="the recipe, the translation head's depth a log-factor of its anchor's depth"),
    # The box head reads the object's apparent size relative to its anchor: the depth as a log-factor of
    # the depth at which the object fills its predicted box leaves the depth head the factor that the
    # object's shape and turn give the box, the same at every depth.
    "box_depth": dict(flags=["--loss-points", "cube", "--depth", "box"], paper=None,
                      what="the recipe, the translation head's depth a log-factor of the depth at which the "
                           "object fills its predicted box"),
    # The pose loss is a mean over positive anchors, of which an object near the camera has several times
    # more than a far one (python benchmark.py probe counts them per depth): every object alike.
    "instance_weighting": dict(flags=["--loss-points", "mesh", "--pose-weighting", "instance"], paper=None,
                               what="the recipe with the pose loss averaged over object instances, not anchors"),
    "cube_instance_weighting": dict(flags=["--loss-points", "cube", "--pose-weighting", "instance"], paper=None,
                                    what="as cube, with the pose loss averaged over object instances, not anchors"),
    # A budget in minutes is a number of steps: a higher peak rate moves the weights further in each,
    # if training from random weights with BatchNorm stays stable at it.
    "lr_2e-3": dict(flags=["--lr", "2e-3"], paper=None,
                    what="the recipe with a peak learning rate of 2e-3 instead of 1e-3"),
    # The rotation term was weighed 10 times while the rotation did not learn at all; with the rotation
    # learning, the far objects' depth is the tighter limit (docs/RESULTS.md), and the layers the heads
    # share then owe the translation more of their gradient.
    "rotation_weight_3": dict(flags=["--rotation-weight", "3"], paper=None,
                              what="the recipe with the rotation term of the pose loss weighed 3 times, not 10"),
    # The pose terms are nearly the whole training loss at the original's 0.02 (the focal and box terms a
    # few percent of it at the end of a 30-minute run), and they drive the layers the heads share
    # (python benchmark.py gradients): weighed less, the detection terms, whose features read where the
    # object is and how large it appears, shape those layers more.
    "transformation_weight_0.005": dict(flags=["--transformation-weight", "0.005"], paper=None,
                                        what="the recipe with the transformation (pose) loss weighed 0.005 "
                                             "instead of the original's 0.02"),
    # Between neighbouring evaluations held-out ADD(-S) moves by up to 0.035 (docs/RESULTS.md): the
    # weights of one step are noisy. The moving average of the trained weights is evaluated instead.
    "ema": dict(flags=["--ema", "0.998"], paper=None,
                what="the recipe, evaluated and saved with the moving average of its trained weights "
                     "(momentum 0.998, about the last 500 steps)"),
    # At 256 px the far objects' depth is read from a span a few pixels wide (docs/RESULTS.md); 384 px
    # helped the depth at twice the step's cost. The network is fully convolutional: trained on 256 px
    # windows of the 512 px input it steps at the 256 px cost and is evaluated on the whole 512 px input.
    "crop_512": dict(flags=["--train-crop", "256"], image_size=512, paper=None,
                     what="the recipe trained on 256 px windows of the 512 px input, each holding the object, "
                          "and evaluated at 512 px"),
    "no_6dof": dict(flags=["--loss-points", "mesh", "--no-6dof-augmentation"], paper=None,
                    what="the recipe without 6DoF augmentation"),
    # The recipe's errors on its training images are nearly its held-out ones (docs/RESULTS.md): does the
    # augmentation's widening of the data (its zoom of 0.7-1.3 stretches the depths to read from 400-1200 mm
    # to 310-1710 mm) cost more fit than it buys generalisation?
    "cube_no_6dof": dict(flags=["--no-6dof-augmentation"], paper=None,
                         what="the recipe without the 6DoF augmentation (no zoom, no in-plane turn), cube corners"),
    # The same question of the backbone's stochastic depth (the original's 0.2, set for ImageNet training over
    # hundreds of epochs), which drops residual branches in every step of a run this short.
    "drop_connect_0": dict(flags=["--drop-connect-rate", "0"], paper=None,
                           what="the recipe without the backbone's stochastic depth (--drop-connect-rate 0)"),
    "cube": dict(flags=["--loss-points", "cube"], paper=0.91,
                 what="the recipe, the 8 cube corners in the loss (ePose; the same run as base, under "
                      "the paper's name)"),
    "swapped": dict(flags=["--loss-points", "cube", "--loss-model-from", str(PARTNER[1])], paper=0.83,
                    data="swapped", what=f"the bunny trained with the {PARTNER[0]}'s cube corners in the loss"),
    "scale": dict(flags=SCALE, paper=0.83, what="the recipe with ePose's scale subnet (learned size)"),
    # In the shared point term a smaller object sits nearer to all target points while the rotation is
    # off, for an asymmetric object too: the size's own term at the true pose has its minimum at the size.
    "scale_apart": dict(flags=SCALE + ["--scale-loss", "apart"], paper=None,
                        what="as scale, the point loss at the true size and the size its own point loss at the "
                             "true pose"),
    # The paper's fix of a collapsing size, on the bunny, where the linear output collapses too.
    "scale_exp_offset_bunny": dict(flags=SCALE + ["--scale-activation", "exp_offset"], paper=None,
                                   what="as scale with scale = exp(raw) + 0.2"),
    "scale_linear": dict(flags=ONE_CLASS + ["--scale-activation", "linear"], paper=0.06, data="occlusion",
                         what="Occlusion scene, one class, scale = raw output (ePose), symmetric objects in"),
    "scale_exp_offset": dict(flags=ONE_CLASS + ["--scale-activation", "exp_offset"], paper=None,
                             data="occlusion", what="as scale_linear with scale = exp(raw) + 0.2"),
    "scale_exp_offset_volume": dict(
        flags=ONE_CLASS + ["--scale-activation", "exp_offset", "--symmetric-loss", "add_s_volume"], paper=None,
        data="occlusion", what="as scale_exp_offset with the per-axis extent term on symmetric objects"),
    "scale_linear_apart": dict(flags=ONE_CLASS + ["--scale-activation", "linear", "--scale-loss", "apart"],
                               paper=None, data="occlusion",
                               what="as scale_linear with the size's own point loss at the true pose"),
    "no_symmetric": dict(flags=ONE_CLASS + ["--scale-activation", "linear"], paper=0.13, data="occlusion",
                         subcommand=["--object-ids", *ASYMMETRIC_OCCLUSION_IDS],
                         what="as scale_linear with the symmetric objects left out"),
    # Is it the clutter? The base recipe on a scene without distractors, occluders or truncation.
    "clean": dict(flags=["--loss-points", "mesh"], paper=None, data="clean",
                  what="the recipe on the bunny alone in each image: no distractors or occluders, never truncated"),
    # Can the network fit the rotation at all? 16 training images, no 6DoF augmentation, scored
    # on the same 16 images: a check of the pipeline, not a held-out figure.
    "memorize": dict(flags=["--loss-points", "mesh", "--no-6dof-augmentation"], paper=None,
                     data="memorize", steps_per_epoch=50, epochs=14,
                     what=f"the recipe on {MEMORIZE_IMAGES} training images, scored on the same images"),
    "memorize_joint": dict(flags=["--loss-points", "mesh", "--no-6dof-augmentation", "--pose-loss", "joint"],
                           paper=None, data="memorize", steps_per_epoch=50, epochs=14,
                           what="as memorize with the original's joint pose loss"),
    "original": dict(flags=["--loss-points", "mesh"], paper=None, recipe=False,
                     what="the original's optimisation (Adam 1e-4, frozen BatchNorm, plateau) at this protocol"),
}
PROBE_STEPS = 8


def dataset(out: pathlib.Path, protocol: dict, seed: int, kind: str = "linemod") -> pathlib.Path:
    """The dataset of a variant (``kind`` as its ``data``), rendered once into ``out/data``."""
    from generators import synthetic

    if kind == "swapped":
        return with_partner_model(dataset(out, protocol, seed), out / "data")
    if kind == "memorize":
        return first_images_view(dataset(out, protocol, seed), out / "data", MEMORIZE_IMAGES)
    if kind == "occlusion":
        spec = synthetic.DatasetSpec(scene="occlusion", num_images=protocol["occlusion_images"], seed=seed)
        path = out / "data" / f"occlusion_{protocol['occlusion_images']}_seed{seed}"
    else:
        clean = kind == "clean"
        params = synthetic.SceneParams(**CLEAN_SCENE) if clean else synthetic.SceneParams()
        spec = synthetic.DatasetSpec(scene="linemod", objects=synthetic.select_objects([OBJECT[0]]),
                                     num_images=protocol["num_images"], seed=seed, params=params,
                                     train_fraction=protocol.get("train_fraction", TRAIN_FRACTION))
        path = out / "data" / f"linemod_{OBJECT[0]}{'_clean' if clean else ''}_{protocol['num_images']}_seed{seed}"
    if synthetic.read_info(path) != spec.describe():
        synthetic.generate_dataset(path, spec, overwrite=path.exists())
    return path


def with_partner_model(data: pathlib.Path, parent: pathlib.Path) -> pathlib.Path:
    """A view of ``data`` whose models/ also hold PARTNER's mesh and models_info entry.

    The images are the base variant's (``data/`` is a link to them), so that the swapped
    variant differs from ``cube`` only in the loss points.
    """
    from epose.core import meshes
    from generators import synthetic
    from generators.synthetic.objects import prepare_object
    from generators.synthetic.writer import write_models

    view = parent / f"{data.name}_with_{PARTNER[0]}_model"
    if (view / "models" / f"obj_{PARTNER[1]:02d}.ply").is_file():
        return view
    shutil.rmtree(view, ignore_errors=True)
    (view / "models").mkdir(parents=True)
    (view / "data").symlink_to((data / "data").resolve(), target_is_directory=True)
    with tempfile.TemporaryDirectory(prefix="bench-learning-partner-") as work:
        partner = prepare_object(synthetic.select_objects([PARTNER[0]])[0], pathlib.Path(work))
        write_models(pathlib.Path(work), [partner])
        infos = meshes.read_yaml(data / "models" / "models_info.yml", "models info file")
        infos.update(meshes.read_yaml(pathlib.Path(work) / "models" / "models_info.yml", "models info file"))
        for ply in (data / "models").glob("obj_*.ply"):
            shutil.copy(ply, view / "models" / ply.name)
        shutil.copy(pathlib.Path(work) / "models" / f"obj_{PARTNER[1]:02d}.ply", view / "models")
        meshes.write_models_info(view / "models" / "models_info.yml", infos)
    return view


def first_images_view(data: pathlib.Path, parent: pathlib.Path, count: int) -> pathlib.Path:
    """A view of ``data`` whose train and test splits are both the first ``count`` training images.

    Everything else (images, masks, poses, models) is a link to ``data``'s.
    """
    scene = f"{OBJECT[1]:02d}"
    view = parent / f"{data.name}_first_{count}"
    ids = (data / "data" / scene / "train.txt").read_text().split()[:count]
    if (view / "data" / scene / "test.txt").is_file() and \
            (view / "data" / scene / "test.txt").read_text().split() == ids:
        return view
    shutil.rmtree(view, ignore_errors=True)
    (view / "data" / scene).mkdir(parents=True)
    for name in ("rgb", "mask", "depth", "gt.yml", "info.yml"):
        source = data / "data" / scene / name
        if source.exists():
            (view / "data" / scene / name).symlink_to(source.resolve())
    (view / "models").symlink_to((data / "models").resolve(), target_is_directory=True)
    shutil.copy(data / "synthetic_info.yml", view / "synthetic_info.yml")
    for split in ("train.txt", "test.txt"):
        (view / "data" / scene / split).write_text("\n".join(ids) + "\n")
    return view


def _finite(value, digits=None):
    """A float (rounded to ``digits`` if given), or None for a missing or undefined (NaN) figure."""
    if value is None or not math.isfinite(float(value)):
        return None
    return float(value) if digits is None else round(float(value), digits)


def _dataset_argv(variant: dict, data) -> list:
    """The dataset subcommand of a variant's ``train.py`` command."""
    if variant.get("data") == "occlusion":
        return ["occlusion", str(data), *variant.get("subcommand", [])]
    return ["linemod", str(data), "--object-id", str(OBJECT[1]), *variant.get("subcommand", [])]


def run_name(name: str, recipe: str) -> str:
    """The name of a variant's run and its figures in ``learning.json``: the variant's, with the recipe's
    when it is not the current one."""
    return name if recipe == "current" else f"{name}_{recipe}"


def recipe_argv(variant: dict, recipe: str = "current") -> list:
    """The ``recipe``'s flags for a variant: none with ``recipe=False``; otherwise the
    ``recipe_values`` beside the options the variant sets itself, but for the protocol's and those
    the recipe leaves at their defaults."""
    if not variant.get("recipe", True):
        return []
    flags = variant["flags"]
    given = {}
    for name in BUILT_IN_RECIPE:
        option = "--" + name.replace("_", "-")
        if option in flags:
            index = flags.index(option) + 1
            given[name] = flags[index] if index < len(flags) and not flags[index].startswith("--") else True
    return recipe_flags(exclude=PROTOCOL_OPTIONS + RECIPES[recipe], given=given)


def _argv(variant, protocol, data, seed, epochs, steps, run_dir, extra=(), recipe="current"):
    # A variant's own input size (its training windows then keep the protocol's step cost) wins over the protocol's.
    size = variant.get("image_size", protocol["image_size"])
    return (["--phi", "0", "--image-size", str(size), "--batch-size", str(protocol["batch_size"]),
             "--seed", str(seed), "--epochs", str(epochs), "--steps", str(steps), "--snapshot-path", str(run_dir),
             "--tensorboard-dir", "", "--workers", "1"]
            + recipe_argv(variant, recipe) + variant["flags"] + list(extra) + _dataset_argv(variant, data))


def step_seconds(variant, protocol, data, seed, recipe="current") -> float:
    """Median seconds of a training step of this variant, after its first (traced) steps.

    The probe is set up as a run of ``TRACE_FIRST_MIN_STEPS`` steps, so that it
    runs the graph a real run runs, and stops after ``PROBE_STEPS``.
    """
    from benchmarks.learning_clock import Clock
    from epose.apps.training.run import TRACE_FIRST_MIN_STEPS, train

    clock = Clock(max_steps=PROBE_STEPS)
    with tempfile.TemporaryDirectory(prefix="bench-learning-probe-") as work:
        argv = _argv(variant, protocol, data, seed, 1, max(PROBE_STEPS, TRACE_FIRST_MIN_STEPS), work,
                     ["--no-evaluation", "--no-snapshots"], recipe)
        train(argv, extra_callbacks=[clock])
    return statistics.median(clock.step_s[2:])


def training_images(data: pathlib.Path, variant: dict) -> int:
    """Images in the training split of the variant's folder (the object's, or Occlusion's 02)."""
    folder = 2 if variant.get("data") == "occlusion" else OBJECT[1]
    return len((data / "data" / f"{folder:02d}" / "train.txt").read_text().split())


def training_images_of(protocol, variant) -> int:
    """Images the variant's training split will hold under ``protocol``, before its data exist."""
    if variant.get("data") == "occlusion":
        return train_count(protocol["occlusion_images"], TRAIN_FRACTION)
    if variant.get("data") == "memorize":
        return MEMORIZE_IMAGES
    return train_count(protocol["num_images"], protocol.get("train_fraction", TRAIN_FRACTION))


def _figures(logs, clock, minutes) -> dict:
    def value(key):
        return _finite(logs.get(key))

    return {"ADD(-S)": value("ADD(-S)"), "ADD": value("ADD"), "ADD-S": value("ADD-S"), "mAP": value("mAP"),
            "translation_error_mm": value("mean_translation_error"),
            "rotation_error_deg": value("mean_rotation_error"),
            # Size figures exist only with a predicted scale, each volume ratio only with objects of its group.
            "size_error_percent": value("mean_size_error_percent"),
            "volume_ratio_symmetric": value("mean_volume_ratio_symmetric"),
            "volume_ratio_asymmetric": value("mean_volume_ratio_asymmetric"),
            # Medians beside the means: a few outsized instances lift a mean over a collapse of most.
            "volume_ratio_symmetric_median": value("median_volume_ratio_symmetric"),
            "volume_ratio_asymmetric_median": value("median_volume_ratio_asymmetric"),
            "steps": clock.steps, "minutes": round(clock.train_s / 60.0, 2), "budget_minutes": minutes,
            "curve": [point[:2] for point in clock.curve], "curve_minutes": [point[2] for point in clock.curve],
            # The pose errors of the matched detections at each evaluation (None: no match).
            "curve_rotation_error_deg": [_finite(point[3], 3) for point in clock.curve],
            "curve_translation_error_mm": [_finite(point[4], 3) for point in clock.curve],
            # The size figures at each evaluation (None without a predicted scale).
            "curve_size_error_percent": [_finite(point[5], 3) for point in clock.curve],
            "curve_volume_ratio_asymmetric_median": [_finite(point[6], 6) for point in clock.curve],
            "curve_volume_ratio_symmetric_median": [_finite(point[7], 6) for point in clock.curve]}


def schedule(variant, train_images, batch_size, total_steps):
    """(epochs, steps per epoch) of a run of at least ``total_steps`` steps, rounded up to whole epochs:
    one pass over the ``train_images`` an epoch, at most ``EPOCH_STEPS`` steps. A variant with its own
    length keeps it (``--minutes`` then only caps it)."""
    steps_per_epoch = variant.get("steps_per_epoch") or min(EPOCH_STEPS, train_images // batch_size)
    total = max(total_steps, steps_per_epoch)
    return variant.get("epochs") or max(1, math.ceil(total / steps_per_epoch)), steps_per_epoch


def run_variant(name, protocol, seed, minutes, out, steps=None, recipe="current") -> dict:
    """Renders the variant's data if needed, sets the schedule's length, trains for the budget,
    returns the held-out figures.

    ``steps``: the schedule's length in steps (rounded up to whole epochs); None: as many as a
    probe of the step time says fit in ``minutes``. A fixed length makes a run repeat the same
    schedule on any machine and under any load; the budget still stops it.
    """
    variant = VARIANTS[name]
    data = dataset(out, protocol, seed, variant.get("data", "linemod"))
    probe = None
    if steps is None:
        probe = step_seconds(variant, protocol, data, seed, recipe)
        gc.collect()
        import keras

        keras.backend.clear_session()
    epochs, steps_per_epoch = schedule(variant, training_images(data, variant), protocol["batch_size"],
                                       steps if steps is not None else int(minutes * 60.0 / probe))
    extra = []
    if "cosine" in recipe_argv(variant, recipe) + variant["flags"]:
        extra = ["--warmup-steps", str(warmup_steps(epochs, steps_per_epoch))]
    run_dir = out / "runs" / run_name(name, recipe)
    # A rerun of a variant replaces its earlier run (the benchmark owns its output folder).
    shutil.rmtree(run_dir, ignore_errors=True)
    argv = _argv(variant, protocol, data, seed, epochs, steps_per_epoch, run_dir, extra, recipe)
    length = f"step {probe:.2f} s" if probe is not None else f"--steps {steps}"
    print(f"[{name}] {length} -> {epochs} epochs x {steps_per_epoch} steps: "
          f"{shlex.join(['python', 'train.py', *argv])}", flush=True)
    from benchmarks.learning_clock import Clock
    from epose.apps.training.run import train

    clock = Clock(budget_s=minutes * 60.0)
    result = train(argv, extra_callbacks=[clock])
    figures = _figures(clock.last_logs, clock, minutes)
    figures.update(command=shlex.join(["python", "train.py", *argv]),
                   probe_step_seconds=None if probe is None else round(probe, 3), planned_steps=epochs * steps_per_epoch,
                   paper_ADD_S=variant["paper"], what=variant["what"], exit_code=result.exit_code,
                   data=variant.get("data", "linemod"))
    return figures


def plot_title(results: dict) -> str:
    """The plot's title, naming the data the variants of ``results`` trained on (their figures' ``data``;
    a report written before that key has the bunny's)."""
    occlusion = {figures.get("data") == "occlusion" for figures in results.values()}
    if occlusion == {True}:
        return "Learning from scratch on the synthetic Occlusion scene"
    if occlusion == {False}:
        return f"Learning from scratch on the synthetic {OBJECT[0]}"
    return "Learning from scratch on synthetic data"


def plot(results: dict, path: pathlib.Path) -> None:
    """The learning curves (held-out ADD(-S) against training steps) as a PNG."""
    plot_learning_curves({name: figures["curve"] for name, figures in results.items()}, path,
                         title=plot_title(results))


def volume_ratio_curves(results: dict) -> dict:
    """{"NAME, asymmetric" / "NAME, symmetric": [[step, median volume ratio], ...]} of the variants whose
    figures have such a curve; evaluations without a ratio are left out."""
    curves = {}
    for name, figures in results.items():
        steps = [point[0] for point in figures.get("curve", [])]
        for group in ("asymmetric", "symmetric"):
            values = figures.get(f"curve_volume_ratio_{group}_median") or []
            points = [[step, value] for step, value in zip(steps, values) if value is not None]
            if points:
                curves[f"{name}, {group}"] = points
    return curves


def plot_volume_ratios(results: dict, path: pathlib.Path):
    """The median predicted / true volume of the held-out instances against training steps, on a log scale
    (a collapse spans orders of magnitude), as a PNG; returns its path, or None (nothing written) where no
    variant of ``results`` learns the size."""
    curves = volume_ratio_curves(results)
    if not curves:
        return None
    return plot_learning_curves(curves, path, title=plot_title(results),
                                y_label="median predicted / true volume, held out", y_limits=None, y_log=True)


def held_out_images(protocol) -> int:
    """The held-out images of a protocol's bunny data: those of its num_images the split does not train on."""
    return protocol["num_images"] - training_images_of(protocol, VARIANTS["base"])


def with_images(protocol, images):
    """``protocol`` rendering ``images`` bunny images, as many held out as before (None: unchanged)."""
    if images is None or images == protocol["num_images"]:
        return protocol
    return dict(protocol, num_images=images, train_fraction=1 - held_out_images(protocol) / images)


def protocol_name(args) -> str:
    """The ``PROTOCOLS`` key of parsed options: ``"full"`` with ``--full``, else ``"cpu"``."""
    return "full" if args.full else "cpu"


def protocol_of(args) -> dict:
    """The protocol of parsed options: ``PROTOCOLS``' cpu or full one, named, with ``--images``,
    ``--image-size`` and ``--batch-size`` applied."""
    name = protocol_name(args)
    protocol = dict(with_images(PROTOCOLS[name], args.images), name=name)
    if args.image_size is not None:
        protocol["image_size"] = args.image_size
    if args.batch_size is not None:
        protocol["batch_size"] = args.batch_size
    return protocol


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="python benchmark.py learning", description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="training budget per variant (default 30)")
    parser.add_argument("--variant", action="append", choices=sorted(VARIANTS), default=None,
                        help="variant to run (repeatable; default: base)")
    parser.add_argument("--out", default="benchmark_results/learning", help="output folder")
    parser.add_argument("--full", action="store_true", help="the 512 px protocol (for a GPU)")
    parser.add_argument("--recipe", choices=sorted(RECIPES), default="current",
                        help="train.py's from-scratch recipe (current), or it with the original's full-circle "
                             "in-plane turn and the rotation weighed 1 (full_circle: the figures measured before "
                             "the fourth session of 2026-12-21)")
    parser.add_argument("--images", type=int, default=None, metavar="N",
                        help="images of the bunny to render (default 1000, 2000 with --full); the held-out "
                             "images stay as many (200, 400 with --full), the others train")
    parser.add_argument("--image-size", type=int, default=None, metavar="PX",
                        help="side of the network input, a multiple of 128 (default 256, 512 with --full); the "
                             "data are the same images at any size")
    parser.add_argument("--batch-size", type=int, default=None, metavar="N",
                        help="images a training step (default 4, 8 with --full); an epoch stays one pass over the "
                             "training images, at most 200 steps")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data, the weights and the order")
    parser.add_argument("--steps", type=int, default=None,
                        help="length of the learning-rate schedule in steps (whole epochs); default: what a probe "
                             "of the step time says fits in --minutes, which then still caps the run")
    args = parser.parse_args(argv)
    if not args.minutes > 0:
        parser.error(f"--minutes must be > 0, got {args.minutes}")
    if args.steps is not None and args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    if args.batch_size is not None and args.batch_size < 1:
        parser.error(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.image_size is not None and (args.image_size < 128 or args.image_size % 128):
        parser.error(f"--image-size must be a multiple of 128 (for example 384), got {args.image_size}")
    held_out = held_out_images(PROTOCOLS[protocol_name(args)])
    if args.images is not None and args.images <= held_out:
        parser.error(f"--images must be more than the {held_out} held-out images, got {args.images}")
    if args.batch_size is not None:
        # Checked before any rendering: an epoch is one pass, so a step cannot take more than the split.
        protocol = protocol_of(args)
        fewest = min(training_images_of(protocol, VARIANTS[name]) for name in args.variant or ["base"])
        if args.batch_size > fewest:
            parser.error(f"--batch-size {args.batch_size} is more than the {fewest} training images of the chosen "
                         f"variants' data; give at most {fewest}")
    # Checked first: a run takes half an hour, and a folder found bad after it would lose its figures.
    check_output_folder(args.out, "--out")
    check_output_file(os.path.join(args.out, "learning.json"), "--out", "learning.json")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    protocol = protocol_of(args)
    report_path = out / "learning.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {"variants": {}}
    for name in args.variant or ["base"]:
        key = run_name(name, args.recipe)
        report["variants"][key] = dict(
            run_variant(name, protocol, args.seed, args.minutes, out, args.steps, args.recipe),
            recipe=args.recipe, protocol=protocol, seed=args.seed, cpus=os.cpu_count())
        write_atomically(report_path, json.dumps(report, indent=2))  # a kill keeps the earlier variants
        plot(report["variants"], out / "learning.png")
        plot_volume_ratios(report["variants"], out / "learning_volume_ratio.png")
        figures = report["variants"][key]
        print(f"[{key}] held-out ADD(-S) {figures['ADD(-S)']} after {figures['steps']} steps "
              f"({figures['minutes']} min); written {report_path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
