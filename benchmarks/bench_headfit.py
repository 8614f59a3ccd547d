"""Can a rotation head learn the rotation from a run's features? A fresh head fitted on them, frozen.

For a train.py run (``--weights RUN``), every training and held-out image
with one object is passed once through the model at ``--at`` and the five
BiFPN levels that the rotation head reads are kept. A new rotation head of
the run's configuration, with fresh random weights (``--seed``), is then
trained on these frozen features alone: the run's pose loss at the true
translation (and the true scale), which leaves only its rotation term; Adam
at the constant rate ``--lr`` with the run's clipnorm; ``--batch`` images a
step drawn at random; ``--steps`` steps. Every ``--every`` steps its rotation
error (degrees) is scored on both splits, as ``benchmark.py probe`` scores
the run's own head: its prediction averaged over the object's positive
anchors, projected to the nearest rotation. The run's own head is scored on
the same images.

``--augment`` takes each training image once through the run's 6DoF
augmentation (one seeded draw per image) before its features are read; the
held-out images are never augmented. A fresh head that learns on frozen
features where the run's head did not says that the joint training kept it
from learning, not what its inputs hold.

    python benchmark.py headfit --weights RUN [--at best|last|init] [--augment] [--steps 1000] [--batch 8]
        [--lr 1e-3] [--every 250] [--seed 0] [--json headfit.json]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.bench_probe import head_errors
from benchmarks.run_diagnostics import (add_run_options, check_run, load_run, mean_rotation, run_losses,
                                        single_object_images, write_results)


def _parser():
    parser = argparse.ArgumentParser(prog="python benchmark.py headfit", description=__doc__.split("\n\n")[0])
    add_run_options(parser, "headfit.json")
    parser.add_argument("--augment", action="store_true",
                        help="read the training images' features after the run's 6DoF augmentation (one draw each)")
    parser.add_argument("--steps", type=int, default=1000, help="training steps of the fresh head (1000)")
    parser.add_argument("--batch", type=int, default=8, help="images a step (8)")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam's constant learning rate (1e-3)")
    parser.add_argument("--every", type=int, default=250, help="score both splits every this many steps (250)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the head's weights, the batches and the augmentation (0)")
    return parser


class FrozenSet:
    """The frozen head inputs and the pose targets of one split.

    Attributes:
        levels: list of 5 float16 arrays (N, H_l, W_l, C): the BiFPN levels P3..P7.
        positives: list of N int arrays: each image's positive anchors (indices into the A anchors).
        rows: list of N float32 arrays (P_n, T + 3): their transformation targets.
        rotations: float64 (N, 3, 3): each image's true rotation.
        run_head: float64 (N, 3, 3): the run's own head, averaged over the positive anchors
            (NaN where an image has none).
        anchors: int. Anchors per image (A); width: int. Target channels (T + 3).
    """

    def __init__(self, levels, positives, rows, rotations, run_head, anchors, width):
        self.levels, self.positives, self.rows = levels, positives, rows
        self.rotations, self.run_head = rotations, run_head
        self.anchors, self.width = int(anchors), int(width)

    def __len__(self):
        return len(self.positives)

    def batch(self, indices):
        """(levels: 5 float32 arrays (B, ...), y_true: float32 (B, A, T + 3)) of the images ``indices``.

        Anchors other than the positive ones get state 0, which the pose loss leaves out.
        """
        targets = np.zeros((len(indices), self.anchors, self.width), np.float32)
        for n, index in enumerate(indices):
            targets[n, self.positives[index]] = self.rows[index]
        return [level[indices].astype(np.float32) for level in self.levels], targets


def collect(model, generator, num_rotation_parameters, augment_seed=None) -> FrozenSet:
    """The head inputs and targets of every image of ``generator`` with exactly one object.

    ``augment_seed``: as ``run_diagnostics.single_object_images`` takes it.
    """
    levels, positives, rows, rotations, run_head = [[] for _ in range(5)], [], [], [], []
    anchors = width = None
    for pyramid, images in single_object_images(model, generator, num_rotation_parameters, augment_seed):
        for k, level in enumerate(pyramid):
            levels[k].append(np.asarray(level).astype(np.float16))
        for image in images:
            anchors, width = image["targets"].shape
            positives.append(image["positive"])
            rows.append(image["targets"][image["positive"]].astype(np.float32))
            rotations.append(image["rotation"])
            run_head.append(image["run_head"])
    if not positives:
        raise ValueError("no image of this split shows exactly one object, so there is nothing to fit the head on")
    return FrozenSet([np.concatenate(level) for level in levels], positives, rows, np.array(rotations),
                     np.array(run_head), anchors, width)


def head_rotations(head, frozen: FrozenSet, num_rotation_parameters, chunk=16):
    """(N, 3, 3): ``head``'s rotation of each image of ``frozen``, averaged over its positive anchors."""
    import tensorflow as tf

    from efficientpose.rotations import rotation_matrix

    per_image = []
    for first in range(0, len(frozen), chunk):
        indices = np.arange(first, min(first + chunk, len(frozen)))
        levels, _ = frozen.batch(indices)
        output = tf.concat(head(levels), axis=1).numpy()
        for n, index in enumerate(indices):
            per_image.append(mean_rotation(np.asarray(rotation_matrix(output[n][frozen.positives[index]],
                                                                      num_rotation_parameters))))
    return np.array(per_image)


def fit_head(head, loss, given, train: FrozenSet, test: FrozenSet, num_rotation_parameters, steps, batch, lr,
             every, seed, clipnorm=None):
    """Trains ``head`` on ``train`` with ``loss`` at the true translation; returns its curve.

    Args:
        head: an ``efficientpose.heads.Head`` (the rotation head), trained in place.
        loss: the run's ``TransformationLoss``.
        given: list of slices of the targets' last axis that follow the head's rotation in the
            prediction given to ``loss``: the true scale (with a scale subnet), then the true translation.
        train, test: ``FrozenSet``.
        steps, batch, every, seed: ints; lr: float (constant); clipnorm: float or None.

    Returns:
        list of [step, mean training loss since the row before (mm; None at step 0), rotation error on
        train, on test (degrees)], step 0 first.
    """
    import keras
    import tensorflow as tf

    optimizer = keras.optimizers.Adam(lr, clipnorm=clipnorm)

    def pose_loss(levels, y_true):
        rotation = tf.concat(head(levels), axis=1)
        y_pred = tf.concat([rotation] + [y_true[..., part] for part in given], axis=-1)
        return loss(y_true, y_pred)

    @tf.function
    def step(levels, y_true):
        with tf.GradientTape() as tape:
            value = pose_loss(levels, y_true)
        gradients = tape.gradient(value, head.trainable_variables)
        optimizer.apply_gradients(zip(gradients, head.trainable_variables))
        return value

    def errors():
        return [head_errors(head_rotations(head, split, num_rotation_parameters), split.rotations)[0]
                for split in (train, test)]

    rng = np.random.default_rng(seed)
    curve, recent = [[0, None, *errors()]], []  # no training loss before the first step
    for index in range(1, steps + 1):
        levels, y_true = train.batch(rng.choice(len(train), size=min(batch, len(train)), replace=False))
        recent.append(float(step(levels, tf.constant(y_true))))
        if index % every == 0 or index == steps:
            curve.append([index, float(np.mean(recent)), *errors()])
            recent = []
    return curve


def run(argv=None) -> dict:
    """The figures as a dict; raises ``BadInput`` for bad input."""
    from epose.apps.runs import BadInput
    from epose.core.cli import check_output_file

    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    for name in ("steps", "batch", "every"):
        if getattr(args, name) < 1:
            raise BadInput(f"--{name} must be >= 1, got {getattr(args, name)}")
    if not (np.isfinite(args.lr) and args.lr > 0):
        raise BadInput(f"--lr must be a finite number > 0, got {args.lr}")
    check_run(args.weights)
    if args.json is not None:
        check_output_file(args.json, "--json", "headfit.json")

    import keras

    from efficientpose.heads import Head
    from efficientpose.losses import transformation_target_layout
    from efficientpose.model import ORIGINAL_CLIPNORM
    from epose.apps.training.run import create_generators
    from epose.core.config import ROTATION_PARAMETERS

    train_args, model = load_run(args.weights, args.at)
    rotation_parameters = ROTATION_PARAMETERS[train_args.rotation]
    generators = create_generators(train_args, augment=args.augment)
    try:
        train = collect(model, generators["train"], rotation_parameters,
                        augment_seed=args.seed if args.augment else None)
        test = collect(model, generators["validation"], rotation_parameters)
    except ValueError as error:  # a dataset with several objects in every image, such as Occlusion
        raise BadInput(f"--weights {args.weights}: {error}; headfit scores runs on one object an image") from None
    loss = run_losses(train_args, generators["train"])["transformation"]

    keras.utils.set_random_seed(args.seed)
    head = Head.from_config(model.get_layer("rotation_net").get_config())
    layout = transformation_target_layout(train_args.scale_subnet)
    given = ([layout["scale"]] if train_args.scale_subnet else []) + [layout["translation"]]
    curve = fit_head(head, loss, given, train, test,
                     rotation_parameters, args.steps, args.batch, args.lr, args.every, args.seed,
                     clipnorm=ORIGINAL_CLIPNORM)
    return {"weights": str(args.weights), "at": args.at, "augment": args.augment, "steps": args.steps,
            "batch": args.batch, "lr": args.lr, "seed": args.seed, "train_images": len(train),
            "test_images": len(test),
            "rotation_error_deg": {"fresh_head_train": curve[-1][2], "fresh_head_test": curve[-1][3],
                                   "run_head_train": head_errors(train.run_head, train.rotations)[0],
                                   "run_head_test": head_errors(test.run_head, test.rotations)[0]},
            "curve": curve, "curve_columns": ["step", "training loss (mm)", "train (deg)", "held out (deg)"],
            "json": args.json}


def main(argv=None):
    """Prints the curve and writes the JSON; returns 0 (bad input raises ``BadInput``: exit 2 in benchmark.py)."""
    results = run(argv)
    errors = results["rotation_error_deg"]
    print(f"{results['weights']} ({results['at']}{', augmented' if results['augment'] else ''}): a fresh rotation "
          f"head on the frozen features of {results['train_images']} training / {results['test_images']} held-out "
          f"images, {results['steps']} steps of {results['batch']}, lr {results['lr']:g}")
    print(f"{'step':>6}{'loss (mm)':>12}{'train (deg)':>13}{'held out (deg)':>16}")
    for step, value, train, test in results["curve"]:
        print(f"{step:>6}{'' if value is None else f'{value:.2f}':>12}{train:>13.1f}{test:>16.1f}")
    print(f"the run's own head: {errors['run_head_train']:.1f} deg on the training images, "
          f"{errors['run_head_test']:.1f} held out")
    write_results(results, results.pop("json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
