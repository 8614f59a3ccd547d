"""Dataset facts as tables: object names and ids, symmetric objects, mask values.

Everything here is data about the Linemod / Occlusion datasets
(Linemod_preprocessed layout of DenseFusion / EfficientPose); the readers in
``generators.linemod`` and ``generators.occlusion`` look these tables up and
never hard-code an id.

Symmetric objects: EfficientPose hard-codes {eggbox 10, glue 11}; the BOP
toolkit (``bop_toolkit_lib/dataset_params.py``) lists Linemod [3, 7, 10, 11]
(bowl, cup, eggbox, glue) and Occlusion [10, 11]. ``SYMMETRIC_OBJECT_IDS``
holds both conventions; ``symmetric_object_ids(dataset, convention)`` picks
one, with ``"bop"`` as the default. (Linemod_preprocessed ships no data for
the bowl 3 and the cup 7, so both conventions agree on its 13 objects.) A
synthetic dataset's own names and symmetric flags (``own_objects``) win over
these tables.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Linemod object id -> name (all 15 objects of the original Linemod).
LINEMOD_OBJECTS: dict[int, str] = {
    1: "ape",
    2: "benchvise",
    3: "bowl",
    4: "camera",
    5: "can",
    6: "cat",
    7: "cup",
    8: "driller",
    9: "duck",
    10: "eggbox",
    11: "glue",
    12: "holepuncher",
    13: "iron",
    14: "lamp",
    15: "phone",
}

# The 13 objects with data folders in Linemod_preprocessed (no bowl, no cup).
LINEMOD_PREPROCESSED_IDS: tuple[int, ...] = (1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15)

# Grey value of a Linemod object in its own ``mask/`` images (any non-zero
# pixel belongs to the object; masks are written as 0 / 255).
LINEMOD_MASK_VALUE = 255

# Occlusion (Linemod-Occluded, Brachmann et al. 2014) lives in Linemod's
# benchvise scene ``data/02``.
OCCLUSION_SCENE_ID = 2
# The 8 annotated Occlusion objects, in class order.
OCCLUSION_OBJECT_IDS: tuple[int, ...] = (1, 5, 6, 8, 9, 10, 11, 12)
# Grey value of each object in ``data/02/merged_masks/*.png``.
OCCLUSION_MASK_VALUES: dict[int, int] = {
    1: 21,
    5: 106,
    6: 128,
    8: 170,
    9: 191,
    10: 213,
    11: 234,
    12: 255,
}

# dataset -> convention -> symmetric object ids.
SYMMETRIC_OBJECT_IDS: dict[str, dict[str, tuple[int, ...]]] = {
    "linemod": {"bop": (3, 7, 10, 11), "efficientpose": (10, 11)},
    "occlusion": {"bop": (10, 11), "efficientpose": (10, 11)},
}
SYMMETRY_CONVENTIONS = ("bop", "efficientpose")
DEFAULT_SYMMETRY_CONVENTION = "bop"


def symmetric_object_ids(dataset: str, convention="bop") -> frozenset[int]:
    """The symmetric object ids of a dataset under a convention.

    Args:
        dataset: str. ``"linemod"`` or ``"occlusion"``.
        convention: ``"bop"`` (default, bop_toolkit), ``"efficientpose"``
            (the original's {10, 11}), or an iterable of object ids to use
            as they are (e.g. ``()`` for none).
    Returns:
        frozenset of int object ids.
    """
    if dataset not in SYMMETRIC_OBJECT_IDS:
        raise ValueError(f"Unknown dataset {dataset!r}; known: {sorted(SYMMETRIC_OBJECT_IDS)}.")
    if isinstance(convention, str):
        table = SYMMETRIC_OBJECT_IDS[dataset]
        if convention not in table:
            raise ValueError(
                f"Unknown symmetry convention {convention!r}; use one of {SYMMETRY_CONVENTIONS} "
                "or an explicit list of object ids."
            )
        return frozenset(table[convention])
    try:
        ids = frozenset(int(i) for i in convention)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"symmetric must be one of {SYMMETRY_CONVENTIONS} or an iterable of object ids, "
            f"got {convention!r}."
        ) from error
    return ids


def object_name(object_id: int) -> str:
    """Name of a Linemod object id (``"object_NN"`` for ids outside the table)."""
    return LINEMOD_OBJECTS.get(int(object_id), f"object_{int(object_id):02d}")


# === A dataset's own objects ===

# A synthetic dataset (``generators.synthetic``; the file is its ``spec.INFO_FILE``) describes
# its objects at its root: ``objects: [{name, obj_id, symmetric, ...}]``. Its objects only fill
# the slots of Linemod's ids (the lego brick in the driller's 8), so their own names and
# symmetric flags win over the Linemod tables above.
OWN_OBJECTS_FILE = "synthetic_info.yml"


@dataclasses.dataclass(frozen=True)
class ObjectFacts:
    """What a dataset says about one of its objects: its name and whether it is symmetric (ADD-S)."""

    name: str
    symmetric: bool


def own_objects(description, source="the dataset description") -> dict[int, ObjectFacts]:
    """{object id: ObjectFacts} of a dataset's own description; {} when it lists no objects.

    Args:
        description: the parsed ``OWN_OBJECTS_FILE`` (a dict with ``objects``: a list of
            ``{"name": str, "obj_id": int, "symmetric": bool, ...}``), or None.
        source: what to name in errors (the file's path).
    Raises:
        ValueError: an entry without an ``obj_id`` and a ``name``.
    """
    facts = {}
    for entry in (description or {}).get("objects") or ():
        if not isinstance(entry, dict) or "obj_id" not in entry or not entry.get("name"):
            raise ValueError(f"{source}: each entry of 'objects' needs an obj_id and a name, got {entry!r}.")
        facts[int(entry["obj_id"])] = ObjectFacts(str(entry["name"]), bool(entry.get("symmetric", False)))
    return facts


# === KITTI (object benchmark): difficulty rules ===

DIFFICULTIES = ("easy", "moderate", "hard")

# Difficulty -> limits on a ground-truth box (pixels, KITTI occlusion level
# 0..3, truncation share 0..1).
DIFFICULTY_LIMITS = {
    "easy": {"min_height": 40.0, "max_occlusion": 0, "max_truncation": 0.15},
    "moderate": {"min_height": 25.0, "max_occlusion": 1, "max_truncation": 0.30},
    "hard": {"min_height": 25.0, "max_occlusion": 2, "max_truncation": 0.50},
}

# Ground truth of these classes is ignored (not missed) when evaluating the key.
NEIGHBOUR_CLASSES = {"Car": "Van", "Pedestrian": "Person_sitting"}

EVALUATED_CLASSES = ("Car", "Pedestrian", "Cyclist")


def difficulty_levels(heights, occluded, truncated):
    """Easiest difficulty each ground-truth box belongs to.

    Args:
        heights: (N,) 2D box heights, pixels.
        occluded: (N,) KITTI occlusion levels (0 visible .. 3 unknown).
        truncated: (N,) truncation shares in [0, 1].
    Returns:
        (N,) int: 0 easy, 1 moderate, 2 hard, -1 none of them. A box of
        level k counts in every difficulty >= k.
    """
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    occluded = np.asarray(occluded, dtype=np.float64).reshape(-1)
    truncated = np.asarray(truncated, dtype=np.float64).reshape(-1)
    levels = np.full(len(heights), -1, dtype=np.int64)
    for index in reversed(range(len(DIFFICULTIES))):
        limits = DIFFICULTY_LIMITS[DIFFICULTIES[index]]
        passes = (
            (heights >= limits["min_height"])
            & (occluded <= limits["max_occlusion"])
            & (truncated <= limits["max_truncation"])
        )
        levels[passes] = index
    return levels




# === nuScenes (detection task): classes ===

# The 10 classes of the nuScenes detection task, in label order: the
# devkit's DETECTION_NAMES (`eval/detection/constants.py`).
DETECTION_CLASSES = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)

# The attributes a detection may carry (the devkit's ATTRIBUTE_NAMES); "" is
# the attribute of the classes without any.
DETECTION_ATTRIBUTES = (
    "pedestrian.moving",
    "pedestrian.sitting_lying_down",
    "pedestrian.standing",
    "cycle.with_rider",
    "cycle.without_rider",
    "vehicle.moving",
    "vehicle.parked",
    "vehicle.stopped",
)

# The attribute a submission gives a detection when the model predicts none.
# The devkit lists which attributes each class may have but names no default;
# these are the common convention (of nuScenes detectors). Barriers
# and traffic cones have no attributes.
DEFAULT_ATTRIBUTES = {
    "car": "vehicle.parked",
    "truck": "vehicle.parked",
    "bus": "vehicle.moving",
    "trailer": "vehicle.parked",
    "construction_vehicle": "vehicle.parked",
    "pedestrian": "pedestrian.moving",
    "motorcycle": "cycle.without_rider",
    "bicycle": "cycle.without_rider",
    "traffic_cone": "",
    "barrier": "",
}

# General nuScenes category -> detection class (devkit
# `eval/detection/utils.py`); categories not listed (animals, personal
# mobility, strollers, wheelchairs, debris, ...) have no detection class.
CATEGORY_TO_DETECTION = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}

# Visibility token -> level: the share of the object visible over all six
# camera images, in percent bins.
VISIBILITY_LEVELS = {"1": "v0-40", "2": "v40-60", "3": "v60-80", "4": "v80-100"}

# Classes whose pose is ambiguous under rotation: the nuScenes detection
# metric ignores the orientation of traffic cones and scores barriers modulo
# pi. They are trained with ADD-S.
NUSCENES_SYMMETRIC_CLASSES = ("barrier", "traffic_cone")
