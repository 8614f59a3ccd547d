"""Writers of a serving function as SavedModel, ONNX and TFLite, each atomic.

Every writer builds the export at a temporary path beside its target and moves
it into place only when it is complete (``epose.core.files``): re-exporting
over an existing export leaves either the old one or the new one, never a
mixture or nothing.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings

import keras
import tensorflow as tf

from epose.apps.export_format import METADATA_FILE, METADATA_KEY, metadata_file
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


def write_onnx(serve, signature, path, metadata=None, opset=ONNX_OPSET, group_norms=()):
    """An ONNX file of ``serve`` at ``path``, with ``metadata`` in its ``metadata_props``.

    The GroupNormalization layers in ``group_norms`` (GroupNormSpec) are
    rewritten as InstanceNormalization in NCHW (``epose.apps.onnx_rewrite``),
    the same normalisation in a form that ONNX Runtime runs faster.
    """
    proto = onnx_proto(serve, signature, opset)
    group_norms = list(group_norms)
    if group_norms:
        proto, replaced = group_norms_to_instance_norms(proto, group_norms)
        if replaced < len(group_norms):
            warnings.warn(f"ONNX export: {len(group_norms) - replaced} of {len(group_norms)} GroupNormalization "
                          "layers kept tf2onnx's slower lowering (their converted nodes had another shape).")
    if metadata is not None:
        entry = proto.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(metadata)
    return write_atomically(path, proto.SerializeToString())


def write_tflite(graph, serve, signature, path, metadata=None):
    """A TFLite file of ``serve`` (signature ``serve``) at ``path``, ``metadata`` in ``PATH.json`` beside it.

    The model is converted through a temporary SavedModel; each file is
    replaced atomically, the model first.
    """
    with tempfile.TemporaryDirectory(prefix="epose_tflite_") as folder:
        _write_savedmodel_folder(graph, serve, signature, folder)
        converter = tf.lite.TFLiteConverter.from_saved_model(folder, signature_keys=["serve"])
        data = converter.convert()
    write_atomically(path, data)
    if metadata is not None:
        write_atomically(metadata_file(path, "tflite"), json.dumps(metadata, indent=2))
    return path
