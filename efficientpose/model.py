"""EfficientPose (and ePose with the scaling subnet) for phi 0-6 as one Keras model.

``EfficientPoseModel`` is a functional ``keras.Model`` whose own outputs are
the training outputs (``TRAINING_OUTPUTS``), so ``fit`` and ``evaluate`` are
Keras' own. ``predict`` runs a *prediction view*: a functional model over the
same layers that ends in the detection filter. ``get_config`` holds the
``ModelConfig``, so a ``.keras`` file rebuilds the model by itself.
"""

from __future__ import annotations

import dataclasses

import keras
import numpy as np
from keras import layers

from efficientpose.backbone import efficientnet_features
from efficientpose.bifpn import build_bifpn
from efficientpose.heads import Head
from efficientpose.layers import (
    AnchorDepth,
    BoxDepth,
    CalculateTxTy,
    ClipBoxes,
    FilterDetections,
    RegressBoxes,
    RegressTranslation,
    RotationToAxisAngle,
    ScaleActivation,
)
from efficientpose.losses import DEFAULT_LOSS_WEIGHTS, ORIGINAL_FOCAL_GAMMA, build_losses
from epose.core.anchors import DEFAULT_ANCHOR_PARAMETERS, num_anchors_for_size
from epose.core.config import ORIGINAL_LEARNING_RATE, ModelConfig
from epose.core.outputs import (
    INFERENCE_SCORE_THRESHOLD,
    MAX_DETECTIONS,
    PREDICTION_OUTPUTS,
    TRAINING_OUTPUTS,
    prediction_outputs,
)

# The optimizer of the original training script: Adam, learning rate
# ORIGINAL_LEARNING_RATE (1e-4), each variable's gradient clipped to a norm of 0.001.
ORIGINAL_CLIPNORM = 0.001

# Everything after the heads runs in float32, so that under a mixed-precision
# policy boxes, translations in mm and NMS keep full precision.
_FLOAT32 = dict(dtype="float32")

__all__ = [
    "ORIGINAL_CLIPNORM",
    "ORIGINAL_LEARNING_RATE",
    "PREDICTION_OUTPUTS",
    "TRAINING_OUTPUTS",
    "EfficientPose",
    "EfficientPoseModel",
    "build_efficientpose",
    "build_from_config",
    "original_optimizer",
]


def original_optimizer(learning_rate=ORIGINAL_LEARNING_RATE, **options):
    """Adam with the original's gradient clipping (``clipnorm`` 0.001).

    ``learning_rate`` is a float or a schedule; ``options`` go to ``keras.optimizers.Adam`` (e.g. ``use_ema``).
    """
    return keras.optimizers.Adam(learning_rate=learning_rate, clipnorm=ORIGINAL_CLIPNORM, **options)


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


def _training_graph(cfg: ModelConfig):
    """The network of ``cfg``: ([image, camera] inputs, the three training outputs)."""
    size = cfg.image_size
    image = keras.Input((size, size, 3), name="image")
    camera = keras.Input((6,), name="camera")
    backbone = efficientnet_features(image, cfg.backbone, cfg.drop_connect_rate, cfg.freeze_bn)
    pyramid = build_bifpn(backbone, cfg.bifpn_width, cfg.bifpn_depth, cfg.freeze_bn)

    heads = _heads(cfg)
    concat = {name: layers.Concatenate(axis=1, name=output, **_FLOAT32)(heads[name](pyramid))
              for name, output in (("class", "classification"), ("box", "regression"), ("rotation", "rotation"),
                                   ("translation", "translation_raw_outputs"))}
    raw_translation = concat["translation"]
    if cfg.depth_form == "anchor":
        raw_translation = AnchorDepth(size, cfg.depth_reference, name="translation_depth", **_FLOAT32)(
            [raw_translation, camera])
    elif cfg.depth_form == "box":
        raw_translation = BoxDepth(size, cfg.depth_reference, name="translation_depth", **_FLOAT32)(
            [raw_translation, camera, concat["box"]])
    xy_tz = RegressTranslation(size, name="translation_regression", **_FLOAT32)(raw_translation)
    translation = CalculateTxTy(name="translation", **_FLOAT32)([xy_tz, camera])
    pose = [concat["rotation"]]
    if cfg.scale_subnet:
        linear = cfg.scale_activation == "linear"
        raw_scaling = layers.Concatenate(axis=1, name="scaling" if linear else "scaling_raw", **_FLOAT32)(
            heads["scaling"](pyramid))
        pose.append(raw_scaling if linear else ScaleActivation(
            cfg.scale_activation, cfg.scale_offset, name="scaling", **_FLOAT32)(raw_scaling))
    transformation = layers.Concatenate(axis=-1, name="transformation", **_FLOAT32)(pose + [translation])

    expected = num_anchors_for_size(size)
    if concat["class"].shape[1] != expected:
        raise RuntimeError(f"Built {concat['class'].shape[1]} anchors for input {size}, expected {expected}.")
    return [image, camera], [concat["class"], concat["box"], transformation]


class _Views:
    """The prediction views of one model, by (score threshold, max detections, NMS threshold).

    A plain holder: Keras tracks layers, lists and dicts set on a model (and
    would save the views' layers as the model's), not this.
    """

    def __init__(self):
        self.by_filter = {}
        self.filter_inputs = None


@keras.saving.register_keras_serializable(package="efficientpose")
class EfficientPoseModel(keras.Model):
    """EfficientPose / ePose as a functional keras.Model.

    Inputs: [image (B, S, S, 3) preprocessed (``preprocess_image``),
    camera (B, 6) (``camera_parameters``)].
    Outputs (training, in ``TRAINING_OUTPUTS`` order): ``classification``
    (B, A, C) sigmoid scores, ``regression`` (B, A, 4) box deltas (ty, tx,
    th, tw) and ``transformation`` (B, A, 6 or 9) = rotation (axis-angle,
    radians / pi) | [scaling, unitless] | translation (dataset units, mm for
    Linemod, camera frame).

    ``predict`` and ``predict_on_batch`` return the detections of
    ``prediction`` instead, a list in ``prediction_output_names`` order:
    boxes (B, D, 4) network-input pixels (x1, y1, x2, y2), scores (B, D),
    labels (B, D) int32, rotations (B, D, 3) axis-angle / pi, translations
    (B, D, 3) [, scalings (B, D, 3)], padded with -1.

    Args:
        model_config: ModelConfig (or its ``to_dict()``).
        name: str. Model name.
    """

    def __init__(self, model_config, name="efficientpose", **kwargs):
        cfg = model_config if isinstance(model_config, ModelConfig) else ModelConfig.from_dict(model_config)
        inputs, outputs = _training_graph(cfg)
        super().__init__(inputs=inputs, outputs=outputs, name=name, **kwargs)
        self._model_config = cfg
        self._views = _Views()

    def __dir__(self):
        # Keras' saving and loading walk every attribute that dir() names:
        # ``prediction`` would build a view there, and loading follows
        # ``training`` (this model) without end.
        return [name for name in super().__dir__() if name not in ("prediction", "training")]

    # === Configuration ===
    @property
    def config(self) -> ModelConfig:
        """The ModelConfig that rebuilds this model."""
        return self._model_config

    def get_config(self):
        return {"model_config": self._model_config.to_dict(), "name": self.name}

    @classmethod
    def from_config(cls, config):
        return cls(**config)

    @property
    def prediction_output_names(self) -> tuple:
        """Names of the prediction outputs, in order (``scalings`` only with the scale subnet)."""
        return prediction_outputs(self._model_config.scale_subnet)

    # === Views ===
    @property
    def training(self):
        """This model: its outputs are the training outputs."""
        return self

    @property
    def prediction(self):
        """The prediction view with the config's detection filter (see ``prediction_view``)."""
        return self.prediction_view()

    def prediction_view(self, score_threshold=None, max_detections=None, nms_threshold=None):
        """A keras.Model over this model's layers that ends in the detection filter.

        Args:
            score_threshold: float in [0, 1] or None (the config's). Minimum class score kept.
            max_detections: int >= 1 or None (the config's). Detections per image.
            nms_threshold: float in (0, 1] or None (the config's). IoU above which NMS suppresses.
        Returns:
            keras.Model, inputs [image, camera], outputs as ``predict``. It
            shares every weight with this model and is built once per values.
        """
        given = dict(score_threshold=score_threshold, max_detections=max_detections, nms_threshold=nms_threshold)
        cfg = dataclasses.replace(self._model_config, **{k: v for k, v in given.items() if v is not None})
        key = (cfg.score_threshold, cfg.max_detections, cfg.nms_threshold)
        view = self._views.by_filter.get(key)
        if view is None:
            detections = FilterDetections(
                score_threshold=cfg.score_threshold, max_detections=cfg.max_detections,
                nms_threshold=cfg.nms_threshold, class_specific_filter=cfg.class_specific_filter,
                name="filtered_detections", **_FLOAT32,
            )(self._filter_inputs())
            view = self._views.by_filter[key] = keras.Model(self.inputs, detections,
                                                            name="efficientpose_prediction")
        return view

    def _filter_inputs(self):
        """[boxes (B, A, 4) pixels, classification, rotation, translation [, scaling]] tensors of the graph."""
        if self._views.filter_inputs is None:
            size = self._model_config.image_size
            boxes = RegressBoxes(size, name="boxes", **_FLOAT32)(self.get_layer("regression").output)
            boxes = ClipBoxes(size, name="clipped_boxes", **_FLOAT32)(boxes)
            names = ["classification", "rotation", "translation"] + (
                ["scaling"] if self._model_config.scale_subnet else [])
            tensors = {name: self.get_layer(name).output for name in names}
            if self._model_config.num_rotation_parameters != 3:
                tensors["rotation"] = RotationToAxisAngle(name="rotation_axis_angle", **_FLOAT32)(tensors["rotation"])
            self._views.filter_inputs = [boxes] + [tensors[name] for name in names]
        return self._views.filter_inputs

    # === Prediction ===
    def predict_step(self, data):
        image_and_camera, _, _ = keras.utils.unpack_x_y_sample_weight(data)
        return self.prediction(image_and_camera, training=False)

    def predict_detections(self, image, camera, score_threshold=None):
        """Detections of one batch, as a dict by prediction output name.

        Args:
            image: (B, S, S, 3) preprocessed images (``preprocess_image``).
            camera: (B, 6) camera vectors (``camera_parameters``).
            score_threshold: float or None (the config's). Minimum score kept.
        Returns:
            dict name -> np.ndarray, shapes as in the class docstring.
        """
        view = self.prediction_view(score_threshold)
        outputs = view.predict_on_batch([np.asarray(image, np.float32), np.asarray(camera, np.float32)])
        return dict(zip(self.prediction_output_names, (np.asarray(o) for o in outputs)))

    # === Training ===
    def compile(self, optimizer=None, loss=None, loss_weights=None, *, model_points=None, symmetric_loss="add_s",
                volume_weight=1.0, pose_loss="joint", rotation_weight=1.0, pose_weighting="anchor", scale_loss="shared",
                **kwargs):
        """keras.Model.compile with the original's training defaults.

        Args:
            optimizer: a Keras optimizer (or its name); None gives the
                original's, ``original_optimizer()`` (Adam, learning rate 1e-4,
                clipnorm 0.001).
            loss: None for the original's losses (``build_losses`` with focal
                gamma ``ORIGINAL_FOCAL_GAMMA`` = 1.5), which need
                ``model_points``; else Keras' ``loss`` argument.
            loss_weights: by training output name; None gives
                ``DEFAULT_LOSS_WEIGHTS`` (1 / 1 / 0.02).
            model_points: (C, P, 3) prior points of each class, object frame,
                mm (e.g. ``generator.get_all_3d_model_points_array_for_loss()``).
            symmetric_loss: ``"add_s"`` or ``"add_s_volume"`` (with ``loss=None``).
            volume_weight: float >= 0. Extent-term weight of ``"add_s_volume"``.
            pose_loss: ``"joint"`` (the original's) or ``"disentangled"``
                (``efficientpose.losses.TransformationLoss``), with ``loss=None``.
            rotation_weight: float > 0. Factor of the disentangled loss's
                rotation term against its translation term, with ``loss=None``.
            pose_weighting: ``"anchor"`` (the original's mean over positive
                anchors) or ``"instance"`` (every object instance alike), with
                ``loss=None``.
            scale_loss: ``"shared"`` (ePose's: the predicted scale in the point
                term) or ``"apart"`` (the scale's own term; a model with the scale
                subnet), with ``loss=None``.
            **kwargs: further ``keras.Model.compile`` arguments (``metrics``,
                ``run_eagerly``, ``jit_compile``, ...).
        """
        if loss is None:
            if model_points is None:
                raise ValueError(
                    "compile() without loss= builds the original's losses, which need the classes' prior points: "
                    "pass model_points= (num_classes, num_points, 3) in mm, e.g. "
                    "generator.get_all_3d_model_points_array_for_loss(), or pass an explicit loss=.")
            loss = build_losses(model_points, scale_subnet=self._model_config.scale_subnet,
                                num_rotation_parameters=self._model_config.num_rotation_parameters,
                                symmetric_loss=symmetric_loss, volume_weight=volume_weight,
                                focal_gamma=ORIGINAL_FOCAL_GAMMA, pose_loss=pose_loss,
                                rotation_weight=rotation_weight, pose_weighting=pose_weighting,
                                scale_loss=scale_loss)
        elif model_points is not None:
            raise ValueError("compile() got both loss= and model_points=; model_points= only builds the default "
                             "losses, so pass one of them.")
        super().compile(optimizer=original_optimizer() if optimizer is None else optimizer, loss=loss,
                        loss_weights=dict(DEFAULT_LOSS_WEIGHTS) if loss_weights is None else loss_weights,
                        **kwargs)

    def compile_from_config(self, config):
        # Keras skips a custom compile() when loading; the saved config holds
        # explicit losses and weights, so compile() takes it as it is.
        self.compile(**keras.saving.deserialize_keras_object(config))
        if self.built:
            self.optimizer.build(self.trainable_variables)


# The public name of the model class.
EfficientPose = EfficientPoseModel


def build_from_config(cfg: ModelConfig) -> EfficientPoseModel:
    """The model of ``cfg`` (a ModelConfig)."""
    return EfficientPoseModel(cfg)


def build_efficientpose(
    phi,
    num_classes,
    *,
    scale_subnet=False,
    norm="group",
    scale_activation="linear",
    score_threshold=INFERENCE_SCORE_THRESHOLD,
    max_detections=MAX_DETECTIONS,
    freeze_bn=False,
    **overrides,
) -> EfficientPoseModel:
    """Builds EfficientPose for ``phi`` in 0..6, optionally with ePose's scaling subnet.

    Args:
        phi: int. Scaling coefficient (input 512 .. 1408 px, backbone B0 .. B6).
        num_classes: int. Object classes.
        scale_subnet: bool. Add the scaling head (3 values per anchor).
        norm: str. ``"group"`` (EfficientPose) or ``"batch"`` (ePose) in the
            rotation, translation and scaling heads.
        scale_activation: str. ``"linear"`` or ``"exp_offset"``.
        score_threshold: float. Minimum score kept by ``prediction`` and ``predict``.
        max_detections: int. Detections per image.
        freeze_bn: bool. Freeze BatchNormalization layers.
        **overrides: further ``ModelConfig`` fields (``scale_offset``,
            ``input_size``, ``nms_threshold``, ...); an unknown key raises.
    Returns:
        EfficientPoseModel (``.training`` is itself, ``.prediction``, ``.config``).
    """
    values = dict(phi=phi, num_classes=num_classes, scale_subnet=scale_subnet, norm=norm,
                  scale_activation=scale_activation, score_threshold=score_threshold,
                  max_detections=max_detections, freeze_bn=freeze_bn, **overrides)
    return EfficientPoseModel(ModelConfig.from_dict(values))
