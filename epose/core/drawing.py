"""Drawing of boxes, labels and 3D cubes on images (cv2 + numpy).

Every function draws in place on an (H, W, 3) uint8 image and returns it;
colours are 3-tuples in the image's own channel order (BGR for images that
go to ``cv2.imwrite``). Cubes are always 8 corners in the project's canonical
order (``geometry.CUBE_SIGNS``), so their 12 edges are ``geometry.CUBE_EDGES``.
"""

from __future__ import annotations

import cv2
import numpy as np

from epose.core import geometry

FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.45
# Projected corners farther than this from the origin (pixels) come from poses
# almost in the camera plane; such a cube is not drawn.
MAX_PIXEL_COORDINATE = 1e5
# Corners nearer than this to the camera plane (z, dataset units) cannot be projected.
MIN_DEPTH = 1e-6


def _pixel(point):
    return int(round(float(point[0]))), int(round(float(point[1])))


def draw_cube(image, corners_2d, color, thickness=2):
    """Draws the 12 edges of a projected cube.

    Args:
        image: (H, W, 3) uint8, drawn in place.
        corners_2d: (8, 2) pixel corners (u, v) in the canonical order.
        color: 3-tuple in the image's channel order. thickness: pixels.
    Returns:
        image. A cube with a non-finite or far-off corner is not drawn.
    """
    corners = np.asarray(corners_2d, dtype=np.float64)
    if corners.shape != (8, 2):
        raise ValueError(f"corners_2d must be (8, 2) pixels in the canonical order, got shape {corners.shape}.")
    if not np.all(np.isfinite(corners)) or np.abs(corners).max() > MAX_PIXEL_COORDINATE:
        return image
    for a, b in geometry.CUBE_EDGES:
        cv2.line(image, _pixel(corners[a]), _pixel(corners[b]), color, thickness, cv2.LINE_AA)
    return image


def draw_box(image, box_xyxy, color, thickness=1):
    """Draws an axis-aligned box (x1, y1, x2, y2) in pixels; returns image."""
    x1, y1, x2, y2 = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)[:4]
    cv2.rectangle(image, _pixel((x1, y1)), _pixel((x2, y2)), color, thickness)
    return image


def draw_label(image, text, origin_xy, color):
    """Writes one line of text whose bottom-left corner is ``origin_xy`` (pixels).

    The text is moved down where it would leave the top of the image.
    Returns image.
    """
    (_, text_height), _ = cv2.getTextSize(str(text), FONT, FONT_SCALE, 1)
    x, y = _pixel(origin_xy)
    cv2.putText(image, str(text), (x, max(y, text_height + 2)), FONT, FONT_SCALE, color, 1, cv2.LINE_AA)
    return image


def draw_posed_cube(image, cube_corners_3d, R, t, camera_matrix, color, scale=1.0, thickness=2):
    """Projects an object-frame cube with a pose and draws it.

    Args:
        image: (H, W, 3) uint8, drawn in place.
        cube_corners_3d: (8, 3) object-frame corners in the canonical order,
            dataset units.
        R: (3, 3) rotation. t: (3,) translation, dataset units (camera frame).
        camera_matrix: (3, 3) intrinsics K of the original image, pixels.
        color: 3-tuple. scale: float, drawn-image pixels per original-image
            pixel. thickness: pixels.
    Returns:
        image. A cube with a corner at or behind the camera plane is not drawn.
    """
    corners = geometry.transform_points(np.asarray(cube_corners_3d, dtype=np.float64).reshape(8, 3), R, t)
    if np.any(corners[:, 2] <= MIN_DEPTH):
        return image
    return draw_cube(image, geometry.project_points(corners, camera_matrix) * float(scale), color, thickness)
