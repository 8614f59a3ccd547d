"""Reader of the nuScenes JSON tables (no devkit: it pins numpy < 2).

A nuScenes release keeps one JSON file per table under
``<dataroot>/<version>/<table>.json``; each file is a list of records, each
with a unique ``token`` and foreign keys named ``<table>_token``. This module
loads the tables the pose generator needs, indexes them by token and checks
the fields it reads, with errors that name the file. It keeps the schema's
units: translations in metres, sizes (w, l, h) in metres, rotations as
quaternions (w, x, y, z), ``camera_intrinsic`` as a 3x3 pixel matrix.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

# === Tables as data ===

KNOWN_VERSIONS = ("v1.0-mini", "v1.0-trainval", "v1.0-test")

CAMERAS = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)

# The fields this package reads from each table (others are kept untouched).
REQUIRED_FIELDS = {
    "scene": ("token", "name"),
    "sample": ("token", "scene_token"),
    "sample_data": (
        "token",
        "sample_token",
        "ego_pose_token",
        "calibrated_sensor_token",
        "filename",
        "width",
        "height",
        "is_key_frame",
    ),
    "sample_annotation": (
        "token",
        "sample_token",
        "instance_token",
        "visibility_token",
        "translation",
        "size",
        "rotation",
        "num_lidar_pts",
        "num_radar_pts",
    ),
    "instance": ("token", "category_token"),
    "category": ("token", "name"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "ego_pose": ("token", "translation", "rotation"),
    "visibility": ("token", "level"),
    "sensor": ("token", "channel", "modality"),
}

TABLE_NAMES = tuple(REQUIRED_FIELDS)

# Scene names of the predefined splits that do not need the full scene lists
# (the nuScenes devkit's `splits.py`: the mini subset's 8 / 2 scenes).
SPLIT_SCENES = {
    "mini_train": (
        "scene-0061",
        "scene-0553",
        "scene-0655",
        "scene-0757",
        "scene-0796",
        "scene-1077",
        "scene-1094",
        "scene-1100",
    ),
    "mini_val": ("scene-0103", "scene-0916"),
}

# Which release each predefined split belongs to.
SPLIT_VERSIONS = {
    "mini_train": "v1.0-mini",
    "mini_val": "v1.0-mini",
    "train": "v1.0-trainval",
    "val": "v1.0-trainval",
    "test": "v1.0-test",
}

# Custom or full-release splits are read from this file in the version folder
# (the devkit's convention): {"split_name": ["scene-0001", ...], ...}.
SPLITS_FILE = "splits.json"


# === Loading ===

def table_root(dataroot, version) -> pathlib.Path:
    """``<dataroot>/<version>``, checked: the version must be known and the folder present."""
    if version not in KNOWN_VERSIONS:
        raise ValueError(f"Unknown nuScenes version {version!r}; known versions are {list(KNOWN_VERSIONS)}.")
    root = pathlib.Path(dataroot) / version
    if not root.is_dir():
        raise FileNotFoundError(
            f"nuScenes table folder {root} does not exist (dataroot={str(dataroot)!r}, version={version!r})."
        )
    return root


def load_table(root, name) -> list:
    """Records of one table: ``<root>/<name>.json``, a JSON list of objects.

    Raises:
        FileNotFoundError: the file is missing (the message names it).
        ValueError: it is not valid JSON, not a list of objects, or a record
            lacks a field of ``REQUIRED_FIELDS[name]`` (names file and record).
    """
    path = pathlib.Path(root) / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(f"nuScenes table {name!r} is missing: {path} does not exist.")
    try:
        with open(path, encoding="utf-8") as handle:
            records = json.load(handle)
    except json.JSONDecodeError as error:
        raise ValueError(f"nuScenes table {path} is not valid JSON: {error}") from error
    if not isinstance(records, list):
        raise ValueError(f"nuScenes table {path} must hold a JSON list of records, got {type(records).__name__}.")
    required = REQUIRED_FIELDS.get(name, ("token",))
    for index, record in enumerate(records):
        if not isinstance(record, dict):
            raise ValueError(f"nuScenes table {path}: record {index} is a {type(record).__name__}, not an object.")
        missing = [field for field in required if field not in record]
        if missing:
            raise ValueError(
                f"nuScenes table {path}: record {index} (token {record.get('token')!r}) lacks the fields {missing}."
            )
    return records


@dataclasses.dataclass
class NuScenesTables:
    """The tables of one release, indexed by token.

    Attributes:
        root: the version folder, ``<dataroot>/<version>``.
        version: e.g. ``"v1.0-mini"``.
        tables: ``{table name: {token: record}}``.
    """

    root: pathlib.Path
    version: str
    tables: dict

    def get(self, table, token):
        """The record of ``token`` in ``table``, or None when the token is unknown."""
        return self.tables[table].get(token)

    def records(self, table):
        """All records of a table, in file order."""
        return list(self.tables[table].values())


def load_tables(dataroot, version="v1.0-mini", names=TABLE_NAMES) -> NuScenesTables:
    """Loads and indexes the tables ``names`` of a release.

    Raises:
        ValueError: unknown version, malformed table, or a duplicated token.
        FileNotFoundError: the version folder or a table file is missing.
    """
    root = table_root(dataroot, version)
    tables = {}
    for name in names:
        records = load_table(root, name)
        index = {}
        for record in records:
            token = record["token"]
            if token in index:
                raise ValueError(f"nuScenes table {root / (name + '.json')}: token {token!r} appears twice.")
            index[token] = record
        tables[name] = index
    return NuScenesTables(root=root, version=version, tables=tables)


# === Splits ===

def scenes_of_split(tables: NuScenesTables, split):
    """Scene names selected by ``split``.

    Args:
        split: None (every scene of the release); ``"mini_train"`` /
            ``"mini_val"``; the name of a list in ``<version>/splits.json``
            (how ``"train"`` / ``"val"`` of v1.0-trainval are given, or any
            custom split); or an explicit list / tuple of scene names.
    Returns:
        list of scene names, each present in the release's scene table (a
        predefined split keeps those of its scenes that are present).
    Raises:
        ValueError: a predefined split of another release, an unknown split,
            scene names absent from the release (for a predefined split:
            all of them).
    """
    known_names = {record["name"] for record in tables.records("scene")}
    if split is None:
        return sorted(known_names)
    if isinstance(split, (list, tuple)):
        names = list(split)
    elif not isinstance(split, str):
        raise ValueError(f"split must be None, a split name or a list of scene names, got {split!r}.")
    else:
        expected_version = SPLIT_VERSIONS.get(split)
        if expected_version is not None and expected_version != tables.version:
            raise ValueError(
                f"nuScenes split {split!r} belongs to {expected_version}, not to {tables.version}."
            )
        splits_path = tables.root / SPLITS_FILE
        if split in SPLIT_SCENES:
            names = list(SPLIT_SCENES[split])
        elif splits_path.is_file():
            with open(splits_path, encoding="utf-8") as handle:
                custom = json.load(handle)
            if split not in custom:
                raise ValueError(
                    f"nuScenes split {split!r} is not in {splits_path}; it lists {sorted(custom)}."
                )
            names = list(custom[split])
        else:
            raise ValueError(
                f"Unknown nuScenes split {split!r}: predefined splits here are {sorted(SPLIT_SCENES)}; "
                f"give others as a list of scene names or in {splits_path}."
            )
    absent = sorted(set(names) - known_names)
    if isinstance(split, str) and split in SPLIT_SCENES and len(absent) < len(names):
        # A predefined split of a partial copy of the release: the scenes present.
        return [name for name in names if name in known_names]
    if absent:
        raise ValueError(
            f"nuScenes split {split!r} names scenes absent from {tables.root / 'scene.json'}: {absent[:10]}"
            + (" ..." if len(absent) > 10 else "")
        )
    return names
