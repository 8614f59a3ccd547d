"""nuScenes camera images with 3D boxes, filtered to what each camera sees.

The pure part of this module turns the nuScenes tables (read by
``generators.nuscenes_tables``) into per-image annotations:

1. every key-frame ``sample_data`` of the chosen cameras in the chosen
   scenes is one image; its ``ego_pose`` and ``calibrated_sensor`` give the
   frames and ``camera_intrinsic`` the 3x3 matrix K (pixels);
2. every ``sample_annotation`` of the image's sample is a box in the global
   frame (translation m, size (w, l, h) m, rotation quaternion (w, x, y, z));
   it is moved global -> ego (inverse ego pose) -> camera (inverse sensor
   pose), as the devkit's ``get_sample_data`` does;
3. the box's category is mapped to one of the 10 detection classes (the
   devkit's ``category_to_detection_name``), and boxes are dropped by these
   rules, in this order, each box counted under the first rule it fails:

   ``class``          category outside the chosen detection classes,
   ``visibility``     visibility token below ``min_visibility`` ("1".."4" =
                      v0-40, v40-60, v60-80, v80-100; default "2"),
   ``num_points``     ``num_lidar_pts + num_radar_pts < min_points`` (default 1),
   ``behind_camera``  a cube corner at depth <= ``min_depth`` (0.1 m),
   ``outside_image``  the in-image rule ``box_visibility`` fails.

   The last two rules are the devkit's ``box_in_image`` with its
   ``BoxVisibility`` levels, by name (``BOX_VISIBILITY_LEVELS``):

   ``"any"``   (default, the devkit's default) every corner deeper than
               ``min_depth`` and at least one corner *seen*: projected
               strictly inside the image (0 < u < width, 0 < v < height)
               and deeper than 1 m;
   ``"all"``   every corner deeper than ``min_depth`` and every corner seen;
   ``"none"``  no test at all (boxes behind the camera or beside the image
               are kept; the batch filter of ``generators.common`` later
               drops those whose clipped 2D box is empty);
   ``"area"``  every corner deeper than ``min_depth`` and at least
               ``min_inside_fraction`` (default 0.5) of the 2D box of the
               projected corners inside the image (this project's rule).

   Counts are over (image, box) pairs: a box of a sample is tested once per
   camera image of that sample.

Records whose tokens point nowhere (an annotation whose instance, category or
visibility is missing; an image whose pose, sensor or sample is missing) are
skipped and counted per table, never fatal.

Units: metres (``generators.driving`` scales them by ``units_per_metre``).
Rotations map the devkit's box frame (x forward = length, y left = width,
z up = height) into the camera frame (x right, y down, z forward); the cube
corners are in the devkit's order (``geometry.cube_corners(order="nuscenes")``).
The generator (``NuScenesGenerator``) is a ``generators.driving.DrivingGenerator``.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from epose.core import geometry
from epose.core.datasets import (
    CATEGORY_TO_DETECTION,
    DETECTION_CLASSES,
    NUSCENES_SYMMETRIC_CLASSES as SYMMETRIC_CLASSES,
    VISIBILITY_LEVELS,
)
from generators.driving import DrivingGenerator, annotation_priors
from generators.nuscenes_tables import CAMERAS, load_tables, scenes_of_split

# === Dataset facts as data ===

# Filter rules, in the order they are applied.
DROP_RULES = ("class", "visibility", "num_points", "behind_camera", "outside_image")

# In-image rules: the devkit's BoxVisibility levels (ANY, ALL, NONE) by
# name, then this project's share-of-area rule (module docstring).
BOX_VISIBILITY_LEVELS = ("any", "all", "none", "area")

# A corner is seen when it projects inside the image from farther than this
# (metres; the devkit's box_in_image).
SEEN_CORNER_MIN_DEPTH = 1.0


def detection_name(category_name):
    """Detection class of a general category name, or None when it has none."""
    return CATEGORY_TO_DETECTION.get(category_name)


def visibility_token(level):
    """The token ("1".."4") of a visibility given as token or level name ("v40-60")."""
    text = str(level)
    if text in VISIBILITY_LEVELS:
        return text
    for token, name in VISIBILITY_LEVELS.items():
        if text == name:
            return token
    raise ValueError(
        f"Unknown nuScenes visibility {level!r}; use a token {sorted(VISIBILITY_LEVELS)} "
        f"or a level {sorted(VISIBILITY_LEVELS.values())}."
    )


@dataclasses.dataclass(frozen=True)
class VisibilityFilter:
    """Which boxes an image keeps (see the module docstring for the rules).

    Attributes:
        min_visibility: str. Lowest visibility token kept, "1".."4" (or a
            level name such as "v40-60"); default "2".
        min_points: int. Lowest ``num_lidar_pts + num_radar_pts`` kept.
        min_depth: float. Every cube corner must be farther than this in
            front of the camera, metres.
        min_inside_fraction: float in [0, 1]. Lowest share of the projected
            cube's 2D box inside the image (``box_visibility="area"`` only).
        box_visibility: str. In-image rule, one of ``BOX_VISIBILITY_LEVELS``
            (default ``"any"``, the devkit's).
    """

    min_visibility: str = "2"
    min_points: int = 1
    min_depth: float = 0.1
    min_inside_fraction: float = 0.5
    box_visibility: str = "any"

    def __post_init__(self):
        object.__setattr__(self, "min_visibility", visibility_token(self.min_visibility))
        if self.box_visibility not in BOX_VISIBILITY_LEVELS:
            raise ValueError(
                f"Unknown box_visibility {self.box_visibility!r}; use one of {list(BOX_VISIBILITY_LEVELS)}."
            )
        if int(self.min_points) != self.min_points or self.min_points < 0:
            raise ValueError(f"min_points must be an integer >= 0, got {self.min_points!r}.")
        if not self.min_depth >= 0:
            raise ValueError(f"min_depth must be >= 0 metres, got {self.min_depth!r}.")
        if not 0.0 <= self.min_inside_fraction <= 1.0:
            raise ValueError(f"min_inside_fraction must be in [0, 1], got {self.min_inside_fraction!r}.")


# === Frames ===

def pose_of(record):
    """(R (3, 3), t (3,) metres) of an ego_pose or calibrated_sensor record."""
    return geometry.quaternion_to_matrix(record["rotation"]), np.asarray(record["translation"], dtype=np.float64)


def boxes_to_camera(translations, rotations, ego_pose, calibrated_sensor):
    """Moves global boxes into a camera frame: global -> ego -> sensor.

    Args:
        translations: (N, 3) box centres in the global frame, metres.
        rotations: (N, 4) box orientations, quaternions (w, x, y, z).
        ego_pose: ego_pose record (pose of the ego frame in the global one).
        calibrated_sensor: calibrated_sensor record (pose of the sensor in
            the ego frame).
    Returns:
        dict with ``rotation`` (N, 3, 3) box frame -> camera frame and
        ``translation`` (N, 3) box centres in the camera frame, metres.
    """
    R = geometry.quaternion_to_matrix(np.asarray(rotations, dtype=np.float64).reshape(-1, 4))
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    R, t = geometry.compose_inverse(R, t, *pose_of(ego_pose))
    R, t = geometry.compose_inverse(R, t, *pose_of(calibrated_sensor))
    return {"rotation": R, "translation": t}


def boxes_to_global(rotations, translations, ego_pose, calibrated_sensor):
    """Moves camera-frame boxes into the global frame: sensor -> ego -> global.

    The inverse of ``boxes_to_camera``.

    Args:
        rotations: (N, 3, 3) box frame -> camera frame.
        translations: (N, 3) box centres in the camera frame, metres.
        ego_pose, calibrated_sensor: the image's records (as ``boxes_to_camera``).
    Returns:
        dict with ``rotation`` (N, 3, 3) box frame -> global frame and
        ``translation`` (N, 3) box centres in the global frame, metres.
    """
    R = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    for record in (calibrated_sensor, ego_pose):
        frame_rotation, frame_translation = pose_of(record)
        R, t = frame_rotation @ R, t @ frame_rotation.T + frame_translation
    return {"rotation": R, "translation": t}


# === In-image rule ===

def box_in_image(corners_camera, camera_matrix, image_size, box_visibility="any", min_depth=0.1,
                 min_inside_fraction=0.5):
    """Whether a camera sees each cube, by the in-image rule ``box_visibility``.

    For ``"any"``, ``"all"`` and ``"none"``, ``in_front & in_image`` is the
    devkit's ``box_in_image`` with ``BoxVisibility.ANY`` / ``ALL`` / ``NONE``
    (module docstring); ``"area"`` is this project's share-of-area rule.

    Args:
        corners_camera: (N, 8, 3) cube corners in the camera frame, metres.
        camera_matrix: (3, 3) intrinsics K, pixels.
        image_size: (width, height), pixels.
        box_visibility: str, one of ``BOX_VISIBILITY_LEVELS``.
        min_depth: float. Every corner must be deeper than this, metres
            (not for ``"none"``).
        min_inside_fraction: float. Lowest share of the projected corners' 2D
            box inside the image (``"area"`` only).
    Returns:
        dict with ``in_front`` (N,) bool (every corner deeper than
        ``min_depth``; all True for ``"none"``), ``in_image`` (N,) bool (the
        image part of the rule; all True for ``"none"``), ``seen_corners``
        (N, 8) bool (projected strictly inside the image from deeper than
        ``SEEN_CORNER_MIN_DEPTH``) and ``projection`` (the dict of
        ``geometry.project_cubes``).
    """
    if box_visibility not in BOX_VISIBILITY_LEVELS:
        raise ValueError(f"Unknown box_visibility {box_visibility!r}; use one of {list(BOX_VISIBILITY_LEVELS)}.")
    corners = np.asarray(corners_camera, dtype=np.float64).reshape(-1, 8, 3)
    projection = geometry.project_cubes(corners, camera_matrix, image_size, min_depth)
    width, height = image_size
    u, v = projection["corners_2d"][..., 0], projection["corners_2d"][..., 1]
    with np.errstate(invalid="ignore"):  # corners at depth 0 project to NaN: not seen
        seen = (u > 0) & (u < width) & (v > 0) & (v < height) & (corners[..., 2] > SEEN_CORNER_MIN_DEPTH)
    everything = np.ones(len(corners), dtype=bool)
    in_image = {
        "any": seen.any(axis=1),
        "all": seen.all(axis=1),
        "none": everything,
        "area": projection["inside_fraction"] >= min_inside_fraction,
    }[box_visibility]
    in_front = everything if box_visibility == "none" else projection["in_front"]
    return {"in_front": in_front, "in_image": in_image, "seen_corners": seen, "projection": projection}


# === Images and boxes ===

def camera_frames(tables, scenes, cameras=CAMERAS):
    """The key-frame camera images of some scenes.

    Args:
        tables: ``NuScenesTables`` of the release.
        scenes: scene names to take images from.
        cameras: camera channels, e.g. ("CAM_FRONT",).
    Returns:
        dict with ``frames``: list of dicts (``token``, ``sample_token``,
        ``channel``, ``filename`` relative to dataroot, ``image_size``
        (width, height) pixels, ``camera_matrix`` (3, 3) pixels,
        ``ego_pose``, ``calibrated_sensor`` records), ordered by scene, then
        sample timestamp, then camera; ``sample_tokens``: every sample of
        the scenes (with or without a camera image), in the same order;
        and ``skipped``: ``{table: count}`` of records skipped for a token
        that points nowhere.
    """
    unknown = sorted(set(cameras) - set(CAMERAS))
    if unknown or not cameras:
        raise ValueError(f"Unknown nuScenes cameras {unknown or list(cameras)}; cameras are {list(CAMERAS)}.")
    skipped = {"sample": 0, "sample_data": 0}
    scene_order = {}
    for record in tables.records("scene"):
        if record["name"] in scenes:
            scene_order[record["token"]] = scenes.index(record["name"])
    samples = {}
    for record in tables.records("sample"):
        if tables.get("scene", record["scene_token"]) is None:
            skipped["sample"] += 1
        elif record["scene_token"] in scene_order:
            samples[record["token"]] = record
    camera_order = {channel: index for index, channel in enumerate(cameras)}
    frames = []
    for record in tables.records("sample_data"):
        if not record["is_key_frame"]:
            continue
        calibrated = tables.get("calibrated_sensor", record["calibrated_sensor_token"])
        sensor = calibrated and tables.get("sensor", calibrated["sensor_token"])
        ego_pose = tables.get("ego_pose", record["ego_pose_token"])
        sample = tables.get("sample", record["sample_token"])
        if calibrated is None or sensor is None or ego_pose is None or sample is None:
            skipped["sample_data"] += 1
            continue
        if sensor["modality"] != "camera" or sensor["channel"] not in camera_order:
            continue
        if record["sample_token"] not in samples:
            continue
        frames.append(
            {
                "token": record["token"],
                "sample_token": record["sample_token"],
                "channel": sensor["channel"],
                "filename": record["filename"],
                "image_size": (int(record["width"]), int(record["height"])),
                "camera_matrix": np.asarray(calibrated["camera_intrinsic"], dtype=np.float64).reshape(3, 3),
                "ego_pose": ego_pose,
                "calibrated_sensor": calibrated,
                "_order": (
                    scene_order[sample["scene_token"]],
                    sample.get("timestamp", 0),
                    camera_order[sensor["channel"]],
                ),
            }
        )
    frames.sort(key=lambda frame: frame["_order"])
    for frame in frames:
        del frame["_order"]
    sample_tokens = sorted(
        samples, key=lambda token: (scene_order[samples[token]["scene_token"]], samples[token].get("timestamp", 0))
    )
    return {"frames": frames, "sample_tokens": sample_tokens, "skipped": skipped}


def sample_boxes(tables, sample_tokens):
    """The annotated boxes of samples, resolved to categories and visibility.

    Args:
        tables: ``NuScenesTables``.
        sample_tokens: the samples whose boxes are wanted.
    Returns:
        dict with ``boxes``: ``{sample token: dict of arrays}`` with
        ``token`` (N,) annotation tokens, ``translation`` (N, 3) m (global),
        ``size`` (N, 3) (w, l, h) m, ``rotation`` (N, 4) (w, x, y, z),
        ``category`` (N,) names, ``detection_name`` (N,) names or None,
        ``visibility`` (N,) int tokens 1..4, ``num_points`` (N,) lidar +
        radar points; and ``skipped``: ``{"sample_annotation": count}`` of
        annotations whose instance, category or visibility is missing.
    """
    wanted = set(sample_tokens)
    rows = {token: [] for token in wanted}
    skipped = 0
    for record in tables.records("sample_annotation"):
        if record["sample_token"] not in wanted:
            continue
        instance = tables.get("instance", record["instance_token"])
        category = instance and tables.get("category", instance["category_token"])
        visibility = tables.get("visibility", record["visibility_token"])
        if instance is None or category is None or visibility is None:
            skipped += 1
            continue
        rows[record["sample_token"]].append((record, category["name"], record["visibility_token"]))
    boxes = {}
    for token, entries in rows.items():
        boxes[token] = {
            "token": np.array([r["token"] for r, _, _ in entries], dtype=object),
            "translation": np.array([r["translation"] for r, _, _ in entries], dtype=np.float64).reshape(-1, 3),
            "size": np.array([r["size"] for r, _, _ in entries], dtype=np.float64).reshape(-1, 3),
            "rotation": np.array([r["rotation"] for r, _, _ in entries], dtype=np.float64).reshape(-1, 4),
            "category": np.array([c for _, c, _ in entries], dtype=object),
            "detection_name": np.array([detection_name(c) for _, c, _ in entries], dtype=object),
            "visibility": np.array([int(v) for _, _, v in entries], dtype=np.int64),
            "num_points": np.array(
                [int(r["num_lidar_pts"]) + int(r["num_radar_pts"]) for r, _, _ in entries], dtype=np.int64
            ),
        }
    return {"boxes": boxes, "skipped": {"sample_annotation": skipped}}


def frame_annotations(frame, boxes, class_names=DETECTION_CLASSES, box_filter=VisibilityFilter()):
    """The boxes one camera image keeps, in its camera frame.

    Args:
        frame: one entry of ``camera_frames(...)["frames"]``.
        boxes: the frame's sample's entry of ``sample_boxes(...)["boxes"]``.
        class_names: detection classes kept; label = index in this tuple.
        box_filter: ``VisibilityFilter``.
    Returns:
        dict with ``annotations`` (all in metres / pixels / radians):
        ``labels`` (K,) int, ``bboxes`` (K, 4) 2D box of the projected
        corners clipped to the image, ``rotations`` (K, 3) axis-angle,
        ``rotation_matrices`` (K, 3, 3), ``translations`` (K, 3) cube centre,
        ``translations_x_y_2D`` (K, 2) projected centre, ``sizes`` (K, 3)
        (l, w, h) along the box's x, y, z axes, ``size_wlh`` (K, 3) the
        table's (w, l, h),
        ``corners`` (K, 8, 3) camera-frame corners in the devkit's order,
        ``corners_2d`` (K, 8, 2), ``visibility`` (K,), ``num_points`` (K,),
        ``tokens`` (K,) annotation tokens; and ``counts``: ``{rule: number of
        boxes dropped}`` for the rules of ``DROP_RULES`` plus ``kept``.
    """
    n = len(boxes["token"])
    label_of = {name: index for index, name in enumerate(class_names)}
    labels = np.array([label_of.get(name, -1) for name in boxes["detection_name"]], dtype=np.int64)
    posed = boxes_to_camera(boxes["translation"], boxes["rotation"], frame["ego_pose"], frame["calibrated_sensor"])
    size = boxes["size"]
    extents = size[:, [1, 0, 2]]  # (w, l, h) -> (l, w, h) along the box's x, y, z
    corners = geometry.posed_corners(extents, posed["rotation"], posed["translation"], order="nuscenes")
    seen = box_in_image(
        corners.reshape(n, 8, 3), frame["camera_matrix"], frame["image_size"], box_filter.box_visibility,
        box_filter.min_depth, box_filter.min_inside_fraction,
    )
    projection = seen["projection"]
    failures = {
        "class": labels < 0,
        "visibility": boxes["visibility"] < int(box_filter.min_visibility),
        "num_points": boxes["num_points"] < box_filter.min_points,
        "behind_camera": ~seen["in_front"],
        "outside_image": ~seen["in_image"],
    }
    keep, counts = geometry.apply_drop_rules(failures, DROP_RULES)
    centres = posed["translation"][keep]
    annotations = {
        "labels": labels[keep],
        "bboxes": projection["clipped_boxes"][keep],
        "rotations": geometry.matrix_to_axis_angle(posed["rotation"][keep]).reshape(-1, 3),
        "rotation_matrices": posed["rotation"][keep],
        "translations": centres,
        "translations_x_y_2D": geometry.project_points(centres[:, None, :], frame["camera_matrix"]).reshape(-1, 2),
        "sizes": extents[keep],
        "size_wlh": size[keep],
        "corners": corners.reshape(n, 8, 3)[keep],
        "corners_2d": projection["corners_2d"][keep],
        "visibility": boxes["visibility"][keep],
        "num_points": boxes["num_points"][keep],
        "tokens": boxes["token"][keep],
    }
    return {"annotations": annotations, "counts": counts}


def load_dataset(
    dataroot,
    version="v1.0-mini",
    split=None,
    cameras=("CAM_FRONT",),
    class_names=DETECTION_CLASSES,
    box_filter=VisibilityFilter(),
):
    """Everything the generator needs, from the tables, in metres.

    Args:
        dataroot: folder holding ``<version>/`` and the ``samples/`` images.
        version: a release of ``nuscenes_tables.KNOWN_VERSIONS``.
        split: see ``nuscenes_tables.scenes_of_split`` (None: all scenes).
        cameras: camera channels.
        class_names: detection classes kept, in label order.
        box_filter: ``VisibilityFilter``.
    Returns:
        dict with ``frames`` (list, see ``camera_frames``), ``sample_tokens``
        (every sample of the split, see ``camera_frames``), ``annotations``
        (list, one ``frame_annotations`` dict per frame), ``drop_counts``
        ``{rule: count}`` summed over images (plus ``kept``), ``skipped``
        ``{table: count}``, ``scenes`` (names) and ``all_sizes`` / ``all_labels``
        (every mapped box of the split, before the visibility rules, for
        prior fallbacks).
    """
    unknown = sorted(set(class_names) - set(DETECTION_CLASSES))
    if unknown:
        raise ValueError(f"Unknown nuScenes detection classes {unknown}; classes are {list(DETECTION_CLASSES)}.")
    tables = load_tables(dataroot, version)
    scenes = scenes_of_split(tables, split)
    framing = camera_frames(tables, scenes, cameras)
    frames = framing["frames"]
    resolved = sample_boxes(tables, {frame["sample_token"] for frame in frames})
    drop_counts = {rule: 0 for rule in DROP_RULES}
    drop_counts["kept"] = 0
    annotations = []
    for frame in frames:
        result = frame_annotations(frame, resolved["boxes"][frame["sample_token"]], class_names, box_filter)
        annotations.append(result["annotations"])
        for rule, count in result["counts"].items():
            drop_counts[rule] += count
    label_of = {name: index for index, name in enumerate(class_names)}
    all_sizes, all_labels = [], []
    for boxes in resolved["boxes"].values():
        for size, name in zip(boxes["size"], boxes["detection_name"]):
            if name in label_of:
                all_sizes.append(size)
                all_labels.append(label_of[name])
    return {
        "frames": frames,
        "sample_tokens": framing["sample_tokens"],
        "annotations": annotations,
        "drop_counts": drop_counts,
        "skipped": {**framing["skipped"], **resolved["skipped"]},
        "scenes": scenes,
        "all_sizes": np.array(all_sizes, dtype=np.float64).reshape(-1, 3),
        "all_labels": np.array(all_labels, dtype=np.int64),
    }


def format_drop_counts(drop_counts, skipped, box_filter, header="nuScenes"):
    """The start-up report: how many (image, box) pairs each rule dropped."""
    total = sum(drop_counts[rule] for rule in DROP_RULES) + drop_counts["kept"]
    lines = [f"{header}: kept {drop_counts['kept']} of {total} (image, box) pairs; dropped by rule:"]
    rule_text = {
        "class": "not a kept detection class",
        "visibility": f"visibility below {box_filter.min_visibility} "
        f"({VISIBILITY_LEVELS[box_filter.min_visibility]})",
        "num_points": f"fewer than {box_filter.min_points} lidar+radar points",
        "behind_camera": f"a corner within {box_filter.min_depth} m of the camera plane or behind it",
        "outside_image": {
            "any": "no corner seen inside the image (from deeper than 1 m)",
            "all": "a corner not seen inside the image (from deeper than 1 m)",
            "none": "no in-image test",
            "area": f"less than {box_filter.min_inside_fraction:.0%} of the projected cube inside the image",
        }[box_filter.box_visibility],
    }
    if box_filter.box_visibility == "none":
        rule_text["behind_camera"] = "no depth test (box_visibility none)"
    for rule in DROP_RULES:
        lines.append(f"  {rule:<14} {drop_counts[rule]:>8}  ({rule_text[rule]})")
    skipped_text = ", ".join(f"{table}: {count}" for table, count in skipped.items())
    lines.append(f"  records skipped for a missing token: {skipped_text}")
    return "\n".join(lines)


def image_path(dataroot, frame):
    """Absolute path of a frame's image (``filename`` is relative to dataroot)."""
    return pathlib.Path(dataroot) / frame["filename"]


# === Generator ===


class NuScenesGenerator(DrivingGenerator):
    """nuScenes key-frame camera images with their visible 3D boxes.

    Args:
        dataroot: folder holding ``<version>/*.json`` and ``samples/``.
        version: ``"v1.0-mini"``, ``"v1.0-trainval"`` or ``"v1.0-test"``.
        split: None (all scenes), ``"mini_train"`` / ``"mini_val"``, a split
            of ``<version>/splits.json`` or a list of scene names.
        cameras: camera channels (``nuscenes_tables.CAMERAS``).
        classes: detection classes, in label order (default all 10).
        min_visibility, min_points, min_depth, min_inside_fraction,
            box_visibility: the ``VisibilityFilter`` rules (module doc);
            ``box_visibility`` is ``"any"`` (default), ``"all"``, ``"none"``
            (the devkit's levels) or ``"area"``.
        size_priors: (C, 3) prior sizes (l, w, h) in metres, or None for the
            class means of this split's kept boxes (give a validation
            generator the training one's ``size_priors_m``).
        symmetric_classes: classes trained with ADD-S.
        units_per_metre: dataset unit of translations and sizes (1: metres).
        translation_scale_norm: divisor of tz for the network; None: 10 m.
        verbose: print the filter report at start-up.
        **kwargs: ``generators.common.Generator`` options (phi, batch_size, ...).

    Attributes:
        drop_counts: ``{rule: (image, box) pairs dropped}`` plus ``kept``.
        skipped: ``{table: records skipped for a missing token}``.
        frames: the image records (``camera_frames``).
        sample_tokens: every sample of the split, in scene and time order
            (the token set of a detection submission).
    """

    def __init__(self, dataroot, version="v1.0-mini", split=None, cameras=("CAM_FRONT",),
                 classes=DETECTION_CLASSES, min_visibility="2", min_points=1, min_depth=0.1,
                 min_inside_fraction=0.5, box_visibility="any", size_priors=None,
                 symmetric_classes=SYMMETRIC_CLASSES, units_per_metre=1.0, translation_scale_norm=None,
                 verbose=True, **kwargs):
        self.dataroot = pathlib.Path(dataroot)
        self.box_filter = VisibilityFilter(
            min_visibility=min_visibility, min_points=min_points, min_depth=min_depth,
            min_inside_fraction=min_inside_fraction, box_visibility=box_visibility,
        )
        data = load_dataset(dataroot, version, split, tuple(cameras), tuple(classes), self.box_filter)
        self.version, self.split, self.scenes = version, split, data["scenes"]
        self.frames = data["frames"]
        self.sample_tokens = data["sample_tokens"]
        self.drop_counts, self.skipped = data["drop_counts"], data["skipped"]
        self.filter_report = format_drop_counts(
            self.drop_counts, self.skipped, self.box_filter, header=f"nuScenes {version} {split or 'all scenes'} {list(cameras)}"
        )
        if verbose:
            print(self.filter_report)
        self._pure_annotations = data["annotations"]
        if size_priors is None:
            size_priors = annotation_priors(self._pure_annotations, len(classes),
                                            data["all_sizes"][:, [1, 0, 2]], data["all_labels"])
        self._images = [image_path(dataroot, frame) for frame in self.frames]
        self._image_sizes = [frame["image_size"] for frame in self.frames]
        self._camera_matrices = [frame["camera_matrix"] for frame in self.frames]
        self._init_driving(
            class_names=tuple(classes), size_priors=size_priors, symmetric_classes=tuple(symmetric_classes),
            units_per_metre=units_per_metre, translation_scale_norm=translation_scale_norm, **kwargs,
        )
