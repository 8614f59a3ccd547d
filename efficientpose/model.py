"""Builds EfficientPose (and ePose with the scaling subnet) for phi 0-6."""

from __future__ import annotations

import dataclasses

import keras
import numpy as np
from keras import layers

from epose.core.anchors import DEFAULT_ANCHOR_PARAMETERS, num_anchors_for_size
from efficientpose.backbone import efficientnet_features
from efficientpose.bifpn import build_bifpn
from epose.core.config import ModelConfig
from efficientpose.heads import Head
from efficientpose.layers import (
    CalculateTxTy,
    ClipBoxes,
    FilterDetections,
    RegressBoxes,
    RegressTranslation,
    ScaleActivation,
)

# Output order of the prediction model (the original's, plus scalings).
PREDICTION_OUTPUTS = ("boxes", "scores", "labels", "rotations", "translations", "scalings")
TRAINING_OUTPUTS = ("classification", "regression", "transformation")


@dataclasses.dataclass
class EfficientPose:
    """The two models of one network, sharing all weights.

    Attributes:
        training: keras.Model, inputs [image (B, S, S, 3), camera (B, 6)],
            outputs ``classification`` (B, A, C) sigmoid scores,
            ``regression`` (B, A, 4) box deltas (ty, tx, th, tw) and
            ``transformation`` (B, A, 6 or 9) = rotation (axis-angle / pi)
            | [scaling] | translation (dataset units, camera frame).
        prediction: keras.Model, same inputs, outputs in the original order
            [boxes (B, D, 4) network-input pixels, scores (B, D), labels (B, D),
            rotations (B, D, 3) axis-angle / pi, translations (B, D, 3)
            [, scalings (B, D, 3)]], padded with -1.
        config: the ModelConfig that rebuilds both.
    """

    training: keras.Model
    prediction: keras.Model
    config: ModelConfig

    @property
    def output_names(self):
        """Names of the prediction outputs, in order."""
        return PREDICTION_OUTPUTS[: 6 if self.config.scale_subnet else 5]

    def predict(self, image, camera):
        """Runs the prediction model on a batch; returns a dict by output name.

        Args:
            image: (B, S, S, 3) preprocessed images (``preprocess_image``).
            camera: (B, 6) camera vectors (``camera_parameters``).
        """
        outputs = self.prediction.predict_on_batch([np.asarray(image, np.float32), np.asarray(camera, np.float32)])
        return dict(zip(self.output_names, [np.asarray(o) for o in outputs]))


def _heads(cfg: ModelConfig):
    common = dict(width=cfg.bifpn_width, depth=cfg.subnet_depth, num_anchors=DEFAULT_ANCHOR_PARAMETERS.num_anchors,
                  freeze_bn=cfg.freeze_bn)
    pose = dict(common, iteration_steps=cfg.iteration_steps, norm=cfg.norm, gn_groups=cfg.gn_groups)
    heads = {
        "box": Head("box", outputs=[["", 4]], name="box_net", **common),
        "class": Head("class", outputs=[["", cfg.num_classes]], output_activation="sigmoid",
                      prior_probability=0.01, name="class_net", **common),
        "rotation": Head("rotation", outputs=[["", cfg.num_rotation_parameters]], name="rotation_net", **pose),
        "translation": Head("translation", outputs=[["xy", 2], ["z", 1]], name="translation_net", **pose),
    }
    if cfg.scale_subnet:
        heads["scaling"] = Head("scaling", outputs=[["", 3]], activation=cfg.scale_head_activation,
                                name="scaling_net", **pose)
    return heads


def build_from_config(cfg: ModelConfig) -> EfficientPose:
    """Builds the training and prediction models of ``cfg``."""
    size = cfg.image_size
    # === Inputs ===
    image = keras.Input((size, size, 3), name="image")
    camera = keras.Input((6,), name="camera")

    # === Features ===
    backbone = efficientnet_features(image, cfg.backbone, cfg.drop_connect_rate, cfg.freeze_bn)
    pyramid = build_bifpn(backbone, cfg.bifpn_width, cfg.bifpn_depth, cfg.freeze_bn)

    # === Heads ===
    # Everything after the heads runs in float32 (``out``), so that under a
    # mixed-precision policy boxes, translations in mm and NMS keep full precision.
    out = dict(dtype="float32")
    heads = _heads(cfg)
    concat = {name: layers.Concatenate(axis=1, name=output, **out)(heads[name](pyramid))
              for name, output in (("class", "classification"), ("box", "regression"), ("rotation", "rotation"),
                                   ("translation", "translation_raw_outputs"))}
    xy_tz = RegressTranslation(size, name="translation_regression", **out)(concat["translation"])
    translation = CalculateTxTy(name="translation", **out)([xy_tz, camera])
    boxes = RegressBoxes(size, name="boxes", **out)(concat["box"])
    boxes = ClipBoxes(size, name="clipped_boxes", **out)(boxes)
    pose = [concat["rotation"]]
    if cfg.scale_subnet:
        linear = cfg.scale_activation == "linear"
        raw_scaling = layers.Concatenate(axis=1, name="scaling" if linear else "scaling_raw", **out)(
            heads["scaling"](pyramid))
        scaling = raw_scaling if linear else ScaleActivation(
            cfg.scale_activation, cfg.scale_offset, name="scaling", **out)(raw_scaling)
        pose.append(scaling)
    transformation = layers.Concatenate(axis=-1, name="transformation", **out)(pose + [translation])

    # === Models ===
    training = keras.Model([image, camera], [concat["class"], concat["box"], transformation], name="efficientpose")
    detections = FilterDetections(
        score_threshold=cfg.score_threshold,
        max_detections=cfg.max_detections,
        nms_threshold=cfg.nms_threshold,
        class_specific_filter=cfg.class_specific_filter,
        name="filtered_detections",
        **out,
    )([boxes, concat["class"], concat["rotation"], translation] + pose[1:])
    prediction = keras.Model([image, camera], detections, name="efficientpose_prediction")
    expected = num_anchors_for_size(size)
    if training.outputs[0].shape[1] != expected:
        raise RuntimeError(f"Built {training.outputs[0].shape[1]} anchors, expected {expected}.")
    return EfficientPose(training=training, prediction=prediction, config=cfg)


def build_efficientpose(
    phi,
    num_classes,
    *,
    scale_subnet=False,
    norm="group",
    scale_activation="linear",
    score_threshold=0.5,
    max_detections=100,
    freeze_bn=False,
    **overrides,
) -> EfficientPose:
    """Builds EfficientPose for ``phi`` in 0..6, optionally with ePose's scaling subnet.

    Args:
        phi: int. Scaling coefficient (input 512 .. 1408 px, backbone B0 .. B6).
        num_classes: int. Object classes.
        scale_subnet: bool. Add the scaling head (3 values per anchor).
        norm: str. ``"group"`` (EfficientPose) or ``"batch"`` (ePose) in the
            rotation, translation and scaling heads.
        scale_activation: str. ``"linear"`` or ``"exp_offset"``.
        score_threshold: float. Minimum score kept by the prediction model.
        max_detections: int. Detections per image.
        freeze_bn: bool. Freeze BatchNormalization layers.
        **overrides: further ``ModelConfig`` fields (``scale_offset``,
            ``input_size``, ``nms_threshold``, ...); an unknown key raises.
    Returns:
        EfficientPose with ``.training``, ``.prediction`` and ``.config``.
    """
    values = dict(phi=phi, num_classes=num_classes, scale_subnet=scale_subnet, norm=norm,
                  scale_activation=scale_activation, score_threshold=score_threshold,
                  max_detections=max_detections, freeze_bn=freeze_bn, **overrides)
    return build_from_config(ModelConfig.from_dict(values))
