"""Linemod (Linemod_preprocessed layout) as a training generator.

Layout (DenseFusion / EfficientPose preprocessing)::

    DATASET/data/NN/rgb/0000.png       RGB images
    DATASET/data/NN/mask/0000.png      object masks (0 / 255)
    DATASET/data/NN/gt.yml             {image id: [{cam_R_m2c, cam_t_m2c (mm), obj_bb, obj_id}]}
    DATASET/data/NN/info.yml           {image id: {cam_K, depth_scale}}
    DATASET/data/NN/train.txt|test.txt one 4-digit image id per line
    DATASET/models/obj_NN.ply          meshes, mm
    DATASET/models/models_info.yml     {obj_id: {diameter, min_x.., size_x..}}, mm

As the original, 2D boxes come from the masks (``obj_bb`` is not used) and
the intrinsics are read per image from ``info.yml``. A synthetic dataset
(``generators.synthetic``) also holds ``DATASET/synthetic_info.yml``
(``epose.core.datasets.OWN_OBJECTS_FILE``): its objects' own names and
symmetric flags then win over Linemod's (the lego brick in the driller's
slot is "lego", and symmetric).

``LinemodFormatGenerator`` reads one scene folder of this layout through a
few hooks (which objects to annotate, where their masks are, which mask
value each has); ``LinemodGenerator`` (one object, its own scene) and
``generators.occlusion.OcclusionGenerator`` (8 objects in scene 02) override
only those hooks.

Bad input: a missing folder or file raises ``FileNotFoundError`` naming it;
an object id the dataset lacks raises ``ValueError`` listing those it has;
an image without rgb / mask file, gt.yml or info.yml entry, with an empty
mask for its object, or with a pose or camera that is not finite or not a
rotation (``pose_problem``) is skipped with one warning per reason, and
counted in ``self.skipped`` (reason -> list of image ids). An image file
that turns out unreadable during training is skipped then
(``Generator.load_readable_group``).
"""

from __future__ import annotations

import dataclasses
import os
import warnings

import cv2
import numpy as np

from epose.core import datasets
from epose.core.geometry import bbox_from_mask
from epose.core.meshes import read_models_info, read_ply_vertices, read_yaml
from generators.common import Generator, ObjectModel

SPLIT_FILES = {True: "train.txt", False: "test.txt"}


@dataclasses.dataclass
class Example:
    """One image of the split and its annotated instances (original pixels, mm).

    Attributes:
        image_id: int.
        image_path, mask_path: str.
        camera_matrix: (3, 3) float64.
        object_ids: (N,) int64.
        rotation_matrices: (N, 3, 3) float64, model -> camera.
        translations: (N, 3) float64, mm.
        bboxes: (N, 4) float64 x1 y1 x2 y2 from the mask, pixels (inclusive).
    """

    image_id: int
    image_path: str
    mask_path: str
    camera_matrix: np.ndarray
    object_ids: np.ndarray
    rotation_matrices: np.ndarray
    translations: np.ndarray
    bboxes: np.ndarray


def read_mask(path):
    """(H, W) uint8 mask of a PNG (the channel maximum for colour files)."""
    mask = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise OSError(f"Cannot read the mask {path} (not an image file, or damaged): replace it, or remove its "
                      "image id from the split file.")
    if mask.ndim == 3:
        mask = mask[..., :3].max(axis=2)
    return np.ascontiguousarray(mask.astype(np.uint8))


# How far cam_R_m2c may be from a rotation (|R R^T - I|, |det R - 1|): gt.yml holds 8 digits.
ROTATION_TOLERANCE = 1e-3


def pose_problem(camera_matrix, rotations, translations):
    """Why an image's camera or poses cannot be trained on or scored, or None when they can.

    Args:
        camera_matrix: (3, 3) intrinsics, pixels.
        rotations: (N, 3, 3) cam_R_m2c.
        translations: (N, 3) cam_t_m2c, mm.
    Returns:
        str (the reason, as counted in ``skipped``) or None.
    """
    if not np.all(np.isfinite(camera_matrix)) or camera_matrix[0, 0] <= 0 or camera_matrix[1, 1] <= 0:
        return "cam_K not finite or without positive focal lengths in info.yml"
    if not (np.all(np.isfinite(rotations)) and np.all(np.isfinite(translations))):
        return "NaN or infinite cam_R_m2c / cam_t_m2c in gt.yml"
    identity = np.einsum("nij,nkj->nik", rotations, rotations) - np.eye(3)
    if np.any(np.abs(identity) > ROTATION_TOLERANCE) or np.any(np.abs(np.linalg.det(rotations) - 1.0) > ROTATION_TOLERANCE):
        return "cam_R_m2c is not a rotation matrix in gt.yml"
    if np.any(translations[:, 2] <= 0):
        return "cam_t_m2c with the object behind the camera (z <= 0) in gt.yml"
    return None


def read_own_objects(dataset_path):
    """{object id: datasets.ObjectFacts} a dataset says of its own objects; {} for a real Linemod."""
    path = os.path.join(os.fspath(dataset_path), datasets.OWN_OBJECTS_FILE)
    if not os.path.isfile(path):
        return {}
    return datasets.own_objects(read_yaml(path, "synthetic dataset description"), path)


def read_split(path):
    """Image ids (ints) listed in a train.txt / test.txt file."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"The split file {path} does not exist.")
    with open(path, encoding="utf-8") as handle:
        lines = [line.strip() for line in handle if line.strip()]
    try:
        return [int(line) for line in lines]
    except ValueError as error:
        raise ValueError(f"The split file {path} must hold one integer image id per line: {error}") from error


class LinemodFormatGenerator(Generator):
    """Reads one scene of the Linemod_preprocessed layout (see module doc).

    Subclasses set the class tables and override the hooks
    ``select_ground_truth``, ``mask_folder``, ``mask_value_of`` and
    ``requires_instance``. A class of one object is renamed after the
    object's own name where the dataset gives one (``read_own_objects``); a
    subclass that leaves ``symmetric_object_ids`` None gets the dataset's own
    symmetric objects, or else the default convention's.

    Args:
        dataset_path: str. The dataset root (holding ``data/`` and ``models/``).
        scene_id: int. The ``data/NN`` folder to read.
        object_ids: tuple of int. The objects to annotate.
        train: bool. Read ``train.txt`` (True) or ``test.txt``.
        image_extension: str.
        **kwargs: the ``Generator`` arguments.
    """

    dataset_name = "linemod"
    mask_folder = "mask"
    requires_instance = True  # skip images where no selected object is annotated

    def __init__(self, dataset_path, scene_id, object_ids, train=True, image_extension=".png", **kwargs):
        if dataset_path is None:
            raise ValueError("dataset_path must be the folder of a Linemod_preprocessed dataset, got None "
                             "(generators.default_data.default_linemod_path() gives the built-in one).")
        self.dataset_path = os.fspath(dataset_path)
        self.data_path = os.path.join(self.dataset_path, "data")
        self.model_path = os.path.join(self.dataset_path, "models")
        for path in (self.dataset_path, self.data_path, self.model_path):
            if not os.path.isdir(path):
                raise FileNotFoundError(f"The dataset folder {path} does not exist (expected the Linemod_preprocessed layout).")
        self.scene_id = int(scene_id)
        self.scene_path = os.path.join(self.data_path, f"{self.scene_id:02d}")
        if not os.path.isdir(self.scene_path):
            available = sorted(int(d) for d in os.listdir(self.data_path) if d.isdigit())
            raise ValueError(
                f"Object id {self.scene_id} is not in the dataset: {self.scene_path} does not exist; "
                f"the dataset has ids {available}."
            )
        self.train = bool(train)
        self.image_extension = image_extension
        self.annotated_object_ids = tuple(int(i) for i in object_ids)

        # === The dataset's own names and symmetric objects (a synthetic dataset's) ===
        self.own_objects = read_own_objects(self.dataset_path)
        if self.own_objects:
            self.class_to_name = {label: self.object_name(ids[0]) if len(ids) == 1 else self.class_to_name[label]
                                  for label, ids in self.class_object_ids.items()}
        if getattr(self, "symmetric_object_ids", None) is None:
            self.symmetric_object_ids = (
                frozenset(i for i, facts in self.own_objects.items() if facts.symmetric) if self.own_objects
                else datasets.symmetric_object_ids(self.dataset_name))

        # === Models ===
        models_info_path = os.path.join(self.model_path, "models_info.yml")
        self.all_models_info = read_models_info(models_info_path)
        needed = set(self.annotated_object_ids)
        if kwargs.get("loss_model_from") is not None:
            needed.add(int(kwargs["loss_model_from"]))
        self.object_models = {}
        for object_id in sorted(needed):
            if object_id not in self.all_models_info:
                role = "loss_model_from=" if object_id == kwargs.get("loss_model_from") else "object id "
                raise ValueError(
                    f"{role}{object_id}: {models_info_path} has no entry for object id {object_id}; "
                    f"it lists {sorted(self.all_models_info)}."
                )
            points = read_ply_vertices(os.path.join(self.model_path, f"obj_{object_id:02d}.ply"), object_id)
            self.object_models[object_id] = ObjectModel(
                object_id, self.object_name(object_id), self.all_models_info[object_id], points
            )

        # === Split and ground truth ===
        self.data_file = os.path.join(self.scene_path, SPLIT_FILES[self.train])
        image_ids = read_split(self.data_file)
        self.gt_dict = read_yaml(os.path.join(self.scene_path, "gt.yml"), "ground-truth file")
        self.info_dict = read_yaml(os.path.join(self.scene_path, "info.yml"), "camera info file")
        self.skipped = {}
        self.examples = [e for e in (self._read_example(i) for i in image_ids) if e is not None]
        for reason, ids in self.skipped.items():
            warnings.warn(
                f"{type(self).__name__}: skipped {len(ids)} of {len(image_ids)} images of {self.scene_path} "
                f"({reason}), e.g. image ids {ids[:5]}.",
                stacklevel=2,
            )
        if not self.examples:
            raise ValueError(
                f"No usable image in {self.data_file} for object ids {self.annotated_object_ids} "
                f"(skipped: { {k: len(v) for k, v in self.skipped.items()} })."
            )
        super().__init__(**kwargs)

    def object_name(self, object_id):
        """The dataset's own name of an object, else Linemod's."""
        own = self.own_objects.get(int(object_id))
        return own.name if own is not None else datasets.object_name(object_id)

    # === Hooks ===
    def select_ground_truth(self, image_id, entries):
        """The gt.yml entries of an image to annotate (default: the annotated objects)."""
        return [e for e in entries if int(e["obj_id"]) in self.annotated_object_ids]

    def mask_value_of(self, object_id):
        """Grey value of ``object_id`` in its mask; None: any non-zero pixel."""
        return None

    # === Reading ===
    def _skip(self, reason, image_id):
        self.skipped.setdefault(reason, []).append(image_id)
        return None

    def _read_example(self, image_id):
        name = f"{image_id:04d}{self.image_extension}"
        image_path = os.path.join(self.scene_path, "rgb", name)
        mask_path = os.path.join(self.scene_path, self.mask_folder, name)
        if not os.path.isfile(image_path):
            return self._skip("rgb file missing", image_id)
        if not os.path.isfile(mask_path):
            return self._skip(f"{self.mask_folder} file missing", image_id)
        if image_id not in self.gt_dict or not self.gt_dict[image_id]:
            return self._skip("no gt.yml entry", image_id)
        if image_id not in self.info_dict or "cam_K" not in (self.info_dict[image_id] or {}):
            return self._skip("no info.yml cam_K entry", image_id)
        entries = self.select_ground_truth(image_id, self.gt_dict[image_id])
        if not entries and self.requires_instance:
            return self._skip(f"no gt.yml entry for object ids {self.annotated_object_ids}", image_id)
        mask = read_mask(mask_path)
        keep, boxes = [], []
        for entry in entries:
            box = bbox_from_mask(mask, self.mask_value_of(int(entry["obj_id"])))
            if box is None:
                self._skip(f"empty {self.mask_folder} for object {int(entry['obj_id'])}", image_id)
                continue
            keep.append(entry)
            boxes.append(box)
        if not keep and self.requires_instance:
            return None
        try:
            camera_matrix = np.asarray(self.info_dict[image_id]["cam_K"], dtype=np.float64).reshape(3, 3)
            rotations = np.asarray([e["cam_R_m2c"] for e in keep], dtype=np.float64).reshape(-1, 3, 3)
            translations = np.asarray([e["cam_t_m2c"] for e in keep], dtype=np.float64).reshape(-1, 3)
        except (KeyError, ValueError, TypeError):
            return self._skip("malformed gt.yml / info.yml entry", image_id)
        problem = pose_problem(camera_matrix, rotations, translations)
        if problem:
            return self._skip(problem, image_id)
        return Example(
            image_id=image_id,
            image_path=image_path,
            mask_path=mask_path,
            camera_matrix=camera_matrix,
            object_ids=np.array([int(e["obj_id"]) for e in keep], dtype=np.int64),
            rotation_matrices=rotations,
            translations=translations,
            bboxes=np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
        )

    # === Generator loading hooks ===
    def size(self):
        return len(self.examples)

    def load_image(self, image_index):
        path = self.examples[image_index].image_path
        image = cv2.imread(path, cv2.IMREAD_COLOR)
        if image is None:
            raise OSError(f"Cannot read the image {path} (not an image file, or damaged): replace it, or remove its "
                          f"id from {self.data_file}.")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def load_mask(self, image_index):
        return read_mask(self.examples[image_index].mask_path)

    def load_annotations(self, image_index):
        e = self.examples[image_index]
        return self.instance_annotations(e.object_ids, e.rotation_matrices, e.translations, e.bboxes, e.camera_matrix)

    def load_camera_matrix(self, image_index):
        return self.examples[image_index].camera_matrix.copy()

    def mask_values(self, annotations):
        values = [self.mask_value_of(int(i)) for i in annotations["object_ids"]]
        return None if all(v is None for v in values) else values


class LinemodGenerator(LinemodFormatGenerator):
    """One Linemod object in its own scene ``data/NN``: one class.

    Args:
        dataset_path: str. Linemod_preprocessed root (``generators.registry``
            falls back to ``generators.default_data.default_linemod_path()``).
        object_id: int. The Linemod object (e.g. 8 for the driller).
        train: bool. ``train.txt`` or ``test.txt``.
        symmetric: None (default: the dataset's own symmetric objects, else
            ``"bop"``), ``"bop"`` (ids 3, 7, 10, 11), ``"efficientpose"``
            (10, 11) or an iterable of symmetric object ids.
        **kwargs: the ``Generator`` arguments (phi, batch_size, points, ...).
    """

    def __init__(self, dataset_path, object_id, train=True, symmetric=None, **kwargs):
        self.object_id = int(object_id)
        self.symmetric_object_ids = None if symmetric is None else datasets.symmetric_object_ids("linemod", symmetric)
        name = datasets.object_name(self.object_id)
        self.class_to_name = {0: name}
        self.class_labels_to_object_ids = {0: self.object_id}
        self.class_object_ids = {0: (self.object_id,)}
        super().__init__(dataset_path, self.object_id, (self.object_id,), train=train, **kwargs)

    def select_ground_truth(self, image_id, entries):
        # One annotation per image, the first of the object (scene 02 lists others too).
        matches = [e for e in entries if int(e["obj_id"]) == self.object_id]
        return matches[:1]

    def get_object_diameter(self):
        """The object's diameter, mm."""
        return self.class_to_model_3d_diameters[0]


# The original's spelling.
LineModGenerator = LinemodGenerator
