"""ePose for Keras 3: EfficientPose / ePose 6D object pose estimation.

Public API:
    build_efficientpose(phi, num_classes, ...) -> EfficientPoseModel, a keras.Model
        (training outputs; ``predict`` / ``predict_detections`` give detections;
        ``.training`` and ``.prediction`` views)
    preprocess_image(image_rgb, phi) -> (network input, scale)
    camera_parameters(camera_matrix, scale, translation_scale_norm=1000.0) -> (6,)
    load_weights(model, path, skip_mismatch=False) -> LoadReport
"""

import importlib as _importlib
import os as _os

_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

# The public names by the module that defines them. They are imported on first use, so that
# ``python -m efficientpose.export -h`` and code that needs only the configuration do not load
# TensorFlow.
_DEFINED_IN = {
    "PHI_TABLE": "epose.core.config",
    "ModelConfig": "epose.core.config",
    "PREDICTION_OUTPUTS": "epose.core.outputs",
    "TRAINING_OUTPUTS": "epose.core.outputs",
    "camera_parameters": "epose.core.preprocessing",
    "preprocess_image": "epose.core.preprocessing",
    "EfficientPose": "efficientpose.model",
    "EfficientPoseModel": "efficientpose.model",
    "build_efficientpose": "efficientpose.model",
    "build_from_config": "efficientpose.model",
    "load_weights": "efficientpose.weights",
}


def __getattr__(name):
    if name not in _DEFINED_IN:
        raise AttributeError(f"module 'efficientpose' has no attribute {name!r}")
    value = getattr(_importlib.import_module(_DEFINED_IN[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_DEFINED_IN))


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
