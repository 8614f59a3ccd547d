"""ePose for Keras 3: EfficientPose / ePose 6D object pose estimation.

Public API:
    build_efficientpose(phi, num_classes, ...) -> EfficientPoseModel, a keras.Model
        (training outputs; ``predict`` / ``predict_detections`` give detections;
        ``.training`` and ``.prediction`` views)
    preprocess_image(image_rgb, phi) -> (network input, scale)
    camera_parameters(camera_matrix, scale, translation_scale_norm=1000.0) -> (6,)
    load_weights(model, path, skip_mismatch=False) -> LoadReport
"""

import os as _os

_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from epose.core.config import PHI_TABLE, ModelConfig  # noqa: E402
from epose.core.outputs import PREDICTION_OUTPUTS, TRAINING_OUTPUTS  # noqa: E402
from epose.core.preprocessing import camera_parameters, preprocess_image  # noqa: E402

_MODEL_NAMES = ("EfficientPose", "EfficientPoseModel", "build_efficientpose", "build_from_config")


def __getattr__(name):
    # The model's names load TensorFlow: imported on first use, so that ``python -m efficientpose.export -h``
    # and code that needs only the configuration do not load it.
    if name in _MODEL_NAMES:
        from efficientpose import model

        return getattr(model, name)
    if name == "load_weights":
        from efficientpose.weights import load_weights

        return load_weights
    raise AttributeError(f"module 'efficientpose' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


__all__ = [
    "PHI_TABLE",
    "PREDICTION_OUTPUTS",
    "TRAINING_OUTPUTS",
    "EfficientPose",
    "EfficientPoseModel",
    "ModelConfig",
    "build_efficientpose",
    "build_from_config",
    "camera_parameters",
    "load_weights",
    "preprocess_image",
]
__version__ = "0.1.0"
