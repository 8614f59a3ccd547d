"""What an export is on disk: its formats, NMS modes, precisions and where its metadata lives.

The writers (``epose.apps.export_writers``) and the runtime
(``epose.apps.runtime``) share these facts. The metadata (JSON: format, NMS
mode, image size, output names, filter parameters, ModelConfig) is stored in
the ONNX model's ``metadata_props`` and in an OpenVINO IR's ``rt_info``
under ``METADATA_KEY``, in ``PATH/METADATA_FILE`` inside a SavedModel folder
and in ``PATH.json`` beside a ``.tflite`` file.

An OpenVINO export is the IR pair ``NAME.xml`` (the graph) and ``NAME.bin``
(the weights) side by side; the ``.xml`` path names it.
"""

from __future__ import annotations

import pathlib

FORMATS = ("savedmodel", "onnx", "tflite", "openvino")
# The file name ending of each file format (a SavedModel is a folder).
EXTENSIONS = {"onnx": ".onnx", "tflite": ".tflite", "openvino": ".xml"}
NMS_MODES = ("graph", "numpy")
# TFLite's interpreter cannot run the batched NMS loop (its WHILE op fails to
# invoke), so a TFLite export ends before the detection filter.
DEFAULT_NMS = {"savedmodel": "graph", "onnx": "graph", "tflite": "numpy", "openvino": "graph"}
# Arithmetic precisions of an export. Only OpenVINO has more than f32: bf16 is a
# compile-time hint of its CPU plugin (the IR keeps f32 weights), int8 a
# post-training quantized IR (``epose.apps.export_openvino``).
PRECISIONS = ("f32", "bf16", "int8")
PRECISION_FORMATS = {"f32": FORMATS, "bf16": ("openvino",), "int8": ("openvino",)}
METADATA_KEY = "epose_export"
METADATA_FILE = "epose_export.json"


def detect_format(path) -> str:
    """``"savedmodel"``, ``"onnx"``, ``"tflite"`` or ``"openvino"`` (``.xml``) from a path; ValueError otherwise."""
    path = pathlib.Path(path)
    if path.is_dir() and (path / "saved_model.pb").is_file():
        return "savedmodel"
    for fmt, ending in EXTENSIONS.items():
        if path.suffix.lower() == ending:
            return fmt
    raise ValueError(
        f"Cannot tell the export format of {str(path)!r}: expected a SavedModel folder "
        "(with saved_model.pb), a '.onnx' file, a '.tflite' file or an OpenVINO IR '.xml' file."
    )


def is_export(path) -> bool:
    """True for a SavedModel folder, a ``.onnx``, a ``.tflite`` or an OpenVINO ``.xml`` path."""
    try:
        detect_format(path)
    except ValueError:
        return False
    return True


def metadata_file(path, fmt):
    """The JSON metadata file of a SavedModel export, or of a TFLite export written before its metadata
    went inside the model; None for ONNX and OpenVINO (inside the model)."""
    path = pathlib.Path(path)
    if fmt == "savedmodel":
        return path / METADATA_FILE
    if fmt == "tflite":
        return pathlib.Path(f"{path}.json")
    return None


def openvino_weights_file(path):
    """The ``.bin`` weights file of the OpenVINO IR whose graph is the ``.xml`` file ``path``."""
    return pathlib.Path(path).with_suffix(".bin")
