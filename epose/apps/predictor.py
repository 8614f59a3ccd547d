"""The model behind inference and export: from ``--weights`` and the model flags to a predictor.

``--weights`` is an original ``.h5``, this project's checkpoint or run folder
(whose ``config.json`` supplies phi and classes; otherwise
``--phi/--num-classes/--scale-subnet``), or an export (SavedModel folder,
``.onnx``, ``.tflite``) that ``epose.apps.runtime.ExportedModel`` runs.
``predict_frame`` turns one RGB image into detections in its own pixels.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from epose.apps.export_format import is_export
from epose.apps.runs import CONFIG_FILE, BadInput, class_names, class_priors, load_model, object_cubes
from epose.apps.runtime import ExportedModel
from epose.core.config import ModelConfig
from epose.core.outputs import INFERENCE_SCORE_THRESHOLD, MAX_DETECTIONS
from epose.core.preprocessing import camera_parameters, preprocess_image
from eval.detections import interpret_outputs, select_detections

def add_model_arguments(parser):
    """The model flags shared by inference.py and ``python -m efficientpose.export``."""
    group = parser.add_argument_group("model")
    group.add_argument("--weights", required=True,
                       help="original .h5, this project's checkpoint or run folder, or an export "
                            "(SavedModel folder, .onnx, .tflite)")
    group.add_argument("--config", default=None,
                       help=f"JSON ModelConfig (or a run's {CONFIG_FILE}); default: {CONFIG_FILE} in the run folder "
                            "or beside the weights")
    group.add_argument("--phi", type=int, default=None, help="scaling coefficient 0..6 (without a config)")
    group.add_argument("--num-classes", type=int, default=None, help="object classes (without a config)")
    group.add_argument("--scale-subnet", action="store_true", default=None, help="the model has ePose's scale subnet")
    group.add_argument("--norm", choices=("group", "batch"), default=None,
                       help="normalization of the pose heads (default group; ePose weights: batch)")
    group.add_argument("--input-size", type=int, default=None, help="network input side, a multiple of 128 "
                                                                   "(default: the phi's)")
    group.add_argument("--score-threshold", type=float, default=None,
                       help=f"minimum score (default: the model's configuration, {INFERENCE_SCORE_THRESHOLD} "
                            "unless it says otherwise)")
    group.add_argument("--max-detections", type=int, default=None,
                       help=f"detections per image (default {MAX_DETECTIONS})")


def load_keras(args):
    """(EfficientPose, weights file, the config file's dict) of the model flags."""
    return load_model(args.weights, args.config, phi=args.phi, num_classes=args.num_classes,
                      scale_subnet=args.scale_subnet, norm=args.norm, input_size=args.input_size,
                      score_threshold=args.score_threshold, max_detections=args.max_detections)


def load_keras_model(args):
    """EfficientPose built from the resolved configuration, with the weights loaded."""
    return load_keras(args)[0]


@dataclasses.dataclass
class Predictor:
    """A model that maps (image, camera) batches to detections.

    Attributes:
        predict: callable (B, S, S, 3), (B, 6) -> dict by prediction output name
            (``EfficientPoseModel.predict_detections``, ``ExportedModel.predict``).
        image_size: int. Network input side S, pixels.
        num_classes: int.
        translation_scale_norm: float. Divisor of the translation units (1000 for mm).
        class_names: {class id: name} from the configuration file, or {}.
        description: str.
        score_threshold: float or None (unknown). The lowest class score ``predict`` returns:
            the detection filter's threshold.
        cubes: {class id: (8, 3) cube corners, dataset units} of the run or export, or {}.
        priors: {class id: (3,) size, dataset units} that a predicted scale multiplies, of the run
            or export, or {} (then taken as the cube's extent).
    """

    predict: object
    image_size: int
    num_classes: int
    translation_scale_norm: float = ModelConfig.translation_scale_norm
    class_names: dict = dataclasses.field(default_factory=dict)
    description: str = ""
    score_threshold: float | None = None
    cubes: dict = dataclasses.field(default_factory=dict)
    priors: dict = dataclasses.field(default_factory=dict)


def _export_predictor(args):
    model = ExportedModel(args.weights, score_threshold=args.score_threshold, spin=not args.no_spin)
    cfg = model.config
    threshold = args.score_threshold if args.score_threshold is not None else \
        model.filter_config.get("score_threshold")
    common = dict(class_names=model.class_names, description=f"{model.format} export {args.weights}",
                  score_threshold=None if threshold is None else float(threshold), cubes=model.cubes,
                  priors=model.priors)
    if cfg is None:
        return Predictor(model.predict, model.image_size, int(args.num_classes or 1), **common)
    return Predictor(model.predict, model.image_size, cfg.num_classes, cfg.translation_scale_norm, **common)


def load_predictor(args):
    """A Predictor for ``--weights``: an export through ExportedModel, else the Keras model."""
    if not pathlib.Path(args.weights).exists():
        raise BadInput(f"Weights {args.weights!r} do not exist; give an .h5 weights file, a train.py run folder "
                       "or an export (ONNX, TFLite, SavedModel, OpenVINO).")
    if is_export(args.weights):
        return _export_predictor(args)
    model, weights, extra = load_keras(args)
    cfg = model.config
    return Predictor(model.predict_detections, cfg.image_size, cfg.num_classes, cfg.translation_scale_norm,
                     class_names(extra),
                     description=f"Keras phi {cfg.phi}, {cfg.num_classes} classes, weights {weights}",
                     score_threshold=float(cfg.score_threshold), cubes=object_cubes(extra),
                     priors=class_priors(extra))


def predict_frame(predictor, image_rgb, camera_matrix, score_threshold=None):
    """Detections of one RGB image.

    Args:
        predictor: Predictor. image_rgb: (H, W, 3) uint8.
        camera_matrix: (3, 3) K of the original image, pixels.
        score_threshold: float or None (keep every detection the model returns).
    Returns:
        (eval.detections.Detections in original-image pixels and radians, image scale).
    """
    image, scale = preprocess_image(image_rgb, image_size=predictor.image_size)
    camera = camera_parameters(camera_matrix, scale, predictor.translation_scale_norm)
    outputs = predictor.predict(image[None], camera[None])
    # Padding entries have score -1; without a threshold keep every real detection.
    threshold = -0.5 if score_threshold is None else score_threshold
    detections = select_detections(interpret_outputs(outputs), scale, score_threshold=threshold,
                                   max_detections=len(outputs["scores"][0]))
    # The network clips boxes to its padded square input; clip them to the image itself.
    height, width = image_rgb.shape[:2]
    detections.boxes = np.clip(detections.boxes, 0.0, [width, height, width, height])
    return detections, scale
