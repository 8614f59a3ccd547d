"""Export of the prediction model to SavedModel, ONNX and TFLite: ``export_model`` and its CLI.

    python -m efficientpose.export --weights phi0.h5 --phi 0 --num-classes 1 \\
        --format onnx --output model.onnx

What the exported graph holds is in ``epose.apps.export_graph``, how each
format is written in ``epose.apps.export_writers`` and how an export runs
(``ExportedModel``) in ``epose.apps.runtime``. The filter parameters and the
ModelConfig are stored with every export (``epose.apps.export_format``).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from epose.apps.export_format import DEFAULT_NMS, FORMATS, NMS_MODES
from epose.apps.export_graph import export_metadata, group_norm_specs, serving_graph
from epose.apps.export_writers import write_onnx, write_savedmodel, write_tflite
from epose.apps.predictor import add_model_arguments, load_keras_model
from epose.apps.runs import BadInput


def _check_modes(fmt, nms):
    """The NMS mode of an export of ``fmt`` (``nms`` or the format's default); ValueError if impossible."""
    if fmt not in FORMATS:
        raise ValueError(f"Unknown export format {fmt!r}; use one of {FORMATS}.")
    nms = DEFAULT_NMS[fmt] if nms is None else nms
    if nms not in NMS_MODES:
        raise ValueError(f"Unknown NMS mode {nms!r}; use one of {NMS_MODES}.")
    if fmt == "tflite" and nms == "graph":
        raise ValueError(
            "TFLite cannot run the in-graph NMS (its WHILE loop over the batch fails in the "
            "interpreter); export with nms='numpy', which runs NMS in numpy in ExportedModel."
        )
    return nms


def export_model(model, fmt, output, nms=None, batch_size=None):
    """Exports a prediction model, replacing an existing export at ``output`` only once the new one is complete.

    Args:
        model: EfficientPose (``build_efficientpose``) or its prediction keras.Model;
            the export keeps its detection filter's parameters.
        fmt: str. ``"savedmodel"`` (a folder), ``"onnx"`` or ``"tflite"`` (a file).
        output: path to write.
        nms: ``"graph"`` or ``"numpy"``; None picks ``DEFAULT_NMS[fmt]``.
        batch_size: int or None (dynamic). TFLite is always exported for batch 1.
    Returns:
        pathlib.Path of the export.
    Raises:
        ValueError: unknown format or NMS mode, or ``tflite`` with ``nms="graph"``.
    """
    nms = _check_modes(fmt, nms)
    if fmt == "tflite":
        batch_size = 1
    output = pathlib.Path(output)
    graph = serving_graph(model, nms, batch_size)
    metadata = export_metadata(model, fmt, nms, graph.output_names)
    if fmt == "savedmodel":
        write_savedmodel(graph.model, graph.serve, graph.signature, output, metadata)
    elif fmt == "onnx":
        write_onnx(graph.serve, graph.signature, output, metadata, group_norms=group_norm_specs(graph.model))
    else:
        write_tflite(graph.model, graph.serve, graph.signature, output, metadata)
    return output


# === CLI ===


def parse_args(argv):
    parser = argparse.ArgumentParser(
        prog="python -m efficientpose.export",
        description="Exports an EfficientPose / ePose prediction model to SavedModel, ONNX or TFLite.",
    )
    add_model_arguments(parser)
    parser.add_argument("--format", required=True, choices=FORMATS, help="export format")
    parser.add_argument("--output", required=True, help="SavedModel folder, .onnx or .tflite file")
    parser.add_argument("--nms", choices=NMS_MODES, default=None,
                        help="NMS in the graph or in numpy at load time (default: graph, numpy for tflite)")
    parser.add_argument("--batch-size", type=int, default=None,
                        help="fixed batch size (default: dynamic; tflite always 1)")
    return parser.parse_args(argv)


def main(argv=None):
    """CLI entry; returns the exit code (2 on bad input)."""
    try:
        args = parse_args(argv)
    except SystemExit as error:
        return int(error.code or 0)
    try:
        nms = _check_modes(args.format, args.nms)
        model = load_keras_model(args)
        path = export_model(model, args.format, args.output, nms=nms, batch_size=args.batch_size)
    except (BadInput, FileNotFoundError, ValueError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    where = "NMS in the graph" if nms == "graph" else "NMS in numpy at load time"
    print(f"Exported {args.format} ({where}) to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
