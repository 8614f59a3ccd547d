"""Training crops: a square window of the network input, at the input's scale.

With ``Generator(train_crop=C)`` every training image is resized as for an
``image_size`` S input (longer side S), and a C x C window of it is the
network input (C < S). The network is fully convolutional: its weights do not
depend on the input's size, so the model trained on windows is evaluated,
saved and exported at S, where the object covers (S / C)^2 times the pixels
it would cover in a C input of the whole image, at the cost of a C step.

The window is chosen at random (seeded), so that it holds one of the image's
objects whole where the object fits (its 2D centre otherwise), and it stays
within the image's content, not its zero padding, where the content allows.
A crop does not move the camera: the translation stays as it is, and the
principal point moves by the window's offset (``shift_camera``), so that the
network's back-projection (``x / image_scale - cx``) still gives the same
camera-frame translation. Instances whose projected centre leaves the window
are dropped; the boxes of those kept are clipped to it.

All coordinates are network-input pixels (S scale) unless said otherwise.
"""

from __future__ import annotations

import numpy as np


def check_train_crop(train_crop, image_size) -> None:
    """Raises ValueError unless ``train_crop`` is None or a multiple of 128 below ``image_size``."""
    if train_crop is None:
        return
    if isinstance(train_crop, bool) or not isinstance(train_crop, (int, np.integer)) or train_crop < 128 \
            or train_crop % 128:
        raise ValueError(f"train_crop must be a positive multiple of 128 (e.g. 256), got {train_crop!r}.")
    if train_crop >= image_size:
        raise ValueError(f"train_crop ({train_crop} px) must be smaller than the image size ({image_size} px): "
                         "it is a window of the input at that size; leave it out to train on the whole input.")


def _offset(low, high, extent, window, rng) -> int:
    """Start of a ``window`` on an axis of ``extent`` px that holds [low, high] (a box side) if it can.

    Drawn uniformly among the starts that hold the whole side and keep the window
    within [0, extent]; with a side longer than the window, the window is centred
    on the side's middle. Clamped to [0, max(extent - window, 0)].
    """
    last = max(extent - window, 0)
    first_start, last_start = max(high - window, 0.0), min(low, last)
    if high - low <= window and first_start <= last_start:
        start = rng.uniform(first_start, last_start)
    else:
        start = 0.5 * (low + high) - 0.5 * window
    return int(np.clip(np.floor(start), 0, last))


def crop_window(boxes, content_size, window, rng):
    """Top-left corner (x0, y0) of a ``window`` x ``window`` crop, integer pixels.

    Args:
        boxes: (N, 4) x1 y1 x2 y2 of the image's objects, pixels; N may be 0.
        content_size: (height, width) of the resized image inside the padded input, pixels.
        window: int. Side of the crop, pixels.
        rng: numpy Generator.
    Returns:
        (x0, y0): one object, drawn at random, lies in the window (whole where it
        fits); with no object the window is anywhere in the content.
    """
    height, width = content_size
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if not len(boxes):
        return int(rng.integers(max(width - window, 0) + 1)), int(rng.integers(max(height - window, 0) + 1))
    x1, y1, x2, y2 = boxes[rng.integers(len(boxes))]
    return _offset(x1, x2, width, window, rng), _offset(y1, y2, height, window, rng)


def shift_camera(camera_matrix, offset, scale):
    """(3, 3) intrinsics whose principal point is moved by a crop at ``offset``.

    Args:
        camera_matrix: (3, 3) K, pixels of the original image.
        offset: (x0, y0) of the window, network-input pixels.
        scale: float. Resize factor original -> network input.
    Returns:
        K with cx - x0 / scale and cy - y0 / scale (original pixels).
    """
    shifted = np.array(camera_matrix, dtype=np.float64)
    shifted[0, 2] -= offset[0] / scale
    shifted[1, 2] -= offset[1] / scale
    return shifted


def crop_annotations(annotations, offset, window):
    """The annotations in the window's pixels, and which instances stay.

    Args:
        annotations: dict with ``bboxes`` (N, 4) and ``translations_x_y_2D`` (N, 2),
            network-input pixels, and other per-instance arrays.
        offset: (x0, y0) of the window. window: int, its side.
    Returns:
        (annotations, keep): boxes and 2D centres moved by -offset, boxes clipped to
        [0, window]; ``keep`` (N,) bool: the 2D centre lies in the window and the
        clipped box is not empty.
    """
    x0, y0 = offset
    shift = np.array([x0, y0, x0, y0], dtype=np.float64)
    boxes = np.clip(np.asarray(annotations["bboxes"], dtype=np.float64) - shift, 0.0, float(window))
    centres = np.asarray(annotations["translations_x_y_2D"], dtype=np.float64) - shift[:2]
    keep = (np.all((centres >= 0.0) & (centres < window), axis=1)
            & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
    cropped = dict(annotations)
    cropped["bboxes"], cropped["translations_x_y_2D"] = boxes, centres
    return cropped, keep


def crop_image(image, offset, window):
    """The ``window`` x ``window`` crop of a (S, S, C) input at ``offset`` (a copy)."""
    x0, y0 = offset
    crop = image[y0:y0 + window, x0:x0 + window]
    if crop.shape[:2] != (window, window):
        raise ValueError(f"A {window} px window at {offset} does not fit the input of shape {image.shape}.")
    return np.ascontiguousarray(crop)
