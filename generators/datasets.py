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
the bowl 3 and the cup 7, so both conventions agree on its 13 objects.)
"""

from __future__ import annotations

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
