"""Scenes: random poses, lights, distractors and occluders, rendered into annotated images.

Poses follow Linemod: a model point X (mm) lies at ``R X + t`` in the OpenCV camera frame
and projects to ``K (R X + t)``; ``cam_R_m2c`` = R (3, 3), ``cam_t_m2c`` = t (3,) in mm.
"""

import dataclasses

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from epose.core import geometry, meshes
from generators.synthetic.objects import PreparedObject
from generators.synthetic.renderer import primitive_radius
from generators.synthetic.spec import OCCLUSION_OBJECTS, UP_AXES, DatasetSpec, SceneParams
from generators.synthetic.textures import finish_image, make_background

# Tries to place each occlusion-scene object clear of those placed before it.
OCCLUSION_PLACEMENT_TRIES = 20


# === Sampling ===


def sample_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (3, 3)."""
    return Rotation.random(random_state=rng).as_matrix()


def sample_upright_rotation(rng: np.random.Generator, params: SceneParams) -> np.ndarray:
    """A model-to-camera rotation (3, 3) seen from the upper hemisphere of the object's up axis.

    The camera looks at the object's origin from elevation ``params.elevation_deg`` (uniform on
    the sphere between the two angles) at any azimuth, with the object's up axis pointing up
    in the image, then rolls by up to ``params.roll_deg`` about its optical axis.
    """
    up = np.eye(3)[UP_AXES.index(params.up_axis)]
    side, front = np.eye(3)[[(UP_AXES.index(params.up_axis) + k) % 3 for k in (1, 2)]]
    low, high = np.radians(params.elevation_deg)
    elevation = np.arcsin(rng.uniform(np.sin(low), np.sin(high)))
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    # Object-frame direction from the object towards the camera.
    towards_camera = np.cos(elevation) * (np.cos(azimuth) * side + np.sin(azimuth) * front) + np.sin(elevation) * up
    z_axis = -towards_camera
    image_up = up - np.dot(up, z_axis) * z_axis
    if np.linalg.norm(image_up) < 1e-6:  # looking straight down: any in-plane direction is up
        image_up = side - np.dot(side, z_axis) * z_axis
    y_axis = -image_up / np.linalg.norm(image_up)  # the image's y axis points down
    x_axis = np.cross(y_axis, z_axis)
    camera_to_model = np.stack([x_axis, y_axis, z_axis], axis=1)
    roll = np.radians(rng.uniform(-params.roll_deg, params.roll_deg))
    return geometry.axis_angle_to_matrix([0.0, 0.0, roll]) @ camera_to_model.T


def target_rotation(rng: np.random.Generator, params: SceneParams) -> np.ndarray:
    """The linemod scene's target rotation (3, 3) by ``params.viewpoints``."""
    return sample_upright_rotation(rng, params) if params.viewpoints == "upright" else sample_rotation(rng)


def sample_translation(rng, K, width, height, radius_mm, depth_mm, inside=True) -> np.ndarray:
    """A translation (3,) in mm at depth ``depth_mm`` whose projected sphere of radius_mm stays
    inside the image (width x height pixels, intrinsics K) when ``inside`` (and when it fits);
    anywhere in the image otherwise."""
    K = np.asarray(K)
    margin = K[0, 0] * radius_mm / depth_mm * 1.05 if inside else 0.0
    u = rng.uniform(min(margin, width / 2), max(width - margin, width / 2))
    v = rng.uniform(min(margin, height / 2), max(height - margin, height / 2))
    return back_project(K, u, v, depth_mm)


def back_project(K, u: float, v: float, depth_mm: float) -> np.ndarray:
    """The camera-frame point (3,) in mm at depth ``depth_mm`` seen at pixel (u, v)."""
    return np.array([(u - K[0, 2]) * depth_mm / K[0, 0], (v - K[1, 2]) * depth_mm / K[1, 1], depth_mm])


def sample_light(rng, params: SceneParams) -> dict:
    """getCameraImage lighting: direction towards the light (camera frame), colour, coefficients."""
    direction = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.3, 1.5)])
    return {
        "lightDirection": (direction / np.linalg.norm(direction)).tolist(),
        "lightColor": rng.uniform(0.75, 1.0, 3).tolist(),
        "lightAmbientCoeff": float(rng.uniform(0.3, 0.7)),
        "lightDiffuseCoeff": float(rng.uniform(0.3, 0.8)),
        "lightSpecularCoeff": float(rng.uniform(0.0, 0.4)),
        "shadow": int(rng.random() < params.shadow_probability),
    }


# === Placements ===


@dataclasses.dataclass
class Placement:
    """A body in a scene: body id, pose R (3, 3), t (3,) mm, bounding radius mm, object (or None)."""

    body: int
    R: np.ndarray
    t: np.ndarray
    radius_mm: float
    obj: PreparedObject = None


def far_enough(t, radius, placements, factor: float = 0.8) -> bool:
    """Whether a sphere at t (mm) of radius (mm) keeps clear of the placed ones (overlap allowed by factor)."""
    return all(np.linalg.norm(t - other.t) >= factor * (radius + other.radius_mm) for other in placements)


def occluder_translation(rng, K, target: Placement, radius: float, params: SceneParams):
    """A translation (3,) mm in front of the target, near its image centre; None if too near the camera."""
    depth = target.t[2] - target.radius_mm - radius - rng.uniform(0, 200)
    if depth < params.depth_range_mm[0] * 0.6:
        return None
    centre = K @ target.t
    offset = rng.normal(0, 1, 2) * K[0, 0] * target.radius_mm / target.t[2]
    u, v = centre[:2] / centre[2] + offset
    return back_project(K, u, v, depth)


def sample_distractors(rng, renderer, candidates, target: Placement, spec: DatasetSpec) -> list:
    """0..max_distractors other objects or primitives, some in front of the target (occluders)."""
    params, K = spec.params, np.asarray(spec.camera_K)
    placements = []
    for _ in range(int(rng.integers(0, params.max_distractors + 1))):
        pick = int(rng.integers(len(candidates) + len(renderer.primitives)))
        if pick < len(candidates):
            obj = candidates[pick]
            body, radius = renderer.bodies[obj.spec.obj_id], obj.radius_mm
        else:
            index = pick - len(candidates)
            body, radius, obj = renderer.primitives[index], primitive_radius(index), None
            renderer.style_primitive(body, rng)
        if any(p.body == body for p in placements):
            continue
        if rng.random() < params.occluder_probability:
            t = occluder_translation(rng, K, target, radius, params)
            if t is None:
                continue
        else:
            depth = rng.uniform(*params.depth_range_mm) + rng.uniform(0, 400)
            t = sample_translation(rng, K, spec.width, spec.height, radius, depth, inside=False)
        if far_enough(t, radius, [target] + placements, factor=1.0):
            placements.append(Placement(body, sample_rotation(rng), t, radius, obj))
    return placements


def place_all(renderer, placements) -> None:
    """Parks every body, then puts the placed ones at their poses."""
    renderer.park_all()
    for placement in placements:
        renderer.place(placement.body, placement.R, placement.t)


# === Visibility and annotations ===


def silhouette_area(mesh: meshes.Mesh, R, t_mm, K, width: int, height: int, scale: float = 0.5) -> float:
    """Pixels covered by the projected mesh without occlusion, counted also outside the image.

    Rasterised at ``scale`` times the image resolution (an estimate, in full-resolution pixels).
    """
    pad_x, pad_y = width // 2, height // 2
    canvas = np.zeros((int((height + 2 * pad_y) * scale) + 1, int((width + 2 * pad_x) * scale) + 1), np.uint8)
    pixels = (geometry.project_posed_points(mesh.vertices, R, t_mm, K) + (pad_x, pad_y)) * scale
    triangles = np.round(pixels[mesh.faces] * 16).astype(np.int32)
    cv2.fillPoly(canvas, list(triangles), 1, lineType=cv2.LINE_8, shift=4)
    return float(np.count_nonzero(canvas)) / scale**2


def visible_fraction(rendered, placement: Placement, spec: DatasetSpec) -> float:
    """Visible pixels of a placed object over its unoccluded silhouette (both in pixels)."""
    visible = int(np.count_nonzero(rendered["segmentation"] == placement.body))
    if visible == 0:
        return 0.0
    full = silhouette_area(placement.obj.outline, placement.R, placement.t, spec.camera_K, spec.width, spec.height)
    return visible / max(full, 1)


def annotation(placement: Placement, mask: np.ndarray) -> dict:
    """A gt.yml entry: cam_R_m2c (9, row-major), cam_t_m2c (3, mm), obj_bb [x, y, w, h] (pixels), obj_id."""
    return {
        "cam_R_m2c": [round(float(v), 8) for v in placement.R.ravel()],
        "cam_t_m2c": [round(float(v), 6) for v in placement.t],
        "obj_bb": geometry.xyxy_to_xywh(geometry.bbox_from_mask(mask)),
        "obj_id": int(placement.obj.spec.obj_id),
    }


def depth_to_png(depth_m: np.ndarray) -> np.ndarray:
    """Depth (H, W) in metres -> uint16 millimetres (0 = no depth)."""
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


# === Images ===


def render_linemod_image(renderer, objects, target_id: int, rng, spec: DatasetSpec) -> dict:
    """One image of object ``target_id`` with random distractors and occluders.

    Returns:
        dict with rgb (H, W, 3) uint8, depth_mm (H, W) uint16, mask (H, W) uint8 (255 on the
        target), gt (list with the target's gt.yml entry).
    """
    params = spec.params
    target_obj = next(obj for obj in objects if obj.spec.obj_id == target_id)
    depth = rng.uniform(*params.depth_range_mm)
    inside = rng.random() >= params.truncation_probability
    t = sample_translation(rng, spec.camera_K, spec.width, spec.height, target_obj.radius_mm, depth, inside)
    target = Placement(renderer.bodies[target_id], target_rotation(rng, params), t, target_obj.radius_mm, target_obj)
    others = [obj for obj in objects if obj.spec.obj_id != target_id]
    light, background = sample_light(rng, params), make_background(rng, spec.width, spec.height)
    for attempt in range(params.placement_tries + 1):
        last = attempt == params.placement_tries
        distractors = [] if last else sample_distractors(rng, renderer, others, target, spec)
        place_all(renderer, [target] + distractors)
        rendered = renderer.render(light)
        if last or not distractors or visible_fraction(rendered, target, spec) >= params.min_visible_fraction:
            break
    mask = rendered["segmentation"] == target.body
    return {
        "rgb": finish_image(rng, rendered, background, params),
        "depth_mm": depth_to_png(rendered["depth_m"]),
        "mask": mask.astype(np.uint8) * 255,
        "gt": [annotation(target, mask)],
    }


def occlusion_placements(rng, renderer, objects, spec: DatasetSpec) -> list:
    """Every object placed apart in 3D, then 0..2 textured primitives (Placements, mm)."""
    params, K = spec.params, spec.camera_K
    placements = []
    for obj in objects:
        for _ in range(OCCLUSION_PLACEMENT_TRIES):
            depth = rng.uniform(params.depth_range_mm[0] + 150, params.depth_range_mm[1])
            t = sample_translation(rng, K, spec.width, spec.height, obj.radius_mm * 0.6, depth)
            if far_enough(t, obj.radius_mm, placements):
                break
        placements.append(Placement(renderer.bodies[obj.spec.obj_id], sample_rotation(rng), t, obj.radius_mm, obj))
    for index in rng.permutation(len(renderer.primitives))[: int(rng.integers(0, 3))]:
        body, radius = renderer.primitives[index], primitive_radius(index)
        renderer.style_primitive(body, rng)
        t = sample_translation(rng, K, spec.width, spec.height, radius, rng.uniform(*params.depth_range_mm))
        if far_enough(t, radius, placements):
            placements.append(Placement(body, sample_rotation(rng), t, radius))
    return placements


def render_occlusion_image(renderer, objects, rng, spec: DatasetSpec) -> dict:
    """One image with every object (and a few primitives), placed apart in 3D, occluding each other.

    Returns:
        dict with rgb, depth_mm, merged_mask (H, W) uint8 (the Occlusion grey values), gt (one
        entry per object, by id) and valid (the ids visible enough to count).
    """
    params = spec.params
    placements = occlusion_placements(rng, renderer, objects, spec)
    light, background = sample_light(rng, params), make_background(rng, spec.width, spec.height)
    place_all(renderer, placements)
    rendered = renderer.render(light)
    merged = np.zeros((spec.height, spec.width), np.uint8)
    gt, valid = [], []
    for placement in sorted((p for p in placements if p.obj is not None), key=lambda p: p.obj.spec.obj_id):
        mask = rendered["segmentation"] == placement.body
        merged[mask] = OCCLUSION_OBJECTS[placement.obj.spec.obj_id][1]
        gt.append(annotation(placement, mask))
        if (mask.sum() >= params.valid_min_pixels
                and visible_fraction(rendered, placement, spec) >= params.valid_visible_fraction):
            valid.append(placement.obj.spec.obj_id)
    return {
        "rgb": finish_image(rng, rendered, background, params),
        "depth_mm": depth_to_png(rendered["depth_m"]),
        "merged_mask": merged,
        "gt": gt,
        "valid": valid,
    }
