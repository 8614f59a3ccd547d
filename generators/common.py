"""The common data generator: load -> filter -> augment -> preprocess -> targets.

``Generator`` is a sequence of batches (``len``, ``[i]``, ``on_epoch_end``;
``generators.keras_dataset.StepDataset`` hands it to Keras), yielding, per batch,
``([images, camera], targets)``:

* ``images``: (B, S, S, 3) float32, preprocessed as the original (ImageNet
  normalization, longer side resized to S, zero padding bottom/right); with
  ``train_crop`` a (B, C, C, 3) window of that input (``generators.crop``).
* ``camera``: (B, 6) float32 ``[fx, fy, cx, cy, translation_scale_norm, scale]``.
* ``targets``: dict of float32 arrays over the A anchors of the input
  (A = 49104 at S = 512), ``classification``, ``regression`` and
  ``transformation`` (``generators.targets``). The ``transformation`` rows
  hold ``rotation`` (3, axis-angle / pi), ``scale`` (3, only with
  ``scale_targets=True``: instance size / class prior size per axis, so that
  target points = prior points * scale), ``translation`` (3, tx, ty, tz,
  dataset units (mm), camera frame), ``is_symmetric``, ``class_id`` and the
  anchor state: W = 9, or 12 with scale targets
  (``epose.core.outputs.transformation_target_layout`` names the columns).
  Anchors centred outside the network input are ignored (as the original;
  with ``ignore_padding_anchors=True`` also those over the zero padding).

A dataset subclasses ``Generator`` and overrides only its loading hooks:
``size``, ``load_image``, ``load_mask``, ``load_annotations``,
``load_camera_matrix`` and (for multi-object masks) ``mask_values``. Before
calling ``Generator.__init__`` it sets the class tables:

* ``class_to_name``: label -> name;
* ``class_labels_to_object_ids``: label -> dataset object id;
* ``class_object_ids``: label -> tuple of the object ids that make up the
  class (one id, or several for ePose's one-class mode);
* ``object_models``: object id -> ``ObjectModel`` for every object that can
  appear (and the ``loss_model_from`` object);
* ``symmetric_object_ids``: frozenset of symmetric object ids.

Annotations (``load_annotations(i)``) are a dict of per-instance arrays in
original pixels: ``labels`` (N,) int, ``bboxes`` (N, 4) x1 y1 x2 y2,
``rotations`` (N, 5) = axis-angle (3, radians), is_symmetric, class id (the
original's packing), ``translations`` (N, 3) mm, ``translations_x_y_2D``
(N, 2) projected model origin, pixels, ``object_ids`` (N,), ``sizes`` (N, 3)
instance cube size, mm, and ``scales`` (N, 3) = sizes / class prior size.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from epose.core.anchors import DEFAULT_ANCHOR_PARAMETERS, anchors_for_shape
from epose.core.geometry import matrix_to_axis_angle
from epose.core.meshes import ModelInfo, sample_points
from epose.core.outputs import NUM_ROTATION_PARAMETERS, transformation_target_width
from epose.core.preprocessing import camera_parameters, input_size_for_phi
from epose.core.preprocessing import preprocess_image as _preprocess_image
from generators import augmentation, crop
from generators.targets import anchor_targets, transformation_targets

POINT_SOURCES = ("mesh", "cube")
ANNOTATION_KEYS = ("labels", "bboxes", "rotations", "translations", "translations_x_y_2D")


@dataclasses.dataclass(frozen=True)
class ObjectModel:
    """One object's 3D model.

    Attributes:
        object_id: int. Dataset object id.
        name: str.
        info: ModelInfo. Diameter and bounding cube, mm.
        points: (N, 3) float32 mesh vertices, mm, or None (no mesh loaded).
    """

    object_id: int
    name: str
    info: ModelInfo
    points: np.ndarray | None = None

    @property
    def cube(self):
        return self.info.cube


def empty_annotations():
    """Annotations of an image with no object (all arrays with N = 0)."""
    return {
        "labels": np.zeros((0,), dtype=np.int64),
        "bboxes": np.zeros((0, 4)),
        "rotations": np.zeros((0, NUM_ROTATION_PARAMETERS + 2)),
        "translations": np.zeros((0, 3)),
        "translations_x_y_2D": np.zeros((0, 2)),
        "object_ids": np.zeros((0,), dtype=np.int64),
        "sizes": np.zeros((0, 3)),
        "scales": np.zeros((0, 3)),
    }


def select_instances(annotations, keep):
    """The annotations of the instances where ``keep`` (N,) bool is True."""
    keep = np.asarray(keep, dtype=bool)
    return {key: np.asarray(value)[keep] for key, value in annotations.items()}


class Generator:
    """Base generator of EfficientPose / ePose training batches.

    Args:
        phi: int. Scaling coefficient 0..6; selects the input size S.
        image_size: int or None. Overrides S (a multiple of 128).
        batch_size: int >= 1.
        shuffle: bool. Shuffle the image order every epoch (seeded).
        seed: int or None. Seed of the shuffling and augmentation; None draws
            one (kept in ``self.seed``). Batch ``i`` of epoch ``e`` is a pure
            function of (seed, e, i), also across workers.
        use_6dof_augmentation: bool. In-plane rotation and scale with poses.
        use_color_augmentation: bool. RandAugment colour operations.
        chance_no_augmentation: float. Probability that an image is left as is.
        rotation_range: (min, max) in-plane rotation, degrees.
        scale_range: (min, max) 6DoF zoom factor.
        color_num_ops: (min, max) colour operations per image.
        color_magnitude: (min, max) colour magnitude (0-30 scale).
        view_correction: bool. 6DoF zoom moves objects along their ray and
            turns them with it (exact views); False: the original's tz / scale.
        translation_scale_norm: float. Divisor of translations for the
            network (1000 for mm data).
        points: ``"mesh"`` (num_points mesh vertices, the original) or
            ``"cube"`` (the 8 corners of the bounding cube, ePose).
        num_points: int. Loss points per class with ``points="mesh"``.
        loss_model_from: int or None. Object id whose mesh / cube every class
            uses for the loss and as its prior (the paper's swap experiment).
        scale_targets: bool. Add the 3 scale targets to ``transformation``.
        ignore_padding_anchors: bool. Also ignore anchors centred over the
            zero padding of the input.
        train_crop: int or None. The network input is a ``train_crop`` square
            window of the image at the ``image_size`` scale (a multiple of 128,
            below ``image_size``; ``generators.crop``), drawn per image from the
            batch's seed; the anchors and targets are the window's. None: the
            whole ``image_size`` input.
    """

    def __init__(
        self,
        *,
        phi=0,
        image_size=None,
        batch_size=1,
        shuffle=True,
        seed=None,
        use_6dof_augmentation=False,
        use_color_augmentation=False,
        chance_no_augmentation=0.02,
        rotation_range=(0.0, 360.0),
        scale_range=(0.7, 1.3),
        color_num_ops=(1, 3),
        color_magnitude=(1, 14),
        view_correction=True,
        translation_scale_norm=1000.0,
        points="mesh",
        num_points=500,
        loss_model_from=None,
        scale_targets=False,
        ignore_padding_anchors=False,
        train_crop=None,
    ):
        # === Argument checks ===
        if image_size is not None and (not isinstance(image_size, int) or image_size < 128 or image_size % 128):
            raise ValueError(f"image_size must be a positive multiple of 128 (e.g. 256, 512), got {image_size!r}.")
        if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}.")
        if points not in POINT_SOURCES:
            raise ValueError(f"points must be one of {POINT_SOURCES}, got {points!r}.")
        if not isinstance(num_points, int) or num_points < 1:
            raise ValueError(f"num_points must be an integer >= 1, got {num_points!r}.")
        if not 0.0 <= chance_no_augmentation <= 1.0:
            raise ValueError(f"chance_no_augmentation must be in [0, 1], got {chance_no_augmentation!r}.")
        if not (0 < scale_range[0] <= scale_range[1]):
            raise ValueError(f"scale_range must be (min, max) with 0 < min <= max, got {scale_range!r}.")
        if rotation_range[0] > rotation_range[1]:
            raise ValueError(f"rotation_range must be (min, max) with min <= max, got {rotation_range!r}.")
        if translation_scale_norm <= 0:
            raise ValueError(f"translation_scale_norm must be > 0, got {translation_scale_norm!r}.")
        for name in ("class_to_name", "class_labels_to_object_ids", "class_object_ids", "object_models"):
            if not hasattr(self, name):
                raise TypeError(f"{type(self).__name__} must set self.{name} before calling Generator.__init__.")

        self.phi = phi
        self.image_size = image_size or input_size_for_phi(phi)
        self.batch_size = batch_size
        self.shuffle = bool(shuffle)
        self.seed = int(np.random.SeedSequence().entropy % (2**63)) if seed is None else int(seed)
        self.use_6dof_augmentation = bool(use_6dof_augmentation)
        self.use_color_augmentation = bool(use_color_augmentation)
        self.chance_no_augmentation = float(chance_no_augmentation)
        self.rotation_range = (float(rotation_range[0]), float(rotation_range[1]))
        self.scale_range = (float(scale_range[0]), float(scale_range[1]))
        self.view_correction = bool(view_correction)
        self.color_augmenter = (
            augmentation.RandAugmentColor(color_num_ops, color_magnitude) if self.use_color_augmentation else None
        )
        self.translation_scale_norm = float(translation_scale_norm)
        self.points = points
        self.num_points = num_points if points == "mesh" else 8
        self.loss_model_from = None if loss_model_from is None else int(loss_model_from)
        self.scale_targets = bool(scale_targets)
        self.ignore_padding_anchors = bool(ignore_padding_anchors)
        crop.check_train_crop(train_crop, self.image_size)
        self.train_crop = None if train_crop is None else int(train_crop)
        if not hasattr(self, "symmetric_object_ids"):
            self.symmetric_object_ids = frozenset()

        # === Anchors ===
        self.anchor_parameters = DEFAULT_ANCHOR_PARAMETERS
        self.anchors, self.translation_anchors = anchors_for_shape(
            (self.input_size, self.input_size), anchor_params=self.anchor_parameters
        )

        # === Classes: priors, loss points, evaluation models ===
        self._build_class_tables()

        # === Order ===
        self._epoch = 0
        self._order = self.epoch_order(0)
        # Images (index -> why) that could not be read when a batch needed them; each is
        # replaced in its batches by the next readable image (load_readable_group).
        self.unreadable = {}

    # === Class tables ===
    def _build_class_tables(self):
        if self.loss_model_from is not None and self.loss_model_from not in self.object_models:
            raise ValueError(
                f"loss_model_from={self.loss_model_from} is not an object of this dataset's models; "
                f"available object ids: {sorted(self.object_models)}."
            )
        self.class_to_model_3d_points, self.class_to_model_3d_bboxes = {}, {}
        self.class_to_model_3d_diameters, self.class_to_symmetric = {}, {}
        priors, loss_points = [], []
        for label in range(self.num_classes()):
            models = [self.object_models[i] for i in self.class_object_ids[label]]
            if len(models) == 1:
                cube, diameter, mesh = models[0].cube, models[0].info.diameter, models[0].points
            else:  # ePose class prior: the average cube of the class's objects
                cube = np.mean([m.cube for m in models], axis=0)
                diameter = float(np.mean([m.info.diameter for m in models]))
                mesh = cube
            self.class_to_model_3d_points[label] = np.asarray(mesh if mesh is not None else cube, dtype=np.float32)
            self.class_to_model_3d_bboxes[label] = cube
            self.class_to_model_3d_diameters[label] = diameter
            self.class_to_symmetric[label] = all(m.object_id in self.symmetric_object_ids for m in models)

            source = self.object_models[self.loss_model_from] if self.loss_model_from is not None else None
            if source is not None:
                prior_cube, prior_mesh = source.cube, source.points
            else:
                prior_cube, prior_mesh = cube, (mesh if len(models) == 1 else None)
            priors.append(prior_cube.max(axis=0) - prior_cube.min(axis=0))
            if self.points == "cube":
                loss_points.append(prior_cube.astype(np.float32))
            else:
                if prior_mesh is None:
                    why = (f"joins objects {self.class_object_ids[label]}" if len(models) > 1
                           else f"has no mesh loaded (object {models[0].object_id})")
                    raise ValueError(
                        f"points='mesh' needs one mesh per class, but class {label} "
                        f"({self.class_to_name[label]}) {why}; "
                        "use points='cube' (the class-average cube) or loss_model_from=OBJECT_ID."
                    )
                loss_points.append(sample_points(prior_mesh, self.num_points))
        self.class_priors = np.asarray(priors, dtype=np.float64)
        self.all_3d_model_points_array_for_loss = np.stack(loss_points).astype(np.float32)
        self.object_ids_to_class_labels = {
            object_id: label for label, ids in self.class_object_ids.items() for object_id in ids
        }
        # The original's set of symmetric names and ids (the evaluation looks ids up in it).
        self.symmetric_objects = frozenset(self.symmetric_object_ids) | frozenset(
            self.object_models[i].name for i in self.symmetric_object_ids if i in self.object_models
        )

    def instance_annotations(self, object_ids, rotation_matrices, translations, bboxes, camera_matrix):
        """Builds an annotation dict from per-instance ground truth.

        Args:
            object_ids: (N,) dataset object ids.
            rotation_matrices: (N, 3, 3) model -> camera rotations.
            translations: (N, 3) mm.
            bboxes: (N, 4) x1 y1 x2 y2, original pixels.
            camera_matrix: (3, 3) intrinsics.
        Returns:
            dict with the keys of the module doc.
        """
        num = len(object_ids)
        annotations = empty_annotations()
        if num == 0:
            return annotations
        object_ids = np.asarray(object_ids, dtype=np.int64)
        labels = np.array([self.object_ids_to_class_labels[i] for i in object_ids], dtype=np.int64)
        rotations = np.zeros((num, NUM_ROTATION_PARAMETERS + 2))
        rotations[:, :3] = matrix_to_axis_angle(np.asarray(rotation_matrices, dtype=np.float64).reshape(num, 3, 3))
        rotations[:, 3] = [float(i in self.symmetric_object_ids) for i in object_ids]
        rotations[:, 4] = labels
        translations = np.asarray(translations, dtype=np.float64).reshape(num, 3)
        centres = translations @ np.asarray(camera_matrix, dtype=np.float64).T
        sizes = np.stack([self.object_models[i].info.size for i in object_ids])
        annotations.update(
            labels=labels,
            bboxes=np.asarray(bboxes, dtype=np.float64).reshape(num, 4),
            rotations=rotations,
            translations=translations,
            translations_x_y_2D=centres[:, :2] / centres[:, 2:3],
            object_ids=object_ids,
            sizes=sizes,
            scales=sizes / self.class_priors[labels],
        )
        return annotations

    # === Order and the sequence protocol ===
    def epoch_order(self, epoch):
        """Image order of pass ``epoch`` over the data (shuffled with the seed when ``shuffle``)."""
        order = np.arange(self.size())
        if self.shuffle:
            np.random.default_rng((self.seed, 0, epoch)).shuffle(order)
        return order

    def __len__(self):
        """Number of batches per epoch (the last one wraps around to stay full)."""
        return math.ceil(self.size() / self.batch_size)

    def batch_group(self, order, index):
        """Image indices of batch ``index`` of a pass with image ``order`` (wrapping around)."""
        start = (index % len(self)) * self.batch_size
        return [int(order[k % self.size()]) for k in range(start, start + self.batch_size)]

    def augmentation_rng(self, epoch, index, part=None):
        """The random generator of batch ``index`` of pass ``epoch``: the same in any worker.

        ``part``: which slice of the batch a replica loads (None: the whole batch); each slice
        draws its own augmentations.
        """
        key = (self.seed, 1, epoch, index % len(self))
        return np.random.default_rng(key if part is None else key + (int(part),))

    def batch_indices(self, index):
        """Image indices of batch ``index`` in the current epoch."""
        return self.batch_group(self._order, index)

    def batch_rng(self, index):
        """The random generator of batch ``index`` in the current epoch."""
        return self.augmentation_rng(self._epoch, index)

    def __getitem__(self, index):
        inputs, targets = self.compute_inputs_targets(self.batch_indices(index), rng=self.batch_rng(index))
        # A tuple: Keras 3 turns a dataset into tf.data and rejects a list of inputs.
        return tuple(inputs), targets

    def on_epoch_end(self):
        """Advances the epoch: a new (seeded) order and new augmentations."""
        self._epoch += 1
        self._order = self.epoch_order(self._epoch)

    # === Template ===
    def compute_inputs_targets(self, group, debug=False, rng=None):
        """Inputs and targets of the images ``group`` (a list of indices).

        Returns:
            ``(inputs, targets)``, or with ``debug=True`` ``(inputs, targets,
            annotations_group)`` (annotations in network-input pixels).
        """
        image_group, annotations_group = self._prepared_group(group, rng, window=True)
        inputs = self.compute_inputs(image_group, annotations_group)
        targets = self.compute_targets(image_group, annotations_group)
        if debug:
            return inputs, targets, annotations_group
        return inputs, targets

    def whole_image_inputs(self, index, data_pass=None):
        """Inputs of batch ``index`` of pass ``data_pass`` over the data as whole images at ``image_size``.

        With ``train_crop`` these are the images that the batch's windows are
        cut from, with the same augmentation (the window is drawn after it);
        without, the batch's own inputs. They hold no targets, since the
        anchors are those of ``input_size``. The BatchNorm statistics of the
        model evaluated at ``image_size`` are taken on them.

        Args:
            index: int. Batch of the pass (wrapping around).
            data_pass: int or None. The pass's order and augmentation
                (``epoch_order``, ``augmentation_rng``); None: the current epoch's.

        Returns:
            ``(image (B, S, S, 3) float32, camera (B, 6) float32)``, S = ``image_size``.
        """
        if data_pass is None:
            group, rng = self.batch_indices(index), self.batch_rng(index)
        else:
            group, rng = self.batch_group(self.epoch_order(data_pass), index), self.augmentation_rng(data_pass, index)
        return tuple(self.compute_inputs(*self._prepared_group(group, rng, window=False)))

    def _prepared_group(self, group, rng, window):
        """(images, annotations) of the images ``group``, augmented with ``rng`` (None: unseeded) and
        preprocessed; with ``window`` False never cut to ``train_crop``."""
        rng = rng if rng is not None else np.random.default_rng()
        image_group, mask_group, group = self.load_readable_group(group)
        annotations_group = self.load_annotations_group(group)
        camera_matrix_group = self.load_camera_matrix_group(group)
        image_group, annotations_group = self.filter_annotations(image_group, annotations_group, group)
        image_group, annotations_group = self.random_transform_group(
            image_group, annotations_group, mask_group, camera_matrix_group, rng
        )
        return self.preprocess_group(image_group, annotations_group, camera_matrix_group, rng, window=window)

    def load_readable_group(self, group):
        """Images and masks of ``group``, each unreadable one replaced by the next readable image.

        A file that cannot be read (``OSError`` from ``load_image`` or
        ``load_mask``: damaged, truncated, removed since the generator was
        built) is skipped with one warning, recorded in ``self.unreadable``
        and never tried again, so a damaged file costs one image, not the
        run. Raises ``OSError`` only when no image of the split can be read.

        Returns:
            (images, masks, group): lists of the images and masks, and the
            indices actually used (``group`` with the replacements).
        """
        loaded = [self._next_readable(int(index)) for index in group]
        return [entry[1] for entry in loaded], [entry[2] for entry in loaded], [entry[0] for entry in loaded]

    def _next_readable(self, index):
        """(index used, image, mask or None) of the first readable image from ``index`` on, wrapping around."""
        size = self.size()
        for candidate in ((index + step) % size for step in range(size)):
            if candidate in self.unreadable:
                continue
            try:
                return candidate, self.load_image(candidate), self.load_mask(candidate) if self.reads_masks() else None
            except OSError as error:
                self.unreadable[candidate] = str(error)
                warnings.warn(f"{type(self).__name__}: skipped image {candidate}: {error} "
                              f"({len(self.unreadable)} of {size} images skipped so far; the next readable "
                              "image takes its place in its batches).", stacklevel=3)
        raise OSError(f"{type(self).__name__}: none of the {size} images can be read "
                      f"(e.g. {next(iter(self.unreadable.values()))}).")

    def reads_masks(self):
        """Whether a batch needs the masks (``load_mask``); a subclass may skip them (None)."""
        return True

    def load_camera_matrix_group(self, group):
        return [self.load_camera_matrix(i) for i in group]

    def load_annotations_group(self, group):
        annotations_group = [self.load_annotations(i) for i in group]
        for i, annotations in zip(group, annotations_group):
            missing = [key for key in ANNOTATION_KEYS if key not in annotations]
            if missing:
                raise KeyError(f"load_annotations({i}) of {type(self).__name__} lacks the keys {missing}.")
        return annotations_group

    def filter_annotations(self, image_group, annotations_group, group):
        """Drops (with a warning) boxes that are empty or outside their image."""
        for n, (image, annotations) in enumerate(zip(image_group, annotations_group)):
            boxes = annotations["bboxes"]
            height, width = image.shape[:2]
            invalid = (
                (boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1])
                | (boxes[:, 0] < 0) | (boxes[:, 1] < 0)
                | (boxes[:, 2] > width) | (boxes[:, 3] > height)
                | ~np.all(np.isfinite(annotations["translations"]), axis=1)
            )
            if invalid.any():
                warnings.warn(
                    f"{type(self).__name__}: image {group[n]} (shape {image.shape}) has invalid boxes "
                    f"{boxes[invalid].tolist()}; dropped.",
                    stacklevel=2,
                )
                annotations_group[n] = select_instances(annotations, ~invalid)
        return image_group, annotations_group

    def random_transform_group(self, image_group, annotations_group, mask_group, camera_matrix_group, rng=None):
        rng = rng if rng is not None else np.random.default_rng()
        for n in range(len(image_group)):
            image_group[n], annotations_group[n] = self.random_transform_group_entry(
                image_group[n], annotations_group[n], mask_group[n], camera_matrix_group[n], rng
            )
        return image_group, annotations_group

    def random_transform_group_entry(self, image, annotations, mask, camera_matrix, rng=None):
        """Colour then 6DoF augmentation of one image (skipped with ``chance_no_augmentation``).

        Args:
            image: (H, W, 3) uint8 RGB. mask: (H, W) uint8. camera_matrix: (3, 3).
            rng: numpy Generator (None: unseeded).
        Returns:
            (image, annotations), annotations in original pixels.
        """
        rng = rng if rng is not None else np.random.default_rng()
        if rng.random() < self.chance_no_augmentation:
            return image, annotations
        if self.color_augmenter is not None:
            image = self.color_augmenter(image, rng)
        if self.use_6dof_augmentation and len(annotations["labels"]):
            image, annotations = self.augment_6DoF_image_and_annotations(image, annotations, mask, camera_matrix, rng)
        return image, annotations

    def augment_6DoF_image_and_annotations(self, image, annotations, mask, camera_matrix, rng):
        """6DoF augmentation; objects that leave the image are dropped.

        When no object would be left, the image and annotations are returned
        unchanged (as the original).
        """
        angle = rng.uniform(*self.rotation_range)
        scale = rng.uniform(*self.scale_range)
        result = augmentation.augment_6dof(
            image, mask, annotations["rotations"][:, :3], annotations["translations"],
            self.mask_values(annotations), camera_matrix, angle, scale, view_correction=self.view_correction,
        )
        if result is None:
            return image, annotations
        annotations = dict(annotations)
        annotations["rotations"] = annotations["rotations"].copy()
        annotations["rotations"][:, :3] = result["rotations"]
        for key in ("translations", "bboxes", "translations_x_y_2D"):
            annotations[key] = result[key]
        return result["image"], select_instances(annotations, result["valid"])

    def mask_values(self, annotations):
        """(N,) grey value of each instance in the mask, or None (any non-zero pixel)."""
        return None

    def preprocess_group(self, image_group, annotations_group, camera_matrix_group, rng=None, window=True):
        for n in range(len(image_group)):
            image_group[n], annotations_group[n] = self.preprocess_group_entry(
                image_group[n], annotations_group[n], camera_matrix_group[n], rng, window=window
            )
        return image_group, annotations_group

    def preprocess_group_entry(self, image, annotations, camera_matrix, rng=None, window=True):
        """Resizes the image (and with ``train_crop`` and ``window`` cuts its window); boxes and 2D centres
        to network-input pixels.

        Adds ``transformation_targets`` (N, W - 1), ``camera_parameters`` (6,)
        and ``valid_extent`` (height, width of the resized image in the
        input, pixels). ``rotations`` stay in radians (the targets hold
        rotation / pi). ``rng`` draws the window (None: unseeded).
        """
        height, width = image.shape[:2]
        image, scale = self.preprocess_image(image)
        annotations = dict(annotations)
        annotations["bboxes"] = annotations["bboxes"] * scale
        annotations["translations_x_y_2D"] = annotations["translations_x_y_2D"] * scale
        content = (int(height * scale + 0.5), int(width * scale + 0.5))
        if self.train_crop is not None and window:
            rng = rng if rng is not None else np.random.default_rng()
            offset = crop.crop_window(annotations["bboxes"], content, self.train_crop, rng)
            image = crop.crop_image(image, offset, self.train_crop)
            annotations, keep = crop.crop_annotations(annotations, offset, self.train_crop)
            annotations = select_instances(annotations, keep)
            camera_matrix = crop.shift_camera(camera_matrix, offset, scale)
            content = tuple(int(np.clip(side - start, 0, self.train_crop))
                            for side, start in zip(content, offset[::-1]))
        annotations["transformation_targets"] = transformation_targets(annotations, self.scale_targets)
        annotations["camera_parameters"] = self.get_camera_parameter_input(
            camera_matrix, scale, self.translation_scale_norm
        )
        side = self.input_size if window else self.image_size
        annotations["valid_extent"] = content if self.ignore_padding_anchors else (side, side)
        return image, annotations

    def compute_inputs(self, image_group, annotations_group):
        images = np.stack(image_group).astype(np.float32)
        camera = np.stack([a["camera_parameters"] for a in annotations_group]).astype(np.float32)
        return [images, camera]

    def compute_targets(self, image_group, annotations_group):
        return anchor_targets(
            self.anchors,
            annotations_group,
            num_classes=self.num_classes(),
            transformation_width=self.transformation_width,
            valid_extents=[a["valid_extent"] for a in annotations_group],
        )

    # === Layout ===
    @property
    def input_size(self):
        """Side of the network input of this generator's batches, pixels: ``train_crop``, else ``image_size``."""
        return self.train_crop or self.image_size

    @property
    def transformation_width(self):
        """W: columns of the ``transformation`` target, anchor state included."""
        return transformation_target_width(self.scale_targets)

    # === The original's public API ===
    def preprocess_image(self, image):
        """(S, S, 3) float32 network input and the resize factor of an RGB image."""
        return _preprocess_image(image, self.phi, self.image_size)

    def get_camera_parameter_input(self, camera_matrix, image_scale, translation_scale_norm):
        """(6,) float32 ``[fx, fy, cx, cy, translation_scale_norm, image_scale]``."""
        return camera_parameters(camera_matrix, image_scale, translation_scale_norm)

    def get_translation_scale_norm(self):
        return self.translation_scale_norm

    def get_all_3d_model_points_array_for_loss(self):
        """(C, P, 3) float32 loss points per class, mm (P = num_points, or 8 for cubes)."""
        return self.all_3d_model_points_array_for_loss

    def get_class_priors(self):
        """(C, 3) float64 prior cube size per class, mm (scale targets divide by it)."""
        return self.class_priors

    def get_models_3d_points_dict(self):
        """label -> (N, 3) float32 model points for evaluation, mm.

        The object's mesh; for a class made of several objects, its average cube.
        """
        return self.class_to_model_3d_points

    def get_objects_diameter_dict(self):
        """label -> model diameter, mm (class average for joined classes)."""
        return self.class_to_model_3d_diameters

    def get_bbox_3d_dict(self):
        """label -> (8, 3) bounding cube corners, mm, in ``geometry.CUBE_SIGNS`` order."""
        return self.class_to_model_3d_bboxes

    def is_symmetric_object(self, name_or_object_id):
        """Whether an object (dataset id or name) is symmetric."""
        return name_or_object_id in self.symmetric_objects

    def num_classes(self):
        return len(self.class_to_name)

    def has_label(self, label):
        return label in self.class_to_name

    def label_to_name(self, label):
        return self.class_to_name[label]

    # === Loading hooks (datasets override these) ===
    def size(self):
        raise NotImplementedError(f"{type(self).__name__} must implement size().")

    def load_image(self, image_index):
        """(H, W, 3) uint8 RGB image."""
        raise NotImplementedError(f"{type(self).__name__} must implement load_image().")

    def load_mask(self, image_index):
        """(H, W) uint8 mask."""
        raise NotImplementedError(f"{type(self).__name__} must implement load_mask().")

    def load_annotations(self, image_index):
        """Annotation dict (module doc), a copy the pipeline may change."""
        raise NotImplementedError(f"{type(self).__name__} must implement load_annotations().")

    def load_camera_matrix(self, image_index):
        """(3, 3) float64 intrinsics, pixels."""
        raise NotImplementedError(f"{type(self).__name__} must implement load_camera_matrix().")

