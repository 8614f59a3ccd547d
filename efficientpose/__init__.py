"""ePose for Keras 3: EfficientPose / ePose 6D object pose estimation.

Public API:
    build_efficientpose(phi, num_classes, ...) -> EfficientPose (.training, .prediction)
    preprocess_image(image_rgb, phi) -> (network input, scale)
    camera_parameters(camera_matrix, scale, translation_scale_norm=1000.0) -> (6,)
    load_weights(model, path, skip_mismatch=False) -> LoadReport
"""

import os as _os

_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from epose.core.config import PHI_TABLE, ModelConfig  # noqa: E402
from efficientpose.model import PREDICTION_OUTPUTS, EfficientPose, build_efficientpose, build_from_config  # noqa: E402
from epose.core.preprocessing import camera_parameters, preprocess_image  # noqa: E402

__all__ = [
    "PHI_TABLE",
    "PREDICTION_OUTPUTS",
    "EfficientPose",
    "ModelConfig",
    "build_efficientpose",
    "build_from_config",
    "camera_parameters",
    "load_weights",
    "preprocess_image",
]
__version__ = "0.1.0"


def __getattr__(name):
    # load_weights pulls in h5py; import it on first use.
    if name == "load_weights":
        from efficientpose.weights import load_weights

        return load_weights
    raise AttributeError(f"module 'efficientpose' has no attribute {name!r}")
