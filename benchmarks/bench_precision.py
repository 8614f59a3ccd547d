"""Accuracy of a trained model in each OpenVINO precision (f32, bf16, int8) on its held-out images.

The model (``--weights``: a run folder or weights file, as evaluate.py) is
exported to OpenVINO IR in each precision with the detection filter at the
evaluation threshold; int8 is calibrated on ``--calibration-images`` images
of the training split (``epose.apps.calibration``: a Linemod-layout root's
``train.txt`` images, or ``--calibration-data``). Each export is evaluated
by ``eval.evaluate.evaluate`` on the test split, and its detections above
``--match-threshold`` are matched to f32's (same class, 2D IoU >= 0.5,
greedy by f32's score).

Printed: a table of held-out ADD(-S), mean translation error (dataset units,
mm for Linemod) and mean rotation error (degrees) per precision, the share of
f32's detections that the precision reproduces and, over the matched pairs,
the mean translation and rotation difference to f32. Written to ``--json``.

    python benchmark.py precision [--precisions f32,bf16,int8] [--json precision.json] \\
        --weights RUN linemod DATASET --object-id 6

bf16 is skipped (with the reason) on a CPU whose OpenVINO plugin has no BF16.
The dataset flags are evaluate.py's (``python evaluate.py -h``).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile

import numpy as np

from epose.core.geometry import axis_angle_to_matrix, box_iou
from epose.core.outputs import INFERENCE_SCORE_THRESHOLD

PRECISIONS = ("f32", "bf16", "int8")
IOU_THRESHOLD = 0.5
TABLE_METRICS = (("ADD(-S)", "ADD(-S)"), ("mean_translation_error", "t err"), ("mean_rotation_error", "R err deg"))


class RecordingExport:
    """An ExportedModel as ``eval.evaluate`` calls a model (``model([image, camera])``), keeping every output."""

    def __init__(self, exported):
        self.exported = exported
        self.outputs = []

    def __call__(self, inputs):
        outputs = self.exported.predict(*inputs)
        self.outputs.append(outputs)
        return outputs


def _kept(outputs, threshold):
    """(boxes, labels, rotation matrices, translations) of batch item 0 with score > ``threshold``."""
    keep = outputs["scores"][0] > threshold
    rotations = axis_angle_to_matrix(outputs["rotations"][0][keep] * np.pi) if keep.any() else np.zeros((0, 3, 3))
    return outputs["boxes"][0][keep], outputs["labels"][0][keep], rotations, outputs["translations"][0][keep]


def match_to_reference(reference_outputs, outputs, threshold=INFERENCE_SCORE_THRESHOLD, iou_threshold=IOU_THRESHOLD):
    """How well one precision reproduces the reference's (f32's) detections, image by image.

    Args:
        reference_outputs, outputs: lists (one per image) of prediction output dicts
            (batch 1, best first, padded with score -1).
        threshold: float. Detections with score > this are compared.
    Returns:
        dict "reference_detections", "matched", "share" (matched / reference, NaN without any),
        "mean_translation_difference" (dataset units) and "mean_rotation_difference"
        (degrees) over the matched pairs (NaN without any).
    """
    from eval.metrics import rotation_error

    total = matched = 0
    translation, rotation = [], []
    for ref, out in zip(reference_outputs, outputs):
        ref_boxes, ref_labels, ref_R, ref_t = _kept(ref, threshold)
        boxes, labels, R, t = _kept(out, threshold)
        total += len(ref_boxes)
        if not len(ref_boxes) or not len(boxes):
            continue
        # Inclusive pixel corners (the original's evaluation convention): a box clipped to no area at the
        # image border still matches its copy, where the continuous IoU of two such boxes is 0.
        iou = box_iou(ref_boxes, boxes, pixel_offset=1.0)
        iou[ref_labels[:, None] != labels[None, :]] = 0.0
        used = set()
        for i in range(len(ref_boxes)):
            # Stable: among equal overlaps (boxes clipped to the same border corner) the earliest wins, so
            # a detection list compared with itself matches each detection to its own copy.
            candidates = [j for j in np.argsort(-iou[i], kind="stable") if j not in used and iou[i, j] >= iou_threshold]
            if not candidates:
                continue
            j = candidates[0]
            used.add(j)
            matched += 1
            translation.append(float(np.linalg.norm(ref_t[i] - t[j])))
            rotation.append(float(rotation_error(R[j], ref_R[i])))
    nan = float("nan")
    return {
        "reference_detections": total,
        "matched": matched,
        "share": matched / total if total else nan,
        "mean_translation_difference": float(np.mean(translation)) if translation else nan,
        "mean_rotation_difference": float(np.mean(rotation)) if rotation else nan,
    }


def format_table(results):
    """Lines of the table of ``run``'s results."""
    lines = [f"{'precision':<10}" + "".join(f"{label:>12}" for _, label in TABLE_METRICS)
             + f"{'match f32':>11}{'dt to f32':>11}{'dR to f32':>11}"]
    for precision, entry in results["precisions"].items():
        if "skipped" in entry:
            lines.append(f"{precision:<10} skipped: {entry['skipped']}")
            continue
        overall, match = entry["overall"], entry["match_f32"]
        lines.append(f"{precision:<10}" + "".join(f"{overall[key]:12.4f}" for key, _ in TABLE_METRICS)
                     + f"{match['share']:11.3f}{match['mean_translation_difference']:11.3f}"
                     f"{match['mean_rotation_difference']:11.3f}")
    return lines


def _parser():
    """This benchmark's own flags; the rest of the command line is evaluate.py's."""
    import argparse

    from epose.apps.calibration import DEFAULT_CALIBRATION_IMAGES

    parser = argparse.ArgumentParser(
        prog="python benchmark.py precision", add_help=False,
        usage="python benchmark.py precision [options below] EVALUATE_OPTIONS (evaluate.py's: --weights, "
              "the dataset, --max-images, ...)",
        description="Exports the model to OpenVINO in each precision and compares held-out ADD(-S), "
                    "translation and rotation errors, and the detections, with f32's.")
    parser.add_argument("--precisions", default=",".join(PRECISIONS), help=f"comma-separated subset of {PRECISIONS}")
    parser.add_argument("--calibration-data", default=None,
                        help="int8: Linemod-layout root or folder of images (default: the dataset's train split)")
    parser.add_argument("--calibration-images", type=int, default=DEFAULT_CALIBRATION_IMAGES)
    parser.add_argument("--int8-ignore", action="append", default=[], metavar="REGEX",
                        help="int8: OpenVINO nodes left in float (as the export's flag)")
    parser.add_argument("--match-threshold", type=float, default=INFERENCE_SCORE_THRESHOLD,
                        help=f"score above which detections are matched to f32's (default {INFERENCE_SCORE_THRESHOLD})")
    parser.add_argument("--json", default="precision.json", help="results file (default precision.json)")
    return parser


def run(argv=None) -> dict:
    """Exports, evaluates and compares each precision; returns the JSON-able results."""
    from epose.apps import evaluate_cli
    from epose.apps.calibration import calibration_batches
    from epose.apps.export import export_model
    from epose.apps.export_openvino import check_precision
    from epose.apps.runs import model_config, resolve_weights
    from epose.apps.runtime import ExportedModel
    from epose.core.cli import check_output_file
    from eval.evaluate import evaluate
    from generators import registry

    parser = _parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if {"-h", "--help"} & set(argv):
        print(parser.format_help() + "\nevaluate.py's options, which follow:\n")
        evaluate_cli.build_parser().print_help()
        raise SystemExit(0)
    args, rest = parser.parse_known_args(argv)
    # Checked first: the exports and evaluations take minutes, and a bad path found at the end would lose them.
    check_output_file(args.json, "--json", "precision.json")
    precisions = [p for p in args.precisions.split(",") if p]
    if sorted(set(precisions) - set(PRECISIONS)) or "f32" not in precisions:
        parser.error(f"--precisions must hold f32 (the reference) and only {PRECISIONS}, got {args.precisions!r}")
    evaluate_cli_args = evaluate_cli.parse_arguments(rest)
    _, config_path = resolve_weights(evaluate_cli_args.weights)
    run_config = model_config(config_path)[1] if config_path is not None else None
    if run_config is not None and run_config.get("model") and evaluate_cli_args.scale_subnet is None:
        evaluate_cli_args.scale_subnet = run_config["model"].get("scale_subnet")
    generator = evaluate_cli.create_test_generator(evaluate_cli_args, run_config)
    model = evaluate_cli.load_evaluated_model(evaluate_cli_args, generator, config_path, run_config)
    threshold = evaluate_cli_args.score_threshold
    view = model.prediction_view(score_threshold=threshold)
    calibration_root = args.calibration_data or registry.resolve_dataset_path(evaluate_cli_args)

    results = {"weights": str(evaluate_cli_args.weights), "score_threshold": threshold,
               "match_threshold": args.match_threshold, "calibration_data": str(calibration_root),
               "calibration_images": args.calibration_images, "int8_ignore": list(args.int8_ignore),
               "precisions": {}}
    recorded = {}
    with tempfile.TemporaryDirectory(prefix="epose_precision_") as folder:
        for precision in precisions:
            try:
                check_precision(precision)
            except ValueError as error:
                results["precisions"][precision] = {"skipped": str(error)}
                continue
            calibration = None
            if precision == "int8":
                calibration = calibration_batches(calibration_root, model.config.image_size,
                                                  args.calibration_images, 1, model.config.translation_scale_norm)
            path = export_model(view, "openvino", os.path.join(folder, f"{precision}.xml"), precision=precision,
                                calibration=calibration, batch_size=1, int8_ignore=args.int8_ignore)
            runner = RecordingExport(ExportedModel(path))
            result = evaluate(runner, generator, score_threshold=threshold, max_images=evaluate_cli_args.max_images)
            recorded[precision] = runner.outputs
            results["precisions"][precision] = {"overall": result["overall"]}
            print(f"{precision}: evaluated {len(runner.outputs)} images", flush=True)
    for precision, outputs in recorded.items():
        results["precisions"][precision]["match_f32"] = match_to_reference(recorded["f32"], outputs,
                                                                           args.match_threshold)
    return results, args.json


def main(argv=None):
    """Prints the table and writes the JSON; returns the exit code (2 on bad input)."""
    from epose.apps.runs import BadInput

    try:
        results, path = run(argv)
    except BadInput as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print("\n".join(format_table(results)))
    from epose.core.files import write_atomically

    write_atomically(path, json.dumps(results, indent=2, default=float))
    print(f"Written to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
