"""``evaluate.py``: ADD(-S) and the other pose metrics of a model on a dataset.

The original's interface (``--phi``, ``--weights``, ``--score-threshold``,
``--validation-image-save-path``, ``linemod [PATH] --object-id N``,
``occlusion PATH``) plus ``--report FILE.json``, ``--plot FILE.png`` and the
``nuscenes`` / ``kitti`` subcommands (``kitti`` also reports the KITTI devkit's AP,
and ``--kitti-labels DIR`` writes the detections as devkit label files;
``nuscenes --submission FILE.json`` writes the devkit's detection submission;
``bop PATH --bop-csv METHOD_DATASET-SPLIT.csv`` the results file bop_toolkit scores).
The datasets and their arguments come from ``generators.registry``.

``--weights`` is an original EfficientPose / ePose ``.h5`` (then ``--phi``,
``--scale-subnet`` and ``--norm`` describe it; the class count comes from
the dataset), this project's weights file or a ``train.py`` run folder
(its ``config.json`` describes the model). Options may come before or after
the dataset subcommand; bad input exits with code 2 and one message, Ctrl-C
with 130 (``epose.core.cli``). The output files and folders are checked
before the evaluation starts.
"""

from __future__ import annotations

import argparse

from epose.apps.cli_contract import run_cli
from epose.apps.runs import BadInput, class_names, load_model, model_config, resolve_weights
from epose.core import cli
from epose.core.outputs import EVALUATION_SCORE_THRESHOLD
from generators import registry

EXIT_OK, EXIT_BAD_INPUT = cli.EXIT_OK, cli.EXIT_BAD_INPUT
# Loss points per class of a run that does not record them (the training default).
DEFAULT_NUM_LOSS_POINTS = 500


def build_parser():
    parser = argparse.ArgumentParser(prog="evaluate.py", description="Evaluate EfficientPose / ePose (Keras 3).")
    registry.add_dataset_subcommands(parser, "evaluate.py")
    parser.add_argument("--weights", required=True,
                        help="an .h5 weights file (original or this project's) or a train.py run folder")
    parser.add_argument("--phi", type=int, default=None, choices=range(7),
                        help="scaling coefficient of original weights (default 0; a run folder knows it)")
    parser.add_argument("--scale-subnet", action="store_true", default=None, help="the weights have the scaling subnet")
    parser.add_argument("--norm", choices=("group", "batch"), default=None,
                        help="normalization of the pose heads (EfficientPose: group, ePose: batch)")
    parser.add_argument("--image-size", type=int, default=None, help="network input side (default: the phi's)")
    parser.add_argument("--one-class", action="store_true", help="occlusion: all objects one class (ePose)")
    parser.add_argument("--score-threshold", type=float, default=EVALUATION_SCORE_THRESHOLD,
                        help=f"score threshold of detections (default {EVALUATION_SCORE_THRESHOLD}: every "
                             "detection the metrics need)")
    parser.add_argument("--validation-image-save-path", default=None,
                        help="folder for images with ground-truth and predicted cubes")
    parser.add_argument("--report", default=None, help="write every metric to this JSON file")
    parser.add_argument("--submission", default=None,
                        help="nuscenes: write the detection submission JSON of the split (devkit format)")
    parser.add_argument("--bop-csv", default=None,
                        help="bop: write the pose estimates as bop_toolkit's results CSV; bop_toolkit reads "
                             "the name METHOD_DATASET-SPLIT.csv (e.g. epose_lmo-test.csv, no _ in METHOD)")
    parser.add_argument("--plot", default=None, help="write accuracy against threshold to this PNG file")
    parser.add_argument("--max-images", type=cli.positive_int, default=None, help="evaluate only the first N images")
    parser.add_argument("--kitti-labels", default=None, metavar="DIR",
                        help="kitti: also write the detections as KITTI label files (one <id>.txt per image)")
    return cli.share_options(parser)


# Output flags: (destination, option, a file name proposed when a folder is given; None: a folder).
OUTPUTS = (("report", "--report", "report.json"), ("plot", "--plot", "accuracy.png"),
           ("submission", "--submission", "submission.json"), ("bop_csv", "--bop-csv", "epose_lmo-test.csv"),
           ("validation_image_save_path", "--validation-image-save-path", None), ("kitti_labels", "--kitti-labels", None))


def check_outputs(args) -> None:
    """Raises ``epose.core.cli.InputError`` for an output flag that cannot be written."""
    for dest, option, example in OUTPUTS:
        path = getattr(args, dest)
        if path is None:
            continue
        if example is None:
            cli.check_output_folder(path, option)
        else:
            cli.check_output_file(path, option, example)


def parse_arguments(argv) -> argparse.Namespace:
    """The checked arguments, with the dataset's defaults filled in; raises ``BadInput``."""
    args = cli.parse_args(build_parser(), argv)
    if args.dataset_type is None:
        raise BadInput(f"choose a dataset: {registry.DATASET_USAGE}")
    if not 0.0 <= args.score_threshold <= 1.0:
        raise BadInput(f"--score-threshold must be in [0, 1], got {args.score_threshold}")
    try:
        registry.check_dataset_path(args)
    except registry.DatasetError as error:
        raise BadInput(str(error)) from error
    registry.fill_defaults(args)
    if args.kitti_labels and not registry.dataset_entry(args.dataset_type).kitti_ap:
        raise BadInput(f"--kitti-labels writes KITTI label files and needs the kitti dataset, not {args.dataset_type}")
    if args.submission and not registry.dataset_entry(args.dataset_type).nuscenes_submission:
        raise BadInput(f"--submission writes a nuScenes detection submission; {args.dataset_type} has none")
    if args.bop_csv and not registry.dataset_entry(args.dataset_type).bop_results:
        raise BadInput(f"--bop-csv writes BOP results and needs the bop dataset, not {args.dataset_type}")
    check_outputs(args)
    return args


def _check_classes(run_config, generator) -> None:
    """Raises ``BadInput`` when a run's classes (id -> name) differ from the generator's."""
    trained = class_names(run_config)
    if trained and trained != dict(generator.class_to_name):
        in_order = " ".join(trained[label] for label in sorted(trained))
        raise BadInput(f"the run was trained with the classes {trained} but the dataset gives "
                       f"{dict(generator.class_to_name)}; give the run's classes in its order "
                       f"(--classes {in_order})")


def create_test_generator(args, run_config):
    """The test split in order, without augmentation, with the loss points the run trained with.

    Options the command line leaves open come from the run's saved
    arguments (``run_config``, or None for bare weights), then from the
    dataset's defaults.
    """
    saved = (run_config or {}).get("arguments", {})
    args.one_class = args.one_class or bool(saved.get("one_class", False))
    entry = registry.dataset_entry(args.dataset_type)
    try:
        return registry.create_generator(
            args, "test", phi=args.phi if args.phi is not None else saved.get("phi", 0),
            image_size=args.image_size or saved.get("image_size"), batch_size=1,
            points=saved.get("loss_points") or entry.default_loss_points(args),
            num_points=saved.get("num_loss_points", DEFAULT_NUM_LOSS_POINTS), scale_targets=bool(args.scale_subnet),
            shuffle=False, seed=0, use_6dof_augmentation=False, use_color_augmentation=False)
    except registry.DatasetError as error:
        raise BadInput(str(error)) from error


def load_evaluated_model(args, generator, config_path, run_config):
    """The model of ``--weights`` for the generator's classes; raises ``BadInput`` if it does not fit."""
    with cli.reading(f"--weights {args.weights}", "give a complete weights file (.h5) or a train.py run folder"):
        model, weights, _ = load_model(
            args.weights, config_path, phi=args.phi if args.phi is not None else (None if run_config else 0),
            num_classes=generator.num_classes(), scale_subnet=args.scale_subnet, norm=args.norm,
            input_size=args.image_size, score_threshold=args.score_threshold,
            translation_scale_norm=float(generator.get_translation_scale_norm()),
        )
    if model.config.image_size != generator.image_size:
        raise BadInput(f"the model's input is {model.config.image_size} px but the generator's "
                       f"{generator.image_size} px; pass --image-size {model.config.image_size}")
    print(f"Evaluating {weights} (phi {model.config.phi}, {generator.num_classes()} classes, "
          f"scale subnet {model.config.scale_subnet}) on {generator.size()} images.")
    return model


def run(argv=None) -> dict:
    """Parses, builds the generator and the model, evaluates; returns the result dict."""
    args = parse_arguments(argv)
    # The evaluation modules import TensorFlow; imported after the checks so that -h and bad
    # options answer without it.
    from eval.bop_results import BopEstimates, write_bop_csv
    from eval.evaluate import evaluate
    from eval.kitti import KittiDetections, format_table
    from eval.nuscenes_submission import SubmissionResults, write_submission
    from eval.report import format_summary, write_report

    _, config_path = resolve_weights(args.weights)
    run_config = model_config(config_path)[1] if config_path is not None else None
    if run_config is not None and run_config.get("model") and args.scale_subnet is None:
        args.scale_subnet = run_config["model"].get("scale_subnet")
    generator = create_test_generator(args, run_config)
    _check_classes(run_config, generator)
    model = load_evaluated_model(args, generator, config_path, run_config)

    # The other result forms collect each image's detections during the one evaluation pass.
    kitti = KittiDetections(generator) if registry.dataset_entry(args.dataset_type).kitti_ap else None
    submission = SubmissionResults(generator) if args.submission else None
    bop = BopEstimates(generator) if args.bop_csv else None
    result = evaluate(model, generator, score_threshold=args.score_threshold,
                      save_path=args.validation_image_save_path, report_path=None, plot_path=args.plot,
                      max_images=args.max_images, per_image=[hook for hook in (kitti, submission, bop) if hook])
    print(format_summary(result))
    if kitti is not None:
        result["kitti"] = kitti.evaluate(label_dir=args.kitti_labels)
        print(format_table(result["kitti"]))
    if submission is not None:
        written = submission.submission()
        write_submission(written, args.submission, generator.sample_tokens)
        print(f"nuScenes submission ({len(written['results'])} samples) written to {args.submission}")
    if bop is not None:
        write_bop_csv(args.bop_csv, bop.estimates)
        print(f"BOP results ({len(bop.estimates)} estimates) written to {args.bop_csv}")
    if args.report:
        write_report(result, args.report)
        print(f"Report written to {args.report}")
    return result


def main(argv=None) -> int:
    """Entry point of ``evaluate.py``; returns the exit code (0, 2 bad input, 130 on Ctrl-C)."""
    return run_cli(_main, argv, prog="evaluate.py")


def _main(argv) -> int:
    run(argv)
    return EXIT_OK
