"""Synthetic Linemod / Occlusion datasets rendered with pybullet's TinyRenderer (CPU, headless).

    python -m generators.synthetic --out DIR --num-images N --seed S [--scene linemod|occlusion]
        [--objects duck mug ...] [--mesh my.ply ...] [--width 640 --height 480] [--overwrite]

writes DIR in the Linemod_preprocessed layout (docs/REFERENCE.md, "Dataset formats"):
``data/NN/{rgb,mask,depth}/0000.png``, ``gt.yml``, ``info.yml``, ``train.txt``, ``test.txt``,
``models/obj_NN.ply`` (mm) and ``models/models_info.yml``. The occlusion scene writes
``data/02`` with all objects in every image, ``merged_masks/`` and ``valid_poses/<name>/<k>.txt``.

Conventions: the world frame of the renderer is the OpenCV camera frame (x right, y down,
z forward, metres); a model point X (mm) projects to ``K (R X + t)`` with ``cam_R_m2c`` = R and
``cam_t_m2c`` = t (mm). The OpenGL camera of pybullet (looking down -z, y up) is reached with
the view matrix diag(1, -1, -1, 1). Every image draws its randomness from
``numpy.random.default_rng([seed, folder_id, image_id])``: same seed, same dataset.

A run writes into ``DIR.tmp-XXXX`` and renames it to DIR at the end; the marker
``DIR/synthetic_info.yml`` (the generation settings) is written last.
"""

import argparse
import dataclasses
import functools
import os
import pathlib
import shutil
import sys
import tempfile
import time

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from epose.core import meshes

# === Dataset facts ===

LINEMOD_K = ((572.4114, 0.0, 325.2611), (0.0, 573.57043, 242.04899), (0.0, 0.0, 1.0))
OCCLUSION_SCENE_ID = 2
# Occlusion: object id -> (Linemod name, grey value in merged_masks).
OCCLUSION_OBJECTS = {
    1: ("ape", 21), 5: ("can", 106), 6: ("cat", 128), 8: ("driller", 170),
    9: ("duck", 191), 10: ("eggbox", 213), 11: ("glue", 234), 12: ("holepuncher", 255),
}
SCENES = ("linemod", "occlusion")
INFO_FILE = "synthetic_info.yml"
FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One object of a synthetic dataset.

    name: str. The name used on the command line (e.g. "duck").
    obj_id: int. The Linemod-style object id (folder ``data/NN``, ``obj_NN.ply``).
    mesh_file: str. A path relative to ``pybullet_data`` or an absolute path (a user mesh).
    diameter_mm: float or None. The diameter the mesh is scaled to; None keeps its size.
    symmetric: bool. Whether the shape is symmetric (ADD-S in evaluation).
    rgba: (4,) floats in [0, 1]. Colour of the mesh (multiplies its texture, if any).
    units: str. Unit of the mesh file when diameter_mm is None ("mm", "cm" or "m").
    """

    name: str
    obj_id: int
    mesh_file: str
    diameter_mm: float = None
    symmetric: bool = False
    rgba: tuple = (1.0, 1.0, 1.0, 1.0)
    units: str = "mm"


# The built-in objects: pybullet_data meshes in the slots of the 8 Occlusion objects, scaled to
# about the diameters of the Linemod objects they stand for (ids 10 and 11 are symmetric, as
# eggbox and glue are in Linemod).
OBJECTS = (
    ObjectSpec("teddy", 1, "teddy2_VHACD_CHs.obj", 102.0, False, (0.62, 0.42, 0.25, 1.0)),
    ObjectSpec("mug", 5, "objects/mug.obj", 200.0, False, (0.85, 0.2, 0.2, 1.0)),
    ObjectSpec("bunny", 6, "bunny.obj", 155.0, False, (0.9, 0.85, 0.8, 1.0)),
    ObjectSpec("lego", 8, "lego/lego.obj", 250.0, False, (1.0, 0.85, 0.2, 1.0)),
    ObjectSpec("duck", 9, "duck.obj", 109.0, False),
    ObjectSpec("torus", 10, "torus/torus_textured.obj", 165.0, True),
    ObjectSpec("soccerball", 11, "soccerball.obj", 176.0, True),
    ObjectSpec("domino", 12, "domino/domino.obj", 146.0, False),
)

# Occluders and distractors: (shape, size in m) — box half extents, (radius, length), radius.
PRIMITIVES = (
    ("box", (0.04, 0.03, 0.06)), ("box", (0.08, 0.02, 0.05)), ("box", (0.015, 0.015, 0.1)),
    ("cylinder", (0.03, 0.14)), ("cylinder", (0.06, 0.04)), ("sphere", (0.045,)),
)
PRIMITIVE_TEXTURES = ("checker_grid.jpg", "tex256.png", "uvmap.png", "checker_blue.png", "colors16.png")


@dataclasses.dataclass(frozen=True)
class SceneParams:
    """How scenes are sampled. Distances in mm, fractions in [0, 1]."""

    depth_range_mm: tuple = (400.0, 1200.0)
    truncation_probability: float = 0.08  # target may leave the image partly
    max_distractors: int = 3
    occluder_probability: float = 0.5  # a distractor goes in front of the target
    min_visible_fraction: float = 0.5  # linemod scene: the target stays this visible
    valid_visible_fraction: float = 0.1  # occlusion scene: valid pose threshold
    valid_min_pixels: int = 50
    shadow_probability: float = 0.3
    noise_sigma: tuple = (0.0, 4.0)  # grey levels
    blur_probability: float = 0.3
    near_m: float = 0.05
    far_m: float = 6.0
    placement_tries: int = 5


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """What to render.

    scene: "linemod" (one folder per object, the object in every image) or "occlusion"
        (folder 02, every object in every image).
    num_images: int >= 1. Images per folder.
    seed: int. Same seed, same dataset.
    objects: tuple of ObjectSpec.
    width, height: image size in pixels.
    camera_K: 3x3 intrinsics (pixels), row-major tuples.
    train_fraction: share of the ids in train.txt (the rest in test.txt).
    """

    scene: str = "linemod"
    num_images: int = 50
    seed: int = 0
    objects: tuple = OBJECTS
    width: int = 640
    height: int = 480
    camera_K: tuple = LINEMOD_K
    train_fraction: float = 0.8
    params: SceneParams = SceneParams()

    def describe(self) -> dict:
        """The settings as plain data (written to synthetic_info.yml)."""
        return {
            "format_version": FORMAT_VERSION,
            "scene": self.scene,
            "num_images": int(self.num_images),
            "seed": int(self.seed),
            "width": int(self.width),
            "height": int(self.height),
            "camera_K": [float(v) for row in self.camera_K for v in row],
            "train_fraction": float(self.train_fraction),
            "objects": [dataclasses.asdict(obj) | {"rgba": list(obj.rgba)} for obj in self.objects],
        }


class SyntheticDataError(ValueError):
    """Bad settings for a synthetic dataset (the message names the value)."""


# === Objects ===


def object_table() -> dict:
    """The built-in objects by name and by id (str): ``{"duck": spec, "9": spec, ...}``."""
    table = {obj.name: obj for obj in OBJECTS}
    table.update({str(obj.obj_id): obj for obj in OBJECTS})
    return table


def select_objects(names) -> tuple:
    """The built-in ObjectSpecs for names or ids (e.g. ``["duck", "5"]``); None -> all."""
    if not names:
        return OBJECTS
    table = object_table()
    unknown = [name for name in names if str(name) not in table]
    if unknown:
        known = ", ".join(f"{obj.name} ({obj.obj_id})" for obj in OBJECTS)
        raise SyntheticDataError(f"Unknown object {unknown[0]!r}; the built-in objects are {known}.")
    chosen = {table[str(name)].obj_id: table[str(name)] for name in names}
    return tuple(chosen[key] for key in sorted(chosen))


def user_objects(mesh_files, units: str = "mm", ids=None) -> tuple:
    """ObjectSpecs for a user's own meshes, ids 1, 2, ... unless given."""
    ids = list(ids) if ids else list(range(1, len(mesh_files) + 1))
    if len(ids) != len(mesh_files) or len(set(ids)) != len(ids):
        raise SyntheticDataError(f"Need one distinct id per mesh: meshes {list(mesh_files)}, ids {ids}.")
    specs = []
    for path, obj_id in zip(mesh_files, ids):
        path = pathlib.Path(path).expanduser().resolve()
        if not path.is_file():
            raise meshes.MeshError(f"Mesh file {path} does not exist.")
        specs.append(ObjectSpec(path.stem, int(obj_id), str(path), None, False, (0.75, 0.7, 0.65, 1.0), units))
    return tuple(specs)


@dataclasses.dataclass(frozen=True)
class PreparedObject:
    """An object ready to render and to write as a Linemod model.

    mesh: meshes.Mesh in mm, centred on its bounding box (the model frame).
    info: models_info.yml entry (mm).
    render_file: str, the mesh file pybullet loads.
    render_scale: float, metres per unit of render_file.
    render_offset: (3,) metres, where the file's origin lies in the model frame.
    """

    spec: ObjectSpec
    mesh: meshes.Mesh
    info: dict
    render_file: str
    render_scale: float
    render_offset: tuple
    outline: meshes.Mesh = None  # a coarse copy of mesh for silhouette areas

    @property
    def radius_mm(self) -> float:
        """Half the diagonal of the bounding box: a sphere around the origin holding the model."""
        return float(np.linalg.norm([self.info[f"size_{a}"] for a in "xyz"]) / 2.0)


def pybullet_data_dir() -> pathlib.Path:
    """The folder of the pybullet_data package (meshes and textures)."""
    import pybullet_data

    return pathlib.Path(pybullet_data.getDataPath())


def prepare_object(spec: ObjectSpec, work_dir: pathlib.Path) -> PreparedObject:
    """Loads, scales and centres the mesh of ``spec``; writes an OBJ for pybullet if needed."""
    source = pathlib.Path(spec.mesh_file)
    if not source.is_absolute():
        source = pybullet_data_dir() / source
    if spec.diameter_mm is None:
        raw = meshes.load_mesh(source, spec.units)
        mm_per_unit = 1.0
        scale = meshes.MM_PER_UNIT[spec.units]
    else:
        raw = meshes.load_mesh(source, "mm")
        mm_per_unit = spec.diameter_mm / max(meshes.diameter(raw.vertices), 1e-12)
        raw = raw.scaled(mm_per_unit)
        scale = mm_per_unit
    centre = meshes.bbox_centre(raw.vertices)
    mesh = raw.translated(-centre)
    render_file, render_scale, offset = str(source), scale / 1000.0, tuple(-centre / 1000.0)
    if source.suffix.lower() != ".obj":
        render_path = work_dir / f"render_obj_{spec.obj_id:02d}.obj"
        meshes.write_obj(render_path, mesh)
        render_file, render_scale, offset = str(render_path), 0.001, (0.0, 0.0, 0.0)
    return PreparedObject(spec, mesh, meshes.model_info(mesh.vertices), render_file, render_scale, offset,
                          meshes.decimated(mesh))


# === Camera geometry ===


def camera_for(width: int, height: int, K=LINEMOD_K, size=(640, 480)) -> tuple:
    """K (3x3 tuples, pixels) of a camera of ``size`` rescaled to an image of width x height."""
    sx, sy = width / size[0], height / size[1]
    K = np.asarray(K, dtype=np.float64)
    scaled = np.array([[K[0, 0] * sx, 0.0, (K[0, 2] + 0.5) * sx - 0.5],
                       [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
    return tuple(tuple(float(v) for v in row) for row in scaled)


def projection_matrix(K, width: int, height: int, near: float, far: float) -> np.ndarray:
    """OpenGL projection (4, 4) reproducing the pinhole K (pixels) for an image of width x height.

    OpenCV pixel centres are integers; OpenGL window pixel i spans [i, i + 1], hence the +0.5.
    """
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    return np.array([
        [2 * fx / width, 0.0, 1 - 2 * cx / width, 0.0],
        [0.0, 2 * fy / height, 2 * cy / height - 1, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])


# OpenCV camera -> OpenGL camera (y and z flipped); the world is the OpenCV camera frame.
VIEW_MATRIX = np.diag([1.0, -1.0, -1.0, 1.0])


def linear_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric depth (metres, along the optical axis) from an OpenGL depth buffer in [0, 1]."""
    ndc = 2.0 * buffer.astype(np.float64) - 1.0
    return 2.0 * far * near / ((far + near) - ndc * (far - near))


def project(points_mm: np.ndarray, R, t_mm, K) -> np.ndarray:
    """Pixels (N, 2) of model points (N, 3) in mm: x = K (R X + t)."""
    camera = points_mm @ np.asarray(R).T + np.asarray(t_mm)
    image = camera @ np.asarray(K).T
    return image[:, :2] / image[:, 2:3]


def silhouette_area(mesh: meshes.Mesh, R, t_mm, K, width: int, height: int, scale: float = 0.5) -> float:
    """Pixels covered by the projected mesh without occlusion, counted also outside the image.

    Rasterised at ``scale`` times the image resolution (an estimate, in full-resolution pixels).
    """
    pad_x, pad_y = width // 2, height // 2
    canvas = np.zeros((int((height + 2 * pad_y) * scale) + 1, int((width + 2 * pad_x) * scale) + 1), np.uint8)
    pixels = (project(mesh.vertices, R, t_mm, K) + (pad_x, pad_y)) * scale
    triangles = np.round(pixels[mesh.faces] * 16).astype(np.int32)
    cv2.fillPoly(canvas, list(triangles), 1, lineType=cv2.LINE_8, shift=4)
    return float(np.count_nonzero(canvas)) / scale**2


def bbox_from_mask(mask: np.ndarray) -> list:
    """[x, y, w, h] (ints, pixels) of the True pixels of mask (H, W); zeros when empty."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return [0, 0, 0, 0]
    x, y = int(cols.min()), int(rows.min())
    return [x, y, int(cols.max()) - x + 1, int(rows.max()) - y + 1]


# === Renderer ===


class Renderer:
    """A pybullet DIRECT client holding every object once; bodies are moved, never reloaded."""

    PARK_POSITION = (1000.0, 0.0, 1.0)  # far outside the view frustum (m)

    def __init__(self, objects, width: int, height: int, K, params: SceneParams):
        import pybullet

        self.p = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        self.width, self.height, self.params = width, height, params
        self.view = VIEW_MATRIX.T.flatten().tolist()
        self.projection = projection_matrix(K, width, height, params.near_m, params.far_m).T.flatten().tolist()
        self.bodies = {obj.spec.obj_id: self._load_object(obj) for obj in objects}
        self.primitives = [self._load_primitive(shape, size) for shape, size in PRIMITIVES]
        data = pybullet_data_dir()
        self.textures = [pybullet.loadTexture(str(data / name), physicsClientId=self.client) for name in PRIMITIVE_TEXTURES]

    def _load_object(self, obj: PreparedObject) -> int:
        visual = self.p.createVisualShape(
            self.p.GEOM_MESH, fileName=obj.render_file, meshScale=[obj.render_scale] * 3,
            visualFramePosition=list(obj.render_offset), rgbaColor=list(obj.spec.rgba), physicsClientId=self.client)
        if visual < 0:
            raise meshes.MeshError(f"pybullet could not load the mesh {obj.render_file}.")
        return self.p.createMultiBody(0, -1, visual, basePosition=self.PARK_POSITION, physicsClientId=self.client)

    def _load_primitive(self, shape: str, size) -> int:
        if shape == "box":
            geometry, kwargs = self.p.GEOM_BOX, {"halfExtents": list(size)}
        elif shape == "cylinder":
            geometry, kwargs = self.p.GEOM_CYLINDER, {"radius": size[0], "length": size[1]}
        else:
            geometry, kwargs = self.p.GEOM_SPHERE, {"radius": size[0]}
        visual = self.p.createVisualShape(geometry, physicsClientId=self.client, **kwargs)
        return self.p.createMultiBody(0, -1, visual, basePosition=self.PARK_POSITION, physicsClientId=self.client)

    def park_all(self) -> None:
        """Moves every body out of view."""
        for body in list(self.bodies.values()) + self.primitives:
            self.p.resetBasePositionAndOrientation(body, self.PARK_POSITION, (0, 0, 0, 1), physicsClientId=self.client)

    def place(self, body: int, R, t_mm) -> None:
        """Puts a body at the model-to-camera pose R (3, 3), t (3,) mm."""
        quaternion = Rotation.from_matrix(np.asarray(R)).as_quat()  # x, y, z, w
        self.p.resetBasePositionAndOrientation(
            body, (np.asarray(t_mm) / 1000.0).tolist(), quaternion.tolist(), physicsClientId=self.client)

    def style_primitive(self, body: int, rng: np.random.Generator) -> None:
        """Gives a primitive a random texture and colour."""
        texture = self.textures[int(rng.integers(len(self.textures)))]
        rgba = list(rng.uniform(0.2, 1.0, 3)) + [1.0]
        self.p.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=rgba, physicsClientId=self.client)

    def render(self, light: dict) -> dict:
        """Renders the current scene.

        Returns:
            dict with rgb (H, W, 3) uint8, depth_m (H, W) float64 (0 on the background) and
            segmentation (H, W) int32 (body id, -1 on the background).
        """
        _, _, rgba, depth, seg = self.p.getCameraImage(
            self.width, self.height, viewMatrix=self.view, projectionMatrix=self.projection,
            renderer=self.p.ER_TINY_RENDERER, physicsClientId=self.client, **light)
        shape = (self.height, self.width)
        seg = np.asarray(seg, dtype=np.int32).reshape(shape)
        depth_m = linear_depth(np.asarray(depth, dtype=np.float32).reshape(shape), self.params.near_m, self.params.far_m)
        depth_m[seg < 0] = 0.0
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(shape + (4,))[:, :, :3]
        return {"rgb": rgb, "depth_m": depth_m, "segmentation": seg}

    def close(self) -> None:
        """Disconnects the pybullet client."""
        if self.client is not None:
            self.p.disconnect(physicsClientId=self.client)
            self.client = None


# === Random scene content ===


def sample_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (3, 3)."""
    return Rotation.random(random_state=rng).as_matrix()


def sample_translation(rng, K, width, height, radius_mm, depth_mm, inside=True) -> np.ndarray:
    """A translation (3,) in mm at depth ``depth_mm`` whose projected sphere of radius_mm stays
    inside the image when ``inside`` (and when it fits); anywhere in the image otherwise."""
    K = np.asarray(K)
    margin = K[0, 0] * radius_mm / depth_mm * 1.05 if inside else 0.0
    u = rng.uniform(min(margin, width / 2), max(width - margin, width / 2))
    v = rng.uniform(min(margin, height / 2), max(height - margin, height / 2))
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
    from scipy.special import ndtri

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


# === Scenes ===


@dataclasses.dataclass
class Placement:
    """A body in a scene: body id, pose R (3, 3), t (3,) mm, bounding radius mm, object (or None)."""

    body: int
    R: np.ndarray
    t: np.ndarray
    radius_mm: float
    obj: PreparedObject = None


def far_enough(t, radius, placements, factor: float = 0.8) -> bool:
    """Whether a sphere at t (mm) of radius keeps clear of the placed ones (overlap allowed by factor)."""
    return all(np.linalg.norm(t - other.t) >= factor * (radius + other.radius_mm) for other in placements)


def primitive_radius(index: int) -> float:
    """Bounding radius (mm) of primitive ``index``."""
    shape, size = PRIMITIVES[index]
    if shape == "box":
        return 1000.0 * float(np.linalg.norm(size))
    if shape == "cylinder":
        return 1000.0 * float(np.hypot(size[0], size[1] / 2))
    return 1000.0 * size[0]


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
            depth = target.t[2] - target.radius_mm - radius - rng.uniform(0, 200)
            if depth < params.depth_range_mm[0] * 0.6:
                continue
            centre = K @ target.t
            offset = rng.normal(0, 1, 2) * K[0, 0] * target.radius_mm / target.t[2]
            u, v = centre[:2] / centre[2] + offset
            t = np.array([(u - K[0, 2]) * depth / K[0, 0], (v - K[1, 2]) * depth / K[1, 1], depth])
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


def visible_fraction(rendered, placement: Placement, spec: DatasetSpec) -> float:
    """Visible pixels of a placed object over its unoccluded silhouette (both in pixels)."""
    visible = int(np.count_nonzero(rendered["segmentation"] == placement.body))
    if visible == 0:
        return 0.0
    full = silhouette_area(placement.obj.outline, placement.R, placement.t, spec.camera_K, spec.width, spec.height)
    return visible / max(full, 1)


def annotation(placement: Placement, mask: np.ndarray) -> dict:
    """A gt.yml entry: cam_R_m2c (9, row-major), cam_t_m2c (3, mm), obj_bb [x, y, w, h], obj_id."""
    return {
        "cam_R_m2c": [round(float(v), 8) for v in placement.R.ravel()],
        "cam_t_m2c": [round(float(v), 6) for v in placement.t],
        "obj_bb": bbox_from_mask(mask),
        "obj_id": int(placement.obj.spec.obj_id),
    }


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
    target = Placement(renderer.bodies[target_id], sample_rotation(rng), t, target_obj.radius_mm, target_obj)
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


def render_occlusion_image(renderer, objects, rng, spec: DatasetSpec) -> dict:
    """One image with every object (and a few primitives), placed apart in 3D, occluding each other.

    Returns:
        dict with rgb, depth_mm, merged_mask (H, W) uint8 (the Occlusion grey values), gt (one
        entry per object, by id) and valid (the ids visible enough to count).
    """
    params, K = spec.params, spec.camera_K
    placements = []
    for obj in objects:
        for _ in range(20):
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
    light, background = sample_light(rng, params), make_background(rng, spec.width, spec.height)
    place_all(renderer, placements)
    rendered = renderer.render(light)
    merged = np.zeros((spec.height, spec.width), np.uint8)
    gt, valid = [], []
    for placement in sorted((p for p in placements if p.obj is not None), key=lambda p: p.obj.spec.obj_id):
        mask = rendered["segmentation"] == placement.body
        merged[mask] = OCCLUSION_OBJECTS[placement.obj.spec.obj_id][1]
        gt.append(annotation(placement, mask))
        if mask.sum() >= params.valid_min_pixels and visible_fraction(rendered, placement, spec) >= params.valid_visible_fraction:
            valid.append(placement.obj.spec.obj_id)
    return {
        "rgb": finish_image(rng, rendered, background, params),
        "depth_mm": depth_to_png(rendered["depth_m"]),
        "merged_mask": merged,
        "gt": gt,
        "valid": valid,
    }


def depth_to_png(depth_m: np.ndarray) -> np.ndarray:
    """Depth (H, W) in metres -> uint16 millimetres (0 = no depth)."""
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


# === Writing ===


def image_rng(seed: int, folder_id: int, image_id: int) -> np.random.Generator:
    """The random generator of one image: independent of the order images are rendered in."""
    return np.random.default_rng([int(seed), int(folder_id), int(image_id)])


def write_png(path: pathlib.Path, image: np.ndarray) -> None:
    """Writes an image; RGB (H, W, 3) arrays are converted to OpenCV's BGR order."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"Could not write {path}.")


def write_yaml(path: pathlib.Path, data) -> None:
    """Writes data as block YAML with flow-style lists (as the Linemod files)."""
    path.write_text(yaml.safe_dump(data, default_flow_style=None, sort_keys=True, width=1000), encoding="utf-8")


def write_split(folder: pathlib.Path, ids, seed: int, folder_id: int, train_fraction: float) -> None:
    """train.txt and test.txt: disjoint, seeded, 4-digit ids one per line."""
    ids = np.asarray(sorted(ids))
    order = np.random.default_rng([int(seed), int(folder_id), 2**31 - 1]).permutation(len(ids))
    num_train = int(round(train_fraction * len(ids)))
    num_train = min(max(num_train, 1), len(ids) - 1) if len(ids) > 1 else len(ids)
    for name, chosen in (("train.txt", ids[order[:num_train]]), ("test.txt", ids[order[num_train:]])):
        (folder / name).write_text("".join(f"{i:04d}\n" for i in sorted(chosen)), encoding="utf-8")


def write_models(root: pathlib.Path, objects) -> None:
    """models/obj_NN.ply (mm) and models/models_info.yml."""
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    for obj in objects:
        colour = np.round(np.asarray(obj.spec.rgba[:3]) * 255).astype(np.uint8)
        meshes.write_ply(models / f"obj_{obj.spec.obj_id:02d}.ply", obj.mesh, colour)
    meshes.write_models_info(models / "models_info.yml", {obj.spec.obj_id: obj.info for obj in objects})


def make_folders(folder: pathlib.Path, names) -> None:
    """Creates folder/<name> for each name."""
    for name in names:
        (folder / name).mkdir(parents=True, exist_ok=True)


def info_entry(spec: DatasetSpec) -> dict:
    """An info.yml entry: cam_K (9, row-major, pixels) and depth_scale."""
    return {"cam_K": [float(v) for row in spec.camera_K for v in row], "depth_scale": 1.0}


def write_linemod_scene(root, renderer, objects, spec: DatasetSpec, progress) -> None:
    """data/NN for every object: the object in each of num_images images."""
    for obj in objects:
        obj_id = obj.spec.obj_id
        folder = root / "data" / f"{obj_id:02d}"
        make_folders(folder, ("rgb", "mask", "depth"))
        gts = {}
        for image_id in range(spec.num_images):
            result = render_linemod_image(renderer, objects, obj_id, image_rng(spec.seed, obj_id, image_id), spec)
            name = f"{image_id:04d}.png"
            write_png(folder / "rgb" / name, result["rgb"])
            write_png(folder / "mask" / name, result["mask"])
            write_png(folder / "depth" / name, result["depth_mm"])
            gts[image_id] = result["gt"]
            progress()
        write_yaml(folder / "gt.yml", gts)
        write_yaml(folder / "info.yml", {i: info_entry(spec) for i in range(spec.num_images)})
        write_split(folder, range(spec.num_images), spec.seed, obj_id, spec.train_fraction)


def write_occlusion_scene(root, renderer, objects, spec: DatasetSpec, progress) -> None:
    """data/02: every object in each image, merged_masks and valid_poses/<name>/<k>.txt."""
    folder = root / "data" / f"{OCCLUSION_SCENE_ID:02d}"
    make_folders(folder, ["rgb", "merged_masks", "depth"] + [f"valid_poses/{name}" for name, _ in OCCLUSION_OBJECTS.values()])
    gts, counts = {}, {obj_id: 0 for obj_id in OCCLUSION_OBJECTS}
    for image_id in range(spec.num_images):
        result = render_occlusion_image(renderer, objects, image_rng(spec.seed, OCCLUSION_SCENE_ID, image_id), spec)
        name = f"{image_id:04d}.png"
        write_png(folder / "rgb" / name, result["rgb"])
        write_png(folder / "merged_masks" / name, result["merged_mask"])
        write_png(folder / "depth" / name, result["depth_mm"])
        gts[image_id] = result["gt"]
        for entry in result["gt"]:
            if entry["obj_id"] in result["valid"]:
                write_valid_pose(folder, entry, image_id, counts[entry["obj_id"]])
                counts[entry["obj_id"]] += 1
        progress()
    write_yaml(folder / "gt.yml", gts)
    write_yaml(folder / "info.yml", {i: info_entry(spec) for i in range(spec.num_images)})
    write_split(folder, range(spec.num_images), spec.seed, OCCLUSION_SCENE_ID, spec.train_fraction)


def write_valid_pose(folder, entry: dict, image_id: int, index: int) -> None:
    """valid_poses/<name>/<index>.txt: the pose (R row-major, t mm) and, last, the image id."""
    name = OCCLUSION_OBJECTS[entry["obj_id"]][0]
    lines = [" ".join(f"{v:.8f}" for v in entry["cam_R_m2c"]), " ".join(f"{v:.6f}" for v in entry["cam_t_m2c"]), str(image_id)]
    (folder / "valid_poses" / name / f"{index}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")


# === Dataset ===


def validate(spec: DatasetSpec) -> None:
    """Raises SyntheticDataError naming the first bad setting."""
    if spec.scene not in SCENES:
        raise SyntheticDataError(f"Unknown scene {spec.scene!r}; use one of {SCENES}.")
    if int(spec.num_images) < 1:
        raise SyntheticDataError(f"num_images must be at least 1, got {spec.num_images}.")
    if spec.width < 16 or spec.height < 16:
        raise SyntheticDataError(f"Image size {spec.width}x{spec.height} is too small (at least 16x16).")
    if not 0.0 < spec.train_fraction <= 1.0:
        raise SyntheticDataError(f"train_fraction must be in (0, 1], got {spec.train_fraction}.")
    if not spec.objects:
        raise SyntheticDataError("No objects to render.")
    ids = [obj.obj_id for obj in spec.objects]
    if len(set(ids)) != len(ids) or min(ids) < 1 or max(ids) > 99:
        raise SyntheticDataError(f"Object ids must be distinct and in 1..99, got {ids}.")
    if spec.scene == "occlusion":
        foreign = sorted(set(ids) - set(OCCLUSION_OBJECTS))
        if foreign:
            raise SyntheticDataError(
                f"The occlusion scene holds only the Occlusion ids {sorted(OCCLUSION_OBJECTS)}; got {foreign}.")


def is_complete(path) -> bool:
    """Whether path holds a finished dataset (the marker is written last)."""
    path = pathlib.Path(path)
    return (path / INFO_FILE).is_file() or ((path / "data").is_dir() and (path / "models" / "models_info.yml").is_file())


def read_info(path) -> dict:
    """The settings a finished synthetic dataset was made with ({} if there are none)."""
    marker = pathlib.Path(path) / INFO_FILE
    return yaml.safe_load(marker.read_text(encoding="utf-8")) if marker.is_file() else {}


def check_target(out: pathlib.Path, overwrite: bool) -> None:
    """Refuses to replace an existing dataset or a non-empty folder unless overwrite."""
    if overwrite or not out.exists():
        return
    if is_complete(out):
        raise SyntheticDataError(f"{out} already holds a complete dataset; pass --overwrite to replace it.")
    if not out.is_dir() or any(out.iterdir()):
        raise SyntheticDataError(f"{out} exists and is not an empty folder; pass --overwrite to replace it.")


def publish(tmp: pathlib.Path, out: pathlib.Path, overwrite: bool) -> None:
    """Renames the finished tmp folder to out (an old out is moved aside, then deleted)."""
    if out.exists():
        check_target(out, overwrite)
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        else:
            old = pathlib.Path(tempfile.mkdtemp(prefix=f"{out.name}.old-", dir=out.parent))
            os.replace(out, old / out.name)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
            return
    os.replace(tmp, out)


def generate_dataset(out, spec: DatasetSpec, overwrite: bool = False, progress=None) -> pathlib.Path:
    """Renders the dataset described by spec into the folder out.

    Args:
        out: str or Path. The dataset folder (created; must not hold a dataset unless overwrite).
        spec: DatasetSpec.
        overwrite: bool. Replace an existing folder.
        progress: optional callable(done, total) called after each image.

    Returns:
        The Path of the finished dataset.
    """
    validate(spec)
    out = pathlib.Path(out).expanduser().absolute()
    check_target(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f"{out.name}.tmp-", dir=out.parent))
    renderer = None
    try:
        with tempfile.TemporaryDirectory(prefix="epose-meshes-") as work:
            objects = [prepare_object(obj, pathlib.Path(work)) for obj in spec.objects]
            renderer = Renderer(objects, spec.width, spec.height, spec.camera_K, spec.params)
            total = spec.num_images * (len(objects) if spec.scene == "linemod" else 1)
            writer = write_linemod_scene if spec.scene == "linemod" else write_occlusion_scene
            writer(tmp, renderer, objects, spec, _Counter(total, progress))
            write_models(tmp, objects)  # models and marker last: a partial folder never looks complete
        write_yaml(tmp / INFO_FILE, spec.describe())
        publish(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if renderer is not None:
            renderer.close()
    return out


class _Counter:
    """Counts rendered images and reports them to an optional callback(done, total)."""

    def __init__(self, total: int, callback):
        self.done, self.total, self.callback = 0, total, callback

    def __call__(self) -> None:
        self.done += 1
        if self.callback is not None:
            self.callback(self.done, self.total)


# === Command line ===


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m generators.synthetic", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="dataset folder to create")
    parser.add_argument("--num-images", type=int, default=50, help="images per object folder (linemod) or in data/02")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scene", choices=SCENES, default="linemod")
    parser.add_argument("--objects", nargs="+", help="built-in object names or ids (default: all 8): "
                        + ", ".join(f"{o.name}={o.obj_id}" for o in OBJECTS))
    parser.add_argument("--mesh", nargs="+", help="your own .ply/.obj meshes instead of the built-in objects")
    parser.add_argument("--mesh-units", choices=sorted(meshes.MM_PER_UNIT), default="mm")
    parser.add_argument("--mesh-ids", type=int, nargs="+", help="object ids of the meshes (default 1, 2, ...)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--train-fraction", type=float, default=0.8)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    parser.add_argument("--quiet", action="store_true")
    return parser.parse_args(argv)


def spec_from_args(args: argparse.Namespace) -> DatasetSpec:
    """The DatasetSpec of parsed options."""
    if args.mesh and args.objects:
        raise SyntheticDataError("Use either --objects (built-in) or --mesh (your own), not both.")
    objects = user_objects(args.mesh, args.mesh_units, args.mesh_ids) if args.mesh else select_objects(args.objects)
    return DatasetSpec(scene=args.scene, num_images=args.num_images, seed=args.seed, objects=objects,
                       width=args.width, height=args.height, camera_K=camera_for(args.width, args.height),
                       train_fraction=args.train_fraction)


def print_progress(done: int, total: int) -> None:
    """Prints progress to stderr about every 10 %."""
    if done == total or done % max(total // 10, 1) == 0:
        print(f"rendered {done}/{total} images", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    """Renders a dataset; returns 0, or 2 on bad input (the message names it)."""
    args = parse_args(argv)
    try:
        spec = spec_from_args(args)
        start = time.perf_counter()
        out = generate_dataset(args.out, spec, args.overwrite, None if args.quiet else print_progress)
    except (SyntheticDataError, meshes.MeshError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    seconds = time.perf_counter() - start
    total = spec.num_images * (len(spec.objects) if spec.scene == "linemod" else 1)
    print(f"wrote {out}: {total} images in {seconds:.1f} s ({total / seconds:.1f} images/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
