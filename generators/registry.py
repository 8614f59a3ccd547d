"""The datasets the command lines know: one ``DatasetEntry`` each, in ``DATASETS``.

An entry holds everything that differs between datasets: the subcommand's
arguments, the generator it builds, the dataset folder (and the built-in
default where there is one), the default loss points and the run-folder
name. ``train.py``, ``evaluate.py`` and ``debug.py`` use the same entries;
adding a dataset is adding one entry here.

The arguments of a subcommand (``args``) are argparse results:
``args.dataset_type`` names the entry, the entry's own arguments (path,
``--object-id``, splits, ...) sit beside it, and ``args.one_class`` (a
top-level option of the scripts) is read where present. Generator options
(phi, batch size, loss points, augmentation, ...) are passed as keywords.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from typing import Callable

from generators import bop
from generators.default_data import default_linemod_path
from generators.kitti import KittiGenerator
from generators.linemod import LinemodGenerator
from generators.nuscenes import BOX_VISIBILITY_LEVELS, NuScenesGenerator
from generators.occlusion import OcclusionGenerator

# The original's object when none is given: the driller; the built-in synthetic dataset has it too.
DEFAULT_LINEMOD_OBJECT_ID = 8
SPLITS = ("train", "test")


class DatasetError(ValueError):
    """A dataset that cannot be read as the arguments name it (missing folder, unknown object id, ...)."""


@dataclasses.dataclass(frozen=True)
class DatasetEntry:
    """One dataset of the command lines.

    Attributes:
        name: the subcommand, also ``args.dataset_type``.
        help: one line for the subcommand list.
        usage: how the subcommand is written, for messages (``"linemod [PATH]"``).
        path_dest: the ``args`` attribute of the dataset folder.
        add_arguments: ``(subparser) -> None``; adds the subcommand's arguments.
        build: ``(path, args, train, **options) -> Generator``; ``train`` picks
            the training split (else the test / validation split).
        default_path: ``() -> path`` of the built-in dataset used when no folder
            is given (rendered on first use), or None when the folder is required.
        has_meshes: whether the objects have meshes; without, the loss points
            are always the 8 cube corners.
        single_object: one object per run (its run folder and evaluation
            images are named after it; the best checkpoint follows ADD, or
            ADD-S for a symmetric object).
        one_class: whether ``--one-class`` (all objects one class) applies.
        kitti_ap: whether evaluation also reports the KITTI devkit's 3D AP|R40.
        bop_results: whether evaluation can write a BOP results CSV (``--bop-csv``).
        nuscenes_submission: whether evaluation can write the nuScenes
            detection submission JSON (``evaluate.py --submission``).
        defaults: ``{args attribute: value}`` filled in by ``fill_defaults``
            where the command line left None.
    """

    name: str
    help: str
    usage: str
    path_dest: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    build: Callable[..., object]
    default_path: Callable[[], os.PathLike] | None = None
    has_meshes: bool = True
    single_object: bool = False
    one_class: bool = False
    kitti_ap: bool = False
    bop_results: bool = False
    nuscenes_submission: bool = False
    defaults: dict = dataclasses.field(default_factory=dict)

    def dataset_path(self, args):
        """The dataset folder given on the command line, or None (then the built-in one, if any)."""
        return getattr(args, self.path_dest, None)

    def default_loss_points(self, args) -> str:
        """``"mesh"`` (mesh samples, the original) or ``"cube"`` (the 8 cube corners, ePose).

        Cube corners where there is no mesh, and for ``--one-class``, whose
        class prior is the average cube of its objects.
        """
        if not self.has_meshes or (self.one_class and getattr(args, "one_class", False)):
            return "cube"
        return "mesh"

    def run_name(self, args) -> str:
        """Sub-folder of ``--snapshot-path`` for a run, as the original: ``object_NN`` or the dataset name."""
        if self.single_object:
            return f"object_{args.object_id}"
        return self.name


# === Subcommand arguments ===


def _linemod_arguments(parser):
    parser.add_argument("linemod_path", nargs="?", default=None,
                        help="Linemod_preprocessed root; omitted: the built-in synthetic dataset")
    parser.add_argument("--object-id", type=int, default=None,
                        help=f"Linemod object to train on (default {DEFAULT_LINEMOD_OBJECT_ID}, the driller)")


def _occlusion_arguments(parser):
    parser.add_argument("occlusion_path", help="Linemod_preprocessed root with data/02/merged_masks, valid_poses")
    parser.add_argument("--object-ids", type=int, nargs="+", default=None, metavar="ID",
                        help="the objects annotated (default all eight: 1 5 6 8 9 10 11 12); the others are "
                             "background")


def _nuscenes_arguments(parser):
    parser.add_argument("nuscenes_path", metavar="DATAROOT", help="folder with v1.0-*/ tables and samples/")
    parser.add_argument("--version", default="v1.0-mini", help="table folder (default v1.0-mini)")
    parser.add_argument("--train-split", default="mini_train", help="training split (default mini_train)")
    parser.add_argument("--val-split", default="mini_val", help="evaluation split (default mini_val)")
    parser.add_argument("--cameras", nargs="+", default=["CAM_FRONT"], help="camera channels (default CAM_FRONT)")
    parser.add_argument("--classes", nargs="+", default=None, help="detection classes (default all 10)")
    parser.add_argument("--min-visibility", default="2", help="lowest visibility token 1..4 kept (default 2)")
    parser.add_argument("--box-visibility", default="any", choices=BOX_VISIBILITY_LEVELS,
                        help="in-image rule: the devkit's any (default: a corner seen) / all (every corner) / "
                             "none (no test), or area (half the projected box inside the image)")


def _kitti_arguments(parser):
    parser.add_argument("kitti_path", metavar="ROOT", help="KITTI object root (training/, ImageSets/)")
    parser.add_argument("--train-split", default="train", help="ImageSets split for training (default train)")
    parser.add_argument("--val-split", default="val", help="ImageSets split for evaluation (default val)")
    parser.add_argument("--classes", nargs="+", default=None, help="KITTI types (default Car Pedestrian Cyclist)")


def _bop_arguments(parser):
    parser.add_argument("bop_path", metavar="PATH", help="BOP dataset root (models/, SPLIT/SCENE/scene_gt.json, ...)")
    parser.add_argument("--split", default=bop.DEFAULT_TRAIN_SPLIT,
                        help=f"training split folder (default {bop.DEFAULT_TRAIN_SPLIT})")
    parser.add_argument("--test-split", default=bop.DEFAULT_TEST_SPLIT,
                        help=f"evaluation split folder (default {bop.DEFAULT_TEST_SPLIT})")
    parser.add_argument("--object-ids", type=int, nargs="+", default=None,
                        help="objects to annotate, one class each (default: all of models_info.json)")
    parser.add_argument("--scene-ids", type=int, nargs="+", default=None, help="scenes to read (default all)")
    parser.add_argument("--min-visibility", type=float, default=bop.DEFAULT_MIN_VISIBILITY,
                        help=f"lowest visib_fract of an annotated instance (default {bop.DEFAULT_MIN_VISIBILITY}, "
                             "as the BOP'19 test targets)")
    parser.add_argument("--targets", default=None,
                        help="evaluation split: only the images of this targets file (test_targets_bop19.json)")
    parser.add_argument("--models", default="models", help="models folder (default models; T-LESS: models_cad)")


# === Generators ===


def _linemod(path, args, train, **options):
    return LinemodGenerator(path, args.object_id, train=train, **options)


def _occlusion(path, args, train, **options):
    if getattr(args, "object_ids", None):
        options["object_ids"] = tuple(args.object_ids)
    return OcclusionGenerator(path, train=train, one_class=getattr(args, "one_class", False), **options)


def _classes(args) -> dict:
    """``classes=`` of a driving generator when ``--classes`` is given (else its default classes)."""
    return {"classes": tuple(args.classes)} if args.classes else {}


def _nuscenes(path, args, train, **options):
    return NuScenesGenerator(path, version=args.version, split=args.train_split if train else args.val_split,
                             cameras=tuple(args.cameras), min_visibility=args.min_visibility,
                             box_visibility=getattr(args, "box_visibility", "any"), **_classes(args), **options)


def _kitti(path, args, train, **options):
    return KittiGenerator(path, split=args.train_split if train else args.val_split, **_classes(args), **options)


def _bop(path, args, train, **options):
    return bop.BopGenerator(path, args.split if train else args.test_split, object_ids=args.object_ids,
                            scene_ids=args.scene_ids, min_visibility=args.min_visibility,
                            targets=None if train else args.targets, models_folder=args.models, **options)


DATASETS = {entry.name: entry for entry in (
    DatasetEntry("linemod", "one Linemod object (Linemod_preprocessed layout)", "linemod [PATH]",
                 "linemod_path", _linemod_arguments, _linemod, default_path=default_linemod_path,
                 single_object=True, defaults={"object_id": DEFAULT_LINEMOD_OBJECT_ID}),
    DatasetEntry("occlusion", "the 8 Occlusion objects in scene 02", "occlusion PATH",
                 "occlusion_path", _occlusion_arguments, _occlusion, one_class=True),
    DatasetEntry("nuscenes", "nuScenes camera images with visible 3D boxes", "nuscenes DATAROOT",
                 "nuscenes_path", _nuscenes_arguments, _nuscenes, has_meshes=False, nuscenes_submission=True),
    DatasetEntry("kitti", "KITTI object, camera 2", "kitti ROOT",
                 "kitti_path", _kitti_arguments, _kitti, has_meshes=False, kitti_ap=True),
    DatasetEntry("bop", "a BOP dataset (LM, LM-O, YCB-V, T-LESS, ...): scene_gt.json, models_info.json",
                 "bop PATH", "bop_path", _bop_arguments, _bop, bop_results=True),
)}
# "linemod [PATH] | occlusion PATH | ...": the datasets as a message shows them.
DATASET_USAGE = " | ".join(entry.usage for entry in DATASETS.values())


# === Public functions ===


def dataset_entry(name) -> DatasetEntry:
    """The entry of a dataset name; raises ValueError naming the known ones."""
    try:
        return DATASETS[name]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; the known datasets are {', '.join(DATASETS)}") from None


def add_dataset_subcommands(parser, prog):
    """Adds one subcommand per dataset to ``parser``; the chosen one is ``args.dataset_type``.

    A script then calls ``epose.core.cli.share_options(parser)`` after its last
    option, so that its options are accepted after the subcommand too.

    Args:
        parser: argparse.ArgumentParser of a script.
        prog: the script's name, for the help line (``"train.py"``).
    Returns:
        the subparsers action (its ``choices`` are the subcommands' parsers).
    """
    sub = parser.add_subparsers(dest="dataset_type", metavar="{" + ",".join(DATASETS) + "}",
                                help=f"dataset; each has its own arguments ({prog} linemod -h)")
    for entry in DATASETS.values():
        entry.add_arguments(sub.add_parser(entry.name, help=entry.help))
    return sub


def fill_defaults(args) -> dict:
    """Sets the entry's ``defaults`` on ``args`` where they are None; returns ``{attribute: value}`` set."""
    filled = {}
    for name, value in dataset_entry(args.dataset_type).defaults.items():
        if getattr(args, name, None) is None:
            setattr(args, name, value)
            filled[name] = value
    return filled


def check_dataset_path(args) -> None:
    """Raises ``DatasetError`` when the dataset folder given on the command line is not a folder."""
    path = dataset_entry(args.dataset_type).dataset_path(args)
    if path is not None and not os.path.isdir(path):
        raise DatasetError(f"the dataset folder {path!r} does not exist")


def resolve_dataset_path(args) -> str:
    """The dataset folder of ``args``, filled in with the built-in dataset's when none was given.

    The built-in dataset is rendered first if needed; its folder is written
    into ``args`` so that later generators (and a saved copy of the
    arguments) use the same folder.
    """
    check_dataset_path(args)
    entry = dataset_entry(args.dataset_type)
    path = entry.dataset_path(args)
    if path is None:
        if entry.default_path is None:
            raise DatasetError(f"the {entry.name} dataset needs its folder: {entry.usage}")
        path = str(entry.default_path())
        setattr(args, entry.path_dest, path)
    return os.fspath(path)


def create_generator(args, split="train", **options):
    """The generator of one split of the dataset ``args`` names.

    Args:
        args: argparse.Namespace with ``dataset_type`` and that subcommand's
            arguments (``add_dataset_subcommands``).
        split: ``"train"`` (the training split) or ``"test"`` (the test /
            validation split).
        **options: ``generators.common.Generator`` options (phi, image_size,
            batch_size, points, shuffle, augmentation, ...) and, for the
            datasets without meshes, ``size_priors`` (C, 3) in metres.
    Raises:
        ValueError: an unknown dataset or split.
        DatasetError: a missing folder, an object id the dataset lacks, a
            split without images.
    """
    entry = dataset_entry(args.dataset_type)
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    fill_defaults(args)
    path = resolve_dataset_path(args)
    try:
        return entry.build(path, args, split == "train", **options)
    except (FileNotFoundError, NotADirectoryError, ValueError, KeyError) as error:
        raise DatasetError(f"cannot read the {entry.name} dataset: {error}") from error
