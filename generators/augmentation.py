"""Data augmentation: 6DoF (in-plane rotation + scale) and RandAugment-style colour.

Both work on one image (H, W, 3) uint8 RGB in original pixels and take a
``numpy.random.Generator`` so that a batch is reproducible from a seed.

6DoF augmentation (as the original EfficientPose): the image and mask are
rotated by ``angle`` degrees about the principal point (cx, cy) and scaled by
``scale`` (in focal-normalized coordinates, so exact also when fx != fy). The pose is changed to match: the rotation about the camera z axis
is prepended to each object's rotation, the translation is rotated likewise
and its depth divided by ``scale``. 2D boxes are recomputed from the warped
mask; an object with no mask pixel left is dropped. (Dividing tz by the zoom
ignores the object's own depth extent, below a pixel for objects far from the
camera compared to their size.) Unlike the original, which divides only tz by
the zoom, the object moves along the ray of its zoomed centre and turns with
it (``zoom_pose``), so that its pose matches its zoomed appearance also near
the image border; ``view_correction=False`` restores the original rule. A zoom
of the image is affine, which no rigid motion reproduces exactly away from the
principal point: boxes of objects near the border drift by about 2 px at a
10% zoom (either rule); the in-plane rotation is exact everywhere.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from epose.core.geometry import axis_angle_to_matrix, bbox_from_mask, matrix_to_axis_angle


# === Geometry helpers ===

def rotation_about_z(angle_degrees):
    """(3, 3) rotation matrix about the camera z axis by ``angle_degrees``."""
    theta = math.radians(angle_degrees)
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def image_warp(camera_matrix, angle, scale):
    """(2, 3) affine pixel map of a camera rotation about z by ``angle`` degrees and a zoom.

    ``p' = c + F (scale * R2(angle)) F^-1 (p - c)`` with F = diag(fx, fy) and
    c the principal point: exact for any fx, fy (the original's
    ``cv2.getRotationMatrix2D`` about c assumes fx = fy).
    """
    K = np.asarray(camera_matrix, dtype=np.float64)
    F = np.diag([K[0, 0], K[1, 1]])
    linear = F @ (scale * rotation_about_z(angle)[:2, :2]) @ np.linalg.inv(F)
    centre = K[:2, 2]
    return np.concatenate([linear, (centre - linear @ centre)[:, None]], axis=1)


def rotation_between(a, b):
    """(3, 3) smallest rotation taking direction ``a`` to direction ``b``."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    sine = np.linalg.norm(axis)
    if sine < 1e-12:
        return np.eye(3)
    angle = math.atan2(sine, float(a @ b))
    return axis_angle_to_matrix(axis / sine * angle)


def zoom_pose(R, t, camera_matrix, scale):
    """The pose that shows an object as a zoom of the image by ``scale`` about (cx, cy) does.

    The object moves along the ray of its zoomed centre pixel to ``|t| / scale``
    and turns with that ray, so that it is seen from the same direction as
    before: its apparent size grows by ``scale`` and its view does not change.
    (Dividing only tz, as the original, keeps tx, ty and so views the object
    more obliquely: off by a few degrees, and by pixels, near the image
    border.)

    Args:
        R: (3, 3) rotation, t: (3,) translation (mm), camera_matrix: (3, 3).
    Returns:
        (R', t').
    """
    K = np.asarray(camera_matrix, dtype=np.float64)
    centre = K @ t
    pixel = centre[:2] / centre[2]
    zoomed = K[:2, 2] + scale * (pixel - K[:2, 2])
    ray = np.linalg.solve(K, np.array([zoomed[0], zoomed[1], 1.0]))
    new_t = ray / np.linalg.norm(ray) * (np.linalg.norm(t) / scale)
    return rotation_between(t, new_t) @ R, new_t


def augment_6dof(image, mask, rotations, translations, mask_values, camera_matrix, angle, scale,
                 view_correction=True):
    """Rotates and scales an image about its principal point, with its poses.

    Args:
        image: (H, W, 3) uint8 RGB image.
        mask: (H, W) uint8 mask.
        rotations: (N, 3) axis-angle rotations model -> camera, radians.
        translations: (N, 3) translations, mm, camera frame.
        mask_values: (N,) grey value of each object in ``mask`` (None: any non-zero).
        camera_matrix: (3, 3) intrinsics, pixels.
        angle: float. In-plane rotation, degrees (counter-clockwise about +z).
        scale: float. Zoom factor (> 1 brings objects closer).
        view_correction: bool. Move each object along its zoomed ray and turn
            it with the ray (``zoom_pose``); False: divide tz by ``scale``
            only, as the original.
    Returns:
        None when no object is left in the image; otherwise a dict with
        ``image`` (H, W, 3) uint8, ``mask`` (H, W) uint8 (nearest-neighbour
        warp), ``rotations`` (N, 3)
        radians, ``translations`` (N, 3) mm, ``bboxes`` (N, 4) pixels,
        ``translations_x_y_2D`` (N, 2) pixels and ``valid`` (N,) bool: the
        objects still visible (the other rows are meaningless).
    """
    K = np.asarray(camera_matrix, dtype=np.float64)
    height, width = image.shape[:2]
    warp = image_warp(K, angle, scale)
    new_image = cv2.warpAffine(image, warp, (width, height), flags=cv2.INTER_LINEAR)
    new_mask = cv2.warpAffine(mask, warp, (width, height), flags=cv2.INTER_NEAREST)

    num = len(rotations)
    R_z = rotation_about_z(angle)
    out = {
        "image": new_image,
        "mask": new_mask,
        "rotations": np.zeros((num, 3)),
        "translations": np.zeros((num, 3)),
        "bboxes": np.zeros((num, 4)),
        "translations_x_y_2D": np.zeros((num, 2)),
        "valid": np.zeros((num,), dtype=bool),
    }
    for i in range(num):
        # Each object's own mask, warped bilinearly and cut at one half: its
        # boundary moves by well under a pixel (nearest-neighbour warping of
        # the grey-value mask, as the original, jitters it by up to ~0.7 px).
        value = None if mask_values is None else mask_values[i]
        own = ((mask != 0) if value is None else (mask == value)).astype(np.uint8) * 255
        box = bbox_from_mask(cv2.warpAffine(own, warp, (width, height), flags=cv2.INTER_LINEAR) >= 128)
        if box is None:
            continue
        R = R_z @ axis_angle_to_matrix(rotations[i])
        t = R_z @ np.asarray(translations[i], dtype=np.float64)
        if view_correction:
            R, t = zoom_pose(R, t, K, scale)
        else:  # the original: the depth alone shrinks
            t[2] /= scale
        out["rotations"][i] = matrix_to_axis_angle(R)
        out["translations"][i] = t
        out["bboxes"][i] = box
        centre = K @ t
        out["translations_x_y_2D"][i] = centre[:2] / centre[2]
        out["valid"][i] = True
    if not out["valid"].any():
        return None
    return out


# === Colour augmentation (RandAugment's colour operations) ===
# Magnitudes follow imgaug's RandAugment as the original used it: M in
# [0, 30]; enhance factors 1 +- M * 0.9 / 30 clipped to [0.1, 1.9]; posterize
# keeps 8 - int(M * 6 / 30) bits; solarize thresholds at 256 - int(M * 256 / 30);
# cutout is one square of side M * (20 / 32) / 30 of the shorter image side,
# filled with grey 128; gaussian noise has std M / 100 * 255 per channel.

_M_MAX = 30.0
_SMOOTH_KERNEL = np.array([[1, 1, 1], [1, 5, 1], [1, 1, 1]], dtype=np.float32) / 13.0
_BLUR_KERNEL = np.ones((5, 5), dtype=np.float32)
_BLUR_KERNEL[1:4, 1:4] = 0.0
_BLUR_KERNEL /= _BLUR_KERNEL.sum()
_GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # RGB -> L


def _blend(image, other, factor):
    """``other + factor * (image - other)`` clipped to uint8 (PIL ImageEnhance)."""
    out = other + factor * (image.astype(np.float32) - other)
    return np.clip(out, 0, 255).astype(np.uint8)


def _enhance_factor(magnitude, rng):
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return float(np.clip(1.0 + sign * magnitude * 0.9 / _M_MAX, 0.1, 1.9))


def _grey(image):
    return image.astype(np.float32) @ _GREY_WEIGHTS


def op_identity(image, magnitude, rng):
    return image


def op_autocontrast(image, magnitude, rng):
    out = np.empty_like(image)
    for c in range(3):
        channel = image[..., c]
        lo, hi = int(channel.min()), int(channel.max())
        if hi <= lo:
            out[..., c] = channel
            continue
        lut = np.clip((np.arange(256) - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
        out[..., c] = cv2.LUT(channel, lut)
    return out


def op_equalize(image, magnitude, rng):
    return np.stack([cv2.equalizeHist(np.ascontiguousarray(image[..., c])) for c in range(3)], axis=-1)


def op_invert(image, magnitude, rng):
    return 255 - image


def op_posterize(image, magnitude, rng):
    bits = 8 - min(int(magnitude * 6 / _M_MAX), 6)
    keep = np.uint8((0xFF << (8 - bits)) & 0xFF)
    return image & keep


def op_solarize(image, magnitude, rng):
    threshold = 256 - int(magnitude * 256 / _M_MAX)
    lut = np.arange(256)
    lut = np.where(lut >= threshold, 255 - lut, lut).astype(np.uint8)
    return cv2.LUT(image, lut)


def op_color(image, magnitude, rng):
    return _blend(image, _grey(image)[..., None], _enhance_factor(magnitude, rng))


def op_contrast(image, magnitude, rng):
    return _blend(image, np.float32(_grey(image).mean()), _enhance_factor(magnitude, rng))


def op_brightness(image, magnitude, rng):
    return _blend(image, np.float32(0.0), _enhance_factor(magnitude, rng))


def op_sharpness(image, magnitude, rng):
    smooth = cv2.filter2D(image, -1, _SMOOTH_KERNEL, borderType=cv2.BORDER_REPLICATE).astype(np.float32)
    return _blend(image, smooth, _enhance_factor(magnitude, rng))


def op_cutout(image, magnitude, rng):
    height, width = image.shape[:2]
    side = int(round(min(height, width) * magnitude * (20.0 / 32.0) / _M_MAX))
    if side < 1:
        return image
    cy, cx = int(rng.integers(0, height)), int(rng.integers(0, width))
    out = image.copy()
    out[max(cy - side // 2, 0):cy + (side + 1) // 2, max(cx - side // 2, 0):cx + (side + 1) // 2] = 128
    return out


def op_blur(image, magnitude, rng):
    return cv2.filter2D(image, -1, _BLUR_KERNEL, borderType=cv2.BORDER_REPLICATE)


def op_smooth(image, magnitude, rng):
    return cv2.filter2D(image, -1, _SMOOTH_KERNEL, borderType=cv2.BORDER_REPLICATE)


def op_gaussian_noise(image, magnitude, rng):
    std = magnitude / 100.0 * 255.0
    noise = rng.standard_normal(image.shape, dtype=np.float32) * std
    return np.clip(image.astype(np.float32) + noise, 0, 255).astype(np.uint8)


COLOR_OPERATIONS = {
    "identity": op_identity,
    "autocontrast": op_autocontrast,
    "equalize": op_equalize,
    "invert": op_invert,
    "posterize": op_posterize,
    "solarize": op_solarize,
    "color": op_color,
    "contrast": op_contrast,
    "brightness": op_brightness,
    "sharpness": op_sharpness,
    "cutout": op_cutout,
    "blur": op_blur,
    "smooth": op_smooth,
    "gaussian_noise": op_gaussian_noise,
}


class RandAugmentColor:
    """RandAugment restricted to colour operations (no geometry): picklable.

    Each call applies ``n`` distinct operations in random order, ``n`` drawn
    from ``num_ops`` (inclusive), each with a magnitude drawn from
    ``magnitude`` (inclusive, on RandAugment's 0-30 scale).

    Args:
        num_ops: (min, max) number of operations per image, default (1, 3).
        magnitude: (min, max) magnitude, default (1, 14).
        operations: names from ``COLOR_OPERATIONS``; None for all.
    """

    def __init__(self, num_ops=(1, 3), magnitude=(1, 14), operations=None):
        self.num_ops = (int(num_ops[0]), int(num_ops[1]))
        self.magnitude = (int(magnitude[0]), int(magnitude[1]))
        self.operations = tuple(operations or COLOR_OPERATIONS)
        unknown = [name for name in self.operations if name not in COLOR_OPERATIONS]
        if unknown:
            raise ValueError(f"Unknown colour operations {unknown}; known: {sorted(COLOR_OPERATIONS)}.")
        if not 0 <= self.num_ops[0] <= self.num_ops[1] <= len(self.operations):
            raise ValueError(
                f"num_ops must satisfy 0 <= min <= max <= {len(self.operations)}, got {num_ops!r}."
            )
        if not 0 <= self.magnitude[0] <= self.magnitude[1] <= _M_MAX:
            raise ValueError(f"magnitude must satisfy 0 <= min <= max <= 30, got {magnitude!r}.")

    def __call__(self, image, rng):
        """Augments a (H, W, 3) uint8 RGB image; returns a new uint8 array."""
        count = int(rng.integers(self.num_ops[0], self.num_ops[1] + 1))
        names = rng.choice(len(self.operations), size=count, replace=False)
        for index in names:
            magnitude = float(rng.integers(self.magnitude[0], self.magnitude[1] + 1))
            image = COLOR_OPERATIONS[self.operations[index]](image, magnitude, rng)
        return np.ascontiguousarray(image, dtype=np.uint8)

    def __repr__(self):
        return f"RandAugmentColor(num_ops={self.num_ops}, magnitude={self.magnitude})"
