"""The project's geometry: cube corners, rotations, frames, projection, image boxes, diameters.

Pure numpy (and scipy) functions, no dataset I/O, no TensorFlow. Conventions:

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
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

# === Corner order ===

# The one corner order of the project: corner i has the sign ``CUBE_SIGNS[i]``
# along the object x, y, z axes. Corners 0-3 are the face z = min, 4-7 the
# face z = max; within a face the order runs (-x,-y), (+x,-y), (+x,+y), (-x,+y),
# so that corner i + 4 lies above corner i. Loss points, drawings and exports
# all use this order.
CUBE_SIGNS = np.array(
    [
        [-1, -1, -1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, -1, 1],
        [1, -1, 1],
        [1, 1, 1],
        [-1, 1, 1],
    ],
    dtype=np.float64,
)

# The 12 edges of a cube in ``CUBE_SIGNS`` order: the two faces, then the
# four edges joining them.
CUBE_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def _permutation(signs):
    """Indices ``p`` with ``CUBE_SIGNS[p] == signs`` row by row."""
    return tuple(int(np.flatnonzero((CUBE_SIGNS == row).all(axis=1))[0]) for row in signs)


# Devkit corner orders, as permutations of ``CUBE_SIGNS``:
# ``corners_in_devkit_order = canonical_corners[CORNER_PERMUTATIONS[name]]``.
#
# nuScenes devkit (``Box.corners``): object frame x forward (length), y left
# (width), z up (height). Corners 0-3 are the front face (x = +l/2), 4-7 the
# rear face; within a face: (left, top), (right, top), (right, bottom),
# (left, bottom). Extents are (l, w, h).
#
# KITTI devkit (``computeBox3D``), centred on the cube centre: object frame x
# forward (length), y down (height), z (width). Corners 0-3 are the bottom
# face (y = +h/2, since y points down), 4-7 the top face, each face in the
# order (+x,+z), (+x,-z), (-x,-z), (-x,+z). Extents are (l, h, w).
CORNER_PERMUTATIONS = {
    "canonical": tuple(range(8)),
    "nuscenes": _permutation([[1, 1, 1], [1, -1, 1], [1, -1, -1], [1, 1, -1],
                              [-1, 1, 1], [-1, -1, 1], [-1, -1, -1], [-1, 1, -1]]),
    "kitti": _permutation([[1, 1, 1], [1, 1, -1], [-1, 1, -1], [-1, 1, 1],
                           [1, -1, 1], [1, -1, -1], [-1, -1, -1], [-1, -1, 1]]),
}
# Points compared with all others per block when the diameter is brute-forced
# (bounds the distance table to this many rows).
_DIAMETER_BLOCK = 2048

CORNER_SIGNS = {name: CUBE_SIGNS[list(p)] for name, p in CORNER_PERMUTATIONS.items()}


# === Rotations ===

# Largest deviation of R @ R.T from the identity and of det(R) from 1 accepted
# as a rotation (float32 matrices and 8-decimal dataset files pass).
ROTATION_TOLERANCE = 1e-4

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


def check_rotations(rotation, name="rotation"):
    """Rotation matrices as float64, checked.

    Args:
        rotation: (..., 3, 3) matrices.
        name: str. The argument's name in error messages.
    Returns:
        (..., 3, 3) float64 array.
    Raises:
        ValueError: a matrix is not finite, or ``R @ R.T`` differs from the
            identity or ``det(R)`` from 1 by more than ``ROTATION_TOLERANCE``.
    """
    R = np.asarray(rotation, dtype=np.float64)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must be rotation matrices of shape (..., 3, 3), got an array of shape {R.shape}.")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} must be finite, got NaN or infinite values.")
    flat = R.reshape(-1, 3, 3)
    gram_error = np.abs(flat @ np.swapaxes(flat, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(flat)
    bad = np.flatnonzero((gram_error > ROTATION_TOLERANCE) | (np.abs(det - 1.0) > ROTATION_TOLERANCE))
    if bad.size:
        k = bad[0]
        raise ValueError(
            f"{name} must hold rotation matrices (R @ R.T = I and det(R) = 1 within "
            f"{ROTATION_TOLERANCE}); matrix {k} has det {det[k]:.6g} and max |R @ R.T - I| "
            f"{gram_error[k]:.3g}. Convert axis-angle vectors with axis_angle_to_matrix()."
        )
    return R


def matrix_to_axis_angle(rotation):
    """Axis-angle vectors of rotation matrices (checked with ``check_rotations``).

    Args:
        rotation: (..., 3, 3) rotation matrices.
    Returns:
        (..., 3) float64 vectors ``axis * angle``, angle in radians in [0, pi]
        (at pi, either of the two opposite axes).
    """
    R = check_rotations(rotation)
    vectors = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return vectors.reshape(R.shape[:-2] + (3,))


def axis_angle_to_matrix(axis_angle):
    """Rotation matrices of axis-angle vectors (Rodrigues' formula).

    Exact at angle 0 (the identity) and at pi.

    Args:
        axis_angle: (..., 3) vectors ``axis * angle``, angle in radians. The
            network's rotation output is axis-angle / pi: multiply it by pi first.
    Returns:
        (..., 3, 3) float64 rotation matrices.
    """
    v = np.asarray(axis_angle, dtype=np.float64)
    if v.ndim < 1 or v.shape[-1] != 3:
        raise ValueError(f"axis_angle must have shape (..., 3), got an array of shape {v.shape}.")
    if not np.all(np.isfinite(v)):
        raise ValueError("axis_angle must be finite, got NaN or infinite values.")
    angle = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None, None]
    kx, ky, kz = np.moveaxis(v, -1, 0)
    zero = np.zeros_like(kx)
    # The unnormalised cross-product matrix [v]x = angle [k]x; dividing the
    # Rodrigues terms by angle and angle^2 keeps angle 0 exact.
    cross = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], axis=-1).reshape(v.shape[:-1] + (3, 3))
    safe = np.where(angle > 0, angle, 1.0)
    return np.eye(3) + (np.sin(angle) / safe) * cross + ((1.0 - np.cos(angle)) / safe**2) * (cross @ cross)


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

def transform_points(points, rotation, translation, scale=None):
    """``R @ (scale * p) + t`` for row points; batch dimensions broadcast.

    Args:
        points: (..., N, 3) points, e.g. (P, 3) model points.
        rotation: (..., 3, 3) rotation(s), e.g. (M, 3, 3) for M poses.
        translation: (..., 3) translation(s), same unit as the points.
        scale: None, or (..., 3) per-axis factors applied to the points
            before the rotation.
    Returns:
        (..., N, 3) float64 points: (P, 3) points with (M, 3, 3) rotations
        give (M, P, 3).
    """
    p = np.asarray(points, dtype=np.float64)
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    if p.shape[-1:] != (3,) or R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,):
        raise ValueError(
            f"transform_points needs points (..., N, 3), rotation (..., 3, 3) and translation (..., 3), "
            f"got shapes {p.shape}, {R.shape} and {t.shape}."
        )
    if scale is not None:
        # R @ diag(s): the scale scales the rotation's columns.
        R = R * np.asarray(scale, dtype=np.float64)[..., None, :]
    return p @ np.swapaxes(R, -1, -2) + t[..., None, :]


def fold_scale_signs(rotation, scale):
    """The transform ``R @ diag(s)`` written with as few negative factors as a rotation allows.

    Negating two factors and the same two columns of ``R`` leaves ``R @ diag(s)`` as it was, and
    negating two columns of a rotation is a half turn about the third axis: a box whose factors
    have two negative ones is the box of their magnitudes, turned half a turn. Each such pair is
    folded into the rotation. Of three negative factors, the one of the smallest magnitude stays
    negative: one negative factor mirrors the object, which no rotation undoes. Positive factors
    are never negated, so one negative factor is left as it is. Every point
    ``R @ (s * p) + t`` stays where it was.

    Args:
        rotation: (..., 3, 3) rotation matrices.
        scale: (..., 3) per-axis factors (zero counts as positive).
    Returns:
        (rotation (..., 3, 3), scale (..., 3)) float64, with ``R' @ diag(s') == R @ diag(s)``.
    """
    R = np.asarray(rotation, dtype=np.float64)
    s = np.asarray(scale, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or s.shape[-1:] != (3,) or R.shape[:-2] != s.shape[:-1]:
        raise ValueError(f"fold_scale_signs needs rotation (..., 3, 3) and scale (..., 3) of the same batch "
                         f"shape, got {R.shape} and {s.shape}.")
    negative = s < 0
    count = np.count_nonzero(negative, axis=-1)
    # Of three negative factors, the one that stays negative is that of the smallest magnitude.
    smallest = np.argmin(np.abs(s), axis=-1)
    stays = (count == 3)[..., None] & (np.arange(3) == smallest[..., None])
    flip = negative & ((count >= 2)[..., None]) & ~stays
    signs = np.where(flip, -1.0, 1.0)
    return R * signs[..., None, :], s * signs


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
        order: ``"canonical"`` (``CUBE_SIGNS``, the project's order),
            ``"nuscenes"`` or ``"kitti"``: whose corner order.
    Returns:
        (..., 8, 3) float64 corners, same unit as ``extents``.
    """
    if order not in CORNER_SIGNS:
        raise ValueError(f"order must be one of {sorted(CORNER_SIGNS)}, got {order!r}.")
    e = np.asarray(extents, dtype=np.float64)
    if e.shape[-1] != 3:
        raise ValueError(f"extents must end in 3 values, got shape {e.shape}.")
    return CORNER_SIGNS[order] * (e[..., None, :] / 2.0)


def box_corners(minimum, size):
    """The 8 corners of the axis-aligned box ``minimum .. minimum + size``, in ``CUBE_SIGNS`` order.

    Args:
        minimum: (3,) (min_x, min_y, min_z), e.g. from models_info.yml, mm.
        size: (3,) (size_x, size_y, size_z), same unit.
    Returns:
        (8, 3) float64 corners.
    """
    low = np.asarray(minimum, dtype=np.float64)
    extent = np.asarray(size, dtype=np.float64)
    return low + extent * (CUBE_SIGNS + 1.0) / 2.0


def object_diameter(points):
    """Largest distance between two of the points (exact), same unit as the points.

    The farthest pair lies on the convex hull, so only hull vertices are
    compared; a flat or degenerate set falls back to comparing all points.

    Args:
        points: (N, 3) points, e.g. model vertices in mm.
    Returns:
        float; 0.0 for fewer than two points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got an array of shape {p.shape}.")
    if len(p) < 2:
        return 0.0
    try:
        p = p[ConvexHull(p).vertices]
    except (QhullError, ValueError):
        pass
    best = 0.0
    for start in range(0, len(p), _DIAMETER_BLOCK):
        best = max(best, float(cdist(p[start:start + _DIAMETER_BLOCK], p, "sqeuclidean").max()))
    return float(np.sqrt(best))


def posed_corners(extents, rotation, translation, order="nuscenes"):
    """Cube corners moved by the pose: (..., 8, 3) ``R @ corner + t``."""
    return transform_points(cube_corners(extents, order), rotation, translation)


def project_points(points_camera, camera_matrix):
    """Pinhole projection of camera-frame points, without distortion.

    ``u = fx X / Z + cx``, ``v = fy Y / Z + cy``.

    Args:
        points_camera: (..., N, 3) points in the camera frame (z forward).
        camera_matrix: (3, 3) intrinsics K in pixels, or (..., 3, 3) one per
            batch entry.
    Returns:
        (..., N, 2) float64 pixel coordinates (u, v); meaningless for z <= 0
        (callers check depth first).
    """
    p = np.asarray(points_camera, dtype=np.float64)
    K = np.asarray(camera_matrix, dtype=np.float64)
    if K.shape[-2:] != (3, 3) or p.shape[-1:] != (3,):
        raise ValueError(
            f"project_points needs points (..., N, 3) and a camera_matrix of shape (3, 3), "
            f"got shapes {p.shape} and {K.shape}."
        )
    uvw = p @ np.swapaxes(K, -1, -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[..., :2] / uvw[..., 2:3]


def project_posed_points(points, rotation, translation, camera_matrix):
    """Pixels of object-frame points seen with a pose: ``K (R p + t)``, divided by depth.

    Args:
        points: (N, 3) object-frame points, dataset units (mm for Linemod).
        rotation: (3, 3) rotation matrix (or (..., 3, 3)); convert axis-angle
            vectors with ``axis_angle_to_matrix`` first.
        translation: (3,) (or (..., 3)) translation, same unit as the points.
        camera_matrix: (3, 3) intrinsics K, pixels.
    Returns:
        (N, 2) (or (..., N, 2)) float64 pixel coordinates (u, v).
    """
    return project_points(transform_points(points, rotation, translation), camera_matrix)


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


def check_boxes(boxes, name="boxes"):
    """(N, >= 4) boxes -> (N, 4) finite float64 (extra columns dropped)."""
    array = np.asarray(boxes, dtype=np.float64)
    if array.ndim == 1 and array.size == 0:
        array = array.reshape(0, 4)
    if array.ndim != 2 or array.shape[1] < 4:
        raise ValueError(
            f"{name} must be an array of shape (N, 4) with x1, y1, x2, y2 in pixels, "
            f"got an array of shape {array.shape}."
        )
    array = array[:, :4]
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got NaN or infinite values.")
    return array


def box_iou(boxes_a, boxes_b, pixel_offset=0.0):
    """Pairwise intersection over union of axis-aligned image boxes.

    Args:
        boxes_a: (N, 4) boxes x1, y1, x2, y2 in pixels (extra columns ignored).
        boxes_b: (M, 4) boxes likewise.
        pixel_offset: float added to every width and height. 0 gives the
            continuous IoU; 1 counts the pixels of boxes with inclusive
            integer corners (the keras-retinanet convention of the original
            EfficientPose's anchor assignment and evaluation).
    Returns:
        (N, M) float64 IoU in [0, 1]; 0 where boxes do not overlap.
    """
    a = check_boxes(boxes_a, "boxes_a")
    b = check_boxes(boxes_b, "boxes_b")
    width = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]) + pixel_offset
    height = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]) + pixel_offset
    intersection = np.where((width > 0) & (height > 0), width * height, 0.0)
    area_a = (a[:, 2] - a[:, 0] + pixel_offset) * (a[:, 3] - a[:, 1] + pixel_offset)
    area_b = (b[:, 2] - b[:, 0] + pixel_offset) * (b[:, 3] - b[:, 1] + pixel_offset)
    union = area_a[:, None] + area_b[None, :] - intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(intersection > 0, intersection / np.where(union > 0, union, 1.0), 0.0)


def bbox_from_mask(mask, value=None):
    """Box of the pixels of a mask equal to ``value`` (any non-zero pixel when None).

    Args:
        mask: (H, W) integer or bool mask.
        value: int or None.
    Returns:
        (4,) float64 (x1, y1, x2, y2): column and row indices of the first and
        last matching pixels (inclusive), or None when no pixel matches.
    """
    m = np.asarray(mask)
    hits = (m != 0) if value is None else (m == value)
    rows = np.flatnonzero(hits.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(hits.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1], rows[-1]], dtype=np.float64)


def xyxy_to_xywh(box):
    """Inclusive pixel box (x1, y1, x2, y2) -> [x, y, w, h] ints, as Linemod's ``obj_bb``.

    ``w = x2 - x1 + 1`` pixels (a one-pixel box has w = 1); None (no pixel)
    gives [0, 0, 0, 0].
    """
    if box is None:
        return [0, 0, 0, 0]
    x1, y1, x2, y2 = (int(round(float(c))) for c in box)
    return [x1, y1, x2 - x1 + 1, y2 - y1 + 1]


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
    import cv2  # only the mask rasteriser needs OpenCV; the rest of the module is numpy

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
