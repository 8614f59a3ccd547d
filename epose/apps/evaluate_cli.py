"""``evaluate.py``: ADD(-S) and the other pose metrics of a model on a dataset.

The original's interface (``--phi``, ``--weights``, ``--score-threshold``,
``--validation-image-save-path``, ``linemod [PATH] --object-id N``,
``occlusion PATH``) plus ``--report FILE.json``, ``--plot FILE.png`` and the
``nuscenes`` / ``kitti`` subcommands (``kitti`` also reports KITTI 3D AP|R40).

``--weights`` is an original EfficientPose / ePose ``.h5`` (then ``--phi``,
``--scale-subnet`` and ``--norm`` describe it; the class count comes from
the dataset), this project's weights file or a ``train.py`` run folder
(its ``config.json`` describes the model). Bad input exits with code 2.
"""

from __future__ import annotations

import argparse
import sys

EXIT_OK, EXIT_BAD_INPUT = 0, 2


def build_parser():
    from epose.apps.training import add_dataset_subcommands

    parser = argparse.ArgumentParser(prog="evaluate.py", description="Evaluate EfficientPose / ePose (Keras 3).")
    add_dataset_subcommands(parser, "evaluate.py")
    parser.add_argument("--weights", required=True,
                        help="an .h5 weights file (original or this project's) or a train.py run folder")
    parser.add_argument("--phi", type=int, default=None, choices=range(7),
                        help="scaling coefficient of original weights (default 0; a run folder knows it)")
    parser.add_argument("--scale-subnet", action="store_true", default=None, help="the weights have the scaling subnet")
    parser.add_argument("--norm", choices=("group", "batch"), default=None,
                        help="normalization of the pose heads (EfficientPose: group, ePose: batch)")
    parser.add_argument("--image-size", type=int, default=None, help="network input side (default: the phi's)")
    parser.add_argument("--one-class", action="store_true", help="occlusion: all objects one class (ePose)")
    parser.add_argument("--score-threshold", type=float, default=0.5, help="score threshold of detections (0.5)")
    parser.add_argument("--validation-image-save-path", default=None,
                        help="folder for images with ground-truth and predicted cubes")
    parser.add_argument("--report", default=None, help="write every metric to this JSON file")
    parser.add_argument("--plot", default=None, help="write accuracy against threshold to this PNG file")
    parser.add_argument("--max-images", type=int, default=None, help="evaluate only the first N images")
    return parser


def _generator_args(args, run_config):
    """Namespace with what ``training.create_generator`` reads, for the test split."""
    saved = (run_config or {}).get("arguments", {})
    values = dict(
        phi=args.phi if args.phi is not None else saved.get("phi", 0),
        image_size=args.image_size or saved.get("image_size"),
        batch_size=1,
        loss_points=saved.get("loss_points") or (
            "cube" if args.dataset_type in ("nuscenes", "kitti") or args.one_class else "mesh"),
        num_loss_points=saved.get("num_loss_points", 500), scale_subnet=bool(args.scale_subnet),
        seed=0, no_6dof_augmentation=True, no_color_augmentation=True,
        one_class=args.one_class or bool(saved.get("one_class", False)),
    )
    return argparse.Namespace(**{**vars(args), **values})


def run(argv=None) -> dict:
    """Parses, builds the generator and the model, evaluates; returns the result dict."""
    import os

    from epose.apps.runs import BadInput, load_model, model_config, resolve_weights
    from epose.apps.training import ORIGINAL_OBJECT_ID, create_generator, dataset_path

    args = build_parser().parse_args(argv)
    if args.dataset_type is None:
        raise BadInput("choose a dataset: linemod [PATH] | occlusion PATH | nuscenes DATAROOT | kitti ROOT")
    if not 0.0 <= args.score_threshold <= 1.0:
        raise BadInput(f"--score-threshold must be in [0, 1], got {args.score_threshold}")
    path = dataset_path(args)
    if path is not None and not os.path.isdir(path):
        raise BadInput(f"the dataset folder {path!r} does not exist")
    if args.dataset_type == "linemod" and args.object_id is None:
        args.object_id = ORIGINAL_OBJECT_ID
    weights, config_path = resolve_weights(args.weights)
    run_config = model_config(config_path)[1] if config_path is not None else None
    if run_config is not None and run_config.get("model"):
        saved_model = run_config["model"]
        args.scale_subnet = saved_model.get("scale_subnet") if args.scale_subnet is None else args.scale_subnet
    generator = create_generator(_generator_args(args, run_config), train=False)
    model, weights, _ = load_model(
        weights, config_path, phi=args.phi if args.phi is not None else (None if run_config else 0),
        num_classes=generator.num_classes(), scale_subnet=args.scale_subnet, norm=args.norm,
        input_size=args.image_size, score_threshold=args.score_threshold,
        translation_scale_norm=float(generator.get_translation_scale_norm()),
    )
    if model.config.image_size != generator.image_size:
        raise BadInput(f"the model's input is {model.config.image_size} px but the generator's "
                       f"{generator.image_size} px; pass --image-size {model.config.image_size}")
    print(f"Evaluating {weights} (phi {model.config.phi}, {generator.num_classes()} classes, "
          f"scale subnet {model.config.scale_subnet}) on {generator.size()} images.")

    from eval.evaluate import evaluate, format_summary

    result = evaluate(model.prediction, generator, score_threshold=args.score_threshold,
                      save_path=args.validation_image_save_path, report_path=None, plot_path=args.plot,
                      max_images=args.max_images)
    print(format_summary(result))
    if args.dataset_type == "kitti":
        from eval.kitti import evaluate_generator

        result["kitti"] = evaluate_generator(model.prediction, generator, args.score_threshold, args.max_images)
        for name, levels in result["kitti"]["ap_3d"].items():
            print(f"KITTI 3D AP|R40 {name:<12}" + "  ".join(f"{k} {v:6.2f}" for k, v in levels.items()))
    if args.report:
        from eval.evaluate import write_report

        write_report(result, args.report)
        print(f"Report written to {args.report}")
    return result


def main(argv=None) -> int:
    from epose.apps.runs import BadInput

    try:
        run(argv)
    except BadInput as error:
        print(f"evaluate.py: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK
