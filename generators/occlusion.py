"""Occlusion (Linemod-Occluded) as a training generator.

Occlusion is Linemod's benchvise scene ``data/02`` with 8 more annotated
objects (ape 1, can 5, cat 6, driller 8, duck 9, eggbox 10, glue 11,
holepuncher 12). It adds to the Linemod layout::

    DATASET/data/02/merged_masks/0000.png       one grey value per object
    DATASET/data/02/valid_poses/<name>/*.txt    last line: an image id where
                                                <name>'s pose is valid

As the original, only the instances listed in ``valid_poses`` are annotated
(Occlusion annotates every object in every image, visible or not) and each
instance's 2D box comes from its grey value in ``merged_masks``. Images with
no valid instance stay in the set as background images.

``one_class=True`` is ePose's "Occlusion 1-class": all objects are one class
whose prior is their average bounding cube (and average diameter); each
instance keeps its own size in ``sizes`` / ``scales`` and its own symmetric
flag.
"""

from __future__ import annotations

import os

from epose.core import datasets
from generators.linemod import LinemodFormatGenerator


def read_valid_poses(valid_poses_path, object_ids):
    """object id -> frozenset of image ids whose pose of the object is valid.

    Args:
        valid_poses_path: str. ``data/02/valid_poses``.
        object_ids: the objects to read (folders named by object name).
    """
    valid = {}
    for object_id in object_ids:
        folder = os.path.join(valid_poses_path, datasets.object_name(object_id))
        if not os.path.isdir(folder):
            raise FileNotFoundError(
                f"The valid-poses folder {folder} of object id {object_id} does not exist "
                "(Occlusion needs data/02/valid_poses/<name>/*.txt, e.g. from HybridPose)."
            )
        ids = set()
        for name in sorted(os.listdir(folder)):
            if not name.endswith(".txt"):
                continue
            path = os.path.join(folder, name)
            with open(path, encoding="utf-8") as handle:
                lines = [line.strip() for line in handle if line.strip()]
            try:
                ids.add(int(lines[-1]))
            except (IndexError, ValueError) as error:
                raise ValueError(
                    f"{path} (object id {object_id}) must end with an integer image id: {error}"
                ) from error
        valid[object_id] = frozenset(ids)
    return valid


class OcclusionGenerator(LinemodFormatGenerator):
    """The Occlusion objects in Linemod's scene 02.

    Args:
        dataset_path: str. Linemod_preprocessed root.
        train: bool. ``train.txt`` or ``test.txt`` of ``data/02``.
        one_class: bool. All objects one class with the class-average cube as
            prior (ePose); use with ``points="cube"``.
        object_ids: the Occlusion objects to annotate (default all 8, in
            class order); e.g. without 10 and 11 for ePose's "no symmetric".
        symmetric: None (default: the dataset's own symmetric objects, as a
            synthetic dataset lists them, else ``"bop"``: ids 10, 11),
            ``"bop"``, ``"efficientpose"`` or an iterable of symmetric object ids.
        **kwargs: the ``Generator`` arguments.
    """

    dataset_name = "occlusion"
    mask_folder = "merged_masks"
    requires_instance = False

    def __init__(self, dataset_path, train=True, one_class=False, object_ids=datasets.OCCLUSION_OBJECT_IDS,
                 symmetric=None, **kwargs):
        object_ids = tuple(int(i) for i in object_ids)
        unknown = [i for i in object_ids if i not in datasets.OCCLUSION_MASK_VALUES]
        if unknown or not object_ids:
            raise ValueError(
                f"object_ids must be a non-empty subset of the Occlusion objects "
                f"{datasets.OCCLUSION_OBJECT_IDS}, got {object_ids!r}."
            )
        self.one_class = bool(one_class)
        self.symmetric_object_ids = None if symmetric is None else datasets.symmetric_object_ids("occlusion",
                                                                                                   symmetric)
        if self.one_class:
            self.class_to_name = {0: "object"}
            self.class_labels_to_object_ids = {0: 0}
            self.class_object_ids = {0: object_ids}
        else:
            self.class_to_name = {k: datasets.object_name(i) for k, i in enumerate(object_ids)}
            self.class_labels_to_object_ids = dict(enumerate(object_ids))
            self.class_object_ids = {k: (i,) for k, i in enumerate(object_ids)}
        self.name_to_mask_value = {datasets.object_name(i): datasets.OCCLUSION_MASK_VALUES[i] for i in object_ids}
        scene_path = os.path.join(os.fspath(dataset_path), "data", f"{datasets.OCCLUSION_SCENE_ID:02d}")
        self.valid_annotations_path = os.path.join(scene_path, "valid_poses")
        if os.path.isdir(scene_path):
            self.class_to_valid_examples = read_valid_poses(self.valid_annotations_path, object_ids)
        super().__init__(dataset_path, datasets.OCCLUSION_SCENE_ID, object_ids, train=train, **kwargs)

    def select_ground_truth(self, image_id, entries):
        return [
            e for e in entries
            if int(e["obj_id"]) in self.annotated_object_ids
            and image_id in self.class_to_valid_examples[int(e["obj_id"])]
        ]

    def mask_value_of(self, object_id):
        return datasets.OCCLUSION_MASK_VALUES[object_id]
