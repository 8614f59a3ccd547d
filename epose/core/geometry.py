"""Geometry of 3D boxes shared by the driving datasets (nuScenes, KITTI).

Pure numpy functions, no dataset I/O. Conventions:

* Points are rows: ``(N, 3)`` arrays of ``(x, y, z)``; a pose ``(R, t)`` maps
  object-frame points ``p`` to ``R @ p + t``.
* Quaternions are ``(w, x, y, z)`` (scalar first), as nuScenes stores them.
* Axis-angle vectors are ``axis * angle`` with the angle in radians.
* A box's *extents* are its full side lengths along the object frame's
  x, y and z axes (metres unless stated otherwise). Cube corners are
  ``signs * extents / 2`` with a sign table per dataset (see the tables).
* Image boxes are ``(x1, y1, x2, y2)`` in pixels; images are ``(width,
  height)`` pixels with the origin at the top-left corner of the first pixel.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# === Corner order tables ===

# nuScenes devkit (`Box.corners`): object frame x forward (length), y left
# (width), z up (height). Corners 0-3 are the front face (x = +l/2), 4-7 the
# rear face; within a face: (left, top), (right, top), (right, bottom),
# (left, bottom). Extents are (l, w, h).
NUSCENES_CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, 1],
        [-1, -1, 1],
        [-1, -1, -1],
        [-1, 1, -1],
    ],
    dtype=np.float64,
)

# KITTI devkit (`computeBox3D`), centred on the cube centre: object frame x
# forward (length), y down (height), z (width). Corners 0-3 are the bottom
# face (y = +h/2, since y points down), 4-7 the top face, each face in the
# order (+x,+z), (+x,-z), (-x,-z), (-x,+z). Extents are (l, h, w).
KITTI_CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [-1, -1, -1],
        [-1, -1, 1],
    ],
    dtype=np.float64,
)

CORNER_SIGNS = {"nuscenes": NUSCENES_CORNER_SIGNS, "kitti": KITTI_CORNER_SIGNS}


# === Rotations ===

def quaternion_to_matrix(quaternion):
    """Rotation matrix of a unit quaternion (normalised first).

    Args:
        quaternion: (..., 4) array ``(w, x, y, z)``.
    Returns:
        (..., 3, 3) float64 rotation matrices.
    """
    q = np.asarray(quaternion, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion must end in 4 values (w, x, y, z), got shape {q.shape}.")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError(f"quaternion must be non-zero, got {q.tolist()}.")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_to_quaternion(rotation):
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of (..., 3, 3) rotations."""
    R = np.asarray(rotation, dtype=np.float64)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.where(wxyz[:, :1] < 0, -1.0, 1.0)
    return wxyz.reshape(R.shape[:-2] + (4,))


def matrix_to_axis_angle(rotation):
    """Axis-angle vectors (radians, angle in [0, pi]) of (..., 3, 3) rotations -> (..., 3)."""
    R = np.asarray(rotation, dtype=np.float64)
    vectors = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return vectors.reshape(R.shape[:-2] + (3,))


def axis_angle_to_matrix(axis_angle):
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) in radians."""
    v = np.asarray(axis_angle, dtype=np.float64)
    matrices = Rotation.from_rotvec(v.reshape(-1, 3)).as_matrix()
    return matrices.reshape(v.shape[:-1] + (3, 3))


def rotation_y(angle):
    """Rotation about the y axis (KITTI's ``rotation_y``; camera y points down).

    ``R @ (1, 0, 0) = (cos a, 0, -sin a)``: a positive angle turns x towards -z.

    Args:
        angle: scalar or (N,) angles, radians.
    Returns:
        (3, 3) or (N, 3, 3) float64 matrices.
    """
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    zero, one = np.zeros_like(a), np.ones_like(a)
    rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def yaw_of_matrix_y(rotation):
    """Angle about y of rotation(s) that turn only about y (inverse of ``rotation_y``), radians."""
    R = np.asarray(rotation, dtype=np.float64)
    return np.arctan2(R[..., 0, 2], R[..., 0, 0])


# === Frames ===

def transform_points(points, rotation, translation):
    """``R @ p + t`` for row points.

    Args:
        points: (..., N, 3) points.
        rotation: (..., 3, 3) rotation(s).
        translation: (..., 3) translation(s), same unit as the points.
    Returns:
        (..., N, 3) float64 points.
    """
    p = np.asarray(points, dtype=np.float64)
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    return np.einsum("...ij,...nj->...ni", R, p) + t[..., None, :]


def inverse_transform_points(points, rotation, translation):
    """``R^T @ (p - t)``: points given in the frame of ``(R, t)``'s target back in its source."""
    p = np.asarray(points, dtype=np.float64)
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    return np.einsum("...ji,...nj->...ni", R, p - t[..., None, :])


def compose_inverse(rotation, translation, frame_rotation, frame_translation):
    """Pose ``(R, t)`` re-expressed in the frame whose pose is ``(Rf, tf)``.

    The frame's pose maps frame coordinates into the current ones; the result
    is ``(Rf^T R, Rf^T (t - tf))``.

    Args:
        rotation: (..., 3, 3); translation: (..., 3).
        frame_rotation: (3, 3); frame_translation: (3,).
    Returns:
        (rotation (..., 3, 3), translation (..., 3)).
    """
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    Rf = np.asarray(frame_rotation, dtype=np.float64)
    tf = np.asarray(frame_translation, dtype=np.float64)
    return np.einsum("ji,...jk->...ik", Rf, R), (t - tf) @ Rf


# === Corners and projection ===

def cube_corners(extents, order="nuscenes"):
    """The 8 corners of a cube centred on the object-frame origin.

    Args:
        extents: (..., 3) full side lengths along the object x, y, z axes:
            (l, w, h) for ``order="nuscenes"``, (l, h, w) for ``"kitti"``.
        order: ``"nuscenes"`` or ``"kitti"``: whose devkit corner order.
    Returns:
        (..., 8, 3) float64 corners, same unit as ``extents``.
    """
    if order not in CORNER_SIGNS:
        raise ValueError(f"order must be one of {sorted(CORNER_SIGNS)}, got {order!r}.")
    e = np.asarray(extents, dtype=np.float64)
    if e.shape[-1] != 3:
        raise ValueError(f"extents must end in 3 values, got shape {e.shape}.")
    return CORNER_SIGNS[order] * (e[..., None, :] / 2.0)


def posed_corners(extents, rotation, translation, order="nuscenes"):
    """Cube corners moved by the pose: (..., 8, 3) ``R @ corner + t``."""
    return transform_points(cube_corners(extents, order), rotation, translation)


def project_points(points, camera_matrix):
    """Pinhole projection of camera-frame points.

    Args:
        points: (..., N, 3) points in the camera frame (z forward).
        camera_matrix: (3, 3) intrinsics K, pixels.
    Returns:
        (..., N, 2) float64 pixel coordinates (u, v); meaningless for z <= 0
        (callers check depth first).
    """
    p = np.asarray(points, dtype=np.float64)
    K = np.asarray(camera_matrix, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"camera_matrix must be 3x3, got shape {K.shape}.")
    uvw = p @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[..., :2] / uvw[..., 2:3]


def bounding_box(points_2d):
    """Axis-aligned box (x1, y1, x2, y2) of (..., N, 2) pixel points -> (..., 4)."""
    p = np.asarray(points_2d, dtype=np.float64)
    return np.concatenate([p.min(axis=-2), p.max(axis=-2)], axis=-1)


def clip_boxes(boxes, image_size):
    """Boxes (..., 4) clipped to an image of ``(width, height)`` pixels."""
    b = np.asarray(boxes, dtype=np.float64)
    width, height = image_size
    limits = np.array([width, height, width, height], dtype=np.float64)
    return np.clip(b, 0.0, limits)


def box_area(boxes):
    """Area (...,) of boxes (..., 4) in pixels^2 (0 for empty boxes)."""
    b = np.asarray(boxes, dtype=np.float64)
    return np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)


def fraction_inside_image(boxes, image_size):
    """Share (...,) of each box's area that lies inside the image, in [0, 1]."""
    area = box_area(boxes)
    inside = box_area(clip_boxes(boxes, image_size))
    return np.where(area > 0, inside / np.maximum(area, 1e-12), 0.0)


def project_cubes(corners_camera, camera_matrix, image_size, min_depth=0.1):
    """Image boxes of posed cubes and how much of each the camera sees.

    Args:
        corners_camera: (N, 8, 3) corners in the camera frame, metres.
        camera_matrix: (3, 3) intrinsics, pixels.
        image_size: (width, height), pixels.
        min_depth: float. A cube is *in front* when all its corners have
            z > min_depth (metres; the nuScenes devkit uses 0.1).
    Returns:
        dict with
        ``corners_2d`` (N, 8, 2) pixels,
        ``in_front`` (N,) bool,
        ``boxes`` (N, 4) unclipped boxes of the projected corners (NaN where
        not in front),
        ``clipped_boxes`` (N, 4) the same clipped to the image,
        ``inside_fraction`` (N,) share of the unclipped box inside the image
        (0 where not in front).
    """
    corners = np.asarray(corners_camera, dtype=np.float64).reshape(-1, 8, 3)
    in_front = np.all(corners[..., 2] > min_depth, axis=-1)
    corners_2d = project_points(corners, camera_matrix)
    boxes = np.where(in_front[:, None], bounding_box(corners_2d), np.nan)
    clipped = clip_boxes(np.nan_to_num(boxes), image_size)
    inside = np.where(in_front, fraction_inside_image(np.nan_to_num(boxes), image_size), 0.0)
    return {
        "corners_2d": corners_2d,
        "in_front": in_front,
        "boxes": boxes,
        "clipped_boxes": clipped,
        "inside_fraction": inside,
    }


def cube_masks(corners_2d, depths, image_shape):
    """Instance mask of projected cubes: each cube's convex hull, nearer on top.

    Args:
        corners_2d: (N, 8, 2) projected corners, pixels.
        depths: (N,) distance used for the drawing order (far first), metres.
        image_shape: (height, width) pixels.
    Returns:
        (height, width) uint8 mask: 0 background, i + 1 for cube i (cubes
        beyond the 255th are not drawn).
    """
    import cv2

    height, width = int(image_shape[0]), int(image_shape[1])
    mask = np.zeros((height, width), dtype=np.uint8)
    points = np.asarray(corners_2d, dtype=np.float64).reshape(-1, 8, 2)
    for index in np.argsort(-np.asarray(depths, dtype=np.float64).reshape(-1), kind="stable"):
        if index >= 255 or not np.all(np.isfinite(points[index])):
            continue
        # Limit far-off coordinates so that cv2's fixed-point drawing stays exact enough.
        pts = np.clip(points[index], -4 * max(width, height), 5 * max(width, height))
        hull = cv2.convexHull(np.round(pts).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, int(index + 1))
    return mask


def apply_drop_rules(failures, rules):
    """First-failing-rule filter: each box is counted under the first rule it fails.

    Args:
        failures: dict rule -> (N,) bool, True where the box fails the rule.
        rules: rule names in the order they are applied.
    Returns:
        (keep (K,) int indices of the boxes that pass every rule,
         counts {rule: boxes dropped by it, "kept": K}).
    """
    alive = None
    counts = {}
    for rule in rules:
        failed = np.asarray(failures[rule], dtype=bool)
        alive = np.ones(failed.shape, dtype=bool) if alive is None else alive
        dropped = alive & failed
        counts[rule] = int(dropped.sum())
        alive &= ~dropped
    counts["kept"] = int(alive.sum())
    return np.flatnonzero(alive), counts
