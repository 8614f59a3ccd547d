"""The objects to render: the built-in table, a user's own meshes, and meshes made ready for pybullet."""

import dataclasses
import pathlib

import numpy as np

from epose.core import geometry, meshes
from generators.synthetic.spec import OBJECTS, ObjectSpec, SyntheticDataError

USER_MESH_RGBA = (0.75, 0.7, 0.65, 1.0)


def object_table() -> dict:
    """The built-in objects by name and by id (str): ``{"duck": spec, "9": spec, ...}``."""
    table = {obj.name: obj for obj in OBJECTS}
    table.update({str(obj.obj_id): obj for obj in OBJECTS})
    return table


def select_objects(names) -> tuple:
    """The built-in ObjectSpecs for names or ids (e.g. ``["duck", "5"]``), by id; None -> all."""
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
    """ObjectSpecs for a user's own meshes (.ply/.obj in ``units``), ids 1, 2, ... unless given."""
    ids = list(ids) if ids else list(range(1, len(mesh_files) + 1))
    if len(ids) != len(mesh_files) or len(set(ids)) != len(ids):
        raise SyntheticDataError(f"Need one distinct id per mesh: meshes {list(mesh_files)}, ids {ids}.")
    specs = []
    for path, obj_id in zip(mesh_files, ids):
        path = pathlib.Path(path).expanduser().resolve()
        if not path.is_file():
            raise meshes.MeshError(f"Mesh file {path} does not exist.")
        specs.append(ObjectSpec(path.stem, int(obj_id), str(path), None, False, USER_MESH_RGBA, units))
    return tuple(specs)


@dataclasses.dataclass(frozen=True)
class PreparedObject:
    """An object ready to render and to write as a Linemod model.

    mesh: meshes.Mesh in mm, centred on its bounding box (the model frame).
    info: models_info.yml entry (mm).
    render_file: str, the mesh file pybullet loads.
    render_scale: float, metres per unit of render_file.
    render_offset: (3,) metres, where the file's origin lies in the model frame.
    outline: meshes.Mesh, a coarse copy of mesh (mm) for silhouette areas.
    """

    spec: ObjectSpec
    mesh: meshes.Mesh
    info: dict
    render_file: str
    render_scale: float
    render_offset: tuple
    outline: meshes.Mesh = None

    @property
    def radius_mm(self) -> float:
        """Half the diagonal of the bounding box: a sphere around the origin holding the model."""
        return float(np.linalg.norm([self.info[f"size_{a}"] for a in "xyz"]) / 2.0)


def pybullet_data_dir() -> pathlib.Path:
    """The folder of the pybullet_data package (meshes and textures)."""
    # pybullet is optional: only rendering needs it.
    import pybullet_data

    return pathlib.Path(pybullet_data.getDataPath())


def prepare_object(spec: ObjectSpec, work_dir: pathlib.Path) -> PreparedObject:
    """Loads, scales and centres the mesh of ``spec``; writes an OBJ into work_dir for pybullet if needed."""
    source = pathlib.Path(spec.mesh_file)
    if not source.is_absolute():
        source = pybullet_data_dir() / source
    if spec.diameter_mm is None:
        raw = meshes.load_mesh(source, spec.units)
        scale = meshes.MM_PER_UNIT[spec.units]
    else:
        raw = meshes.load_mesh(source, "mm")
        scale = spec.diameter_mm / max(geometry.object_diameter(raw.vertices), 1e-12)
        raw = raw.scaled(scale)
    centre = meshes.bbox_centre(raw.vertices)
    mesh = raw.translated(-centre)
    render_file, render_scale, offset = str(source), scale / 1000.0, tuple(-centre / 1000.0)
    if source.suffix.lower() != ".obj":
        render_path = work_dir / f"render_obj_{spec.obj_id:02d}.obj"
        meshes.write_obj(render_path, mesh)
        render_file, render_scale, offset = str(render_path), 0.001, (0.0, 0.0, 0.0)
    return PreparedObject(spec, mesh, meshes.model_info(mesh.vertices), render_file, render_scale, offset,
                          meshes.decimated(mesh))
