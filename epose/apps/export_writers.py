"""Writers of a serving function as SavedModel, ONNX, TFLite and OpenVINO IR, each atomic.

Every writer builds the export in a hidden temporary folder beside its target,
TensorFlow's and OpenVINO's conversion scratch included, and moves it into
place only when it is complete (``epose.core.files``: ``atomic_directory`` for
a SavedModel, ``atomic_files`` for the others, the OpenVINO ``.xml`` and
``.bin`` as one replacement). Re-exporting over an existing export leaves
either the old one or the new one, never a mixture or nothing. A writer holds
the output's lock while it works, and first clears what killed exports of the
same output left (``clear_leftovers``), so a kill at any moment, followed by a
rerun, leaves no partial file.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import warnings

import keras
import tensorflow as tf

from epose.apps import export_openvino, tflite_metadata
from epose.apps.export_format import METADATA_FILE, METADATA_KEY, metadata_file, openvino_weights_file
from epose.apps.onnx_rewrite import group_norms_to_instance_norms
from epose.core import files

ONNX_OPSET = 17


def export_files(fmt, path) -> list:
    """The paths an export of format ``fmt`` at ``path`` replaces: ``[path]``, an OpenVINO IR's ``.bin`` too."""
    path = pathlib.Path(path)
    return [path, openvino_weights_file(path)] if fmt == "openvino" else [path]


def clear_leftovers(fmt, path) -> list:
    """Clears what killed exports of ``path`` left beside it (``epose.core.files.clear_leftovers``).

    Every writer does it on entry; calling it before a long conversion tells
    at once whether another live export writes ``path`` (``OutputLocked``).
    Returns the leftovers moved in, restored or removed.
    """
    path, *others = export_files(fmt, path)
    return files.clear_leftovers(path, others)


def _write_savedmodel_folder(graph, serve, signature, folder):
    """Writes ``serve`` (tracking ``graph``'s variables) as a SavedModel with the endpoint ``serve``."""
    archive = keras.export.ExportArchive()
    archive.track(graph)
    archive.add_endpoint("serve", serve, input_signature=signature)
    archive.write_out(os.fspath(folder), verbose=False)


def write_savedmodel(graph, serve, signature, path, metadata=None):
    """A SavedModel folder at ``path`` (endpoint ``serve``), with ``metadata`` in ``METADATA_FILE``.

    An existing folder at ``path`` is replaced only once the new one is complete.
    """
    with files.atomic_directory(path) as folder:
        _write_savedmodel_folder(graph, serve, signature, folder)
        if metadata is not None:
            (folder / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
    return path


def onnx_proto(serve, signature, opset=ONNX_OPSET):
    """Converts ``serve`` (signature tensors -> dict of tensors) to an onnx.ModelProto with tf2onnx.

    This is tf2onnx's ``convert.from_function`` without its transpose
    optimizer: that pass takes most of the conversion time and ONNX Runtime's
    own graph optimisation reaches the same latency without it.
    """
    # tf2onnx is an optional dependency (the ``export`` extra).
    from tf2onnx import optimizer, tf_loader, tfonnx
    from tf2onnx.convert import tensor_names_from_structed

    function = tf.function(serve, input_signature=signature, autograph=False)
    concrete = function.get_concrete_function()
    inputs = [t.name for t in concrete.inputs if t.dtype != tf.resource]
    outputs = [t.name for t in concrete.outputs if t.dtype != tf.resource]
    renames = tensor_names_from_structed(concrete, inputs, outputs)
    with tf.device("/cpu:0"):
        frozen = tf_loader.from_function(concrete, inputs, outputs)
    with tf.Graph().as_default() as tf_graph:
        tf.import_graph_def(frozen, name="")
        graph = tfonnx.process_tf_graph(tf_graph, opset=opset, input_names=inputs, output_names=outputs,
                                        tensors_to_rename=renames, continue_on_error=False)
    # tf2onnx has no public switch for one pass; its table of passes is read here.
    passes = {name: value for name, value in optimizer._get_optimizers().items() if name != "optimize_transpose"}
    return optimizer.optimize_graph(graph, optimizers=passes).make_model("efficientpose")


def rewritten_onnx_proto(serve, signature, opset=ONNX_OPSET, group_norms=()):
    """``onnx_proto`` with the GroupNormalization layers in ``group_norms`` (GroupNormSpec) rewritten.

    They become InstanceNormalization in NCHW (``epose.apps.onnx_rewrite``),
    the same normalisation in a form that ONNX Runtime runs faster.
    """
    proto = onnx_proto(serve, signature, opset)
    group_norms = list(group_norms)
    if group_norms:
        proto, replaced = group_norms_to_instance_norms(proto, group_norms)
        if replaced < len(group_norms):
            warnings.warn(f"ONNX export: {len(group_norms) - replaced} of {len(group_norms)} GroupNormalization "
                          "layers kept tf2onnx's slower lowering (their converted nodes had another shape).")
    return proto


def write_onnx(serve, signature, path, metadata=None, opset=ONNX_OPSET, group_norms=()):
    """An ONNX file of ``serve`` at ``path`` (``rewritten_onnx_proto``), with ``metadata`` in its ``metadata_props``."""
    path = pathlib.Path(path)
    with files.atomic_files(path) as folder:
        proto = rewritten_onnx_proto(serve, signature, opset, group_norms)
        if metadata is not None:
            entry = proto.metadata_props.add()
            entry.key, entry.value = METADATA_KEY, json.dumps(metadata)
        (folder / path.name).write_bytes(proto.SerializeToString())
    return path


def write_tflite(graph, serve, signature, path, metadata=None):
    """A TFLite file of ``serve`` (signature ``serve``) at ``path``, ``metadata`` inside it.

    The model is converted through a temporary SavedModel, in the writer's
    temporary folder beside ``path``. The metadata is a named entry of the
    flatbuffer (``epose.apps.tflite_metadata``), so the file is replaced
    atomically with its description; the ``PATH.json`` of an older export
    beside it is removed afterwards.
    """
    path = pathlib.Path(path)
    with files.atomic_files(path) as folder:
        scratch = folder / "savedmodel"
        _write_savedmodel_folder(graph, serve, signature, scratch)
        converter = tf.lite.TFLiteConverter.from_saved_model(os.fspath(scratch), signature_keys=["serve"])
        data = converter.convert()
        shutil.rmtree(scratch)
        if metadata is not None:
            data = tflite_metadata.with_metadata(data, METADATA_KEY, json.dumps(metadata).encode("utf-8"))
        (folder / path.name).write_bytes(data)
    legacy = metadata_file(path, "tflite")
    if legacy.is_file():
        legacy.unlink()
    return path


def write_openvino(graph, serve, signature, path, metadata=None, precision="f32", calibration=None,
                   form=export_openvino.DEFAULT_GRAPH_FORM, group_norms=(), ignored_patterns=()):
    """An OpenVINO IR of ``serve``: ``path`` (``.xml``) and its weights ``.bin`` beside it.

    Args:
        graph, serve, signature: as the other writers (``ServingGraph``).
        path: the ``.xml`` file to write.
        metadata: dict stored in the IR's ``rt_info`` under ``METADATA_KEY``.
        precision: ``"f32"``, ``"bf16"`` (the same f32 IR, compiled with a bf16 hint)
            or ``"int8"`` (quantized by NNCF on ``calibration``).
        calibration: list of (image, camera) batches; required for int8.
        form: graph form converted by OpenVINO (``export_openvino.GRAPH_FORMS``).
        group_norms: GroupNormSpec rewritten in the ``"onnx"`` form.
        ignored_patterns: node-name patterns NNCF leaves in float (int8).

    Weights are stored in f32 (not OpenVINO's default f16 compression), so an
    f32 export computes what the Keras model computes. The pair is one
    replacement (``epose.core.files.atomic_files``): both files are written
    into a hidden temporary folder beside ``path`` (the conversion's scratch
    too), which is renamed to ``.NAME.xml.XXXX.new`` once complete; then the
    weights and the graph are renamed into place. A kill between those two
    renames leaves the ``.new`` folder: ``ExportedModel`` refuses the pair
    while it is there, and the next export of ``path`` moves the rest in first.
    """
    ov = export_openvino.openvino_module()
    export_openvino.check_precision(precision)
    if precision == "int8" and not calibration:
        raise ValueError("An int8 OpenVINO export needs calibration images (--calibration-data PATH).")
    path = pathlib.Path(path)
    with files.atomic_files(*export_files("openvino", path)) as folder:
        model = export_openvino.convert(
            serve, signature, form, scratch=folder,
            write_savedmodel=lambda scratch: _write_savedmodel_folder(graph, serve, signature, scratch),
            onnx_proto=lambda: rewritten_onnx_proto(serve, signature, group_norms=group_norms))
        if precision == "int8":
            model = export_openvino.quantize(model, calibration, ignored_patterns)
        if metadata is not None:
            model.set_rt_info(json.dumps(metadata), [METADATA_KEY])
        ov.save_model(model, os.fspath(folder / path.name), compress_to_fp16=False)
    return path
