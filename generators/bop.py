"""BOP datasets (LM, LM-O, YCB-V, T-LESS, every BOP challenge set) as a training generator.

Layout (BOP-scenewise; docs/formats/bop.md)::

    DATASET/models/models_info.json          {obj_id: {diameter, min_x.., size_z, [symmetries_discrete],
                                               [symmetries_continuous]}}, mm
    DATASET/models/obj_OBJID.ply             meshes, mm (OBJID 6 digits)
    DATASET/models_eval/obj_OBJID.ply        resampled meshes for the pose errors (optional)
    DATASET/SPLIT/SCENE/scene_gt.json        {im_id: [{cam_R_m2c: 9 row-major, cam_t_m2c: 3 mm, obj_id}]}
    DATASET/SPLIT/SCENE/scene_camera.json    {im_id: {cam_K: 9 row-major, depth_scale, ...}}
    DATASET/SPLIT/SCENE/scene_gt_info.json   {im_id: [{bbox_obj, bbox_visib, px_count_*, visib_fract}]}
    DATASET/SPLIT/SCENE/rgb|gray/IMID.png|jpg
    DATASET/SPLIT/SCENE/depth/IMID.png       uint16, depth_scale mm per unit
    DATASET/SPLIT/SCENE/mask_visib/IMID_GTID.png   visible part of instance GTID (index into scene_gt)

SPLIT is ``train_pbr``, ``test``, ``val``, ``test_primesense``, ...; SCENE and IMID
are 6-digit numbers. ``scene_gt_info.json`` lists the instances in the order of
``scene_gt.json``.

What is read, and how:

* one class per selected object id (``object_ids``, default every object of
  ``models_info.json``), named ``obj_OBJID``;
* an instance is annotated when its object is selected and its
  ``visib_fract >= min_visibility`` (default 0.1: the BOP'19 test targets are
  the instances at least 10 % visible) and some pixel of it is visible; an image without
  such an instance is skipped (counted in ``self.skipped``);
* the 2D box is ``bbox_visib`` (the visible part, as the masks give it in the
  Linemod layout): ``[x, y, w, h]`` with ``w = x_max - x_min`` in bop_toolkit,
  so ``(x, y, x + w, y + h)`` is the inclusive box of ``bbox_from_mask``;
* an object is symmetric (ADD-S in ADD(-S), the loss's ADD-S) when its
  ``models_info.json`` entry has a ``symmetries_discrete`` or
  ``symmetries_continuous`` list that is not empty;
* the points of the loss and of the metrics are the ``models_eval`` mesh
  vertices when that folder has the object, else the ``models`` mesh's;
  diameters and cubes come from ``models/models_info.json``;
* ``load_mask`` merges the instances' ``mask_visib`` files into one image
  (instance k of ``scene_gt`` has value k + 1) for the 6DoF augmentation; an
  instance without a mask file gets its ``bbox_visib`` rectangle.

Bad input: a missing folder or file raises ``FileNotFoundError`` naming it; an
unknown object or scene id raises ``ValueError`` listing those there are.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import cv2
import numpy as np

from epose.core.meshes import MODEL_INFO_KEYS, ModelInfo, read_ply_vertices
from generators.common import Generator, ObjectModel
from generators.linemod import read_mask

DEFAULT_MIN_VISIBILITY = 0.1
DEFAULT_TRAIN_SPLIT = "train_pbr"
DEFAULT_TEST_SPLIT = "test"
IMAGE_FOLDERS = ("rgb", "gray")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


# === Files ===


def read_json(path, what="file"):
    """A JSON file's content; errors name the file."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"The {what} {path} does not exist.")
    with open(path, encoding="utf-8") as handle:
        try:
            return json.load(handle)
        except json.JSONDecodeError as error:
            raise ValueError(f"The {what} {path} is not valid JSON: {error}") from error


def read_id_table(path, what):
    """A BOP JSON table keyed by integer ids as strings (``scene_gt.json``, ...) -> {int: value}."""
    content = read_json(path, what)
    if not isinstance(content, dict):
        raise ValueError(f"The {what} {path} must map ids to entries, got a {type(content).__name__}.")
    try:
        return {int(key): value for key, value in content.items()}
    except ValueError as error:
        raise ValueError(f"The {what} {path} has a key that is not an integer id: {error}") from error


@dataclasses.dataclass(frozen=True)
class BopModelInfo:
    """One entry of ``models_info.json``.

    Attributes:
        info: ModelInfo. Diameter and bounding cube, mm.
        symmetries_discrete: (K, 4, 4) float64 model-frame transforms (translation mm), K >= 0.
        symmetries_continuous: tuple of {"axis": (3,), "offset": (3,) mm} dicts.
    """

    info: ModelInfo
    symmetries_discrete: np.ndarray
    symmetries_continuous: tuple

    @property
    def symmetric(self) -> bool:
        """Whether the object has a symmetry (ADD-S then scores it)."""
        return len(self.symmetries_discrete) > 0 or len(self.symmetries_continuous) > 0


def read_bop_models_info(path):
    """Parses ``models_info.json``.

    Returns:
        dict object_id (int) -> BopModelInfo.
    """
    infos = {}
    for object_id, entry in read_id_table(path, "models info file").items():
        missing = [k for k in MODEL_INFO_KEYS if not isinstance(entry, dict) or k not in entry]
        if missing:
            raise ValueError(f"{path}: the entry of object id {object_id} lacks {missing}.")
        size = np.array([entry["size_x"], entry["size_y"], entry["size_z"]], dtype=np.float64)
        if not np.all(size > 0) or not float(entry["diameter"]) > 0:
            raise ValueError(f"{path}: object id {object_id} has a non-positive size {size.tolist()} or "
                             f"diameter {entry['diameter']!r}.")
        try:
            discrete = np.asarray(entry.get("symmetries_discrete", []), dtype=np.float64).reshape(-1, 4, 4)
            continuous = tuple(
                {"axis": np.asarray(s["axis"], dtype=np.float64).reshape(3),
                 "offset": np.asarray(s["offset"], dtype=np.float64).reshape(3)}
                for s in entry.get("symmetries_continuous", [])
            )
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{path}: object id {object_id} has malformed symmetries (expected "
                             "symmetries_discrete as 16-value row-major 4x4 lists and symmetries_continuous "
                             f"as {{axis, offset}} entries): {error}") from error
        infos[object_id] = BopModelInfo(
            ModelInfo(diameter=float(entry["diameter"]),
                      minimum=np.array([entry["min_x"], entry["min_y"], entry["min_z"]], dtype=np.float64),
                      size=size),
            discrete, continuous,
        )
    return infos


def model_file(models_path, object_id):
    """``<models folder>/obj_OBJID.ply``."""
    return os.path.join(models_path, f"obj_{int(object_id):06d}.ply")


def read_scene_camera(path):
    """``scene_camera.json`` -> {im_id: {"K": (3, 3) float64 pixels, "depth_scale": float (mm per unit)}}."""
    cameras = {}
    for im_id, entry in read_id_table(path, "camera file").items():
        try:
            K = np.asarray(entry["cam_K"], dtype=np.float64).reshape(3, 3)
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{path}: image {im_id} has no 9-value cam_K: {error}") from error
        cameras[im_id] = {"K": K, "depth_scale": float(entry.get("depth_scale", 1.0))}
    return cameras


def read_targets(path):
    """``test_targets_bop19.json`` -> frozenset of (scene_id, im_id) with a target."""
    content = read_json(path, "targets file")
    try:
        return frozenset((int(t["scene_id"]), int(t["im_id"])) for t in content)
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"The targets file {path} must list {{scene_id, im_id, obj_id, inst_count}} "
                         f"entries: {error}") from error


def _image_files(folder):
    """{im_id: file name} of the images in a scene's rgb/ or gray/ folder."""
    files = {}
    for name in os.listdir(folder):
        stem, extension = os.path.splitext(name)
        if stem.isdigit() and extension.lower() in IMAGE_EXTENSIONS:
            files.setdefault(int(stem), name)
    return files


@dataclasses.dataclass
class BopImage:
    """One image of the split and its annotated instances (original pixels, mm).

    Attributes:
        scene_id, im_id: int. The BOP ids (CSV results name images by them).
        image_path: str. depth_path: str or None.
        camera_matrix: (3, 3) float64. depth_scale: float, mm per depth unit.
        gt_ids: (N,) int64. Index of each instance in the image's ``scene_gt`` list.
        object_ids: (N,) int64.
        rotation_matrices: (N, 3, 3) float64, model -> camera.
        translations: (N, 3) float64, mm.
        bboxes: (N, 4) float64 x1 y1 x2 y2 of ``bbox_visib``, pixels (inclusive).
        visib_fract: (N,) float64.
        mask_paths: list of N str (``mask_visib`` files, may be missing).
    """

    scene_id: int
    im_id: int
    image_path: str
    depth_path: str | None
    camera_matrix: np.ndarray
    depth_scale: float
    gt_ids: np.ndarray
    object_ids: np.ndarray
    rotation_matrices: np.ndarray
    translations: np.ndarray
    bboxes: np.ndarray
    visib_fract: np.ndarray
    mask_paths: list


# === Generator ===


class BopGenerator(Generator):
    """One split of a BOP dataset (see the module doc).

    Args:
        dataset_path: str. The dataset root (holding ``models/`` and the split folders).
        split: str. The split folder (``train_pbr``, ``test``, ``val``, ...).
        object_ids: iterable of int or None. The objects to annotate, one class
            each in the given order (None: every object of ``models_info.json``,
            sorted).
        scene_ids: iterable of int or None. The scenes to read (None: all).
        min_visibility: float in [0, 1]. Lowest ``visib_fract`` of an annotated instance.
        targets: str or None. A ``test_targets_bop19.json``: read only the images it lists.
        models_folder: str. The folder of ``models_info.json`` and the meshes
            (``models``; T-LESS: ``models_cad``).
        symmetric: None (from ``models_info.json``) or an iterable of symmetric object ids.
        **kwargs: the ``Generator`` arguments (phi, batch_size, points, ...).
    """

    dataset_name = "bop"

    def __init__(self, dataset_path, split, object_ids=None, scene_ids=None, min_visibility=DEFAULT_MIN_VISIBILITY,
                 targets=None, models_folder="models", symmetric=None, **kwargs):
        if dataset_path is None:
            raise ValueError("dataset_path must be the folder of a BOP dataset (models/, SPLIT/SCENE/...), got None.")
        self.dataset_path = os.fspath(dataset_path)
        self.split = str(split)
        self.split_path = os.path.join(self.dataset_path, self.split)
        self.model_path = os.path.join(self.dataset_path, models_folder)
        for path, what in ((self.dataset_path, "dataset folder"), (self.model_path, "models folder")):
            if not os.path.isdir(path):
                raise FileNotFoundError(f"The {what} {path} does not exist (expected the BOP layout).")
        if not os.path.isdir(self.split_path):
            splits = sorted(d for d in os.listdir(self.dataset_path)
                            if os.path.isdir(os.path.join(self.dataset_path, d, "")) and not d.startswith("models"))
            raise FileNotFoundError(f"The split folder {self.split_path} does not exist; the dataset has {splits}.")
        if not 0.0 <= float(min_visibility) <= 1.0:
            raise ValueError(f"min_visibility must be in [0, 1] (a visib_fract), got {min_visibility!r}.")
        self.min_visibility = float(min_visibility)

        # === Models and classes ===
        models_info_path = os.path.join(self.model_path, "models_info.json")
        self.models_info = read_bop_models_info(models_info_path)
        selected = sorted(self.models_info) if object_ids is None else [int(i) for i in object_ids]
        unknown = [i for i in selected if i not in self.models_info]
        if unknown or not selected or len(set(selected)) != len(selected):
            raise ValueError(f"object ids {selected} must be distinct ids of {models_info_path}, which lists "
                             f"{sorted(self.models_info)}.")
        self.annotated_object_ids = tuple(selected)
        if symmetric is None:
            self.symmetric_object_ids = frozenset(i for i, m in self.models_info.items() if m.symmetric)
        else:
            self.symmetric_object_ids = frozenset(int(i) for i in symmetric)
        self.class_to_name = {k: f"obj_{i:06d}" for k, i in enumerate(selected)}
        self.class_labels_to_object_ids = dict(enumerate(selected))
        self.class_object_ids = {k: (i,) for k, i in enumerate(selected)}
        needed = set(selected)
        if kwargs.get("loss_model_from") is not None:
            needed.add(int(kwargs["loss_model_from"]))
        self.object_models = {i: self._object_model(i, models_info_path) for i in sorted(needed)}

        # === Scenes and images ===
        available = sorted(int(d) for d in os.listdir(self.split_path) if d.isdigit())
        scenes = available if scene_ids is None else [int(i) for i in scene_ids]
        missing = [i for i in scenes if i not in available]
        if missing or not scenes:
            raise ValueError(f"scene ids {scenes} must be scenes of {self.split_path}, which has {available}.")
        self.targets = None if targets is None else read_targets(targets)
        self.skipped = {}
        self.images = []
        for scene_id in scenes:
            self.images.extend(self._read_scene(scene_id))
        for reason, keys in self.skipped.items():
            warnings.warn(f"{type(self).__name__}: {len(keys)} of {self.split} ({reason}), e.g. (scene, image) "
                          f"{keys[:5]}.", stacklevel=2)
        if not self.images:
            raise ValueError(
                f"No image of {self.split_path} (scenes {scenes}) has an instance of object ids "
                f"{self.annotated_object_ids} at least {self.min_visibility} visible "
                f"(skipped: { {k: len(v) for k, v in self.skipped.items()} })."
            )
        self._missing_masks = False
        super().__init__(**kwargs)

    # === Reading ===
    def _object_model(self, object_id, models_info_path):
        if object_id not in self.models_info:
            raise ValueError(f"loss_model_from={object_id}: {models_info_path} has no entry for object id "
                             f"{object_id}; it lists {sorted(self.models_info)}.")
        eval_path = model_file(os.path.join(self.dataset_path, "models_eval"), object_id)
        path = eval_path if os.path.isfile(eval_path) else model_file(self.model_path, object_id)
        return ObjectModel(object_id, f"obj_{object_id:06d}", self.models_info[object_id].info,
                           read_ply_vertices(path, object_id))

    def _skip(self, reason, key):
        self.skipped.setdefault(reason, []).append(key)

    def _read_scene(self, scene_id):
        """The BopImages of one scene folder with at least one annotated instance."""
        folder = os.path.join(self.split_path, f"{scene_id:06d}")
        scene_gt = read_id_table(os.path.join(folder, "scene_gt.json"), "ground-truth file")
        scene_info = read_id_table(os.path.join(folder, "scene_gt_info.json"), "ground-truth info file")
        cameras = read_scene_camera(os.path.join(folder, "scene_camera.json"))
        image_folder = next((os.path.join(folder, name) for name in IMAGE_FOLDERS
                             if os.path.isdir(os.path.join(folder, name))), None)
        if image_folder is None:
            raise FileNotFoundError(f"The scene {folder} has no image folder ({' or '.join(IMAGE_FOLDERS)}).")
        files = _image_files(image_folder)
        depth_folder = os.path.join(folder, "depth")
        images = []
        for im_id in sorted(scene_gt):
            key = (scene_id, im_id)
            if self.targets is not None and key not in self.targets:
                continue
            if im_id not in files:
                self._skip("no image file", key)
                continue
            if im_id not in cameras:
                self._skip("no scene_camera.json entry", key)
                continue
            entries, infos = scene_gt[im_id], scene_info.get(im_id)
            if infos is None or len(infos) != len(entries):
                self._skip("scene_gt_info.json does not match scene_gt.json", key)
                continue
            image = self._read_image(folder, key, entries, infos)
            if image is None:
                continue
            depth_path = os.path.join(depth_folder, f"{im_id:06d}.png")
            image.image_path = os.path.join(image_folder, files[im_id])
            image.depth_path = depth_path if os.path.isfile(depth_path) else None
            image.camera_matrix = cameras[im_id]["K"]
            image.depth_scale = cameras[im_id]["depth_scale"]
            images.append(image)
        return images

    def _read_image(self, folder, key, entries, infos):
        """The annotated instances of one image as a BopImage (paths and camera filled in later), or None."""
        scene_id, im_id = key
        keep = []
        for gt_id, (entry, info) in enumerate(zip(entries, infos)):
            if int(entry["obj_id"]) not in self.annotated_object_ids:
                continue
            if float(info.get("visib_fract", 0.0)) < self.min_visibility:
                self._skip(f"instances below min_visibility {self.min_visibility}", key + (gt_id,))
                continue
            x, y, w, h = (float(v) for v in info["bbox_visib"])
            if x < 0 or y < 0 or w < 0 or h < 0:  # bop_toolkit writes [-1, -1, -1, -1] when nothing is visible
                self._skip("instances without a visible pixel", key + (gt_id,))
                continue
            keep.append((gt_id, entry, float(info.get("visib_fract", 0.0)), [x, y, x + w, y + h]))
        if not keep:
            self._skip(f"images without an instance of object ids {self.annotated_object_ids} to annotate", key)
            return None
        try:
            rotations = np.asarray([e["cam_R_m2c"] for _, e, _, _ in keep], dtype=np.float64).reshape(-1, 3, 3)
            translations = np.asarray([e["cam_t_m2c"] for _, e, _, _ in keep], dtype=np.float64).reshape(-1, 3)
        except (KeyError, ValueError, TypeError):
            self._skip("malformed scene_gt.json entries", key)
            return None
        return BopImage(
            scene_id=scene_id, im_id=im_id, image_path="", depth_path=None, camera_matrix=np.eye(3), depth_scale=1.0,
            gt_ids=np.array([g for g, _, _, _ in keep], dtype=np.int64),
            object_ids=np.array([int(e["obj_id"]) for _, e, _, _ in keep], dtype=np.int64),
            rotation_matrices=rotations, translations=translations,
            bboxes=np.asarray([b for _, _, _, b in keep], dtype=np.float64).reshape(-1, 4),
            visib_fract=np.array([v for _, _, v, _ in keep], dtype=np.float64),
            mask_paths=[os.path.join(folder, "mask_visib", f"{im_id:06d}_{g:06d}.png") for g, _, _, _ in keep],
        )

    # === BOP ids ===
    def image_key(self, image_index):
        """(scene_id, im_id) of an image: how BOP results name it."""
        image = self.images[image_index]
        return image.scene_id, image.im_id

    def object_id_of_label(self, label):
        """The BOP object id of a class label."""
        return self.class_labels_to_object_ids[int(label)]

    # === Generator loading hooks ===
    def size(self):
        return len(self.images)

    def load_image(self, image_index):
        path = self.images[image_index].image_path
        image = cv2.imread(path, cv2.IMREAD_COLOR)  # gray/ images come back as 3 equal channels
        if image is None:
            raise OSError(f"Cannot read the image {path}.")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def load_depth(self, image_index):
        """(H, W) float32 depth, mm (0: no measurement); OSError when the image has no depth file."""
        image = self.images[image_index]
        depth = None if image.depth_path is None else cv2.imread(image.depth_path, cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise OSError(f"Image {self.image_key(image_index)} of {self.split_path} has no readable depth file.")
        return depth.astype(np.float32) * np.float32(image.depth_scale)

    def reads_masks(self):
        # Only the 6DoF augmentation reads masks; without it, skip reading one file per instance.
        return self.use_6dof_augmentation

    def load_mask(self, image_index):
        """(H, W) mask whose value k + 1 marks the visible pixels of the image's k-th annotated instance.

        uint8, or uint16 with more than 254 instances.
        """
        image = self.images[image_index]
        masks = [read_mask(p) if os.path.isfile(p) else None for p in image.mask_paths]
        shape = next((m.shape for m in masks if m is not None), None) or self.load_image(image_index).shape[:2]
        mask = np.zeros(shape, dtype=np.uint8 if len(masks) < 255 else np.uint16)
        for k, own in enumerate(masks):
            if own is not None:
                mask[own > 0] = k + 1
                continue
            if not self._missing_masks:
                warnings.warn(f"{type(self).__name__}: no mask file {image.mask_paths[k]}; its bbox_visib "
                              "rectangle stands in for the 6DoF augmentation (and for every other missing mask).",
                              stacklevel=2)
                self._missing_masks = True
            x1, y1, x2, y2 = (int(round(v)) for v in image.bboxes[k])
            mask[y1:y2 + 1, x1:x2 + 1] = k + 1
        return mask

    def load_annotations(self, image_index):
        image = self.images[image_index]
        annotations = self.instance_annotations(image.object_ids, image.rotation_matrices, image.translations,
                                                image.bboxes, image.camera_matrix)
        annotations["mask_values"] = np.arange(1, len(image.object_ids) + 1, dtype=np.int64)
        return annotations

    def load_camera_matrix(self, image_index):
        return self.images[image_index].camera_matrix.copy()

    def mask_values(self, annotations):
        return annotations["mask_values"]
