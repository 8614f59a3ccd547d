"""OpenVINO: conversion of a serving function to an IR, its precisions, and the compiled model that runs it.

* Graph forms (``GRAPH_FORMS``): ``"savedmodel"`` lets OpenVINO convert the
  TensorFlow SavedModel of the serving function itself; ``"onnx"`` converts the
  project's ONNX file (GroupNormalization rewritten as InstanceNormalization in
  NCHW, the form ONNX Runtime runs fastest). ``DEFAULT_GRAPH_FORM`` is the one
  OpenVINO's CPU plugin runs faster (docs/formats/export.md).
* Precisions (``epose.apps.export_format.PRECISIONS``): ``f32`` compiles with
  an f32 inference-precision hint (on CPUs with bf16 units OpenVINO would
  otherwise pick bf16 by itself); ``bf16`` stores the same f32 IR and compiles
  it with a bf16 hint, which only CPUs reporting ``BF16`` in
  ``OPTIMIZATION_CAPABILITIES`` honour; ``int8`` is an IR quantized after
  training by NNCF on calibration inputs (``epose.apps.calibration``), its
  remaining float layers (the camera and box arithmetic, ``FLOAT_LAYERS``,
  and what the user names) run in f32.

OpenVINO and NNCF are optional (the ``openvino`` extra) and imported in the
functions that need them.
"""

from __future__ import annotations

import os
import re
import tempfile

from epose.core.cli import InputError

GRAPH_FORMS = ("savedmodel", "onnx")
DEFAULT_GRAPH_FORM = "savedmodel"
DEVICE = "CPU"
# The inference-precision hint that each export precision compiles with.
INFERENCE_PRECISION = {"f32": "f32", "bf16": "bf16", "int8": "f32"}


_GENERIC_NAME = re.compile(r"^(Group)?Convolution_\d+$")
# Node-name patterns that int8 always leaves in float: the layers that compute with the camera
# input (fx, fy, cx, cy, the depth norm, the image scale; with ``--depth anchor`` also the depth
# itself, "translation_depth") and the box arithmetic. Elementwise
# operations that int8 does not make faster, and whose ranges (products up to about 1e5 in the
# translation) leave 8-bit steps of hundreds of millimetres. The anchor offsets of the
# translation ("translation_regression", within +-320 px) stay quantized: left in float with a
# static batch, OpenVINO's CPU plugin broadcasts their sum to (B, A, A) and the model does not compile.
FLOAT_LAYERS = (r".*/translation/.*", r".*/translation_depth/.*", r".*/boxes/.*")


def openvino_module():
    try:
        import openvino  # optional: the ``openvino`` extra
    except ImportError as error:
        raise ValueError("OpenVINO exports need the openvino package: pip install -e .[openvino]") from error
    return openvino


def cpu_capabilities():
    """The OPTIMIZATION_CAPABILITIES of OpenVINO's CPU plugin on this machine (list of str, e.g. ["FP32", "INT8", "BF16"])."""
    return list(openvino_module().Core().get_property(DEVICE, "OPTIMIZATION_CAPABILITIES"))


def check_precision(precision, capabilities=None):
    """Raises ValueError unless this CPU (or ``capabilities``, a list of str) can run ``precision``.

    bf16 needs ``"BF16"`` among the CPU plugin's capabilities (AVX512-BF16 or
    AMX); without it OpenVINO would silently run f32 and the export would
    claim a precision it does not have.
    """
    if precision != "bf16":
        return
    capabilities = cpu_capabilities() if capabilities is None else list(capabilities)
    if "BF16" not in capabilities:
        raise ValueError(
            f"--precision bf16 needs a CPU with bfloat16 units (AVX512-BF16 or AMX); OpenVINO reports this CPU's "
            f"OPTIMIZATION_CAPABILITIES as {capabilities}. Use --precision f32 or int8 here, or export on such a CPU."
        )


def compile_config(precision="f32", num_threads=None, profile=False):
    """The CPU plugin properties for ``precision``: latency hint, inference precision, threads, and with
    ``profile`` the per-node counters (``InferRequest.profiling_info``; they cost a little time per call)."""
    config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": INFERENCE_PRECISION[precision]}
    if num_threads:
        config["INFERENCE_NUM_THREADS"] = int(num_threads)
    if profile:
        config["PERF_COUNT"] = True
    return config


def compile_model(model, precision="f32", num_threads=None, profile=False):
    """An OpenVINO CompiledModel of ``model`` (an ov.Model or an ``.xml`` path) on the CPU (``compile_config``)."""
    core = openvino_module().Core()
    if not hasattr(model, "get_ops"):
        model = core.read_model(os.fspath(model))
    return core.compile_model(model, DEVICE, compile_config(precision, num_threads, profile))


def convert(serve, signature, form=DEFAULT_GRAPH_FORM, write_savedmodel=None, onnx_proto=None, scratch=None):
    """An ov.Model of ``serve`` (signature tensors -> dict of tensors by name) in graph form ``form``.

    Args:
        serve, signature: the serving function and its [image, camera] tf.TensorSpec.
        form: one of ``GRAPH_FORMS``.
        write_savedmodel: callable(folder) writing the SavedModel of ``serve`` (form "savedmodel").
        onnx_proto: callable() -> onnx.ModelProto of ``serve`` (form "onnx").
        scratch: folder for the graph written for the conversion (removed after it);
            None: the system's temporary folder. The writer passes its own
            temporary folder beside the export, so that a kill leaves nothing elsewhere.
    Returns:
        ov.Model with inputs ``image`` (B, S, S, 3) and ``camera`` (B, 6); B as in ``signature``.
    """
    if form not in GRAPH_FORMS:
        raise ValueError(f"Unknown OpenVINO graph form {form!r}; use one of {GRAPH_FORMS}.")
    ov = openvino_module()
    with tempfile.TemporaryDirectory(prefix="epose_openvino_", dir=scratch) as folder:
        if form == "savedmodel":
            write_savedmodel(folder)
            model = ov.convert_model(folder)
        else:
            path = os.path.join(folder, "model.onnx")
            with open(path, "wb") as stream:
                stream.write(onnx_proto().SerializeToString())
            model = ov.convert_model(path)
    # tf2onnx names the ONNX inputs "image:0"; both forms get the signature's names.
    for port, spec in zip(sorted(model.inputs, key=lambda p: _base_name(p) != "image"), ("image", "camera")):
        port.get_tensor().set_names({spec})
    for port in model.outputs:
        port.get_tensor().set_names({_base_name(port)})
    name_convolutions(model)
    return model


def name_convolutions(model):
    """Names OpenVINO's convolutions after the Keras layer they compute; returns how many were renamed.

    The TensorFlow front end calls them ``Convolution_123``; their bias
    addition keeps the layer's path (``.../rotation_net/rotation-0/BiasAdd``).
    Each convolution takes its consumer's path and its own type
    (``.../rotation-0/Convolution``, the depthwise half of a separable
    convolution ``.../rotation-0/GroupConvolution``), with ``_2``, ``_3``...
    where a head shared by the pyramid levels repeats a name, so that
    ``--int8-ignore`` patterns can name a head or a layer.
    """
    used = {op.get_friendly_name() for op in model.get_ops()}
    renamed = 0
    # Consumers first: a pointwise convolution is named before the depthwise one it consumes.
    for op in reversed(model.get_ordered_ops()):
        kind, name = op.get_type_name(), op.get_friendly_name()
        if kind not in ("Convolution", "GroupConvolution") or not _GENERIC_NAME.match(name):
            continue
        consumers = [target.get_node().get_friendly_name() for target in op.output(0).get_target_inputs()]
        if not consumers or "/" not in consumers[0]:
            continue
        base = f"{consumers[0].rsplit('/', 1)[0]}/{kind}"
        new, count = base, 1
        while new in used:
            count += 1
            new = f"{base}_{count}"
        op.set_friendly_name(new)
        used.add(new)
        renamed += 1
    return renamed


def _base_name(port):
    """A port's name without tf2onnx's ``:0`` suffix."""
    return port.get_any_name().split(":")[0]


def quantize(model, batches, ignored_patterns=()):
    """The ov.Model quantized to int8 by NNCF's post-training quantization.

    The layers of ``FLOAT_LAYERS`` always stay in float; NNCF's bias correction
    is off, since its fast form leaves a graph with layers in float that OpenVINO
    cannot compile.

    Args:
        model: ov.Model with inputs ``image``, ``camera``.
        batches: list of (image (B, S, S, 3), camera (B, 6)) float32 calibration inputs,
            preprocessed as inference does (``epose.apps.calibration``).
        ignored_patterns: regular expressions of further OpenVINO node names left in float
            (e.g. a pose head's layers, when int8 costs them accuracy).
    Raises:
        InputError: the quantized model does not compile (names in ``ignored_patterns``
            that cut through a part OpenVINO rewrites).
    """
    if not batches:
        raise ValueError("int8 quantization needs at least one calibration image.")
    try:
        import nncf  # optional: the ``openvino`` extra
        from nncf.quantization.advanced_parameters import AdvancedQuantizationParameters
    except ImportError as error:
        raise ValueError("--precision int8 needs NNCF: pip install -e .[openvino]") from error
    dataset = nncf.Dataset(batches, lambda batch: {"image": batch[0], "camera": batch[1]})
    patterns = list(FLOAT_LAYERS) + list(ignored_patterns)
    quantized = nncf.quantize(model, dataset, subset_size=len(batches),
                              ignored_scope=nncf.IgnoredScope(patterns=patterns, validate=False),
                              advanced_parameters=AdvancedQuantizationParameters(disable_bias_correction=True))
    # Nodes left in float can cut through the shapes NNCF rewrites (the detection filter's broadcasts
    # after the translation head): found here, not when the export is loaded for inference.
    try:
        compile_model(quantized, "int8")
    except RuntimeError as error:
        detail = " ".join(line.strip() for line in str(error).splitlines() if line.strip())[:300]
        given = f"--int8-ignore {' '.join(ignored_patterns)}: " if ignored_patterns else ""
        raise InputError(
            f"{given}the int8 model with these nodes left in float does not compile in OpenVINO ({detail}); "
            "name only a head's own layers, e.g. '.*translation_net/.*'"
        ) from error
    return quantized
