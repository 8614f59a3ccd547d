"""Export of the prediction model to SavedModel, ONNX, TFLite and OpenVINO IR: ``export_model`` and its CLI.

    python -m efficientpose.export --weights phi0.h5 --phi 0 --num-classes 1 \\
        --format onnx --output model.onnx
    python -m efficientpose.export --weights RUN --format openvino --precision int8 \\
        --calibration-data DATASET_ROOT --output model.xml

What the exported graph holds is in ``epose.apps.export_graph``, how each
format is written in ``epose.apps.export_writers`` and how an export runs
(``ExportedModel``) in ``epose.apps.runtime``; OpenVINO's conversion and
precisions are in ``epose.apps.export_openvino`` and the int8 calibration
inputs in ``epose.apps.calibration``. The filter parameters (score threshold
included), the class names, the precision and the ModelConfig are stored with
every export (``epose.apps.export_format``).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from epose.apps.calibration import DEFAULT_CALIBRATION_IMAGES, calibration_batches
from epose.apps.export_format import DEFAULT_NMS, EXTENSIONS, FORMATS, NMS_MODES, PRECISION_FORMATS, PRECISIONS
from epose.apps.export_openvino import DEFAULT_GRAPH_FORM, GRAPH_FORMS, check_precision
from epose.apps.cli_contract import run_cli
from epose.apps.predictor import load_keras, add_model_arguments
from epose.apps.runs import BadInput, class_names, class_priors, object_cubes
from epose.core.cli import check_output_file, check_output_folder, positive_int, reading


def _check_modes(fmt, nms, precision="f32", graph_form=DEFAULT_GRAPH_FORM):
    """The NMS mode of an export of ``fmt`` (``nms`` or the format's default); ValueError if impossible."""
    if fmt not in FORMATS:
        raise ValueError(f"Unknown export format {fmt!r}; use one of {FORMATS}.")
    if precision not in PRECISIONS:
        raise ValueError(f"Unknown precision {precision!r}; use one of {PRECISIONS}.")
    if fmt not in PRECISION_FORMATS[precision]:
        raise ValueError(f"Precision {precision} is for the formats {PRECISION_FORMATS[precision]}, not {fmt!r}.")
    nms = DEFAULT_NMS[fmt] if nms is None else nms
    if nms not in NMS_MODES:
        raise ValueError(f"Unknown NMS mode {nms!r}; use one of {NMS_MODES}.")
    if fmt == "openvino" and graph_form not in GRAPH_FORMS:
        raise ValueError(f"Unknown OpenVINO graph form {graph_form!r}; use one of {GRAPH_FORMS}.")
    if fmt == "openvino" and graph_form == "onnx" and nms == "graph":
        raise ValueError(
            "OpenVINO cannot convert the in-graph NMS of the ONNX graph (its ONNX front end rejects tf2onnx's "
            "Loop over the batch); export the onnx graph form with nms='numpy', or use the savedmodel form."
        )
    if fmt == "tflite" and nms == "graph":
        raise ValueError(
            "TFLite cannot run the in-graph NMS (its WHILE loop over the batch fails in the "
            "interpreter); export with nms='numpy', which runs NMS in numpy in ExportedModel."
        )
    return nms


def export_model(model, fmt, output, nms=None, batch_size=None, precision="f32", calibration=None,
                 class_names=None, graph_form=DEFAULT_GRAPH_FORM, int8_ignore=(), cubes=None, priors=None):
    """Exports a prediction model, replacing an existing export at ``output`` only once the new one is complete.

    The writer holds ``output``'s lock while it works and first clears what
    killed exports of ``output`` left (``epose.apps.export_writers``), so a
    kill at any moment, followed by a rerun, leaves no partial file.

    Args:
        model: EfficientPose (``build_efficientpose``) or its prediction keras.Model;
            the export keeps its detection filter's parameters.
        fmt: str. ``"savedmodel"`` (a folder), ``"onnx"``, ``"tflite"`` or
            ``"openvino"`` (``NAME.xml`` with ``NAME.bin`` beside it).
        output: path to write.
        nms: ``"graph"`` or ``"numpy"``; None picks ``DEFAULT_NMS[fmt]``.
        batch_size: int or None (dynamic). TFLite is always exported for batch 1.
        precision: ``"f32"``; OpenVINO also ``"bf16"`` (CPUs with bf16 units) and ``"int8"``.
        calibration: int8 only: a list of (image (B, S, S, 3), camera (B, 6)) batches
            (``epose.apps.calibration.calibration_batches``).
        class_names: {class id: name} stored with the export, or None.
        graph_form: OpenVINO only: the graph it converts (``export_openvino.GRAPH_FORMS``).
        int8_ignore: int8 only: node-name patterns left in float.
        cubes: {class id: (8, 3) cube corners, dataset units} stored with the export
            (``inference.py`` draws them), or None.
        priors: {class id: (3,) size a predicted scale multiplies, dataset units} stored with the
            export (``epose.apps.runs.class_priors``), or None.
    Returns:
        pathlib.Path of the export.
    Raises:
        ValueError: unknown format, NMS mode or precision, ``tflite`` with
            ``nms="graph"``, bf16 on a CPU without it, int8 without calibration.
        epose.core.files.OutputLocked: another live process writes ``output``.
    """
    # The graph and the writers load TensorFlow: imported here, so that the command line is checked
    # (and -h answers) without it.
    from epose.apps.export_graph import export_metadata, group_norm_specs, serving_graph
    from epose.apps.export_writers import write_onnx, write_openvino, write_savedmodel, write_tflite

    nms = _check_modes(fmt, nms, precision, graph_form)
    check_precision(precision)
    if fmt == "tflite":
        batch_size = 1
    output = pathlib.Path(output)
    graph = serving_graph(model, nms, batch_size)
    metadata = export_metadata(model, fmt, nms, graph.output_names, precision, class_names, cubes, priors)
    if fmt == "openvino":
        write_openvino(graph.model, graph.serve, graph.signature, output, metadata, precision, calibration,
                       graph_form, group_norm_specs(graph.model), int8_ignore)
    elif fmt == "savedmodel":
        write_savedmodel(graph.model, graph.serve, graph.signature, output, metadata)
    elif fmt == "onnx":
        write_onnx(graph.serve, graph.signature, output, metadata, group_norms=group_norm_specs(graph.model))
    else:
        write_tflite(graph.model, graph.serve, graph.signature, output, metadata)
    return output


# === CLI ===

PROG = "python -m efficientpose.export"


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Exports an EfficientPose / ePose prediction model to SavedModel, ONNX, TFLite or OpenVINO IR.",
    )
    add_model_arguments(parser)
    parser.add_argument("--format", required=True, choices=FORMATS, help="export format")
    parser.add_argument("--output", required=True,
                        help="SavedModel folder, .onnx or .tflite file, or OpenVINO .xml (its .bin beside it)")
    parser.add_argument("--nms", choices=NMS_MODES, default=None,
                        help="NMS in the graph or in numpy at load time (default: graph, numpy for tflite)")
    parser.add_argument("--batch-size", type=positive_int, default=None,
                        help="fixed batch size (default: dynamic; tflite always 1)")
    openvino = parser.add_argument_group("OpenVINO (--format openvino)")
    openvino.add_argument("--precision", choices=PRECISIONS, default="f32",
                          help="f32; bf16 (an inference hint, CPUs with AVX512-BF16/AMX only); "
                               "int8 (NNCF post-training quantization on --calibration-data)")
    openvino.add_argument("--calibration-data", default=None,
                          help="int8: a Linemod-layout dataset root (its train.txt images) or a folder of images")
    openvino.add_argument("--calibration-images", type=int, default=DEFAULT_CALIBRATION_IMAGES,
                          help=f"int8: images to calibrate on (default {DEFAULT_CALIBRATION_IMAGES})")
    openvino.add_argument("--int8-ignore", action="append", default=[], metavar="REGEX",
                          help="int8: leave the OpenVINO nodes whose names match in float (repeatable)")
    openvino.add_argument("--openvino-graph", choices=GRAPH_FORMS, default=DEFAULT_GRAPH_FORM,
                          help=f"the graph OpenVINO converts (default {DEFAULT_GRAPH_FORM}, the faster one)")
    return parser.parse_args(argv)


def _check_flags(args):
    """The NMS mode of the CLI flags; ValueError / BadInput on flags that cannot go together."""
    nms = _check_modes(args.format, args.nms, args.precision, args.openvino_graph)
    check_precision(args.precision)
    if args.precision != "int8":
        if args.calibration_data is not None:
            raise BadInput("--calibration-data is for --precision int8 only.")
        return nms
    if args.calibration_data is None:
        raise BadInput("--precision int8 needs --calibration-data PATH: a Linemod-layout dataset root or a folder "
                       "of images, preprocessed as inference does.")
    if args.calibration_images < 1:
        raise BadInput(f"--calibration-images must be at least 1, got {args.calibration_images}.")
    return nms


def _calibration(args, model):
    """The calibration batches of the CLI flags (int8), else None."""
    if args.precision != "int8":
        return None
    return calibration_batches(args.calibration_data, model.config.image_size, args.calibration_images,
                               args.batch_size, model.config.translation_scale_norm)


def main(argv=None):
    """CLI entry; returns the exit code: 0, 2 with one message for bad input, 130 on Ctrl-C."""
    try:
        args = parse_args(argv)
    except SystemExit as error:  # argparse's own message is printed already
        return int(error.code or 0)
    return run_cli(_export, args, prog=PROG)


def _export(args) -> int:
    try:
        nms = _check_flags(args)
    except ValueError as error:  # options that cannot go together
        raise BadInput(str(error)) from None
    # Before the model loads and converts, which can take minutes.
    if args.format == "savedmodel":
        check_output_folder(args.output, "--output")
    else:
        ending = EXTENSIONS[args.format]
        if pathlib.Path(args.output).suffix.lower() != ending:
            # ExportedModel and inference.py tell the format by the ending.
            raise BadInput(f"--output {args.output}: a {args.format} export is a {ending} file; "
                           f"name it {pathlib.Path(args.output).with_suffix(ending)}")
        check_output_file(args.output, "--output", example=f"model{ending}")
    from epose.apps.export_writers import clear_leftovers

    # What killed exports of --output left, and whether a live one writes it (OutputLocked: exit 2).
    clear_leftovers(args.format, args.output)
    with reading(f"--weights {args.weights}", "give a complete weights file or run folder"):
        model, _, extra = load_keras(args)
    path = export_model(model, args.format, args.output, nms=nms, batch_size=args.batch_size,
                        precision=args.precision, calibration=_calibration(args, model),
                        class_names=class_names(extra), graph_form=args.openvino_graph,
                        int8_ignore=args.int8_ignore, cubes=object_cubes(extra),
                        priors=class_priors(extra))
    where = "NMS in the graph" if nms == "graph" else "NMS in numpy at load time"
    precision = "" if args.format != "openvino" else f", {args.precision}"
    print(f"Exported {args.format} ({where}{precision}) to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
