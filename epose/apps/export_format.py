"""What an export is on disk: its formats, NMS modes and where its metadata lives.

The writers (``epose.apps.export_writers``) and the runtime
(``epose.apps.runtime``) share these facts. The metadata (JSON: format, NMS
mode, image size, output names, filter parameters, ModelConfig) is stored in
the ONNX model's ``metadata_props`` under ``METADATA_KEY``, in
``PATH/METADATA_FILE`` inside a SavedModel folder and in ``PATH.json`` beside
a ``.tflite`` file.
"""

from __future__ import annotations

import pathlib

FORMATS = ("savedmodel", "onnx", "tflite")
NMS_MODES = ("graph", "numpy")
# TFLite's interpreter cannot run the batched NMS loop (its WHILE op fails to
# invoke), so a TFLite export ends before the detection filter.
DEFAULT_NMS = {"savedmodel": "graph", "onnx": "graph", "tflite": "numpy"}
METADATA_KEY = "epose_export"
METADATA_FILE = "epose_export.json"


def detect_format(path) -> str:
    """``"savedmodel"``, ``"onnx"`` or ``"tflite"`` from a path; ValueError otherwise."""
    path = pathlib.Path(path)
    if path.is_dir() and (path / "saved_model.pb").is_file():
        return "savedmodel"
    if path.suffix.lower() == ".onnx":
        return "onnx"
    if path.suffix.lower() == ".tflite":
        return "tflite"
    raise ValueError(
        f"Cannot tell the export format of {str(path)!r}: expected a SavedModel folder "
        "(with saved_model.pb), a '.onnx' file or a '.tflite' file."
    )


def is_export(path) -> bool:
    """True for a SavedModel folder, a ``.onnx`` or a ``.tflite`` path."""
    try:
        detect_format(path)
    except ValueError:
        return False
    return True


def metadata_file(path, fmt):
    """The JSON metadata file of a SavedModel or TFLite export; None for ONNX (inside the model)."""
    path = pathlib.Path(path)
    if fmt == "savedmodel":
        return path / METADATA_FILE
    if fmt == "tflite":
        return pathlib.Path(f"{path}.json")
    return None
