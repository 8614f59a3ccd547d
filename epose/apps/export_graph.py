"""The graph that an export holds: the prediction model with or without its detection filter.

* ``nms="graph"``: the whole prediction model, ``FilterDetections`` included
  (``tf.map_fn`` over the batch and ``tf.image.non_max_suppression`` per class
  become an ONNX ``Loop`` with ``NonMaxSuppression``). Outputs
  ``PREDICTION_OUTPUTS``: boxes (B, D, 4), scores (B, D), labels (B, D),
  rotations (B, D, 3), translations (B, D, 3) [, scalings (B, D, 3)].
* ``nms="numpy"``: the graph ends before the filter, with its inputs
  ``RAW_OUTPUTS``: boxes (B, A, 4) clipped network-input pixels,
  classification (B, A, C) sigmoid scores, rotation (B, A, 3) axis-angle / pi,
  translation (B, A, 3) dataset units (mm) in the camera frame [, scaling
  (B, A, 3)]; ``epose.apps.detection_filter`` selects the detections.

Box decoding, clipping, the translation back-projection with the camera input
and the scale activation are in the graph either way.
"""

from __future__ import annotations

import dataclasses

import keras
import tensorflow as tf

from efficientpose.layers import FilterDetections
from epose.apps.detection_filter import DEFAULT_FILTER
from epose.apps.onnx_rewrite import GroupNormSpec
from epose.apps.runs import cubes_record, priors_record
from epose.core.outputs import PREDICTION_OUTPUTS

# The inputs of FilterDetections, in its order; ``scaling`` only with the scale subnet.
RAW_OUTPUTS = ("boxes", "classification", "rotation", "translation", "scaling")


def prediction_model(model):
    """The prediction keras.Model of an EfficientPose model, or ``model`` itself if it is one."""
    return getattr(model, "prediction", model)


def filter_layer(prediction):
    """The one FilterDetections layer of a prediction keras.Model; ValueError if not exactly one."""
    found = [layer for layer in prediction.layers if isinstance(layer, FilterDetections)]
    if len(found) != 1:
        raise ValueError(f"Expected one FilterDetections layer in {prediction.name!r}, found {len(found)}.")
    return found[0]


def filter_config_of_layer(layer):
    """The postprocessing parameters (dict, keys of ``DEFAULT_FILTER``) of a FilterDetections layer."""
    config = layer.get_config()
    return {key: config[key] for key in DEFAULT_FILTER}


def filter_config_of(prediction):
    """The postprocessing parameters (dict) of a prediction model's FilterDetections layer."""
    return filter_config_of_layer(filter_layer(prediction))


def raw_outputs_model(prediction):
    """The prediction model cut before FilterDetections.

    Returns:
        keras.Model, inputs [image (B, S, S, 3), camera (B, 6)], outputs a dict
        by ``RAW_OUTPUTS`` name (see the module docstring).
    """
    inputs = filter_layer(prediction).input
    return keras.Model(prediction.inputs, dict(zip(RAW_OUTPUTS, inputs)), name="efficientpose_raw")


@dataclasses.dataclass
class ServingGraph:
    """What the writers need of one export.

    Attributes:
        model: keras.Model whose variables the export tracks.
        serve: function (image (B, S, S, 3), camera (B, 6)) -> dict of tensors by name.
        signature: [image, camera] tf.TensorSpec; B is ``batch_size`` or None.
        output_names: list of str, the keys of ``serve``'s dict.
    """

    model: keras.Model
    serve: object
    signature: list
    output_names: list


def serving_graph(model, nms, batch_size=None) -> ServingGraph:
    """The serving function of a prediction model with the filter in the graph (``nms="graph"``) or not.

    Args:
        model: EfficientPose (``build_efficientpose``) or its prediction keras.Model.
        nms: ``"graph"`` or ``"numpy"``.
        batch_size: int or None (dynamic).
    """
    prediction = prediction_model(model)
    size = int(prediction.inputs[0].shape[1])
    signature = [tf.TensorSpec((batch_size, size, size, 3), tf.float32, name="image"),
                 tf.TensorSpec((batch_size, 6), tf.float32, name="camera")]
    if nms == "graph":
        graph, names = prediction, PREDICTION_OUTPUTS[: len(prediction.outputs)]
    else:
        graph = raw_outputs_model(prediction)
        names = RAW_OUTPUTS[: len(graph.outputs)]

    def serve(image, camera):
        outputs = graph([image, camera], training=False)
        if not isinstance(outputs, dict):
            outputs = dict(zip(names, outputs))
        return {name: tf.identity(outputs[name], name=name) for name in names}

    return ServingGraph(graph, serve, signature, list(names))


def group_norm_specs(graph):
    """GroupNormSpec of every GroupNormalization layer of a Keras model (heads' sublayers included)."""
    found = []
    for layer in graph.layers:
        candidates = [layer] + list(getattr(layer, "sublayers_by_name", dict)().values())
        for candidate in candidates:
            if isinstance(candidate, keras.layers.GroupNormalization):
                spec = GroupNormSpec.of_layer(candidate)
                if spec is not None:
                    found.append(spec)
    return found


def export_metadata(model, fmt, nms, output_names, precision="f32", class_names=None, cubes=None, priors=None):
    """The JSON-able description stored with an export (see ``epose.apps.export_format``).

    ``class_names`` ({class id: name} or None) is stored as ``{"0": name, ...}``;
    ``cubes`` ({class id: (8, 3) corners, dataset units} or None) as
    ``{"0": [[x, y, z] * 8], ...}`` (``epose.apps.runs.cubes_record``); ``priors`` ({class id:
    (3,) size a predicted scale multiplies, dataset units} or None) as ``{"0": [x, y, z], ...}``
    (``epose.apps.runs.priors_record``).
    """
    prediction = prediction_model(model)
    config = getattr(model, "config", None)
    return {
        "format": fmt,
        "nms": nms,
        "precision": precision,
        "class_names": {str(k): str(v) for k, v in (class_names or {}).items()},
        "cubes": cubes_record(cubes),
        "class_priors": priors_record(priors),
        "image_size": int(prediction.inputs[0].shape[1]),
        "outputs": list(output_names),
        "filter": filter_config_of(prediction),
        "model_config": None if config is None else config.to_dict(),
    }
