"""Runs an export (SavedModel, ONNX, TFLite or OpenVINO IR) like the Keras model: ``ExportedModel``.

    model = ExportedModel("model.onnx")
    outputs = model.predict(image, camera)      # same dict as EfficientPoseModel.predict_detections

An ONNX export needs only ONNX Runtime, a TFLite export only a TFLite
interpreter and an OpenVINO IR only OpenVINO: TensorFlow, onnx and the
runtimes are imported in the functions that need them, each an optional
dependency of its own format.
"""

from __future__ import annotations

import json
import os
import pathlib
import warnings

import numpy as np

from epose.apps import export_openvino, tflite_metadata
from epose.apps.detection_filter import DEFAULT_FILTER, filter_batch
from epose.apps.export_format import DEFAULT_NMS, METADATA_KEY, detect_format, metadata_file
from epose.apps.runs import class_priors, object_cubes
from epose.core.cli import InputError
from epose.core.config import ModelConfig
from epose.core.files import unfinished_replacement
from epose.core.outputs import PREDICTION_OUTPUTS


def onnx_session(path, providers=None, num_threads=None, spin=True):
    """An ONNX Runtime InferenceSession (CPU unless ``providers`` says otherwise).

    Args:
        path: .onnx file.
        providers: execution providers; None: ["CPUExecutionProvider"].
        num_threads: int or None (ONNX Runtime's default: the physical cores).
        spin: bool. Worker threads spin between operators (ONNX Runtime's
            default; see ``ExportedModel``) or sleep.
    """
    import onnxruntime as ort  # optional: the ``export`` extra

    options = ort.SessionOptions()
    if num_threads:
        options.intra_op_num_threads = int(num_threads)
    for key in ("session.intra_op.allow_spinning", "session.inter_op.allow_spinning"):
        options.add_session_config_entry(key, "1" if spin else "0")
    return ort.InferenceSession(os.fspath(path), options, providers=providers or ["CPUExecutionProvider"])


def tflite_interpreter(path, num_threads=None):
    """A TFLite interpreter: ai_edge_litert's when installed, else tf.lite's (deprecated there)."""
    try:
        from ai_edge_litert.interpreter import Interpreter  # optional: the standalone TFLite runtime
    except ImportError:
        import tensorflow as tf  # only when the standalone runtime is missing

        Interpreter = tf.lite.Interpreter
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Interpreter(model_path=os.fspath(path), num_threads=num_threads)


def read_metadata(path, fmt=None) -> dict:
    """The metadata stored with an export (``epose.apps.export_format``), or {} with a warning."""
    fmt = fmt or detect_format(path)
    file = metadata_file(path, fmt)
    if fmt == "openvino":
        model = export_openvino.openvino_module().Core().read_model(os.fspath(path))
        if model.has_rt_info([METADATA_KEY]):
            return json.loads(model.get_rt_info([METADATA_KEY]).astype(str))
    elif fmt == "tflite":
        embedded = tflite_metadata.read_metadata(pathlib.Path(path).read_bytes(), METADATA_KEY)
        if embedded is not None:
            return json.loads(embedded.decode("utf-8"))
        if file.is_file():  # an export written before the metadata went inside the model
            return json.loads(file.read_text())
    elif file is None:
        import onnx  # optional: the ``export`` extra

        proto = onnx.load(os.fspath(path), load_external_data=False)
        for entry in proto.metadata_props:
            if entry.key == METADATA_KEY:
                return json.loads(entry.value)
    elif file.is_file():
        return json.loads(file.read_text())
    warnings.warn(f"{path} carries no ePose export metadata; using the default postprocessing "
                  f"{DEFAULT_FILTER} and reading the rest from the graph.")
    return {}


def _savedmodel_runner(path):
    """(run(image, camera) -> dict, input side or None, the loaded object to keep alive)."""
    import tensorflow as tf  # only SavedModel exports need TensorFlow

    loaded = tf.saved_model.load(os.fspath(path))
    serve = loaded.serve
    size = int(serve.input_signature[0].shape[1]) if serve.input_signature else None

    def run(image, camera):
        return {k: np.asarray(v) for k, v in serve(tf.constant(image), tf.constant(camera)).items()}

    return run, size, loaded


def _onnx_runner(path, providers, num_threads, spin):
    session = onnx_session(path, providers, num_threads, spin)
    # tf2onnx may name the inputs "image:0", "camera:0".
    inputs = {i.name.split(":")[0]: i for i in session.get_inputs()}
    names = [o.name for o in session.get_outputs()]
    side = inputs["image"].shape[1]

    def run(image, camera):
        values = session.run(names, {inputs["image"].name: image, inputs["camera"].name: camera})
        return {name.split(":")[0]: value for name, value in zip(names, values)}

    return run, side if isinstance(side, int) else None, session


def _openvino_runner(path, precision, num_threads):
    if precision == "bf16" and "BF16" not in export_openvino.cpu_capabilities():
        warnings.warn(f"{path} is a bf16 export but this CPU has no bfloat16 units; running it in f32.")
        precision = "f32"
    compiled = export_openvino.compile_model(path, precision, num_threads)
    request = compiled.create_infer_request()
    names = [port.get_any_name() for port in compiled.outputs]
    side = compiled.input("image").get_partial_shape()[1]

    def run(image, camera):
        results = request.infer({"image": image, "camera": camera})
        return {name: np.array(results[port]) for name, port in zip(names, compiled.outputs)}

    return run, side.get_length() if side.is_static else None, compiled


def _tflite_runner(path, num_threads):
    interpreter = tflite_interpreter(path, None if num_threads is None else int(num_threads))
    runner = interpreter.get_signature_runner("serve")
    size = int(runner.get_input_details()["image"]["shape"][1])

    def run(image, camera):
        # The TFLite export has batch 1.
        parts = [runner(image=image[b : b + 1], camera=camera[b : b + 1]) for b in range(len(image))]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    return run, size, interpreter


class LowerThresholdError(InputError):
    """A score threshold below the one an export with in-graph NMS has applied already."""


class ExportedModel:
    """Runs an exported model (SavedModel, ONNX, TFLite, OpenVINO) like EfficientPoseModel.predict_detections.

    Args:
        path: SavedModel folder, ``.onnx`` or ``.tflite`` file, or OpenVINO ``.xml``.
        score_threshold: float or None. With numpy NMS, the threshold to use instead
            of the exported model's; with in-graph NMS it can only raise the
            threshold (lower-scored detections are masked with -1), and a
            threshold below the graph's raises ``LowerThresholdError``: the
            graph has already dropped those detections.
            An OpenVINO IR whose replacement a kill interrupted (its ``.xml`` and
            ``.bin`` may not match) raises ``epose.core.cli.InputError``.
        providers: ONNX Runtime execution providers (default CPU).
        num_threads: int or None. Threads of ONNX Runtime / TFLite / OpenVINO.
        spin: bool. Let ONNX Runtime's threads spin between operators, its own
            default and the faster choice on cores of their own. Turn it off on
            a machine shared with busy processes, where spinning threads take
            the cores from the others and from each other.
    Attributes:
        format, nms, precision ("f32", or an OpenVINO export's "bf16" / "int8"),
        image_size, metadata (dict), filter_config (dict), config (ModelConfig or None),
        class_names ({class id: name}, {} when the export carries none), cubes ({class id: (8, 3)
        corners}, {} when it carries none), priors ({class id: (3,) size a predicted scale
        multiplies}, {} when it carries none).
    """

    def __init__(self, path, score_threshold=None, providers=None, num_threads=None, spin=True):
        self.path = pathlib.Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"Exported model {str(self.path)!r} does not exist.")
        self.format = detect_format(self.path)
        pending = unfinished_replacement(self.path) if self.format == "openvino" else None
        if pending is not None:  # epose.apps.export_writers.write_openvino: .bin moved in, .xml not yet
            raise InputError(
                f"{self.path}: the export that replaced it was stopped between its .bin and its .xml ({pending.name} "
                f"is left beside it), so the two may not match; export it again, which first completes that "
                f"replacement.")
        self.metadata = read_metadata(self.path, self.format)
        self.nms = self.metadata.get("nms", DEFAULT_NMS[self.format])
        self.precision = self.metadata.get("precision", "f32")
        self.filter_config = {**DEFAULT_FILTER, **self.metadata.get("filter", {})}
        self.score_threshold = score_threshold
        exported = self.filter_config.get("score_threshold")
        if score_threshold is not None and self.nms != "numpy" and exported is not None and \
                float(score_threshold) < float(exported):
            raise LowerThresholdError(
                f"{self.path} filters its detections in the graph at score {float(exported):g}; a lower score "
                f"threshold ({float(score_threshold):g}) cannot bring back what the graph dropped. Export again "
                f"with --score-threshold {float(score_threshold):g}, or with --nms numpy (the threshold is then "
                f"chosen at inference), or give a threshold of at least {float(exported):g}.")
        if score_threshold is not None and self.nms == "numpy":
            self.filter_config["score_threshold"] = float(score_threshold)
        if self.format == "savedmodel":
            self._run, size, self._backend = _savedmodel_runner(self.path)
        elif self.format == "onnx":
            self._run, size, self._backend = _onnx_runner(self.path, providers, num_threads, bool(spin))
        elif self.format == "openvino":
            self._run, size, self._backend = _openvino_runner(self.path, self.precision, num_threads)
        else:
            self._run, size, self._backend = _tflite_runner(self.path, num_threads)
        self.image_size = int(self.metadata.get("image_size") or size)

    @property
    def config(self):
        """The ModelConfig stored with the export, or None."""
        values = self.metadata.get("model_config")
        return None if values is None else ModelConfig.from_dict(values)

    @property
    def class_names(self):
        """{class id: name} stored with the export, or {}."""
        return {int(k): str(v) for k, v in (self.metadata.get("class_names") or {}).items()}

    @property
    def cubes(self):
        """{class id: (8, 3) cube corners, dataset units} stored with the export, or {}."""
        return object_cubes(self.metadata)

    @property
    def priors(self):
        """{class id: (3,) size a predicted scale multiplies, dataset units} stored with the export, or {}."""
        return class_priors(self.metadata)

    def predict_raw(self, image, camera):
        """The graph's own outputs by name (per-anchor outputs for numpy NMS)."""
        image = np.ascontiguousarray(image, np.float32)
        camera = np.ascontiguousarray(camera, np.float32)
        if image.ndim != 4 or image.shape[1:] != (self.image_size, self.image_size, 3):
            raise ValueError(f"image must be (B, {self.image_size}, {self.image_size}, 3), got {image.shape}.")
        if camera.shape != (image.shape[0], 6):
            raise ValueError(f"camera must be ({image.shape[0]}, 6), got {camera.shape}.")
        return self._run(image, camera)

    def predict(self, image, camera):
        """Detections of a batch, as ``EfficientPoseModel.predict_detections``.

        Args:
            image: (B, S, S, 3) float32 preprocessed images (``preprocess_image``).
            camera: (B, 6) float32 camera vectors (``camera_parameters``).
        Returns:
            dict boxes (B, D, 4) network-input pixels, scores (B, D), labels (B, D)
            int32, rotations (B, D, 3) axis-angle / pi, translations (B, D, 3) mm
            [, scalings (B, D, 3)]; padded with -1.
        """
        outputs = self.predict_raw(image, camera)
        if self.nms == "numpy":
            return filter_batch(outputs, **self.filter_config)
        outputs = {name: outputs[name] for name in PREDICTION_OUTPUTS if name in outputs}
        outputs["labels"] = outputs["labels"].astype(np.int32)
        if self.score_threshold is None:
            return outputs
        drop = outputs["scores"] <= self.score_threshold
        return {name: np.where(drop.reshape(drop.shape + (1,) * (value.ndim - 2)), -1, value).astype(value.dtype)
                for name, value in outputs.items()}
