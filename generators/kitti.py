"""KITTI 3D object detection (camera 2) as pose annotations.

Layout::

    ROOT/training/image_2/000000.png   left colour images
    ROOT/training/label_2/000000.txt   one object a line (below)
    ROOT/training/calib/000000.txt     P0..P3 (3x4), R0_rect, Tr_velo_to_cam, ...
    ROOT/testing/{image_2,calib}/      the test images (no labels)
    ROOT/ImageSets/<split>.txt         optional id lists (e.g. train / val)

A label line holds 15 values (16 with a detection score)::

    type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]

``truncated`` in [0, 1], ``occluded`` 0 (visible) .. 3 (unknown), 2D box in
pixels, dimensions (h, w, l) and location (x, y, z) in metres in the
rectified camera frame (x right, y down, z forward), location = centre of the
box's bottom face, ``rotation_y`` radians about the camera's y axis.

The pose annotations put the object frame at the cube centre, with KITTI's
axes: x along the length, y along the height (down), z along the width, so
the rotation is ``rotation_y(rotation_y)`` and the sizes along the object
axes are (l, h, w); the cube corners follow the KITTI devkit's order
(``geometry.cube_corners(order="kitti")``). The centre is the location
moved up by h / 2 (y - h/2) and then into camera 2's own frame: ``P2 = K [I |
b]`` with ``b = K^-1 P2[:, 3]`` (about 6 cm along x), so that projecting with
K alone (the network's camera input) equals projecting with P2.
``camera_centre_to_location`` undoes both steps for evaluation.
"""

from __future__ import annotations

import dataclasses
import pathlib

import cv2
import numpy as np

from epose.core.datasets import DIFFICULTIES, difficulty_levels
from epose.core import geometry
from generators.driving import DrivingGenerator, annotation_priors

# === Dataset facts as data ===

OBJECT_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc", "DontCare")
DEFAULT_CLASSES = ("Car", "Pedestrian", "Cyclist")
LABEL_FIELDS = (
    "type", "truncated", "occluded", "alpha", "x1", "y1", "x2", "y2",
    "h", "w", "l", "x", "y", "z", "rotation_y",
)
SPLIT_FOLDERS = {"training": "training", "testing": "testing"}
IMAGE_SUFFIX = ".png"
# No KITTI class is treated as symmetric.
SYMMETRIC_CLASSES = ()
DROP_RULES = ("dontcare", "class", "difficulty", "behind_camera")


# === Files ===

def parse_label_line(line, path="<string>", line_number=1, require_score=False):
    """One KITTI label line -> dict (see the module doc for units).

    Args:
        require_score: a detection result line, which must carry the 16th
            (score) field.
    Raises:
        ValueError: naming ``path`` and ``line_number`` when the line has not
            15 or 16 fields (16 with ``require_score``) or a number does not parse.
    """
    fields = line.split()
    if len(fields) not in ((16,) if require_score else (15, 16)):
        expected = "16 fields (the 16th the score)" if require_score else "15 fields (16 with a score)"
        raise ValueError(
            f"{path}, line {line_number}: a KITTI {'detection' if require_score else 'label'} line has "
            f"{expected}, got {len(fields)}: {line.strip()!r}"
        )
    try:
        values = [float(v) for v in fields[1:]]
    except ValueError as error:
        raise ValueError(f"{path}, line {line_number}: {error} in {line.strip()!r}") from error
    return {
        "name": fields[0],
        "truncated": values[0],
        "occluded": int(round(values[1])),
        "alpha": values[2],
        "bbox": values[3:7],
        "dimensions": values[7:10],
        "location": values[10:13],
        "rotation_y": values[13],
        "score": values[14] if len(values) == 15 else 1.0,
    }


def read_label_file(path, require_score=False):
    """All objects of a label_2 (or detection result) file, as arrays.

    Args:
        path: the file.
        require_score: a detection result file: every line needs a score.
    Returns:
        dict with ``name`` (N,) str, ``truncated`` (N,), ``occluded`` (N,)
        int, ``alpha`` (N,), ``bbox`` (N, 4) pixels, ``dimensions`` (N, 3)
        (h, w, l) m, ``location`` (N, 3) bottom centre m, ``rotation_y``
        (N,) rad, ``score`` (N,) (1 where the file has none).
    Raises:
        FileNotFoundError: naming the file; ValueError: naming file and line.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"KITTI label file {path} does not exist.")
    objects = []
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            if line.strip():
                objects.append(parse_label_line(line, path, number, require_score))
    return stack_objects(objects)


def stack_objects(objects):
    """Per-field arrays of a list of ``parse_label_line`` dicts."""
    def column(key, width=None, dtype=np.float64):
        values = np.array([o[key] for o in objects], dtype=dtype)
        return values.reshape(-1, width) if width else values.reshape(-1)

    return {
        "name": np.array([o["name"] for o in objects], dtype=object),
        "truncated": column("truncated"),
        "occluded": column("occluded", dtype=np.int64),
        "alpha": column("alpha"),
        "bbox": column("bbox", 4),
        "dimensions": column("dimensions", 3),
        "location": column("location", 3),
        "rotation_y": column("rotation_y"),
        "score": column("score"),
    }


def read_calib_file(path):
    """Matrices of a calib file: ``{name: flat float64 array}`` (P2 has 12 values).

    Raises:
        FileNotFoundError naming the file; ValueError naming file and line
        for a malformed line, or when ``P2`` is missing or not 12 numbers.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"KITTI calibration file {path} does not exist.")
    matrices = {}
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            name, sep, rest = line.partition(":")
            if not sep:
                raise ValueError(f"{path}, line {number}: expected 'NAME: numbers', got {line.strip()!r}")
            try:
                matrices[name.strip()] = np.array([float(v) for v in rest.split()], dtype=np.float64)
            except ValueError as error:
                raise ValueError(f"{path}, line {number}: {error} in {line.strip()!r}") from error
    if "P2" not in matrices or matrices["P2"].size != 12:
        raise ValueError(f"{path}: needs a line 'P2:' with 12 numbers (3x4 projection of camera 2).")
    return matrices


def split_projection(projection):
    """``P = K [I | b]`` -> (K (3, 3) pixels, b (3,) metres): camera offset from the rectified frame."""
    P = np.asarray(projection, dtype=np.float64).reshape(3, 4)
    K = P[:, :3].copy()
    return K, np.linalg.solve(K, P[:, 3])


def split_ids(root, split):
    """(folder, ids) of a split.

    Args:
        root: KITTI object root.
        split: ``"training"`` / ``"testing"`` (every image of that folder),
            the name of ``ROOT/ImageSets/<split>.txt`` (ids of training/), or
            a list of ids (of training/).
    Returns:
        (``"training"`` or ``"testing"``, sorted list of 6-digit id strings).
    """
    root = pathlib.Path(root)
    if isinstance(split, (list, tuple)):
        return "training", [f"{int(i):06d}" for i in split]
    if split in SPLIT_FOLDERS:
        folder = root / SPLIT_FOLDERS[split] / "image_2"
        if not folder.is_dir():
            raise FileNotFoundError(f"KITTI image folder {folder} does not exist.")
        return SPLIT_FOLDERS[split], sorted(p.stem for p in folder.glob("*" + IMAGE_SUFFIX))
    listing = root / "ImageSets" / f"{split}.txt"
    if not listing.is_file():
        raise FileNotFoundError(
            f"KITTI split {split!r}: {listing} does not exist (use 'training', 'testing', "
            "an ImageSets/<name>.txt file or a list of ids)."
        )
    ids = []
    with open(listing, encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            if line.strip():
                if not line.strip().isdigit():
                    raise ValueError(f"{listing}, line {number}: expected an image id, got {line.strip()!r}")
                ids.append(f"{int(line):06d}")
    return "training", ids


# === Poses ===

def location_to_camera_centre(location, dimensions, camera_offset):
    """Cube centres in camera 2's frame from KITTI locations.

    Args:
        location: (N, 3) bottom-face centres, rectified frame, m.
        dimensions: (N, 3) (h, w, l), m.
        camera_offset: (3,) ``b`` of ``split_projection``, m.
    Returns:
        (N, 3) float64 centres (x, y - h/2, z) + b, m.
    """
    location = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    heights = np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)[:, 0]
    centre = location - np.stack([np.zeros_like(heights), heights / 2, np.zeros_like(heights)], axis=1)
    return centre + np.asarray(camera_offset, dtype=np.float64)


def camera_centre_to_location(centre, dimensions, camera_offset):
    """Inverse of ``location_to_camera_centre``: KITTI bottom-centre locations (N, 3), m."""
    centre = np.asarray(centre, dtype=np.float64).reshape(-1, 3) - np.asarray(camera_offset, dtype=np.float64)
    heights = np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)[:, 0]
    return centre + np.stack([np.zeros_like(heights), heights / 2, np.zeros_like(heights)], axis=1)


def dimensions_to_sizes(dimensions):
    """KITTI (h, w, l) -> sizes along the object axes (l, h, w), (N, 3)."""
    return np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)[:, [2, 0, 1]]


def frame_annotations(objects, projection, image_size, class_names=DEFAULT_CLASSES, max_difficulty="hard", min_depth=0.1):
    """The boxes of one image as pose annotations.

    Args:
        objects: ``read_label_file`` dict.
        projection: (12,) or (3, 4) P2.
        image_size: (width, height), pixels.
        class_names: classes kept; label = index in this tuple.
        max_difficulty: keep boxes of this difficulty or easier
            (``"easy"``/``"moderate"``/``"hard"``), or None to keep all.
        min_depth: boxes whose centre is not this far in front (m) are dropped.
    Returns:
        dict with ``annotations``: ``labels`` (K,), ``bboxes`` (K, 4) the
        label's 2D box clipped to the image, ``rotations`` (K, 3) axis-angle,
        ``rotation_matrices`` (K, 3, 3), ``translations`` (K, 3) cube centre
        (camera 2, m), ``translations_x_y_2D`` (K, 2), ``sizes`` (K, 3)
        (l, h, w), ``dimensions`` (K, 3) (h, w, l), ``corners`` (K, 8, 3)
        camera-frame corners (KITTI order), ``corners_2d`` (K, 8, 2),
        ``difficulty`` (K,) 0/1/2/-1, ``truncated``, ``occluded``; and
        ``counts`` ``{rule: dropped}`` for ``DROP_RULES`` plus ``kept``.
    """
    if max_difficulty is not None and max_difficulty not in DIFFICULTIES:
        raise ValueError(f"max_difficulty must be one of {list(DIFFICULTIES)} or None, got {max_difficulty!r}.")
    K, offset = split_projection(projection)
    names = np.asarray(objects["name"], dtype=object)
    n = len(names)
    label_of = {name: index for index, name in enumerate(class_names)}
    labels = np.array([label_of.get(name, -1) for name in names], dtype=np.int64)
    bbox = objects["bbox"].reshape(-1, 4)
    difficulty = difficulty_levels(bbox[:, 3] - bbox[:, 1], objects["occluded"], objects["truncated"])
    centres = location_to_camera_centre(objects["location"], objects["dimensions"], offset)
    R = geometry.rotation_y(objects["rotation_y"]).reshape(n, 3, 3)
    sizes = dimensions_to_sizes(objects["dimensions"])
    corners = geometry.posed_corners(sizes, R, centres, order="kitti").reshape(n, 8, 3)
    limit = DIFFICULTIES.index(max_difficulty) if max_difficulty is not None else None
    failures = {
        "dontcare": names == "DontCare",
        "class": labels < 0,
        "difficulty": np.zeros(n, dtype=bool) if limit is None else ~((difficulty >= 0) & (difficulty <= limit)),
        "behind_camera": centres[:, 2] <= min_depth,
    }
    keep, counts = geometry.apply_drop_rules(failures, DROP_RULES)
    annotations = {
        "labels": labels[keep],
        "bboxes": geometry.clip_boxes(bbox[keep], image_size),
        "rotations": geometry.matrix_to_axis_angle(R[keep]).reshape(-1, 3),
        "rotation_matrices": R[keep],
        "translations": centres[keep],
        "translations_x_y_2D": geometry.project_points(centres[keep][:, None, :], K).reshape(-1, 2),
        "sizes": sizes[keep],
        "dimensions": objects["dimensions"].reshape(-1, 3)[keep],
        "corners": corners[keep],
        "corners_2d": geometry.project_points(corners[keep], K).reshape(-1, 8, 2),
        "difficulty": difficulty[keep],
        "truncated": objects["truncated"][keep],
        "occluded": objects["occluded"][keep],
    }
    return {"annotations": annotations, "counts": counts}


def poses_to_objects(labels, scores, rotations, translations, sizes, class_names, camera_offset,
                     units_per_metre=1.0, bboxes=None):
    """Predicted poses (the generator's conventions) -> KITTI object arrays.

    Args:
        labels: (N,) class labels; scores: (N,).
        rotations: (N, 3) axis-angle, radians (only the turn about y is kept).
        translations: (N, 3) cube centres in camera 2's frame, dataset units.
        sizes: (N, 3) (l, h, w) along the object axes, dataset units.
        class_names: label -> KITTI type.
        camera_offset: (3,) ``b`` of ``split_projection(P2)``, metres.
        units_per_metre: the generator's unit.
        bboxes: optional (N, 4) 2D boxes, pixels.
    Returns:
        dict as ``read_label_file`` returns (``name``, ``location`` bottom
        centre m, ``dimensions`` (h, w, l) m, ``rotation_y``, ``score``, ...),
        ready for ``eval.kitti.evaluate_kitti``.
    """
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    n = len(labels)
    sizes_m = np.asarray(sizes, dtype=np.float64).reshape(n, 3) / units_per_metre
    dimensions = sizes_m[:, [1, 2, 0]]
    centres = np.asarray(translations, dtype=np.float64).reshape(n, 3) / units_per_metre
    rotation_y = geometry.yaw_of_matrix_y(geometry.axis_angle_to_matrix(np.asarray(rotations).reshape(n, 3)))
    objects = {
        "name": np.array([class_names[label] for label in labels], dtype=object),
        "truncated": np.zeros(n),
        "occluded": np.zeros(n, dtype=np.int64),
        "alpha": rotation_y - np.arctan2(centres[:, 0], centres[:, 2]),
        "dimensions": dimensions,
        "location": camera_centre_to_location(centres, dimensions, camera_offset),
        "rotation_y": rotation_y,
        "score": np.asarray(scores, dtype=np.float64).reshape(n),
    }
    if bboxes is not None:
        objects["bbox"] = np.asarray(bboxes, dtype=np.float64).reshape(n, 4)
    return objects


def read_label_dir(folder, ids):
    """``read_label_file`` of ``<folder>/<id>.txt`` for each id -> dict id -> objects.

    A missing file is an image without detections (KITTI's result folders
    may omit them) only when ``folder`` exists; a missing folder raises.
    """
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"KITTI label folder {folder} does not exist.")
    out = {}
    for image_id in ids:
        path = folder / f"{image_id}.txt"
        out[image_id] = read_label_file(path) if path.is_file() else stack_objects([])
    return out


@dataclasses.dataclass
class KittiImage:
    """One image of a split: its files and calibration.

    Attributes:
        image_id: 6-digit id string.
        image_path, label_path (None for testing), calib_path: paths.
        projection: (3, 4) P2.
        camera_matrix: (3, 3) K of P2, pixels.
        image_size: (width, height), pixels.
    """

    image_id: str
    image_path: pathlib.Path
    label_path: pathlib.Path | None
    calib_path: pathlib.Path
    projection: np.ndarray
    camera_matrix: np.ndarray
    image_size: tuple


def load_split(root, split="training", class_names=DEFAULT_CLASSES, max_difficulty="hard", image_sizes=None):
    """Files, calibration and annotations of every image of a split, in metres.

    Args:
        root, split: see ``split_ids``.
        class_names, max_difficulty: see ``frame_annotations``.
        image_sizes: callable id -> (width, height) or None (reads each image's header via cv2).
    Returns:
        dict with ``images`` (list of ``KittiImage``), ``annotations`` (list
        of ``frame_annotations`` dicts, empty for testing), ``drop_counts``
        summed, ``ground_truth`` (list of ``read_label_file`` dicts, for
        ``eval.kitti.evaluate_kitti``).
    """
    unknown = sorted(set(class_names) - set(OBJECT_TYPES) - {"DontCare"})
    if unknown or "DontCare" in class_names:
        raise ValueError(
            f"Unknown or non-object KITTI classes {unknown or ['DontCare']}; "
            f"classes are {[t for t in OBJECT_TYPES if t != 'DontCare']}."
        )
    root = pathlib.Path(root)
    folder, ids = split_ids(root, split)
    base = root / folder
    images, annotations, ground_truth = [], [], []
    counts = {rule: 0 for rule in DROP_RULES}
    counts["kept"] = 0
    for image_id in ids:
        image_path = base / "image_2" / f"{image_id}{IMAGE_SUFFIX}"
        calib_path = base / "calib" / f"{image_id}.txt"
        label_path = base / "label_2" / f"{image_id}.txt" if folder == "training" else None
        if not image_path.is_file():
            raise FileNotFoundError(f"KITTI image {image_path} does not exist.")
        projection = read_calib_file(calib_path)["P2"].reshape(3, 4)
        size = image_sizes(image_id) if image_sizes else image_size_of(image_path)
        images.append(
            KittiImage(image_id, image_path, label_path, calib_path, projection, projection[:, :3].copy(), size)
        )
        if label_path is None:
            continue
        objects = read_label_file(label_path)
        result = frame_annotations(objects, projection, size, class_names, max_difficulty)
        annotations.append(result["annotations"])
        ground_truth.append(objects)
        for rule, count in result["counts"].items():
            counts[rule] += count
    return {"images": images, "annotations": annotations, "drop_counts": counts, "ground_truth": ground_truth}


def image_size_of(path):
    """(width, height) of an image file, pixels (PNG header, else decoded with cv2)."""
    path = pathlib.Path(path)
    with open(path, "rb") as handle:
        header = handle.read(24)
    if header[:8] == b"\x89PNG\r\n\x1a\n" and header[12:16] == b"IHDR":
        return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise OSError(f"Cannot read the image {path}.")
    return image.shape[1], image.shape[0]


def format_drop_counts(drop_counts, header="KITTI"):
    """The start-up report: how many label boxes each rule dropped."""
    total = sum(drop_counts[rule] for rule in DROP_RULES) + drop_counts["kept"]
    lines = [f"{header}: kept {drop_counts['kept']} of {total} label boxes; dropped by rule:"]
    lines += [f"  {rule:<14} {drop_counts[rule]:>8}" for rule in DROP_RULES]
    return "\n".join(lines)


# === Generator ===


class KittiGenerator(DrivingGenerator):
    """KITTI camera-2 images with their 3D boxes as poses.

    Args:
        root: KITTI object root (``training/``, ``testing/``, ``ImageSets/``).
        split: ``"training"``, an ``ImageSets/<split>.txt`` name (e.g.
            ``"train"``, ``"val"``) or a list of ids. ``"testing"`` has no
            labels and cannot train.
        classes: KITTI types kept, in label order (default Car, Pedestrian,
            Cyclist). ``DontCare`` boxes are always dropped.
        max_difficulty: keep boxes of this difficulty or easier (default
            ``"hard"``: boxes outside every difficulty are dropped), or None.
        size_priors: (C, 3) prior sizes (l, h, w) in metres, or None for the
            class means of this split's kept boxes.
        symmetric_classes: classes trained with ADD-S (none by default).
        units_per_metre: dataset unit (1: metres).
        translation_scale_norm: divisor of tz for the network; None: 10 m.
        verbose: print the filter report at start-up.
        **kwargs: ``generators.common.Generator`` options.

    Attributes:
        drop_counts: ``{rule: boxes dropped}`` plus ``kept``.
        images: list of ``KittiImage`` (ids, paths, P2, K).
        ground_truth: the raw label dicts, for ``eval.kitti.evaluate_kitti``.
    """

    def __init__(self, root, split="training", classes=DEFAULT_CLASSES, max_difficulty="hard",
                 size_priors=None, symmetric_classes=SYMMETRIC_CLASSES, units_per_metre=1.0,
                 translation_scale_norm=None, verbose=True, **kwargs):
        if split == "testing":
            raise ValueError("KITTI split 'testing' has no labels; KittiGenerator needs a labelled split.")
        self.root = pathlib.Path(root)
        data = load_split(root, split, tuple(classes), max_difficulty)
        self.split, self.images = split, data["images"]
        self.ground_truth, self.drop_counts = data["ground_truth"], data["drop_counts"]
        self.filter_report = format_drop_counts(self.drop_counts, header=f"KITTI {split}")
        if verbose:
            print(self.filter_report)
        self._pure_annotations = data["annotations"]
        if size_priors is None:
            size_priors = annotation_priors(self._pure_annotations, len(classes))
        self._images = [image.image_path for image in self.images]
        self._image_sizes = [image.image_size for image in self.images]
        self._camera_matrices = [image.camera_matrix for image in self.images]
        self._init_driving(
            class_names=tuple(classes), size_priors=size_priors, symmetric_classes=tuple(symmetric_classes),
            units_per_metre=units_per_metre, translation_scale_norm=translation_scale_norm, **kwargs,
        )
