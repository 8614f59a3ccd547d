"""Calibration inputs for int8 quantization: images preprocessed exactly as inference preprocesses them.

``--calibration-data PATH`` is either

* a dataset root in the Linemod_preprocessed layout (``data/NN/rgb/*.png`` with
  ``data/NN/info.yml``, as the synthetic writer makes): the images of each
  folder's ``train.txt`` (all of its ``rgb/`` images where there is none), with
  each image's own intrinsics from ``info.yml``, so held-out test images stay
  out of the calibration; or
* a folder of images (searched recursively), with a generic camera (focal
  length the longer image side, principal point the image centre). The camera
  vector reaches only the translation back-projection, which stays in float.

Images are taken in sorted order, spread evenly over the set when there are
more than ``count``.
"""

from __future__ import annotations

import pathlib

import numpy as np

from epose.apps.cameras import read_camera_file
from epose.apps.frames import IMAGE_EXTENSIONS, read_image
from epose.apps.runs import BadInput
from epose.core.preprocessing import camera_parameters, preprocess_image
from generators.linemod import read_split

DEFAULT_CALIBRATION_IMAGES = 300


def generic_camera(height, width):
    """(3, 3) K of an image without intrinsics: f = the longer side, principal point at the centre (pixels)."""
    focal = float(max(height, width))
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def _linemod_folders(root):
    data = root / "data"
    if not data.is_dir():
        return []
    return sorted(f for f in data.iterdir() if (f / "rgb").is_dir() and (f / "info.yml").is_file())


def calibration_files(path):
    """[(image path, camera source or None)] of a Linemod-layout root or a folder of images.

    Raises:
        BadInput: ``path`` does not exist or holds no images.
    """
    root = pathlib.Path(path)
    if not root.is_dir():
        raise BadInput(f"Calibration data {str(root)!r} is not a folder; give a Linemod-layout dataset root "
                       "(data/NN/rgb, info.yml) or a folder of images.")
    found = []
    for folder in _linemod_folders(root):
        camera = read_camera_file(folder / "info.yml")
        images = sorted(p for p in (folder / "rgb").iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
        split = folder / "train.txt"
        if split.is_file():
            train = {int(i) for i in read_split(split)}
            images = [p for p in images if p.stem.isdigit() and int(p.stem) in train]
        found.extend((p, camera) for p in images)
    if not found and not _linemod_folders(root):
        found = [(p, None) for p in sorted(root.rglob("*")) if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()]
    if not found:
        raise BadInput(f"Calibration data {str(root)!r} holds no images ({', '.join(IMAGE_EXTENSIONS)}): give a "
                       "Linemod-layout dataset root (data/NN/rgb with train.txt) or a folder of images.")
    return found


def spread(items, count):
    """``count`` items spread evenly over ``items`` (all of them when there are fewer)."""
    if count is None or len(items) <= count:
        return list(items)
    picks = np.linspace(0, len(items) - 1, int(count)).round().astype(int)
    return [items[i] for i in picks]


def calibration_batches(path, image_size, count=DEFAULT_CALIBRATION_IMAGES, batch_size=None,
                        translation_scale_norm=1000.0):
    """Preprocessed calibration inputs: ``preprocess_image`` and ``camera_parameters`` as in inference.

    Args:
        path: Linemod-layout dataset root or folder of images (module docstring).
        image_size: int. Network input side S, pixels.
        count: int. Images to use (default 300).
        batch_size: int or None. The export's fixed batch (None: dynamic, batches of 1).
        translation_scale_norm: float. The model's divisor of the translation units.
    Returns:
        list of (image (B, S, S, 3) float32, camera (B, 6) float32); unreadable files are skipped.
    Raises:
        BadInput: no readable image.
    """
    samples = []
    for file, camera in spread(calibration_files(path), count):
        rgb = read_image(file)
        if rgb is None:
            continue
        K = generic_camera(*rgb.shape[:2]) if camera is None else camera.matrix_for(file.name)
        image, scale = preprocess_image(rgb, image_size=image_size)
        samples.append((image, camera_parameters(K, scale, translation_scale_norm)))
    if not samples:
        raise BadInput(f"No calibration image in {str(path)!r} could be read.")
    size = int(batch_size or 1)
    # A fixed batch needs full batches: the last one is completed with the first images.
    total = -(-len(samples) // size) * size
    padded = [samples[k % len(samples)] for k in range(total)]
    return [(np.stack([s[0] for s in padded[k : k + size]]).astype(np.float32),
             np.stack([s[1] for s in padded[k : k + size]]).astype(np.float32))
            for k in range(0, len(padded), size)]
