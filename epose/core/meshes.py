"""3D object models: meshes, Linemod model files (PLY, ``models_info.yml``) and loss points.

A Linemod model is a PLY file ``models/obj_NN.ply`` with vertices in millimetres, in a model
frame whose origin is the centre of the model's axis-aligned bounding cube, and one entry of
``models/models_info.yml``: ``{diameter, min_x, min_y, min_z, size_x, size_y, size_z}`` (mm),
where the diameter is the largest distance between two vertices. Reading and writing both
live here. Units are those of the dataset (mm for Linemod) unless stated otherwise.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np
import plyfile
import yaml

from epose.core.geometry import box_corners, object_diameter

# Millimetres per unit of the units a user mesh may come in.
MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
MODEL_INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


class MeshError(ValueError):
    """A mesh file is missing, unreadable or has no usable geometry (the message names it)."""


@dataclasses.dataclass(frozen=True)
class Mesh:
    """A triangle mesh.

    vertices: float64 array (N, 3), in the unit stated by whoever made it (mm in this project).
    faces: int64 array (M, 3), indices into ``vertices``.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def scaled(self, factor: float) -> "Mesh":
        """The same mesh with every coordinate multiplied by ``factor``."""
        return Mesh(self.vertices * float(factor), self.faces)

    def translated(self, offset) -> "Mesh":
        """The same mesh with ``offset`` (3,) added to every vertex."""
        return Mesh(self.vertices + np.asarray(offset, dtype=np.float64), self.faces)


# === Linemod model files ===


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
        """(8, 3) float64 corners of the bounding cube, mm, in ``geometry.CUBE_SIGNS`` order."""
        return box_corners(self.minimum, self.size)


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
    label = f" (object id {object_id})" if object_id is not None else ""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"The model file {path}{label} does not exist.")
    try:
        data = plyfile.PlyData.read(path)
        vertex = data["vertex"]
        points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=-1).astype(np.float32)
    except Exception as error:  # plyfile raises several types on corrupt input
        raise ValueError(f"The model file {path}{label} is not a readable PLY mesh with x, y, z vertices: {error}") from error
    if points.shape[0] == 0 or not np.all(np.isfinite(points)):
        raise ValueError(f"The model file {path}{label} has no vertices or non-finite coordinates.")
    return points


# === Meshes ===


def load_mesh(path, units: str = "mm") -> Mesh:
    """Reads a .obj or .ply triangle mesh and returns it in millimetres.

    Args:
        path: str or Path. The mesh file (``.obj`` or ``.ply``).
        units: str. The unit of the file's coordinates, one of ``MM_PER_UNIT`` ("mm", "cm", "m").

    Returns:
        Mesh with vertices (N, 3) in mm, only the vertices the faces use.

    Raises:
        MeshError: the file is missing, of another type, corrupt, or has no triangles.
    """
    path = pathlib.Path(path)
    if units not in MM_PER_UNIT:
        raise MeshError(f"Unknown mesh unit {units!r} for {path}; use one of {sorted(MM_PER_UNIT)}.")
    if not path.is_file():
        raise MeshError(f"Mesh file {path} does not exist.")
    readers = {".obj": read_obj, ".ply": read_ply}
    reader = readers.get(path.suffix.lower())
    if reader is None:
        raise MeshError(f"Mesh file {path} has the suffix {path.suffix!r}; use one of {sorted(readers)}.")
    mesh = compact(reader(path), path)
    return mesh.scaled(MM_PER_UNIT[units])


def read_obj(path) -> Mesh:
    """Reads the geometry of a Wavefront OBJ file (``v`` and ``f`` lines; polygons fanned).

    Args:
        path: Path. The .obj file.

    Returns:
        Mesh in the file's units (all ``v`` vertices, faces (M, 3)).
    """
    vertices, faces = [], []
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            for line_number, line in enumerate(handle, start=1):
                fields = line.split()
                if not fields:
                    continue
                if fields[0] == "v":
                    vertices.append([float(value) for value in fields[1:4]])
                elif fields[0] == "f":
                    faces.extend(_fan([_obj_index(field, len(vertices)) for field in fields[1:]]))
    except (ValueError, IndexError) as error:
        raise MeshError(f"Corrupt OBJ file {path} at line {line_number}: {error}") from error
    return Mesh(np.asarray(vertices, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3))


def _obj_index(field: str, num_vertices: int) -> int:
    """The 0-based vertex index of an OBJ face field such as ``12/5/3`` or ``-1``."""
    index = int(field.split("/")[0])
    return index - 1 if index > 0 else num_vertices + index


def _fan(polygon: list) -> list:
    """Triangles (0, i, i + 1) covering a convex polygon given by vertex indices."""
    return [[polygon[0], polygon[i], polygon[i + 1]] for i in range(1, len(polygon) - 1)]


def read_ply(path) -> Mesh:
    """Reads the geometry of a PLY file (ASCII or binary) with plyfile.

    Args:
        path: Path. The .ply file with a ``vertex`` element (x, y, z) and a ``face`` element
            (``vertex_indices`` or ``vertex_index``).

    Returns:
        Mesh in the file's units.
    """
    try:
        data = plyfile.PlyData.read(str(path))
        vertex = data["vertex"]
        vertices = np.stack([np.asarray(vertex[axis], dtype=np.float64) for axis in "xyz"], axis=1)
        faces = _ply_faces(data, path)
    except MeshError:
        raise
    except Exception as error:  # plyfile raises many types on a corrupt file
        raise MeshError(f"Corrupt PLY file {path}: {error}") from error
    return Mesh(vertices, faces)


def _ply_faces(data, path) -> np.ndarray:
    """Triangles (M, 3) of a PLY's ``face`` element, polygons fanned."""
    names = [element.name for element in data.elements]
    if "face" not in names:
        raise MeshError(f"PLY file {path} has no face element (elements: {names}).")
    face = data["face"]
    prop = next((name for name in ("vertex_indices", "vertex_index") if name in face.data.dtype.names), None)
    if prop is None:
        raise MeshError(f"PLY file {path} has faces without vertex_indices ({face.data.dtype.names}).")
    triangles = [tri for polygon in face[prop] for tri in _fan(list(polygon))]
    return np.asarray(triangles, dtype=np.int64).reshape(-1, 3)


def compact(mesh: Mesh, source="mesh") -> Mesh:
    """Drops the vertices no face uses and checks the indices.

    Args:
        mesh: Mesh.
        source: what to name in an error (the file).

    Returns:
        Mesh whose vertices are exactly those the faces use, in first-use order.
    """
    if len(mesh.faces) == 0:
        raise MeshError(f"{source} has no triangles.")
    if mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.vertices):
        raise MeshError(f"{source} has face indices outside 0..{len(mesh.vertices) - 1}.")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError(f"{source} has non-finite vertex coordinates.")
    used, inverse = np.unique(mesh.faces.ravel(), return_inverse=True)
    return Mesh(mesh.vertices[used], inverse.reshape(-1, 3).astype(np.int64))


# === Geometry ===


def bbox_centre(vertices: np.ndarray) -> np.ndarray:
    """Centre (3,) of the axis-aligned bounding box of vertices (N, 3)."""
    return (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0


def centred(mesh: Mesh) -> Mesh:
    """The mesh moved so that its bounding-box centre is the origin (the Linemod model frame)."""
    return mesh.translated(-bbox_centre(mesh.vertices))


def decimated(mesh: Mesh, cells: int = 24) -> Mesh:
    """A coarse copy of the mesh by vertex clustering (for silhouettes, not for models).

    Vertices are snapped to a grid of ``cells`` steps across the largest bounding-box side and
    merged; triangles that collapse are dropped. The outline moves by at most one step.
    """
    low = mesh.vertices.min(axis=0)
    step = max(float((mesh.vertices.max(axis=0) - low).max()) / cells, 1e-12)
    keys = np.floor((mesh.vertices - low) / step).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[mesh.faces]
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = np.unique(np.sort(faces[keep], axis=1), axis=0)
    if len(faces) == 0:
        return mesh
    return Mesh(mesh.vertices[first], faces)


def model_info(vertices: np.ndarray) -> dict:
    """The models_info.yml entry of a model with vertices (N, 3) in mm.

    Returns:
        dict with float values in mm: diameter, min_x, min_y, min_z, size_x, size_y, size_z.
    """
    low = vertices.min(axis=0)
    size = vertices.max(axis=0) - low
    info = {"diameter": object_diameter(vertices)}
    info.update({f"min_{axis}": float(low[i]) for i, axis in enumerate("xyz")})
    info.update({f"size_{axis}": float(size[i]) for i, axis in enumerate("xyz")})
    return info


# === Writing ===


def write_ply(path, mesh: Mesh, color=None) -> None:
    """Writes a binary PLY with vertex x, y, z (float32, the mesh's units) and triangles.

    Args:
        path: Path of the file to write.
        mesh: Mesh (vertices in mm for a Linemod model).
        color: optional (3,) uint8 RGB given to every vertex as red, green, blue.
    """
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if color is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertex = np.empty(len(mesh.vertices), dtype=fields)
    for i, axis in enumerate("xyz"):
        vertex[axis] = mesh.vertices[:, i]
    if color is not None:
        for i, channel in enumerate(("red", "green", "blue")):
            vertex[channel] = int(color[i])
    face = np.empty(len(mesh.faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = mesh.faces
    elements = [plyfile.PlyElement.describe(vertex, "vertex"), plyfile.PlyElement.describe(face, "face")]
    plyfile.PlyData(elements, text=False).write(str(path))


def write_obj(path, mesh: Mesh) -> None:
    """Writes the mesh as a plain OBJ (``v`` and ``f`` lines) in the mesh's units."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    pathlib.Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_models_info(path, infos: dict) -> None:
    """Writes models_info.yml: ``{obj_id: {diameter, min_x, ..., size_z}}`` (mm).

    Args:
        path: Path of the yml file.
        infos: dict obj_id (int) -> model_info() dict.
    """
    rounded = {int(obj_id): {key: round(float(value), 6) for key, value in info.items()} for obj_id, info in sorted(infos.items())}
    pathlib.Path(path).write_text(yaml.safe_dump(rounded, sort_keys=True), encoding="utf-8")


# === Loss points ===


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
