"""Export of the prediction model to SavedModel, ONNX and TFLite, and one loader for all three.

    python -m efficientpose.export --weights phi0.h5 --phi 0 --num-classes 1 \\
        --format onnx --output model.onnx
    model = ExportedModel("model.onnx")
    outputs = model.predict(image, camera)      # same dict as EfficientPose.predict

What is inside the exported graph:

* ``nms="graph"`` (default for ``savedmodel`` and ``onnx``): the whole prediction
  model, FilterDetections included (tf.map_fn over the batch and
  tf.image.non_max_suppression per class become an ONNX ``Loop`` with
  ``NonMaxSuppression``). Outputs: boxes (B, D, 4), scores (B, D), labels (B, D),
  rotations (B, D, 3), translations (B, D, 3) [, scalings (B, D, 3)].
* ``nms="numpy"`` (default and only choice for ``tflite``, whose interpreter
  cannot run the batched NMS loop: "pack.cc HaveSameShapes ... WHILE failed to
  invoke"): the graph ends before FilterDetections, with the decoded per-anchor
  outputs boxes (B, A, 4) clipped network-input pixels, classification (B, A, C)
  sigmoid scores, rotation (B, A, 3) axis-angle / pi, translation (B, A, 3) mm in
  the camera frame [, scaling (B, A, 3)]. ``ExportedModel`` then applies the
  score threshold, class-specific NMS and top-k in numpy (``filter_detections``),
  which reproduces the Keras layer's selection exactly.

Box decoding, clipping, the translation back-projection with the camera input and
the scale activation are always in the graph. The postprocessing parameters and the
ModelConfig are stored with the export: in the ONNX model's ``metadata_props``,
in ``PATH/epose_export.json`` inside a SavedModel folder, and in ``PATH.json``
beside a ``.tflite`` file.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import sys
import tempfile
import warnings

import numpy as np

from epose.core.files import write_atomically

FORMATS = ("savedmodel", "onnx", "tflite")
NMS_MODES = ("graph", "numpy")
DEFAULT_NMS = {"savedmodel": "graph", "onnx": "graph", "tflite": "numpy"}
DETECTION_OUTPUTS = ("boxes", "scores", "labels", "rotations", "translations", "scalings")
RAW_OUTPUTS = ("boxes", "classification", "rotation", "translation", "scaling")
METADATA_KEY = "epose_export"
METADATA_FILE = "epose_export.json"
ONNX_OPSET = 17
# The prediction model's defaults (ModelConfig), used when an export carries no metadata.
DEFAULT_FILTER = dict(score_threshold=0.5, max_detections=100, nms_threshold=0.5,
                      class_specific_filter=True, nms=True)


# === Postprocessing in numpy ===


def box_iou_tf(box, boxes):
    """IoU of one box with many, exactly as tf.image.non_max_suppression computes it.

    Args:
        box: (4,) float32 corners; boxes: (N, 4) float32 corners (any corner order).
    Returns:
        (N,) float32 IoU; 0 where either box has no area.
    """
    lo_a, hi_a = np.minimum(box[:2], box[2:]), np.maximum(box[:2], box[2:])
    lo_b, hi_b = np.minimum(boxes[:, :2], boxes[:, 2:]), np.maximum(boxes[:, :2], boxes[:, 2:])
    area_a = (hi_a[0] - lo_a[0]) * (hi_a[1] - lo_a[1])
    area_b = (hi_b[:, 0] - lo_b[:, 0]) * (hi_b[:, 1] - lo_b[:, 1])
    inter = np.maximum(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b), np.float32(0)).prod(axis=1)
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where((area_a > 0) & (area_b > 0), inter / union, np.float32(0))
    return iou.astype(np.float32)


def non_max_suppression(boxes, scores, max_output_size, iou_threshold):
    """Greedy NMS with the selection rule of tf.image.non_max_suppression.

    Candidates are visited by descending score (ties: lower index first); one is
    kept unless its IoU with a kept box is above ``iou_threshold``.

    Args:
        boxes: (N, 4) float32. scores: (N,) float32. max_output_size: int.
        iou_threshold: float.
    Returns:
        (K,) int64 indices into ``boxes``, K <= max_output_size, best first.
    """
    boxes = np.asarray(boxes, np.float32)
    order = np.argsort(-np.asarray(scores, np.float32), kind="stable")
    kept = []
    threshold = np.float32(iou_threshold)
    while order.size and len(kept) < max_output_size:
        best, order = order[0], order[1:]
        kept.append(best)
        if order.size:
            order = order[box_iou_tf(boxes[best], boxes[order]) <= threshold]
    return np.asarray(kept, dtype=np.int64)


def filter_detections(boxes, classification, others, score_threshold=0.5, max_detections=100,
                      nms_threshold=0.5, class_specific_filter=True, nms=True):
    """Score threshold, NMS and top-k for one image: FilterDetections in numpy.

    Args:
        boxes: (A, 4) float32 network-input pixels. classification: (A, C) scores.
        others: list of (A, k) arrays gathered alongside (rotation, translation, scaling).
        score_threshold, max_detections, nms_threshold, class_specific_filter, nms:
            as ``efficientpose.layers.FilterDetections``.
    Returns:
        [boxes (D, 4), scores (D,), labels (D,) int32, *others (D, k)], best first,
        D = max_detections, padded with -1.
    """
    boxes = np.asarray(boxes, np.float32)
    classification = np.asarray(classification, np.float32)
    threshold = np.float32(score_threshold)

    def indices_for(scores):
        keep = np.flatnonzero(scores > threshold)
        if nms and keep.size:
            keep = keep[non_max_suppression(boxes[keep], scores[keep], max_detections, nms_threshold)]
        return keep

    if class_specific_filter:
        parts = [(indices_for(classification[:, c]), c) for c in range(classification.shape[1])]
        anchors = np.concatenate([keep for keep, _ in parts]).astype(np.int64)
        labels = np.concatenate([np.full(keep.size, c, np.int64) for keep, c in parts])
    else:
        anchors = indices_for(classification.max(axis=1)).astype(np.int64)
        labels = classification.argmax(axis=1)[anchors]
    scores = classification[anchors, labels]
    top = np.argsort(-scores, kind="stable")[:max_detections]
    anchors, labels, scores = anchors[top], labels[top], scores[top]
    pad = max_detections - top.size

    def padded(values, dtype):
        values = np.asarray(values, dtype)
        return np.concatenate([values, np.full((pad,) + values.shape[1:], -1, dtype)])

    return [padded(boxes[anchors], np.float32), padded(scores, np.float32), padded(labels, np.int32)] + [
        padded(np.asarray(o)[anchors], np.float32) for o in others
    ]


def filter_batch(raw, **filter_config):
    """``filter_detections`` over a batch of raw outputs.

    Args:
        raw: dict with ``boxes`` (B, A, 4), ``classification`` (B, A, C),
            ``rotation`` (B, A, 3), ``translation`` (B, A, 3) [, ``scaling``].
        **filter_config: arguments of ``filter_detections``.
    Returns:
        dict boxes (B, D, 4), scores (B, D), labels (B, D) int32, rotations,
        translations [, scalings] (B, D, 3).
    """
    names = ["rotation", "translation"] + (["scaling"] if raw.get("scaling") is not None else [])
    per_image = [filter_detections(raw["boxes"][b], raw["classification"][b], [raw[n][b] for n in names],
                                   **filter_config) for b in range(len(raw["boxes"]))]
    out_names = DETECTION_OUTPUTS[: 3 + len(names)]
    return {name: np.stack([p[k] for p in per_image]) for k, name in enumerate(out_names)}


# === Graphs to export ===


def _filter_layer(prediction):
    from efficientpose.layers import FilterDetections

    layers = [layer for layer in prediction.layers if isinstance(layer, FilterDetections)]
    if len(layers) != 1:
        raise ValueError(f"Expected one FilterDetections layer in {prediction.name!r}, found {len(layers)}.")
    return layers[0]


def filter_config_of_layer(layer):
    """The postprocessing parameters (dict) of a FilterDetections layer."""
    config = layer.get_config()
    return {key: config[key] for key in DEFAULT_FILTER}


def filter_config_of(prediction):
    """The postprocessing parameters (dict) of a prediction model's FilterDetections layer."""
    return filter_config_of_layer(_filter_layer(prediction))


def raw_outputs_model(prediction):
    """The prediction model cut before FilterDetections.

    Returns:
        keras.Model, inputs [image (B, S, S, 3), camera (B, 6)], outputs a dict
        boxes (B, A, 4), classification (B, A, C), rotation (B, A, 3),
        translation (B, A, 3) [, scaling (B, A, 3)] (see the module docstring).
    """
    import keras

    inputs = _filter_layer(prediction).input
    return keras.Model(prediction.inputs, dict(zip(RAW_OUTPUTS, inputs)), name="efficientpose_raw")


def _as_prediction(model):
    return getattr(model, "prediction", model)


def _serving_parts(model, nms, batch_size):
    """(keras model to track, function image, camera -> dict, input signature, output names)."""
    import tensorflow as tf

    prediction = _as_prediction(model)
    size = int(prediction.inputs[0].shape[1])
    signature = [tf.TensorSpec((batch_size, size, size, 3), tf.float32, name="image"),
                 tf.TensorSpec((batch_size, 6), tf.float32, name="camera")]
    if nms == "graph":
        names = DETECTION_OUTPUTS[: len(prediction.outputs)]
        graph = prediction
    else:
        graph = raw_outputs_model(prediction)
        names = RAW_OUTPUTS[: len(graph.outputs)]

    def serve(image, camera):
        outputs = graph([image, camera], training=False)
        if isinstance(outputs, dict):
            return {name: tf.identity(outputs[name], name=name) for name in names}
        return {name: tf.identity(o, name=name) for name, o in zip(names, outputs)}

    return graph, serve, signature, list(names)


def export_metadata(model, fmt, nms, output_names):
    """The JSON-able description stored with an export."""
    prediction = _as_prediction(model)
    config = getattr(model, "config", None)
    return {
        "format": fmt,
        "nms": nms,
        "image_size": int(prediction.inputs[0].shape[1]),
        "outputs": list(output_names),
        "filter": filter_config_of(prediction),
        "model_config": None if config is None else config.to_dict(),
    }


def write_savedmodel(graph, serve, signature, path):
    """Writes ``serve`` (tracking ``graph``'s variables) as a SavedModel with the endpoint ``serve``."""
    import keras

    archive = keras.export.ExportArchive()
    archive.track(graph)
    archive.add_endpoint("serve", serve, input_signature=signature)
    archive.write_out(os.fspath(path), verbose=False)


def write_onnx(serve, signature, path, metadata=None, opset=ONNX_OPSET, group_norms=()):
    """Converts ``serve`` (signature tensors -> dict of tensors) to ONNX with tf2onnx.

    This is tf2onnx's ``convert.from_function`` without its transpose
    optimizer: that pass takes most of the conversion time (minutes on 2
    cores) and ONNX Runtime reaches the same latency without it (measured at
    phi 0: 51 ms either way). The GroupNormalization layers in
    ``group_norms`` (GroupNormSpec) are then rewritten as InstanceNormalization
    in NCHW (``epose.apps.onnx_rewrite``), the same normalisation in a form
    ONNX Runtime runs faster. The file is written atomically.
    """
    import tensorflow as tf
    from tf2onnx import optimizer, tf_loader, tfonnx
    from tf2onnx.convert import tensor_names_from_structed

    from epose.apps.onnx_rewrite import group_norms_to_instance_norms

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
    graph = optimizer.optimize_graph(graph, optimizers=passes)
    proto = graph.make_model("efficientpose")
    group_norms = list(group_norms)
    if group_norms:
        proto, replaced = group_norms_to_instance_norms(proto, group_norms)
        if replaced < len(group_norms):
            warnings.warn(f"ONNX export: {len(group_norms) - replaced} of {len(group_norms)} GroupNormalization "
                          "layers kept tf2onnx's slower lowering (their converted nodes had another shape).")
    if metadata is not None:
        entry = proto.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(metadata)
    write_atomically(path, proto.SerializeToString())


def group_norm_specs(graph):
    """GroupNormSpec of every GroupNormalization layer of a Keras model (heads' sublayers included)."""
    import keras

    from epose.apps.onnx_rewrite import GroupNormSpec

    found = []
    for layer in graph.layers:
        candidates = [layer] + list(getattr(layer, "sublayers_by_name", dict)().values())
        for candidate in candidates:
            if isinstance(candidate, keras.layers.GroupNormalization):
                spec = GroupNormSpec.of_layer(candidate)
                if spec is not None:
                    found.append(spec)
    return found


def write_tflite(graph, serve, signature, path):
    """Converts ``serve`` to TFLite through a temporary SavedModel (signature ``serve``)."""
    import tensorflow as tf

    with tempfile.TemporaryDirectory(prefix="epose_tflite_") as folder:
        write_savedmodel(graph, serve, signature, folder)
        converter = tf.lite.TFLiteConverter.from_saved_model(folder, signature_keys=["serve"])
        data = converter.convert()
    write_atomically(path, data)


def export_model(model, fmt, output, nms=None, batch_size=None):
    """Exports a prediction model.

    Args:
        model: EfficientPose (``build_efficientpose``) or its prediction keras.Model.
        fmt: str. ``"savedmodel"`` (a folder), ``"onnx"`` or ``"tflite"`` (a file).
        output: path to write.
        nms: ``"graph"`` or ``"numpy"``; None picks ``DEFAULT_NMS[fmt]``.
        batch_size: int or None (dynamic). TFLite is always exported for batch 1.
    Returns:
        pathlib.Path of the export.
    Raises:
        ValueError: unknown format or NMS mode, or ``tflite`` with ``nms="graph"``.
    """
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
    if fmt == "tflite":
        batch_size = 1
    output = pathlib.Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    graph, serve, signature, names = _serving_parts(model, nms, batch_size)
    metadata = export_metadata(model, fmt, nms, names)
    if fmt == "savedmodel":
        if output.exists():
            shutil.rmtree(output)
        write_savedmodel(graph, serve, signature, output)
        (output / METADATA_FILE).write_text(json.dumps(metadata, indent=2))
    elif fmt == "onnx":
        write_onnx(serve, signature, output, metadata, group_norms=group_norm_specs(graph))
    else:
        write_tflite(graph, serve, signature, output)
        write_atomically(f"{output}.json", json.dumps(metadata, indent=2))
    return output


# === Loading ===


def detect_format(path):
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


def onnx_session(path, providers=None, num_threads=None, spin=True):
    """An ONNX Runtime InferenceSession (CPU unless ``providers`` says otherwise).

    Args:
        path: .onnx file.
        providers: execution providers; None: ["CPUExecutionProvider"].
        num_threads: int or None (ONNX Runtime's default: the physical cores).
        spin: bool. Worker threads spin between operators (ONNX Runtime's
            default; see ``ExportedModel``) or sleep.
    """
    import onnxruntime as ort

    options = ort.SessionOptions()
    if num_threads:
        options.intra_op_num_threads = int(num_threads)
    for key in ("session.intra_op.allow_spinning", "session.inter_op.allow_spinning"):
        options.add_session_config_entry(key, "1" if spin else "0")
    return ort.InferenceSession(os.fspath(path), options, providers=providers or ["CPUExecutionProvider"])


def tflite_interpreter(path, num_threads=None):
    """A TFLite interpreter: ai_edge_litert's when installed, else tf.lite's (deprecated there)."""
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        import tensorflow as tf

        Interpreter = tf.lite.Interpreter
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Interpreter(model_path=os.fspath(path), num_threads=num_threads)


class ExportedModel:
    """Runs an exported model (SavedModel, ONNX or TFLite) like EfficientPose.predict.

    Args:
        path: SavedModel folder, ``.onnx`` or ``.tflite`` file.
        score_threshold: float or None. With numpy NMS, the threshold to use instead
            of the exported model's; with in-graph NMS it can only raise the
            threshold (lower-scored detections are masked with -1).
        providers: ONNX Runtime execution providers (default CPU).
        num_threads: int or None. Threads of ONNX Runtime / TFLite.
        spin: bool. Let ONNX Runtime's threads spin between operators, its own
            default: at phi 0 on 2 cores of their own the network ran in 47 ms
            spinning against 59 ms sleeping. Turn it off on a machine shared
            with busy processes: there spinning threads made the same network
            2.3x slower (240 vs 104 ms median).
    Attributes:
        format, nms, image_size, metadata (dict), config (ModelConfig or None).
    """

    def __init__(self, path, score_threshold=None, providers=None, num_threads=None, spin=True):
        self.path = pathlib.Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"Exported model {str(self.path)!r} does not exist.")
        self.format = detect_format(self.path)
        self.metadata = self._read_metadata()
        self.nms = self.metadata.get("nms", DEFAULT_NMS[self.format])
        self.filter_config = {**DEFAULT_FILTER, **self.metadata.get("filter", {})}
        self.score_threshold = score_threshold
        if score_threshold is not None and self.nms == "numpy":
            self.filter_config["score_threshold"] = float(score_threshold)
        self._spin = bool(spin)
        self._run = getattr(self, f"_load_{self.format}")(providers, num_threads)
        self.image_size = int(self.metadata.get("image_size") or self._input_size)

    # --- metadata ---
    def _read_metadata(self):
        if self.format == "savedmodel":
            file = self.path / METADATA_FILE
        elif self.format == "tflite":
            file = pathlib.Path(f"{self.path}.json")
        else:
            import onnx

            proto = onnx.load(os.fspath(self.path), load_external_data=False)
            for entry in proto.metadata_props:
                if entry.key == METADATA_KEY:
                    return json.loads(entry.value)
            file = None
        if file is not None and file.is_file():
            return json.loads(file.read_text())
        warnings.warn(f"{self.path} carries no ePose export metadata; using the default postprocessing "
                      f"{DEFAULT_FILTER} and reading the rest from the graph.")
        return {}

    @property
    def config(self):
        """The ModelConfig stored with the export, or None."""
        from epose.core.config import ModelConfig

        values = self.metadata.get("model_config")
        return None if values is None else ModelConfig.from_dict(values)

    # --- backends: each returns run(image, camera) -> dict of numpy arrays ---
    def _load_savedmodel(self, providers, num_threads):
        import tensorflow as tf

        loaded = tf.saved_model.load(os.fspath(self.path))
        serve = loaded.serve
        self._input_size = int(serve.input_signature[0].shape[1]) if serve.input_signature else None
        self._loaded = loaded

        def run(image, camera):
            return {k: np.asarray(v) for k, v in serve(tf.constant(image), tf.constant(camera)).items()}

        return run

    def _load_onnx(self, providers, num_threads):
        session = onnx_session(self.path, providers, num_threads, self._spin)
        inputs = {i.name.split(":")[0]: i.name for i in session.get_inputs()}
        names = [o.name for o in session.get_outputs()]
        shape = session.get_inputs()[[i.name for i in session.get_inputs()].index(inputs["image"])].shape
        self._input_size = shape[1] if isinstance(shape[1], int) else None
        self._session = session

        def run(image, camera):
            values = session.run(names, {inputs["image"]: image, inputs["camera"]: camera})
            return {name.split(":")[0]: value for name, value in zip(names, values)}

        return run

    def _load_tflite(self, providers, num_threads):
        interpreter = tflite_interpreter(self.path, None if num_threads is None else int(num_threads))
        runner = interpreter.get_signature_runner("serve")
        self._input_size = int(runner.get_input_details()["image"]["shape"][1])
        self._interpreter = interpreter

        def run(image, camera):
            parts = [runner(image=image[b : b + 1], camera=camera[b : b + 1]) for b in range(len(image))]
            return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

        return run

    # --- prediction ---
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
        """Detections of a batch, as ``EfficientPose.predict``.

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
        outputs = {name: outputs[name] for name in DETECTION_OUTPUTS if name in outputs}
        outputs["labels"] = outputs["labels"].astype(np.int32)
        if self.score_threshold is not None:
            drop = outputs["scores"] <= self.score_threshold
            outputs = {name: np.where(drop.reshape(drop.shape + (1,) * (value.ndim - 2)), -1, value).astype(value.dtype)
                       for name, value in outputs.items()}
        return outputs


# === CLI ===


def parse_args(argv):
    from epose.apps.inference import add_model_arguments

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
    from epose.apps.inference import load_keras_model

    try:
        args = parse_args(argv)
    except SystemExit as error:
        return int(error.code or 0)
    try:
        model = load_keras_model(args)
        path = export_model(model, args.format, args.output, nms=args.nms, batch_size=args.batch_size)
    except (FileNotFoundError, ValueError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"Exported {args.format} ({'NMS in the graph' if (args.nms or DEFAULT_NMS[args.format]) == 'graph' else 'NMS in numpy at load time'}) to {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
