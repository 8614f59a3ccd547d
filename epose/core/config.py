"""Hyperparameters as data: one per-phi table, validated overrides.

Every number that depends on the scaling coefficient ``phi`` lives in
``PHI_TABLE``; everything else is a documented default in ``DEFAULTS``.
The values are those of the original EfficientPose (Bukschat & Vetter 2020).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

# BatchNormalization constants of the BiFPN and the heads (the EfficientNet
# backbone keeps Keras' defaults, momentum 0.99 and epsilon 1e-3, as the
# original does).
BN_MOMENTUM = 0.997
BN_EPSILON = 1e-4

# GroupNormalization epsilon of the original (tensorflow-addons default).
GN_EPSILON = 1e-3

# phi -> per-phi hyperparameters of the original implementation.
#   input_size:        square network input, pixels
#   bifpn_width:       channels of the BiFPN and of every head
#   bifpn_depth:       number of BiFPN cells
#   subnet_depth:      separable conv layers in each head
#   iteration_steps:   refinement steps of the rotation/translation/scaling heads
#   gn_groups:         GroupNormalization groups (about 16 channels a group)
#   backbone:          EfficientNet variant
PHI_TABLE: dict[int, dict[str, Any]] = {
    0: dict(input_size=512, bifpn_width=64, bifpn_depth=3, subnet_depth=3, iteration_steps=1, gn_groups=4, backbone="B0"),
    1: dict(input_size=640, bifpn_width=88, bifpn_depth=4, subnet_depth=3, iteration_steps=1, gn_groups=4, backbone="B1"),
    2: dict(input_size=768, bifpn_width=112, bifpn_depth=5, subnet_depth=3, iteration_steps=1, gn_groups=7, backbone="B2"),
    3: dict(input_size=896, bifpn_width=160, bifpn_depth=6, subnet_depth=4, iteration_steps=2, gn_groups=10, backbone="B3"),
    4: dict(input_size=1024, bifpn_width=224, bifpn_depth=7, subnet_depth=4, iteration_steps=2, gn_groups=14, backbone="B4"),
    5: dict(input_size=1280, bifpn_width=288, bifpn_depth=7, subnet_depth=4, iteration_steps=2, gn_groups=18, backbone="B5"),
    6: dict(input_size=1408, bifpn_width=384, bifpn_depth=8, subnet_depth=5, iteration_steps=3, gn_groups=24, backbone="B6"),
}

NORMS = ("group", "batch")
SCALE_ACTIVATIONS = ("linear", "exp_offset")
# Rotation head widths by form name: the original's axis-angle / pi, the continuous 6D form.
ROTATION_PARAMETERS = {"axis_angle": 3, "6d": 6}
# Forms of the translation head's depth: the original's raw value times translation_scale_norm,
# a log-factor of each anchor's own depth (``efficientpose.layers.AnchorDepth``), or one of the depth
# at which the object fills the box predicted at the anchor (``efficientpose.layers.BoxDepth``).
DEPTH_FORMS = ("raw", "anchor", "box")

# The original's training defaults. They live here, free of TensorFlow, so that a
# command line is checked (and refused) before TensorFlow is imported.
# Loss weights of the original training script, by output name.
DEFAULT_LOSS_WEIGHTS = {"classification": 1.0, "regression": 1.0, "transformation": 0.02}
# Forms of the pose term: the original's one point loss, or rotation and translation apart.
POSE_LOSSES = ("joint", "disentangled")
# Where the pose term takes a learned scale from: the predicted one in the point term (ePose's), or the
# true one there, the predicted scale then having its own term at the true rotation and translation.
SCALE_LOSSES = ("shared", "apart")
# How the pose term averages its anchors: each positive anchor alike (the original's, so an object near
# the camera, which covers more anchors, weighs more), or each object instance alike.
POSE_WEIGHTINGS = ("anchor", "instance")
# Adam's learning rate of the original training script.
ORIGINAL_LEARNING_RATE = 1e-4
# ImageNet EfficientNet weights of the original (qubvel/efficientnet, autoaugment, no top), by phi.
IMAGENET_URL = "https://github.com/Callidior/keras-applications/releases/download/efficientnet/"
IMAGENET_NOTOP_SHA256 = {
    0: "c1421ad80a9fc67c2cc4000f666aa50789ce39eedb4e06d531b0c593890ccff3",
    1: "75de265d03ac52fa74f2f510455ba64f9c7c5fd96dc923cd4bfefa3d680c4b68",
    2: "433b60584fafba1ea3de07443b74cfd32ce004a012020b07ef69e22ba8669333",
}


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild an EfficientPose / ePose graph.

    Attributes:
        phi: int. Scaling coefficient, 0..6.
        num_classes: int. Number of object classes (>= 1).
        scale_subnet: bool. Add the ePose scaling head (3 values per anchor).
        norm: str. Normalization of the rotation, translation and scaling
            heads: ``"group"`` (original EfficientPose) or ``"batch"`` (ePose).
        scale_activation: str. ``"linear"`` (ePose: the raw head output is the
            scale) or ``"exp_offset"`` (scale = exp(raw) + scale_offset).
        scale_offset: float. Lower bound of the scale with ``exp_offset``.
        scale_head_activation: str. Activation inside the scaling head; the
            ePose code uses ``"relu"`` there (``"swish"`` elsewhere).
        num_rotation_parameters: int. The rotation head's form: 3 (axis-angle
            / pi, the original's) or 6 (the continuous 6D form, two matrix
            columns; ``efficientpose.rotations``). Prediction outputs are
            axis-angle / pi in both cases.
        depth_form: str. The translation head's depth: ``"raw"`` (the
            original's: the head's value times ``translation_scale_norm``) or
            ``"anchor"`` (the head's value is the log of a factor of the depth
            at which an object of ``depth_reference`` fills its anchor) or
            ``"box"`` (the same with the box predicted at the anchor).
        depth_reference: float. With ``depth_form="anchor"`` or ``"box"``: an object size
            in dataset units (mm for Linemod), best that of the dataset's objects.
        score_threshold: float. Minimum class score kept by the prediction model.
        max_detections: int. Detections per image after NMS (padded with -1).
        nms_threshold: float. IoU above which NMS suppresses a box.
        class_specific_filter: bool. NMS per class (original) or over the best class.
        freeze_bn: bool. Keep BatchNormalization statistics fixed in training.
        input_size: int or None. Override of the per-phi input size, a
            multiple of 128 (for quick experiments); None keeps the original.
        translation_scale_norm: float. Default divisor of the translation
            units (1000 for mm datasets, see ``camera_parameters``).
        drop_connect_rate: float. Stochastic depth of the backbone blocks.
    """

    phi: int = 0
    num_classes: int = 1
    scale_subnet: bool = False
    norm: str = "group"
    scale_activation: str = "linear"
    scale_offset: float = 0.2
    scale_head_activation: str = "relu"
    num_rotation_parameters: int = 3
    depth_form: str = "raw"
    depth_reference: float = 150.0
    score_threshold: float = 0.5
    max_detections: int = 100
    nms_threshold: float = 0.5
    class_specific_filter: bool = True
    freeze_bn: bool = False
    input_size: int | None = None
    translation_scale_norm: float = 1000.0
    drop_connect_rate: float = 0.2

    def __post_init__(self):
        if not isinstance(self.phi, int) or isinstance(self.phi, bool) or self.phi not in PHI_TABLE:
            raise ValueError(f"phi must be one of {sorted(PHI_TABLE)}, got {self.phi!r}.")
        if not isinstance(self.num_classes, int) or self.num_classes < 1:
            raise ValueError(f"num_classes must be an integer >= 1, got {self.num_classes!r}.")
        if self.norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {self.norm!r}.")
        if self.scale_activation not in SCALE_ACTIVATIONS:
            raise ValueError(
                f"scale_activation must be one of {SCALE_ACTIVATIONS}, got {self.scale_activation!r}."
            )
        if self.scale_head_activation not in ("relu", "swish"):
            raise ValueError(
                f"scale_head_activation must be 'relu' or 'swish', got {self.scale_head_activation!r}."
            )
        if self.num_rotation_parameters not in ROTATION_PARAMETERS.values():
            raise ValueError(
                f"num_rotation_parameters must be 3 (axis-angle) or 6 (the 6D form), "
                f"got {self.num_rotation_parameters!r}."
            )
        if self.depth_form not in DEPTH_FORMS:
            raise ValueError(f"depth_form must be one of {DEPTH_FORMS}, got {self.depth_form!r}.")
        if not self.depth_reference > 0:
            raise ValueError(f"depth_reference must be > 0 (an object size in dataset units), "
                             f"got {self.depth_reference!r}.")
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {self.score_threshold!r}.")
        if not 0.0 <= self.drop_connect_rate < 1.0:
            raise ValueError(f"drop_connect_rate must be a probability in [0, 1), got {self.drop_connect_rate!r}.")
        if not isinstance(self.max_detections, int) or self.max_detections < 1:
            raise ValueError(f"max_detections must be an integer >= 1, got {self.max_detections!r}.")
        if not 0.0 < self.nms_threshold <= 1.0:
            raise ValueError(f"nms_threshold must be in (0, 1], got {self.nms_threshold!r}.")
        if self.input_size is not None and (
            not isinstance(self.input_size, int) or self.input_size < 128 or self.input_size % 128
        ):
            raise ValueError(
                f"input_size must be a positive multiple of 128 (e.g. 256, 512), got {self.input_size!r}."
            )
        if self.translation_scale_norm <= 0:
            raise ValueError(
                f"translation_scale_norm must be > 0, got {self.translation_scale_norm!r}."
            )

    # === Derived values ===
    @property
    def image_size(self) -> int:
        """Side of the square network input in pixels."""
        return self.input_size or PHI_TABLE[self.phi]["input_size"]

    def __getattr__(self, name):
        # Per-phi values read as attributes: cfg.bifpn_width, cfg.backbone, ...
        table = PHI_TABLE.get(object.__getattribute__(self, "phi"), {})
        if name in table:
            return table[name]
        raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")

    @property
    def transformation_width(self) -> int:
        """Width of the ``transformation`` output: rotation [+ scaling] + translation."""
        return self.num_rotation_parameters + (3 if self.scale_subnet else 0) + 3

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "ModelConfig":
        """Builds a config from a mapping, rejecting unknown keys by name."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise KeyError(f"Unknown model configuration keys {unknown}; known keys are {sorted(known)}.")
        return cls(**dict(values))
