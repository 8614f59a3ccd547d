"""A tiny dataset in the exact Linemod_preprocessed layout, drawn with numpy/cv2.

Objects are axis-aligned boxes centred at their model origin (as Linemod's
models are centred on their bounding cube); an image shows each object's
projected box as a filled convex polygon, in the rgb image and in the mask.
So a mask's 2D box is the box of the projected cube corners (to rasterization,
well under a pixel) and tests can check geometry by hand. No pybullet.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import yaml
from plyfile import PlyData, PlyElement

from epose.core import datasets
from epose.core.geometry import box_corners

LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
IMAGE_SHAPE = (480, 640)
_FACES = [(0, 1, 2), (0, 2, 3), (4, 6, 5), (4, 7, 6), (0, 4, 5), (0, 5, 1),
          (1, 5, 6), (1, 6, 2), (2, 6, 7), (2, 7, 3), (3, 7, 4), (3, 4, 0)]


def object_size(object_id):
    """(3,) box size of a fixture object, mm: distinct per object, 40-90 mm."""
    return np.array([40.0 + 3 * object_id, 50.0 + 2 * (object_id % 5), 60.0 + 2 * (object_id % 7)])


def write_box_ply(path, size, dense=False):
    """A box mesh centred at the origin: its 8 corners (or ~600 surface points with ``dense``)."""
    corners = box_corners(-size / 2, size)
    points = [corners]
    if dense:
        grid = np.linspace(-0.5, 0.5, 10)
        u, v = np.meshgrid(grid, grid)
        u, v = u.ravel(), v.ravel()
        for axis in range(3):
            for side in (-0.5, 0.5):
                face = np.zeros((u.size, 3))
                others = [a for a in range(3) if a != axis]
                face[:, axis] = side
                face[:, others[0]], face[:, others[1]] = u, v
                points.append(face * size)
    vertices = np.concatenate(points).astype(np.float32)
    vertex = np.zeros(len(vertices), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"),
                                            ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = vertices.T
    vertex["red"] = 200
    faces = np.zeros(len(_FACES), dtype=[("vertex_indices", "i4", (3,))])
    faces["vertex_indices"] = np.array(_FACES)
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(faces, "face")], text=False).write(path)


def random_rotation(rng):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R, _ = cv2.Rodrigues(axis * rng.uniform(0, np.pi))
    return R


def pose_at_pixel(rng, u, v, K, depth_range=(750.0, 1000.0)):
    """A random rotation and a translation whose origin projects to pixel (u, v)."""
    tz = rng.uniform(*depth_range)
    t = np.array([(u - K[0, 2]) * tz / K[0, 0], (v - K[1, 2]) * tz / K[1, 1], tz])
    return random_rotation(rng), t


def project(points, R, t, K):
    cam = points @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:3]


def fill_box(canvas, corners_2d, value):
    hull = cv2.convexHull(np.round(corners_2d * 16).astype(np.int32))
    cv2.fillConvexPoly(canvas, hull, value, lineType=cv2.LINE_8, shift=4)


def write_scene(root, scene_id, objects_per_image, num_images, rng, K=LINEMOD_K, merged=False,
                invalid=frozenset(), image_shape=IMAGE_SHAPE):
    """Writes data/NN of one scene; returns {image_id: [(obj_id, R, t)]}.

    Args:
        objects_per_image: object ids drawn in every image, placed on a grid
            so that they do not overlap; the first is the scene's own object
            (drawn into ``mask/``).
        merged: also write ``merged_masks`` with the Occlusion grey values.
        invalid: (object id, image id) pairs left out of ``valid_poses``.
    """
    folder = os.path.join(root, "data", f"{scene_id:02d}")
    for sub in ("rgb", "mask", "depth") + (("merged_masks",) if merged else ()):
        os.makedirs(os.path.join(folder, sub), exist_ok=True)
    height, width = image_shape
    count = len(objects_per_image)
    cols = int(np.ceil(np.sqrt(count)))
    rows = int(np.ceil(count / cols))
    gt, info, poses = {}, {}, {}
    for image_id in range(num_images):
        image = rng.integers(0, 80, size=(height, width, 3), dtype=np.uint8)
        mask = np.zeros((height, width), dtype=np.uint8)
        merged_mask = np.zeros((height, width), dtype=np.uint8)
        entries, placed = [], []
        for k, object_id in enumerate(objects_per_image):
            cx = (k % cols + 0.5) * width / cols + rng.uniform(-10, 10)
            cy = (k // cols + 0.5) * height / rows + rng.uniform(-10, 10)
            R, t = pose_at_pixel(rng, cx, cy, K)
            size = object_size(object_id)
            corners = project(box_corners(-size / 2, size), R, t, K)
            colour = tuple(int(c) for c in rng.integers(100, 256, size=3))
            fill_box(image, corners, colour)
            if k == 0:
                fill_box(mask, corners, 255)
            if merged and object_id in datasets.OCCLUSION_MASK_VALUES:
                fill_box(merged_mask, corners, datasets.OCCLUSION_MASK_VALUES[object_id])
            x1, y1 = corners.min(axis=0)
            x2, y2 = corners.max(axis=0)
            entries.append({
                "cam_R_m2c": [float(v) for v in R.ravel()],
                "cam_t_m2c": [float(v) for v in t],
                "obj_bb": [int(x1), int(y1), int(x2 - x1), int(y2 - y1)],
                "obj_id": int(object_id),
            })
            placed.append((int(object_id), R, t))
        name = f"{image_id:04d}.png"
        cv2.imwrite(os.path.join(folder, "rgb", name), image)
        cv2.imwrite(os.path.join(folder, "mask", name), np.repeat(mask[..., None], 3, axis=2))
        cv2.imwrite(os.path.join(folder, "depth", name), np.zeros((height, width), dtype=np.uint16))
        if merged:
            cv2.imwrite(os.path.join(folder, "merged_masks", name), merged_mask)
        gt[image_id] = entries
        info[image_id] = {"cam_K": [float(v) for v in np.asarray(K).ravel()], "depth_scale": 1.0}
        poses[image_id] = placed
    with open(os.path.join(folder, "gt.yml"), "w") as handle:
        yaml.safe_dump(gt, handle)
    with open(os.path.join(folder, "info.yml"), "w") as handle:
        yaml.safe_dump(info, handle)
    train = [i for i in range(num_images) if i % 4 != 3]
    test = [i for i in range(num_images) if i % 4 == 3]
    for split, ids in (("train.txt", train), ("test.txt", test)):
        with open(os.path.join(folder, split), "w") as handle:
            handle.write("".join(f"{i:04d}\n" for i in ids))
    if merged:
        for object_id in datasets.OCCLUSION_OBJECT_IDS:
            valid_folder = os.path.join(folder, "valid_poses", datasets.object_name(object_id))
            os.makedirs(valid_folder, exist_ok=True)
            for image_id in range(num_images):
                if (object_id, image_id) in invalid:
                    continue
                with open(os.path.join(valid_folder, f"{image_id}.txt"), "w") as handle:
                    handle.write(f"pose of {object_id}\n{image_id}\n")
    return poses


def write_models(root, object_ids, dense=()):
    folder = os.path.join(root, "models")
    os.makedirs(folder, exist_ok=True)
    info = {}
    for object_id in object_ids:
        size = object_size(object_id)
        write_box_ply(os.path.join(folder, f"obj_{object_id:02d}.ply"), size, dense=object_id in dense)
        info[int(object_id)] = {
            "diameter": float(np.linalg.norm(size)),
            "min_x": float(-size[0] / 2), "min_y": float(-size[1] / 2), "min_z": float(-size[2] / 2),
            "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2]),
        }
    with open(os.path.join(folder, "models_info.yml"), "w") as handle:
        yaml.safe_dump(info, handle)


def make_linemod(root, object_ids=(1, 10), num_images=8, seed=0, dense=(1,), occlusion=False, invalid=frozenset()):
    """Writes a Linemod_preprocessed dataset under ``root``; returns its poses.

    Every object of ``object_ids`` gets its own scene ``data/NN`` with one
    object per image. With ``occlusion``, scene 02 holds the benchvise and
    the 8 Occlusion objects, with ``merged_masks`` and ``valid_poses``.

    Returns:
        {scene id: {image id: [(obj_id, R (3, 3), t (3,) mm)]}}
    """
    rng = np.random.default_rng(seed)
    model_ids = set(object_ids) | ({2, *datasets.OCCLUSION_OBJECT_IDS} if occlusion else set())
    write_models(root, sorted(model_ids), dense=dense)
    poses = {}
    for object_id in object_ids:
        if occlusion and object_id == 2:
            continue
        poses[object_id] = write_scene(root, object_id, [object_id], num_images, rng)
    if occlusion:
        poses[2] = write_scene(root, 2, [2, *datasets.OCCLUSION_OBJECT_IDS], num_images, rng,
                               merged=True, invalid=invalid)
    return poses
