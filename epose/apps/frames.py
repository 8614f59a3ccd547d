"""Frames for inference: an image, a folder of images, a video file or a webcam.

``iter_frames`` yields (name, (H, W, 3) uint8 RGB or None) whatever the source;
None marks a file that could not be read, which the caller skips and counts.
"""

from __future__ import annotations

import os
import pathlib

import cv2

from epose.apps.runs import BadInput

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def read_image(path):
    """(H, W, 3) uint8 RGB of an image file, or None if it cannot be read."""
    image = cv2.imread(os.fspath(path), cv2.IMREAD_COLOR)
    return None if image is None else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _capture_frames(capture, prefix, max_frames):
    """(``prefix_NNNNNN.jpg``, RGB frame) of a cv2.VideoCapture until it ends or ``max_frames``; releases it."""
    index = 0
    try:
        while max_frames is None or index < max_frames:
            ok, frame = capture.read()
            if not ok:
                break
            yield f"{prefix}_{index:06d}.jpg", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            index += 1
    finally:
        capture.release()


def _opened(capture, what):
    if not capture.isOpened():
        raise BadInput(f"Cannot open {what}.")
    return capture


def _folder_frames(path, max_frames):
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
    if not files:
        raise BadInput(f"Input folder {str(path)!r} holds no images ({', '.join(IMAGE_EXTENSIONS)}).")
    files = files[:max_frames] if max_frames else files
    return len(files), ((p.name, read_image(p)) for p in files)


def _video_frames(path, max_frames):
    capture = _opened(cv2.VideoCapture(os.fspath(path)), f"video {str(path)!r}")
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    total = min(count, max_frames) if (count and max_frames) else (count or max_frames)
    return total, _capture_frames(capture, path.stem, max_frames)


def iter_frames(source, max_frames=None):
    """Frames of an image, a folder of images, a video file or a webcam.

    Args:
        source: str. A file, a folder (its images in name order), a video file
            or a webcam index (``"0"``).
        max_frames: int or None. Stop after this many frames.
    Returns:
        (total or None, iterator of (name, (H, W, 3) uint8 RGB or None)); None
        marks a file that could not be read.
    """
    source = str(source)
    if source.isdigit() and not pathlib.Path(source).exists():
        capture = _opened(cv2.VideoCapture(int(source)), f"webcam {source}")
        return max_frames, _capture_frames(capture, f"webcam{source}", max_frames)
    path = pathlib.Path(source)
    if not path.exists():
        raise BadInput(f"Input {source!r} does not exist.")
    if path.is_dir():
        return _folder_frames(path, max_frames)
    if path.suffix.lower() in VIDEO_EXTENSIONS:
        return _video_frames(path, max_frames)
    return 1, iter([(path.name, read_image(path))])
