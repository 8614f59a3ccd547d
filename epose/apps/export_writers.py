"""Writers of a serving function as SavedModel, ONNX, TFLite and OpenVINO IR, each atomic.

Every writer builds the export at a temporary path beside its target and moves
it into place only when it is complete (``epose.core.files``): re-exporting
over an existing export leaves either the old one or the new one, never a
mixture or nothing.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
import warnings

import keras
import tensorflow as tf

from epose.apps import export_openvino, tflite_metadata
from epose.apps.export_format import METADATA_FILE, METADATA_KEY, metadata_file, openvino_weights_file
from epose.apps.onnx_rewrite import group_norms_to_instance_norms
from epose.core.files import atomic_directory, write_atomically

ONNX_OPSET = 17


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
    with atomic_directory(path) as folder:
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
    proto = rewritten_onnx_proto(serve, signature, opset, group_norms)
    if metadata is not None:
        entry = proto.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(metadata)
    return write_atomically(path, proto.SerializeToString())


def write_tflite(graph, serve, signature, path, metadata=None):
    """A TFLite file of ``serve`` (signature ``serve``) at ``path``, ``metadata`` inside it.

    The model is converted through a temporary SavedModel. The metadata is a
    named entry of the flatbuffer (``epose.apps.tflite_metadata``), so the file
    is replaced atomically with its description; the ``PATH.json`` of an
    older export beside it is removed afterwards.
    """
    with tempfile.TemporaryDirectory(prefix="epose_tflite_") as folder:
        _write_savedmodel_folder(graph, serve, signature, folder)
        converter = tf.lite.TFLiteConverter.from_saved_model(folder, signature_keys=["serve"])
        data = converter.convert()
    if metadata is not None:
        data = tflite_metadata.with_metadata(data, METADATA_KEY, json.dumps(metadata).encode("utf-8"))
    write_atomically(path, data)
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
    f32 export computes what the Keras model computes. Both files are written
    beside their targets first; then the weights and the graph are renamed
    into place one after the other (an error between the two puts the old
    weights back), so an existing export is replaced only by a complete one.
    """
    ov = export_openvino.openvino_module()
    export_openvino.check_precision(precision)
    if precision == "int8" and not calibration:
        raise ValueError("An int8 OpenVINO export needs calibration images (--calibration-data PATH).")
    model = export_openvino.convert(
        serve, signature, form,
        write_savedmodel=lambda folder: _write_savedmodel_folder(graph, serve, signature, folder),
        onnx_proto=lambda: rewritten_onnx_proto(serve, signature, group_norms=group_norms))
    if precision == "int8":
        model = export_openvino.quantize(model, calibration, ignored_patterns)
    if metadata is not None:
        model.set_rt_info(json.dumps(metadata), [METADATA_KEY])
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        ov.save_model(model, os.fspath(folder / "model.xml"), compress_to_fp16=False)
        _replace_pair([(folder / "model.bin", openvino_weights_file(path)), (folder / "model.xml", path)])
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return path


def _replace_pair(moves):
    """Renames each (source, target) in order; if a later rename fails, the earlier targets get their old files back."""
    done = []
    try:
        for source, target in moves:
            backup = None
            if target.exists():
                backup = target.with_name(f".{target.name}.old")
                os.replace(target, backup)
            done.append((target, backup))
            os.replace(source, target)
    except BaseException:
        for target, backup in reversed(done):
            if backup is not None:
                os.replace(backup, target)
            elif target.exists():
                target.unlink()
        raise
    for _, backup in done:
        if backup is not None and backup.exists():
            backup.unlink()
