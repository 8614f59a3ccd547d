"""The pybullet TinyRenderer (CPU, headless) behind an OpenCV pinhole camera.

The world frame of the renderer is the OpenCV camera frame (x right, y down, z forward,
metres); pybullet's OpenGL camera (looking down -z, y up) is reached with the view matrix
diag(1, -1, -1, 1), and the projection matrix reproduces the intrinsics K (pixels).
"""

import numpy as np
from scipy.spatial.transform import Rotation

from epose.core import meshes
from generators.synthetic.objects import PreparedObject, pybullet_data_dir
from generators.synthetic.spec import SceneParams

# Occluders and distractors: (shape, size in m) — box half extents, (radius, length), radius.
PRIMITIVES = (
    ("box", (0.04, 0.03, 0.06)), ("box", (0.08, 0.02, 0.05)), ("box", (0.015, 0.015, 0.1)),
    ("cylinder", (0.03, 0.14)), ("cylinder", (0.06, 0.04)), ("sphere", (0.045,)),
)
PRIMITIVE_TEXTURES = ("checker_grid.jpg", "tex256.png", "uvmap.png", "checker_blue.png", "colors16.png")

# OpenCV camera -> OpenGL camera (y and z flipped); the world is the OpenCV camera frame.
VIEW_MATRIX = np.diag([1.0, -1.0, -1.0, 1.0])


def primitive_radius(index: int) -> float:
    """Bounding radius (mm) of primitive ``index`` of PRIMITIVES."""
    shape, size = PRIMITIVES[index]
    if shape == "box":
        return 1000.0 * float(np.linalg.norm(size))
    if shape == "cylinder":
        return 1000.0 * float(np.hypot(size[0], size[1] / 2))
    return 1000.0 * size[0]


def projection_matrix(K, width: int, height: int, near: float, far: float) -> np.ndarray:
    """OpenGL projection (4, 4) reproducing the pinhole K (pixels) for an image of width x height.

    near, far: clipping distances (metres). OpenCV pixel centres are integers; OpenGL window
    pixel i spans [i, i + 1], hence the +0.5.
    """
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    return np.array([
        [2 * fx / width, 0.0, 1 - 2 * cx / width, 0.0],
        [0.0, 2 * fy / height, 2 * cy / height - 1, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])


def linear_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric depth (metres, along the optical axis) from an OpenGL depth buffer in [0, 1]."""
    ndc = 2.0 * buffer.astype(np.float64) - 1.0
    return 2.0 * far * near / ((far + near) - ndc * (far - near))


class Renderer:
    """A pybullet DIRECT client holding every object once; bodies are moved, never reloaded.

    objects: PreparedObjects (bodies by obj_id in ``bodies``); the PRIMITIVES are loaded too
    (``primitives``, in that order). width, height: pixels; K: (3, 3) intrinsics (pixels).
    """

    PARK_POSITION = (1000.0, 0.0, 1.0)  # far outside the view frustum (m)

    def __init__(self, objects, width: int, height: int, K, params: SceneParams):
        # pybullet is optional: only rendering needs it.
        import pybullet

        self.p = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        self.width, self.height, self.params = width, height, params
        self.view = VIEW_MATRIX.T.flatten().tolist()
        self.projection = projection_matrix(K, width, height, params.near_m, params.far_m).T.flatten().tolist()
        self.bodies = {obj.spec.obj_id: self._load_object(obj) for obj in objects}
        self.primitives = [self._load_primitive(shape, size) for shape, size in PRIMITIVES]
        data = pybullet_data_dir()
        self.textures = [pybullet.loadTexture(str(data / name), physicsClientId=self.client)
                         for name in PRIMITIVE_TEXTURES]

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
        """Renders the current scene under ``light`` (getCameraImage lighting arguments).

        Returns:
            dict with rgb (H, W, 3) uint8, depth_m (H, W) float64 (0 on the background) and
            segmentation (H, W) int32 (body id, -1 on the background).
        """
        _, _, rgba, depth, seg = self.p.getCameraImage(
            self.width, self.height, viewMatrix=self.view, projectionMatrix=self.projection,
            renderer=self.p.ER_TINY_RENDERER, physicsClientId=self.client, **light)
        shape = (self.height, self.width)
        seg = np.asarray(seg, dtype=np.int32).reshape(shape)
        depth_buffer = np.asarray(depth, dtype=np.float32).reshape(shape)
        depth_m = linear_depth(depth_buffer, self.params.near_m, self.params.far_m)
        depth_m[seg < 0] = 0.0
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(shape + (4,))[:, :, :3]
        return {"rgb": rgb, "depth_m": depth_m, "segmentation": seg}

    def close(self) -> None:
        """Disconnects the pybullet client."""
        if self.client is not None:
            self.p.disconnect(physicsClientId=self.client)
            self.client = None
