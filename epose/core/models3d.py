"""3D object models: PLY vertices, ``models_info.yml``, cubes and loss points.

Units are those of the dataset (mm for Linemod). The model frame is the
object's own frame; in Linemod its origin is the centre of the bounding cube.

Cube corner order (as the original): corners 0-3 lie at ``z = min_z`` in the
order (min, min), (max, min), (max, max), (min, max) over (x, y); corners 4-7
are the same at ``z = min_z + size_z``.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import yaml

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
MODEL_INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def read_yaml(path, what="file"):
    """Reads a YAML file, raising errors that name it."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"The {what} {path} does not exist.")
    with open(path, encoding="utf-8") as handle:
        try:
            content = yaml.load(handle, Loader=_LOADER)
        except yaml.YAMLError as error:
            raise ValueError(f"The {what} {path} is not valid YAML: {error}") from error
    if not isinstance(content, dict):
        raise ValueError(f"The {what} {path} must hold a mapping, got {type(content).__name__}.")
    return content


@dataclasses.dataclass(frozen=True)
class ModelInfo:
    """One entry of ``models_info.yml``.

    Attributes:
        diameter: float. Largest distance between two vertices, mm.
        minimum: (3,) float64 (min_x, min_y, min_z), mm.
        size: (3,) float64 (size_x, size_y, size_z), mm.
    """

    diameter: float
    minimum: np.ndarray
    size: np.ndarray

    @property
    def cube(self) -> np.ndarray:
        """(8, 3) float64 corners of the bounding cube, mm (order in the module doc)."""
        return cube_corners(self.minimum, self.size)


def cube_corners(minimum, size):
    """(8, 3) float64 corners of the box ``minimum .. minimum + size`` (mm)."""
    lo = np.asarray(minimum, dtype=np.float64)
    hi = lo + np.asarray(size, dtype=np.float64)
    x = np.array([lo[0], hi[0], hi[0], lo[0]] * 2)
    y = np.array([lo[1], lo[1], hi[1], hi[1]] * 2)
    z = np.array([lo[2]] * 4 + [hi[2]] * 4)
    return np.stack([x, y, z], axis=1)


def read_models_info(path):
    """Parses ``models/models_info.yml``.

    Returns:
        dict object_id (int) -> ModelInfo.
    """
    content = read_yaml(path, "models info file")
    infos = {}
    for key, entry in content.items():
        missing = [k for k in MODEL_INFO_KEYS if not isinstance(entry, dict) or k not in entry]
        if missing:
            raise ValueError(f"{path}: the entry of object id {key} lacks {missing}.")
        size = np.array([entry["size_x"], entry["size_y"], entry["size_z"]], dtype=np.float64)
        if not np.all(size > 0) or not float(entry["diameter"]) > 0:
            raise ValueError(
                f"{path}: object id {key} has a non-positive size {size.tolist()} or diameter "
                f"{entry['diameter']!r}."
            )
        infos[int(key)] = ModelInfo(
            diameter=float(entry["diameter"]),
            minimum=np.array([entry["min_x"], entry["min_y"], entry["min_z"]], dtype=np.float64),
            size=size,
        )
    return infos


def read_ply_vertices(path, object_id=None):
    """Vertices of a PLY mesh.

    Args:
        path: str. The ``.ply`` file (ascii or binary).
        object_id: int or None. Only used in error messages.
    Returns:
        (N, 3) float32 x, y, z in the file's units (mm for Linemod).
    """
    from plyfile import PlyData  # imported here: not needed by workers that never read meshes

    label = f" (object id {object_id})" if object_id is not None else ""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"The model file {path}{label} does not exist.")
    try:
        data = PlyData.read(path)
        vertex = data["vertex"]
        points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=-1).astype(np.float32)
    except Exception as error:  # plyfile raises several types on corrupt input
        raise ValueError(f"The model file {path}{label} is not a readable PLY mesh with x, y, z vertices: {error}") from error
    if points.shape[0] == 0 or not np.all(np.isfinite(points)):
        raise ValueError(f"The model file {path}{label} has no vertices or non-finite coordinates.")
    return points


def sample_points(points, num_points):
    """Exactly ``num_points`` points of a model, never padded with zeros.

    Point ``k`` of the result is vertex ``floor(k * N / num_points)``: with
    more vertices than needed, an evenly spaced subsample of the vertex list;
    with fewer, every vertex is repeated ``num_points // N`` or one more times,
    the extra copies spread evenly over the list (for the 8 cube corners and
    500 points: corners 0, 2, 4, 6 get 63 copies, the others 62, whose mean is
    still the cube centre). A mean over the points never sees a zero pad.

    Args:
        points: (N, 3) model points, mm.
        num_points: int >= 1.
    Returns:
        (num_points, 3) float32.
    """
    points = np.asarray(points, dtype=np.float32)
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points!r}.")
    count = points.shape[0]
    if count == 0:
        raise ValueError("Cannot sample loss points from an empty point set.")
    indices = (np.arange(num_points) * count) // num_points
    return points[indices]
