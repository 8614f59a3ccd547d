"""Synthetic Linemod / Occlusion datasets rendered with pybullet's TinyRenderer (CPU, headless).

A tool above the dataset readers: only ``generators.default_data`` (the built-in default
dataset) and the command line ``python -m generators.synthetic`` use it. Its modules:

- ``spec``: what to render (DatasetSpec, ObjectSpec, the built-in OBJECTS, SceneParams, checks);
- ``objects``: the object table, a user's own meshes, meshes made ready for pybullet;
- ``renderer``: the pybullet Renderer behind an OpenCV pinhole camera;
- ``textures``: procedural backgrounds and sensor noise;
- ``scene``: random poses, lights, distractors, visibility, annotated images;
- ``writer``: the Linemod_preprocessed or the BOP layout, written atomically (generate_dataset);
- ``cli``: the command line.

pybullet and pybullet_data are imported only when rendering starts.
"""

from generators.synthetic.cli import main, parse_args, print_progress, spec_from_args
from generators.synthetic.objects import PreparedObject, object_table, prepare_object, select_objects, user_objects
from generators.synthetic.renderer import Renderer
from generators.synthetic.scene import sample_light
from generators.synthetic.spec import (
    FORMAT_VERSION,
    INFO_FILE,
    LAYOUTS,
    LINEMOD_K,
    OBJECTS,
    OCCLUSION_OBJECTS,
    SCENES,
    DatasetSpec,
    ObjectSpec,
    SceneParams,
    SyntheticDataError,
    camera_for,
    train_count,
    validate,
)
from generators.synthetic.writer import generate_dataset, is_complete, read_info

__all__ = [
    "DatasetSpec", "FORMAT_VERSION", "INFO_FILE", "LAYOUTS", "LINEMOD_K", "OBJECTS", "OCCLUSION_OBJECTS", "ObjectSpec",
    "PreparedObject", "Renderer", "SCENES", "SceneParams", "SyntheticDataError", "camera_for",
    "generate_dataset", "is_complete", "main", "object_table", "parse_args", "prepare_object", "print_progress",
    "read_info", "sample_light", "select_objects",
    "spec_from_args", "train_count", "user_objects", "validate",
]
