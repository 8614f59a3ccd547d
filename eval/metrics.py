"""Pose errors of 6D object pose estimates: small pure numpy functions.

Every error takes one signature, as bop_toolkit's::

    error(R_pred, t_pred, R_gt, t_gt, points, scale=None, scale_gt=None)

and works on one pose (``R`` of shape (3, 3), ``t`` of shape (3,): returns a
float) or on a batch of M poses of the same object (``R`` of shape (M, 3, 3),
``t`` of shape (M, 3): returns an (M,) float64 array).

Units: ``points`` and ``t`` are in the units of the dataset (mm for Linemod),
distances come back in the same units, rotation errors in degrees and
projection errors in pixels. ``points`` are in the object's model frame; a
model point ``x`` seen with the pose (R, t) is at ``R @ (scale * x) + t`` in
the camera frame. ``scale`` (3 values per pose) multiplies the *predicted*
points before rotation, for models with a scale subnet (ePose): the predicted
points are then the scaled prior. ``scale_gt`` does the same for the ground
truth (the instance's own size relative to the prior); left out, the ground
truth points are ``points`` themselves.
"""

from __future__ import annotations

import numpy as np
from pykdtree.kdtree import KDTree
from scipy.spatial import cKDTree

from epose.core.geometry import check_rotations

# Poses whose transformed points are processed at once in the batched errors
# (bounds the temporary arrays to about CHUNK_POINTS x 3 float64 values).
CHUNK_POINTS = 2_000_000

# Leaf size of the ADD-S KD-trees (pykdtree), tuned on queries a few mm off
# model surfaces of a few thousand points (benchmarks/bench_metrics.py).
KDTREE_LEAF_SIZE = 32


# === Input checks ===


def _as_points(points, name="points"):
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 1:
        raise ValueError(
            f"{name} must be an array of shape (P, 3) with P >= 1 3D points, "
            f"got an array of shape {array.shape}."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got NaN or infinite values.")
    return array


def _as_rotations(rotation, name):
    """(3, 3) or (M, 3, 3) -> ((M, 3, 3) float64, batched?)."""
    array = np.asarray(rotation, dtype=np.float64)
    if array.shape[-2:] != (3, 3) or array.ndim not in (2, 3):
        raise ValueError(
            f"{name} must be a rotation matrix of shape (3, 3) or a batch of shape (M, 3, 3), "
            f"got an array of shape {array.shape}."
        )
    batched = array.ndim == 3
    array = check_rotations(array, name).reshape(-1, 3, 3)
    return array, batched


def _as_vectors(vector, name, count, batched, what="translation"):
    """(3,) or (M, 3) (or (3, 1)) -> (M, 3) float64 with M == count."""
    array = np.asarray(vector, dtype=np.float64)
    if not batched and array.shape in ((3,), (3, 1), (1, 3)):
        array = array.reshape(1, 3)
    if array.shape != (count, 3):
        expected = "(3,)" if not batched else f"({count}, 3)"
        raise ValueError(
            f"{name} must be a {what} of shape {expected} to go with the rotations, "
            f"got an array of shape {np.shape(vector)}."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got NaN or infinite values.")
    return array


def _as_scales(scale, name, count, batched, positive=True):
    """Per-axis factors (M, 3); ``positive``: the ground truth's, a size, must be > 0.

    A predicted factor need only be finite: a network can predict 0 or a negative
    size (a flattened or mirrored object), which is a poor pose to score, not bad input.
    """
    if scale is None:
        return None
    array = _as_vectors(scale, name, count, batched, what="per-axis scale (3 values)")
    if positive and np.any(array <= 0):
        raise ValueError(f"{name} must be positive per-axis factors, got {array[array <= 0][:3]}.")
    return array


def _pose_batch(R_pred, t_pred, R_gt, t_gt, scale, scale_gt):
    R_p, batched = _as_rotations(R_pred, "R_pred")
    R_g, batched_gt = _as_rotations(R_gt, "R_gt")
    if R_p.shape != R_g.shape or batched != batched_gt:
        raise ValueError(
            f"R_pred and R_gt must have the same shape, got {np.shape(R_pred)} and {np.shape(R_gt)}."
        )
    count = R_p.shape[0]
    t_p = _as_vectors(t_pred, "t_pred", count, batched)
    t_g = _as_vectors(t_gt, "t_gt", count, batched)
    s_p = _as_scales(scale, "scale", count, batched, positive=False)
    s_g = _as_scales(scale_gt, "scale_gt", count, batched)
    return R_p, t_p, R_g, t_g, s_p, s_g, batched


def _result(values, batched):
    values = np.asarray(values, dtype=np.float64)
    return values if batched else float(values[0])


def _chunks(count, num_points):
    step = max(1, CHUNK_POINTS // max(num_points, 1))
    for start in range(0, count, step):
        yield slice(start, min(count, start + step))


# === The shared primitive ===


def _linear(R, scale):
    """(M, 3, 3) matrices R @ diag(scale): the scale folded into the rotation."""
    return R if scale is None else R * scale[:, None, :]


def _apply(points, A, b):
    """(P, 3) points, (M, 3, 3) matrices, (M, 3) offsets -> (M, P, 3) ``A x + b``.

    One stacked product (M, 3, 3) @ (3, P), returned as a transposed view
    (not C-contiguous), rather than one BLAS product (P, 3) @ (3, 3M): it
    leaves no BLAS threads spinning on the cores that the KD-tree queries of
    ADD-S use next.
    """
    out = A @ points.T
    out += b[:, :, None]
    return out.transpose(0, 2, 1)


def _transform(points, R, t, scale):
    """Unchecked core: (P, 3), (M, 3, 3), (M, 3), (M, 3) or None -> (M, P, 3)."""
    return _apply(points, _linear(R, scale), t)


def _row_norms(vectors):
    """(..., 3) -> (...) Euclidean norms."""
    return np.sqrt(np.einsum("...i,...i->...", vectors, vectors))


# === Pose errors ===


def add(R_pred, t_pred, R_gt, t_gt, points, scale=None, scale_gt=None):
    """ADD: mean distance between corresponding model points under both poses.

    Args:
        R_pred, R_gt: (3, 3) or (M, 3, 3) rotation matrices.
        t_pred, t_gt: (3,) or (M, 3) translations, dataset units.
        points: (P, 3) model points, dataset units.
        scale: None or (3,) / (M, 3) factors of the predicted points.
        scale_gt: None or (3,) / (M, 3) factors of the ground-truth points.
    Returns:
        float (or (M,) array) in dataset units:
        ``mean_x || (R_pred (scale x) + t_pred) - (R_gt (scale_gt x) + t_gt) ||``.
    """
    pts = _as_points(points)
    R_p, t_p, R_g, t_g, s_p, s_g, batched = _pose_batch(R_pred, t_pred, R_gt, t_gt, scale, scale_gt)
    # pred - gt = (R_pred S_pred - R_gt S_gt) x + (t_pred - t_gt): one map per pose.
    difference = _linear(R_p, s_p) - _linear(R_g, s_g)
    offset = t_p - t_g
    out = np.empty(R_p.shape[0])
    for part in _chunks(R_p.shape[0], pts.shape[0]):
        out[part] = _row_norms(_apply(pts, difference[part], offset[part])).mean(axis=1)
    return _result(out, batched)


def add_s(R_pred, t_pred, R_gt, t_gt, points, scale=None, scale_gt=None):
    """ADD-S: mean distance from each ground-truth point to the nearest predicted point.

    Exact nearest neighbours (a KD-tree, pykdtree), every point, no
    subsampling. As bop_toolkit's ``adi``: the mean over ground-truth
    points. The distances are computed in the predicted object's frame (a
    rigid motion keeps them), so one tree over the model serves every pose
    of a batch when ``scale`` is None. The tree queries run on all cores
    (OpenMP; the environment variable OMP_NUM_THREADS limits them).

    Args:
        R_pred, R_gt: (3, 3) or (M, 3, 3) rotation matrices.
        t_pred, t_gt: (3,) or (M, 3) translations, dataset units.
        points: (P, 3) model points, dataset units.
        scale: None or (3,) / (M, 3) factors of the predicted points.
        scale_gt: None or (3,) / (M, 3) factors of the ground-truth points.
    Returns:
        float (or (M,) array) in dataset units.
    """
    pts = _as_points(points)
    R_p, t_p, R_g, t_g, s_p, s_g, batched = _pose_batch(R_pred, t_pred, R_gt, t_gt, scale, scale_gt)
    count = R_p.shape[0]
    out = np.empty(count)
    # Ground-truth points in the predicted object's model frame:
    # R_pred^T (R_gt S_gt x + t_gt - t_pred), one map per pose.
    R_p_T = np.swapaxes(R_p, 1, 2)
    to_local = R_p_T @ _linear(R_g, s_g)
    offset = np.einsum("mij,mj->mi", R_p_T, t_g - t_p)
    # Queries of several poses in a spatially coherent order (their mean does
    # not depend on it) walk the tree with fewer cache misses; for one pose
    # the ordering costs more than it saves.
    queries = pts[_spatial_order(pts)] if count > 1 else pts
    shared_tree = _tree(pts) if s_p is None else None
    for part in _chunks(count, pts.shape[0]):
        local = _apply(queries, to_local[part], offset[part])
        if shared_tree is not None:
            distances, _ = shared_tree.query(local.reshape(-1, 3), k=1)
            out[part] = distances.reshape(local.shape[:2]).mean(axis=1)
            continue
        for row, index in enumerate(range(part.start, part.stop)):
            distances, _ = _tree(pts * s_p[index]).query(local[row], k=1)
            out[index] = distances.mean()
    return _result(out, batched)


def _tree(points):
    """Exact nearest-neighbour KD-tree over (P, 3) float64 points."""
    return KDTree(np.ascontiguousarray(points, dtype=np.float64), leafsize=KDTREE_LEAF_SIZE)


def _spatial_order(points):
    """(P,) permutation of (P, 3) points that keeps neighbours together (KD-tree leaf order)."""
    return cKDTree(points, leafsize=KDTREE_LEAF_SIZE).indices


def add_s_brute_force(R_pred, t_pred, R_gt, t_gt, points, scale=None, scale_gt=None):
    """ADD-S by brute force over all point pairs: the reference of ``add_s``.

    Same arguments and result as ``add_s`` for one pose; O(P^2) time, memory
    in chunks of ground-truth points.
    """
    pts = _as_points(points)
    R_p, t_p, R_g, t_g, s_p, s_g, batched = _pose_batch(R_pred, t_pred, R_gt, t_gt, scale, scale_gt)
    out = np.empty(R_p.shape[0])
    for m in range(R_p.shape[0]):
        pred = _transform(pts, R_p[m : m + 1], t_p[m : m + 1], None if s_p is None else s_p[m : m + 1])[0]
        gt = _transform(pts, R_g[m : m + 1], t_g[m : m + 1], None if s_g is None else s_g[m : m + 1])[0]
        pred_sq = np.einsum("ij,ij->i", pred, pred)
        nearest = np.empty(gt.shape[0])
        step = max(1, 4_000_000 // pred.shape[0])
        for start in range(0, gt.shape[0], step):
            block = gt[start : start + step]
            sq = pred_sq[None, :] - 2.0 * block @ pred.T  # + |block|^2, the same per row
            closest = pred[np.argmin(sq, axis=1)]
            # The exact distance to the closest point (the expansion above cancels badly).
            nearest[start : start + step] = np.linalg.norm(block - closest, axis=1)
        out[m] = nearest.mean()
    return _result(out, batched)


def rotation_error(R_pred, R_gt):
    """Angle of the relative rotation, ``arccos((tr(R_pred R_gt^T) - 1) / 2)``.

    Computed as ``atan2(sin, cos)`` of the relative rotation, which equals
    the arccos form and stays exact near 0 and 180 degrees.

    Args:
        R_pred, R_gt: (3, 3) or (M, 3, 3) rotation matrices.
    Returns:
        float (or (M,) array) in degrees, in [0, 180].
    """
    R_p, batched = _as_rotations(R_pred, "R_pred")
    R_g, batched_gt = _as_rotations(R_gt, "R_gt")
    if R_p.shape != R_g.shape or batched != batched_gt:
        raise ValueError(
            f"R_pred and R_gt must have the same shape, got {np.shape(R_pred)} and {np.shape(R_gt)}."
        )
    relative = R_p @ np.swapaxes(R_g, 1, 2)
    cosine = (np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0
    skew = relative - np.swapaxes(relative, 1, 2)
    sine = np.linalg.norm(np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1), axis=1) / 2.0
    return _result(np.degrees(np.arctan2(sine, cosine)), batched)


def translation_error(t_pred, t_gt):
    """Euclidean distance between translations.

    Args:
        t_pred, t_gt: (3,) or (M, 3) translations, dataset units.
    Returns:
        float (or (M,) array) in dataset units.
    """
    shape = np.shape(t_pred)
    batched = len(shape) == 2 and shape != (3, 1) and shape != (1, 3)
    count = shape[0] if batched else 1
    t_p = _as_vectors(t_pred, "t_pred", count, batched)
    t_g = _as_vectors(t_gt, "t_gt", count, batched)
    return _result(np.linalg.norm(t_p - t_g, axis=1), batched)


def projection_error_2d(R_pred, t_pred, R_gt, t_gt, points, camera_matrix, scale=None, scale_gt=None):
    """Mean 2D distance between the model points projected with both poses.

    Pinhole projection without distortion (as cv2.projectPoints with no
    distortion coefficients): ``u = fx X / Z + cx``, ``v = fy Y / Z + cy``.

    Args:
        R_pred, R_gt: (3, 3) or (M, 3, 3) rotation matrices.
        t_pred, t_gt: (3,) or (M, 3) translations, dataset units.
        points: (P, 3) model points, dataset units.
        camera_matrix: (3, 3) intrinsics K in pixels, or (M, 3, 3) one per pose.
        scale: None or (3,) / (M, 3) factors of the predicted points.
        scale_gt: None or (3,) / (M, 3) factors of the ground-truth points.
    Returns:
        float (or (M,) array) in pixels.
    """
    pts = _as_points(points)
    R_p, t_p, R_g, t_g, s_p, s_g, batched = _pose_batch(R_pred, t_pred, R_gt, t_gt, scale, scale_gt)
    count = R_p.shape[0]
    K = np.asarray(camera_matrix, dtype=np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (count, 3, 3))
    if K.shape != (count, 3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(
            f"camera_matrix must be a finite (3, 3) matrix or ({count}, 3, 3), one per pose, "
            f"got an array of shape {np.shape(camera_matrix)}."
        )
    # K (R S x + t) = (K R S) x + K t: homogeneous pixels in one map per pose.
    maps = {side: (K @ _linear(R, sc), np.einsum("mij,mj->mi", K, t))
            for side, (R, t, sc) in {"pred": (R_p, t_p, s_p), "gt": (R_g, t_g, s_g)}.items()}
    out = np.empty(count)
    for part in _chunks(count, pts.shape[0]):
        pixels = {}
        for side, (A, b) in maps.items():
            homogeneous = _apply(pts, A[part], b[part])
            pixels[side] = homogeneous[..., :2] / homogeneous[..., 2:3]
        out[part] = _row_norms(pixels["pred"] - pixels["gt"]).mean(axis=1)
    return _result(out, batched)
