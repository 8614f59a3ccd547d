"""Image and camera preprocessing as the original EfficientPose (its normalisation to float32 rounding)."""

from __future__ import annotations

import cv2
import numpy as np

from epose.core.config import PHI_TABLE

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# (x / 255 - mean) / std as one multiply-add per value: x * _GAIN + _OFFSET.
_GAIN = (1.0 / (255.0 * np.asarray(IMAGENET_STD))).astype(np.float32)
_OFFSET = (-np.asarray(IMAGENET_MEAN) / np.asarray(IMAGENET_STD)).astype(np.float32)


def input_size_for_phi(phi: int) -> int:
    """Network input side (pixels) of the original for ``phi``."""
    if not isinstance(phi, int) or phi not in PHI_TABLE:
        raise ValueError(f"phi must be one of {sorted(PHI_TABLE)}, got {phi!r}.")
    return PHI_TABLE[phi]["input_size"]


def preprocess_image(image_rgb, phi=0, image_size=None):
    """Resizes, normalizes and pads an RGB image for the network.

    The longer side is resized to the input size (cv2 bilinear), values are
    scaled to [0, 1], normalized with the ImageNet mean and std, and the
    image is zero-padded at the bottom and right to a square.

    Args:
        image_rgb: (H, W, 3) uint8 or float RGB image.
        phi: int. Scaling coefficient; selects the input size.
        image_size: int or None. Overrides the input size of ``phi``.
    Returns:
        (input_image, scale): (S, S, 3) float32 network input and the resize
        factor S / max(H, W).
    """
    size = image_size or input_size_for_phi(phi)
    image = np.asarray(image_rgb)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"preprocess_image expects an HxWx3 RGB image, got an array of shape {image.shape}."
        )
    height, width = image.shape[:2]
    if height < 1 or width < 1:
        raise ValueError(f"preprocess_image got an empty image of shape {image.shape}.")
    if height > width:
        scale = size / height
        resized_height, resized_width = size, int(width * scale)
    else:
        scale = size / width
        resized_height, resized_width = int(height * scale), size
    resized = cv2.resize(image, (resized_width, resized_height))
    # Normalised straight into the padded input: no intermediate float image, no copy for the padding.
    padded = np.zeros((size, size, 3), np.float32)
    content = padded[:resized_height, :resized_width]
    np.multiply(resized, _GAIN, out=content, casting="unsafe")
    content += _OFFSET
    return padded, scale


def camera_parameters(camera_matrix, scale, translation_scale_norm=1000.0):
    """The camera input of the network.

    Args:
        camera_matrix: (3, 3) intrinsics K in pixels of the original image.
        scale: float. Resize factor returned by ``preprocess_image``.
        translation_scale_norm: float. Divisor of the translation units: the
            network predicts tz / translation_scale_norm (1000 for mm data,
            so that it works in metres internally).
    Returns:
        (6,) float32 ``[fx, fy, cx, cy, translation_scale_norm, scale]``.
    """
    K = np.asarray(camera_matrix, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"camera_matrix must be a 3x3 matrix, got an array of shape {K.shape}.")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"camera_matrix must have finite entries and fx, fy > 0, got {K.tolist()}.")
    if translation_scale_norm <= 0:
        raise ValueError(f"translation_scale_norm must be > 0, got {translation_scale_norm!r}.")
    return np.array(
        [K[0, 0], K[1, 1], K[0, 2], K[1, 2], translation_scale_norm, scale], dtype=np.float32
    )
