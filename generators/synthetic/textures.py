"""Image content around the rendered objects: procedural backgrounds and sensor noise.

All images are RGB (H, W, 3) uint8 in pixels; every function draws from the rng it is given.
"""

import functools

import cv2
import numpy as np
from scipy.special import ndtri

from generators.synthetic.spec import SceneParams


def make_background(rng, width: int, height: int) -> np.ndarray:
    """A procedural background (H, W, 3) uint8: noise or gradient, stripes, random shapes on top."""
    base = (value_noise if rng.random() < 0.5 else gradient)(rng, width, height)
    if rng.random() < 0.3:
        base = cv2.addWeighted(base, 0.5, stripes(rng, width, height), 0.5, 0.0)
    if rng.random() < 0.75:
        draw_shapes(rng, base)
    return base


def _upsample(small: np.ndarray, width: int, height: int, interpolation=cv2.INTER_LINEAR) -> np.ndarray:
    """A small float image (h, w, 3) in [0, 255] resized to (height, width, 3) uint8."""
    return cv2.resize(np.clip(small, 0, 255).astype(np.uint8), (width, height), interpolation=interpolation)


def gradient(rng, width, height, step: int = 8) -> np.ndarray:
    """A linear gradient between two random colours along a random direction."""
    angle = rng.uniform(0, 2 * np.pi)
    xs, ys = np.arange(0, width, step, dtype=np.float32), np.arange(0, height, step, dtype=np.float32)
    ramp = xs[None, :] * np.cos(angle) + ys[:, None] * np.sin(angle)
    ramp = (ramp - ramp.min()) / max(float(np.ptp(ramp)), 1.0)
    start, end = rng.uniform(0, 255, 3), rng.uniform(0, 255, 3)
    return _upsample(start + ramp[..., None] * (end - start), width, height)


def value_noise(rng, width, height, octaves: int = 4, step: int = 4) -> np.ndarray:
    """Smooth multi-scale colour noise (cubic upsampling of random grids)."""
    small = (max(width // step, 2), max(height // step, 2))
    total = np.zeros((small[1], small[0], 3), np.float32)
    for octave in range(octaves):
        cells = 2 ** (octave + 2)
        grid = rng.random((cells * height // width + 2, cells + 2, 3), dtype=np.float32)
        total += cv2.resize(grid, small, interpolation=cv2.INTER_CUBIC) / 2 ** octave
    total = (total - total.min()) / max(float(np.ptp(total)), 1e-6)
    low, high = rng.uniform(0, 128, 3), rng.uniform(128, 255, 3)
    return _upsample(low + total * (high - low), width, height)


def stripes(rng, width, height, step: int = 2) -> np.ndarray:
    """Sinusoidal stripes or a checker pattern in two random colours."""
    xs = np.arange(0, width, step, dtype=np.float32)[None, :]
    ys = np.arange(0, height, step, dtype=np.float32)[:, None]
    period = rng.uniform(8, 80)
    angle = rng.uniform(0, np.pi)
    wave = np.sin((xs * np.cos(angle) + ys * np.sin(angle)) * 2 * np.pi / period)
    if rng.random() < 0.5:
        wave = wave * np.sin((-xs * np.sin(angle) + ys * np.cos(angle)) * 2 * np.pi / period)
    mix = (wave > 0).astype(np.float32)[..., None]
    first, second = rng.uniform(0, 255, 3), rng.uniform(0, 255, 3)
    return _upsample(first * mix + second * (1 - mix), width, height, cv2.INTER_NEAREST)


def draw_shapes(rng, image: np.ndarray, max_shapes: int = 25) -> None:
    """Draws random rectangles, circles, lines and polygons onto image (H, W, 3) in place."""
    height, width = image.shape[:2]
    for _ in range(int(rng.integers(3, max_shapes))):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        kind = int(rng.integers(4))
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        size = int(rng.integers(5, max(6, width // 4)))
        thickness = -1 if rng.random() < 0.6 else int(rng.integers(1, 6))
        if kind == 0:
            cv2.rectangle(image, (x, y), (x + size, y + int(rng.integers(5, size + 6))), colour, thickness)
        elif kind == 1:
            cv2.circle(image, (x, y), size // 2, colour, thickness)
        elif kind == 2:
            end = (int(rng.integers(0, width)), int(rng.integers(0, height)))
            cv2.line(image, (x, y), end, colour, max(thickness, 1))
        else:
            points = (np.array([x, y]) + rng.integers(-size, size + 1, (int(rng.integers(3, 7)), 2))).astype(np.int32)
            cv2.fillPoly(image, [points], colour)


@functools.lru_cache(maxsize=1)
def _normal_quantiles() -> np.ndarray:
    """(256,) float32 standard normal quantiles at (i + 0.5) / 256: Gaussian noise from bytes."""
    return ndtri((np.arange(256) + 0.5) / 256.0).astype(np.float32)


def sensor_noise(rng, shape, sigma: float) -> np.ndarray:
    """Approximately Gaussian noise (int16 grey levels) of standard deviation sigma."""
    table = np.round(_normal_quantiles() * sigma).astype(np.int16)
    return table[rng.integers(0, 256, shape, dtype=np.uint8)]


def finish_image(rng, rendered: dict, background: np.ndarray, params: SceneParams) -> np.ndarray:
    """The rendered objects over the background, with sensor noise and sometimes blur (RGB uint8)."""
    image = np.where(rendered["segmentation"][..., None] >= 0, rendered["rgb"], background)
    if rng.random() < params.blur_probability:
        image = cv2.GaussianBlur(image, (3, 3), 0)
    noise = sensor_noise(rng, image.shape, rng.uniform(*params.noise_sigma))
    return cv2.add(image.astype(np.int16), noise, dtype=cv2.CV_16S).clip(0, 255).astype(np.uint8)
