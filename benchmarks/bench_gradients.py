"""Which loss drives the layers the heads share: the gradient of each loss term on them.

For a train.py run (``--weights RUN``), on ``--batches`` batches of its own
training data (augmented as in training, seeded), the training loss is split
into four terms, each weighted as in training:

* ``classification`` (focal) and ``box`` (smooth L1);
* ``rotation``: the pose loss with the true translation in place of the
  predicted one (with the scale subnet, the scale is part of it);
* ``translation``: the rest of the pose loss.

For each term it prints and writes the median over batches of the term and
of the norm of its gradient on the shared layers (the backbone and the
BiFPN: every weight outside ``box_net``, ``class_net``, ``rotation_net``,
``translation_net`` and ``scaling_net``), and that norm's share of the sum.
``--at init`` takes the run's model with fresh random weights (the start of
training, seeded by the run's ``--seed``) instead of its best checkpoint.

    python benchmark.py gradients --weights RUN [--at best|last|init] [--batches 8] [--json gradients.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys

from benchmarks.run_diagnostics import add_run_options, check_run, load_run, run_losses, write_results

HEADS = ("box_net", "class_net", "rotation_net", "translation_net", "scaling_net")
TERMS = ("classification", "box", "rotation", "translation")


def pose_loss_parts(loss, y_true, y_pred, translation):
    """(rotation part, translation part) of the pose loss ``loss(y_true, y_pred)``.

    The rotation part is the loss with the predicted translation replaced by the
    true one; the translation part is what is left. Both are scalars, in the
    loss's units (mm), and they sum to the loss.

    Args:
        loss: an ``efficientpose.losses.TransformationLoss``.
        y_true: (B, A, T + 3) targets; y_pred: (B, A, W) predictions.
        translation: dict with slices ``"true"`` and ``"pred"``: where the
            translation (3 values, mm) sits in ``y_true`` and ``y_pred``.
    """
    import tensorflow as tf

    whole = loss(y_true, y_pred)
    start, stop = translation["pred"].start, translation["pred"].stop
    true_translation = tf.cast(y_true[..., translation["true"]], y_pred.dtype)
    at_true = tf.concat([y_pred[..., :start], true_translation, y_pred[..., stop:]], axis=-1)
    rotation = loss(y_true, at_true)
    return rotation, whole - rotation


def _parser():
    parser = argparse.ArgumentParser(prog="python benchmark.py gradients", description=__doc__.split("\n\n")[0])
    add_run_options(parser, "gradients.json")
    parser.add_argument("--batches", type=int, default=8, help="training batches to take the median over (8)")
    return parser


def run(argv=None) -> dict:
    """The figures as a dict (``terms``: {term: {loss, shared_gradient_norm, share}}); raises BadInput."""
    from epose.core.cli import check_output_file
    from epose.apps.runs import BadInput

    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.batches < 1:
        raise BadInput(f"--batches must be >= 1, got {args.batches}")
    check_run(args.weights)
    if args.json is not None:
        check_output_file(args.json, "--json", "gradients.json")

    import numpy as np
    import tensorflow as tf

    from efficientpose.losses import transformation_target_layout, transformation_width
    from epose.apps.training.run import create_generators
    from epose.core.config import DEFAULT_LOSS_WEIGHTS, ROTATION_PARAMETERS

    train_args, model = load_run(args.weights, args.at)
    generator = create_generators(train_args)["train"]
    rotation_parameters = ROTATION_PARAMETERS[train_args.rotation]
    losses = run_losses(train_args, generator)
    weights = dict(DEFAULT_LOSS_WEIGHTS, transformation=train_args.transformation_weight)
    width = transformation_width(train_args.scale_subnet, rotation_parameters)
    translation = {"true": transformation_target_layout(train_args.scale_subnet)["translation"],
                   "pred": slice(width - 3, width)}
    shared = [v for v in model.trainable_variables if not any(head in v.path for head in HEADS)]

    figures = {term: {"loss": [], "norm": []} for term in TERMS}
    for index in range(min(args.batches, len(generator))):
        inputs, targets = generator[index]
        with tf.GradientTape(persistent=True) as tape:
            outputs = dict(zip(model.output_names, model(inputs, training=True)))
            rotation, rest = pose_loss_parts(losses["transformation"], targets["transformation"],
                                             outputs["transformation"], translation)
            terms = {"classification": weights["classification"] * losses["classification"](
                         targets["classification"], outputs["classification"]),
                     "box": weights["regression"] * losses["regression"](targets["regression"],
                                                                         outputs["regression"]),
                     "rotation": weights["transformation"] * rotation,
                     "translation": weights["transformation"] * rest}
        for term, value in terms.items():
            gradients = [g for g in tape.gradient(value, shared) if g is not None]
            figures[term]["loss"].append(float(value))
            figures[term]["norm"].append(float(np.sqrt(sum(float(tf.reduce_sum(g * g)) for g in gradients))))
        del tape
    norms = {term: statistics.median(values["norm"]) for term, values in figures.items()}
    total = sum(norms.values()) or 1.0
    return {"weights": str(args.weights), "at": args.at, "batches": len(figures["box"]["loss"]),
            "pose_loss": train_args.pose_loss, "rotation_weight": train_args.rotation_weight,
            "transformation_weight": train_args.transformation_weight, "shared_variables": len(shared),
            "terms": {term: {"loss": statistics.median(values["loss"]), "shared_gradient_norm": norms[term],
                             "share": norms[term] / total} for term, values in figures.items()},
            "json": args.json}


def main(argv=None):
    """Prints the table and writes the JSON; returns 0 (bad input raises ``BadInput``: exit 2 in benchmark.py)."""
    results = run(argv)
    print(f"{results['weights']} ({results['at']}), {results['batches']} training batches, "
          f"pose loss {results['pose_loss']}, rotation weight {results['rotation_weight']:g}:")
    print(f"{'term':<16}{'weighted loss':>14}{'gradient on shared layers':>28}{'share':>8}")
    for term, row in results["terms"].items():
        print(f"{term:<16}{row['loss']:>14.4f}{row['shared_gradient_norm']:>28.4f}{row['share']:>8.1%}")
    write_results(results, results.pop("json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
