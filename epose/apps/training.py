"""Training of EfficientPose / ePose: parse -> validate -> generators -> model -> compile -> callbacks -> fit.

``train.py`` is a thin wrapper around ``main``. The command line follows the
original EfficientPose ``train.py`` (subcommands ``linemod`` / ``occlusion``,
``--phi``, ``--weights``, ``--batch-size``, ...) and adds the ePose options
(``--scale-subnet``, ``--norm``, ``--scale-activation``, ``--loss-points``,
``--one-class``, ``--symmetric-loss``), the driving datasets (``nuscenes``,
``kitti``) and what the original lacked (``--image-size``, ``--resume``,
``--strategy``, ``--mixed-precision``, ``--seed``).

The run folder (``--snapshot-path``, plus ``object_NN`` / ``occlusion`` /
``nuscenes`` / ``kitti`` as the original) holds::

    config.json                       model configuration (ModelConfig), dataset and
                                      training arguments; ``load_run_model`` rebuilds from it
    phi_0_linemod_best_ADD.h5         best weights by the monitored metric, in the
                                      original's legacy HDF5 layout (``efficientpose.weights``)
    history.csv                       one row of losses and metrics per epoch
    checkpoints/epoch-0003.weights.h5 last finished epoch: model and optimizer variables
    checkpoints/state.json            epoch, optimizer iterations, learning rate and the
                                      state of the best-checkpoint and learning-rate callbacks
    logs/                             TensorBoard events (only with tensorboard installed)

Every file is written to a temporary name and renamed, so an interrupted run
keeps its last good checkpoint and loses at most the epoch in progress;
``--resume RUN`` continues it at the next epoch with the same optimizer state,
learning rate and data order.

Bad input (a missing dataset folder or weights file, an object id the dataset
lacks, ``--batch-size 0``, an ``--image-size`` that is not a multiple of 128,
incompatible weights, ...) ends with a message and exit code 2
(``EXIT_BAD_INPUT``), checked before any model is built where possible; a loss
that becomes NaN or infinite stops training with exit code 3 (``EXIT_NAN``)
and leaves the last good checkpoint in place.

Nothing runs at import time; the command line is checked before any model
or dataset is touched.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import pathlib
import sys
import tempfile
import time

import keras
import numpy as np

from epose.core.files import write_atomically
from generators import keras_dataset
from epose.apps.runs import (  # noqa: F401  (re-exported: the run-folder format lives in runs)
    CHECKPOINT_DIR,
    CONFIG_FILE,
    RUN_FORMAT,
    RUN_VERSION,
    STATE_FILE,
    BadInput,
    load_run_model,
    read_run_config,
    read_state,
)

# === Constants ===

EXIT_OK, EXIT_BAD_INPUT, EXIT_NAN = 0, 2, 3
HISTORY_FILE = "history.csv"
TENSORBOARD_DIR = "logs"

# The original's defaults that depend on nothing else.
ORIGINAL_STEPS = 179 * 10  # ten passes over Linemod's ~179 training images per epoch
ORIGINAL_EPOCHS = 500
ORIGINAL_LR = 1e-4
ORIGINAL_CLIPNORM = 0.001
ORIGINAL_OBJECT_ID = 8  # driller; the built-in synthetic dataset has it too
# ReduceLROnPlateau of the original (on the mean ADD(-S) distance).
PLATEAU = dict(factor=0.5, patience=25, min_delta=1e-4, cooldown=0, min_lr=1e-7)
# EvaluateCallback log key of the mean ADD(-S) distance (the original's
# "MixedAveragePointDistanceMean_in_mm").
MEAN_ADD_S_KEY = "mean_ADD(-S)_error"

# ImageNet EfficientNet weights of the original (qubvel/efficientnet, autoaugment, no top).
IMAGENET_URL = "https://github.com/Callidior/keras-applications/releases/download/efficientnet/"
IMAGENET_NOTOP_SHA256 = {
    0: "c1421ad80a9fc67c2cc4000f666aa50789ce39eedb4e06d531b0c593890ccff3",
    1: "75de265d03ac52fa74f2f510455ba64f9c7c5fd96dc923cd4bfefa3d680c4b68",
    2: "433b60584fafba1ea3de07443b74cfd32ce004a012020b07ef69e22ba8669333",
}

DATASETS = ("linemod", "occlusion", "nuscenes", "kitti")
# Options a resumed run may change; everything else comes from its config.json.
RESUME_OVERRIDES = ("epochs", "lr", "workers", "multiprocessing", "max_queue_size", "run_eagerly",
                    "validation_image_save_path", "strategy")
# Names of the backbone layers (EfficientNet naming, fixed by the weight contract).
BACKBONE_PREFIXES = ("stem_", "block")


class NaNLossError(RuntimeError):
    """Raised by ``NaNGuard`` when the training loss is no longer finite."""


# === Command line ===


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _image_size(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a multiple of 128 (e.g. 256, 512), got {text!r}") from None
    if value < 128 or value % 128:
        raise argparse.ArgumentTypeError(f"expected a positive multiple of 128 (e.g. 256, 512), got {value}")
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {value}")
    return value


def add_dataset_subcommands(parser, prog):
    """The dataset subcommands shared by ``train.py`` and ``evaluate.py``.

    ``linemod [PATH] [--object-id N]``, ``occlusion PATH``, ``nuscenes DATAROOT ...``
    and ``kitti ROOT ...``; the chosen one is ``args.dataset_type``.
    """
    sub = parser.add_subparsers(dest="dataset_type", metavar="{linemod,occlusion,nuscenes,kitti}",
                                help=f"dataset; each has its own arguments ({prog} linemod -h)")

    linemod = sub.add_parser("linemod", help="one Linemod object (Linemod_preprocessed layout)")
    linemod.add_argument("linemod_path", nargs="?", default=None,
                         help="Linemod_preprocessed root; omitted: the built-in synthetic dataset")
    linemod.add_argument("--object-id", type=int, default=None,
                         help=f"Linemod object to train on (default {ORIGINAL_OBJECT_ID}, the driller)")

    occlusion = sub.add_parser("occlusion", help="the 8 Occlusion objects in scene 02")
    occlusion.add_argument("occlusion_path", help="Linemod_preprocessed root with data/02/merged_masks, valid_poses")

    nuscenes = sub.add_parser("nuscenes", help="nuScenes camera images with visible 3D boxes")
    nuscenes.add_argument("nuscenes_path", metavar="DATAROOT", help="folder with v1.0-*/ tables and samples/")
    nuscenes.add_argument("--version", default="v1.0-mini", help="table folder (default v1.0-mini)")
    nuscenes.add_argument("--train-split", default="mini_train", help="training split (default mini_train)")
    nuscenes.add_argument("--val-split", default="mini_val", help="evaluation split (default mini_val)")
    nuscenes.add_argument("--cameras", nargs="+", default=["CAM_FRONT"], help="camera channels (default CAM_FRONT)")
    nuscenes.add_argument("--classes", nargs="+", default=None, help="detection classes (default all 10)")
    nuscenes.add_argument("--min-visibility", default="2", help="lowest visibility token 1..4 kept (default 2)")

    kitti = sub.add_parser("kitti", help="KITTI object, camera 2")
    kitti.add_argument("kitti_path", metavar="ROOT", help="KITTI object root (training/, ImageSets/)")
    kitti.add_argument("--train-split", default="train", help="ImageSets split for training (default train)")
    kitti.add_argument("--val-split", default="val", help="ImageSets split for evaluation (default val)")
    kitti.add_argument("--classes", nargs="+", default=None, help="KITTI types (default Car Pedestrian Cyclist)")

    return sub


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``train.py`` (the original's options first, then ePose's and ours)."""
    stamp = time.strftime("%d_%m_%Y_%H_%M_%S")
    parser = argparse.ArgumentParser(
        prog="train.py", description="Train EfficientPose / ePose (Keras 3) on Linemod, Occlusion, nuScenes or KITTI.")
    add_dataset_subcommands(parser, "train.py")

    # === The original's options ===
    parser.add_argument("--weights", help="initial weights: 'imagenet' (backbone) or an .h5 file "
                                          "(EfficientPose, ePose, EfficientDet or this project's)")
    parser.add_argument("--freeze-backbone", action="store_true", help="do not train the backbone layers")
    parser.add_argument("--no-freeze-bn", action="store_true", help="train the BatchNormalization layers")
    parser.add_argument("--batch-size", type=_positive_int, default=1, help="images per batch (default 1)")
    parser.add_argument("--lr", type=_positive_float, default=ORIGINAL_LR, help="Adam learning rate (default 1e-4)")
    parser.add_argument("--no-color-augmentation", action="store_true", help="no colour augmentation")
    parser.add_argument("--no-6dof-augmentation", action="store_true", help="no 6DoF augmentation")
    parser.add_argument("--phi", type=int, default=0, choices=range(7), help="scaling coefficient 0..6 (default 0)")
    parser.add_argument("--epochs", type=_positive_int, default=ORIGINAL_EPOCHS, help="epochs (default 500)")
    parser.add_argument("--steps", type=_positive_int, default=None,
                        help=f"steps per epoch (default {ORIGINAL_STEPS}; one pass over the data for the "
                             "built-in synthetic dataset)")
    parser.add_argument("--snapshot-path", default=os.path.join("checkpoints", stamp),
                        help="parent of the run folder (default checkpoints/<date_time>)")
    parser.add_argument("--tensorboard-dir", default=None,
                        help="TensorBoard folder (default RUN/logs; '' for none); needs tensorboard installed")
    parser.add_argument("--no-snapshots", dest="snapshots", action="store_false",
                        help="do not save the best weights (the resume checkpoint is kept)")
    parser.add_argument("--no-evaluation", dest="evaluation", action="store_false",
                        help="no ADD / ADD-S evaluation after each epoch")
    parser.add_argument("--compute-val-loss", action="store_true", help="compute the validation loss each epoch")
    parser.add_argument("--score-threshold", type=float, default=0.5, help="score threshold of the detections (0.5)")
    parser.add_argument("--validation-image-save-path", default=None,
                        help="folder for evaluation images with drawn cubes, each epoch")
    parser.add_argument("--workers", type=int, default=4, help="data loading workers (default 4; 0: in the main thread)")
    parser.add_argument("--multiprocessing", action="store_true", help="workers are processes, not threads")
    parser.add_argument("--max-queue-size", type=_positive_int, default=10, help="batches queued by the workers")

    # === ePose ===
    parser.add_argument("--scale-subnet", action="store_true", help="ePose scaling subnet (learned cube size)")
    parser.add_argument("--norm", choices=("group", "batch"), default="group",
                        help="normalization of the pose heads: group (EfficientPose) or batch (ePose)")
    parser.add_argument("--scale-activation", choices=("linear", "exp_offset"), default="linear",
                        help="scale = raw (ePose) or exp(raw) + offset (bounded below)")
    parser.add_argument("--scale-offset", type=float, default=0.2, help="offset of exp_offset (default 0.2)")
    parser.add_argument("--loss-points", choices=("mesh", "cube"), default=None,
                        help="loss points: mesh samples (original; the default for Linemod and Occlusion) "
                             "or the 8 cube corners (ePose; the default with --one-class, nuScenes and KITTI)")
    parser.add_argument("--num-loss-points", type=_positive_int, default=500,
                        help="mesh points of the loss with --loss-points mesh (default 500)")
    parser.add_argument("--one-class", action="store_true", help="occlusion: all objects one class (ePose)")
    parser.add_argument("--symmetric-loss", choices=("add_s", "add_s_volume"), default="add_s",
                        help="loss of symmetric objects; add_s_volume adds an extent term (needs --scale-subnet)")
    parser.add_argument("--volume-weight", type=float, default=1.0, help="weight of the add_s_volume term")

    # === Beyond the original ===
    parser.add_argument("--image-size", type=_image_size, default=None,
                        help="network input side, a multiple of 128 (default: the phi's, 512 at phi 0)")
    parser.add_argument("--resume", metavar="RUN", default=None,
                        help="continue the run in folder RUN (holding config.json) at its next epoch")
    parser.add_argument("--strategy", choices=("none", "mirrored", "multi_worker"), default="none",
                        help="tf.distribute strategy: several GPUs (mirrored) or hosts (multi_worker, TF_CONFIG)")
    parser.add_argument("--mixed-precision", action="store_true",
                        help="mixed precision (mixed_float16; for GPUs)")
    parser.add_argument("--seed", type=int, default=None, help="seed of weights, data order and augmentation")
    parser.add_argument("--run-eagerly", action="store_true", help="no tf.function (debugging; slow per step)")
    return parser


def _defaults(parser):
    """{dest: default} of the top-level options."""
    return {action.dest: action.default for action in parser._actions if action.dest != "help"}


def parse_args(argv=None) -> argparse.Namespace:
    """Parses and checks the command line; exits with code 2 on a bad option.

    With ``--resume RUN`` the arguments saved in ``RUN/config.json`` are
    used, except those of ``RESUME_OVERRIDES`` given on the command line.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if args.resume is not None:
        if args.dataset_type is not None:
            parser.error(f"--resume {args.resume} takes the dataset from its config.json; "
                         f"drop the '{args.dataset_type} ...' arguments")
        try:
            saved = read_run_config(args.resume)
        except BadInput as error:
            parser.error(str(error))
        defaults = _defaults(parser)
        merged = dict(saved["arguments"])
        for name in RESUME_OVERRIDES:
            value = getattr(args, name)
            if value != defaults.get(name):
                merged[name] = value
        merged["resume"] = args.resume
        args = argparse.Namespace(**merged)
    elif args.dataset_type is None:
        parser.error("choose a dataset: linemod [PATH] | occlusion PATH | nuscenes DATAROOT | kitti ROOT "
                     "(or --resume RUN)")
    try:
        validate_args(args)
    except BadInput as error:
        parser.error(str(error))
    return args


def validate_args(args) -> None:
    """Checks what can be checked without TensorFlow, fills dataset-dependent defaults; raises ``BadInput``."""
    if args.loss_points is None:
        no_mesh = args.dataset_type in ("nuscenes", "kitti") or args.one_class
        args.loss_points = "cube" if no_mesh else "mesh"
    if args.workers < 0:
        raise BadInput(f"--workers must be >= 0, got {args.workers}")
    if not 0.0 <= args.score_threshold <= 1.0:
        raise BadInput(f"--score-threshold must be in [0, 1], got {args.score_threshold}")
    if args.scale_activation == "exp_offset" and not args.scale_offset >= 0:
        raise BadInput(f"--scale-offset must be >= 0, got {args.scale_offset}")
    if args.symmetric_loss == "add_s_volume" and not args.scale_subnet:
        raise BadInput("--symmetric-loss add_s_volume needs --scale-subnet (without a predicted scale "
                       "the extent term is always 0)")
    if args.one_class and args.dataset_type != "occlusion":
        raise BadInput(f"--one-class applies to the occlusion dataset, not to {args.dataset_type}")
    if args.one_class and args.loss_points != "cube":
        raise BadInput("--one-class joins 8 objects into one class whose prior is their average cube: "
                       "use --loss-points cube")
    if args.dataset_type in ("nuscenes", "kitti") and args.loss_points != "cube":
        raise BadInput(f"{args.dataset_type} has no meshes: use --loss-points cube")
    path = dataset_path(args)
    if path is not None and not os.path.isdir(path):
        raise BadInput(f"the dataset folder {path!r} does not exist")
    if args.weights not in (None, "imagenet") and not os.path.isfile(args.weights):
        raise BadInput(f"--weights {args.weights!r}: no such file (give an .h5 weights file or 'imagenet')")
    if args.weights == "imagenet" and args.phi not in IMAGENET_NOTOP_SHA256:
        raise BadInput(f"--weights imagenet is known here for phi {sorted(IMAGENET_NOTOP_SHA256)}, not {args.phi}; "
                       "download efficientnet-b<phi> notop weights and pass the file")


def dataset_path(args):
    """The dataset folder of the arguments (None: the built-in synthetic Linemod)."""
    return {"linemod": getattr(args, "linemod_path", None), "occlusion": getattr(args, "occlusion_path", None),
            "nuscenes": getattr(args, "nuscenes_path", None), "kitti": getattr(args, "kitti_path", None)
            }.get(args.dataset_type)


def run_name(args) -> str:
    """Sub-folder of ``--snapshot-path`` for the run (as the original: object_NN, occlusion, ...)."""
    if args.dataset_type == "linemod":
        return f"object_{args.object_id}"
    return args.dataset_type


# === Run folder ===


# === Data ===


def create_generator(args, train, size_priors=None):
    """The generator of one split of the dataset the arguments name.

    Args:
        args: parsed arguments (dataset subcommand, phi, image size, batch size, ...).
        train: bool. The training split (augmented, shuffled) or the test /
            validation split (in order, no augmentation).
        size_priors: (C, 3) class priors in metres for nuScenes and KITTI
            evaluation splits (the training split's), or None.
    Raises:
        BadInput: a wrong path, an object id the dataset lacks, a split without images.
    """
    options = dict(phi=args.phi, image_size=args.image_size, batch_size=args.batch_size,
                   points=args.loss_points, num_points=args.num_loss_points, scale_targets=args.scale_subnet,
                   shuffle=train, seed=args.seed,
                   use_6dof_augmentation=train and not args.no_6dof_augmentation,
                   use_color_augmentation=train and not args.no_color_augmentation)
    try:
        if args.dataset_type == "linemod":
            from generators.linemod import LinemodGenerator

            return LinemodGenerator(args.linemod_path, args.object_id, train=train, **options)
        if args.dataset_type == "occlusion":
            from generators.occlusion import OcclusionGenerator

            return OcclusionGenerator(args.occlusion_path, train=train, one_class=args.one_class, **options)
        if args.dataset_type == "nuscenes":
            from generators.nuscenes import NuScenesGenerator

            extra = dict(version=args.version, cameras=tuple(args.cameras), min_visibility=args.min_visibility)
            if args.classes:
                extra["classes"] = tuple(args.classes)
            split = args.train_split if train else args.val_split
            return NuScenesGenerator(args.nuscenes_path, split=split, size_priors=size_priors, **extra, **options)
        if args.dataset_type == "kitti":
            from generators.kitti import KittiGenerator

            extra = {"classes": tuple(args.classes)} if args.classes else {}
            split = args.train_split if train else args.val_split
            return KittiGenerator(args.kitti_path, split=split, size_priors=size_priors, **extra, **options)
    except (FileNotFoundError, NotADirectoryError, ValueError, KeyError) as error:
        raise BadInput(f"cannot read the {args.dataset_type} dataset: {error}") from error
    raise BadInput(f"unknown dataset {args.dataset_type!r}; choose one of {DATASETS}")


def create_generators(args) -> dict:
    """Training and evaluation generators of the arguments.

    Returns:
        dict ``train`` (augmented, shuffled) and ``validation`` (test split,
        in order, no augmentation), the latter with the training split's
        class priors. Raises ``BadInput`` as ``create_generator``.
    """
    if args.dataset_type == "linemod" and args.linemod_path is None:
        from generators.default_data import default_linemod_path

        args.linemod_path = str(default_linemod_path())  # once, and recorded in config.json
    train = create_generator(args, train=True)
    validation = create_generator(args, train=False, size_priors=getattr(train, "size_priors_m", None))
    return {"train": train, "validation": validation}


# === Model ===


def create_model(args, generator):
    """Builds the EfficientPose / ePose model for the generator's classes (no weights loaded)."""
    from efficientpose.model import build_efficientpose

    return build_efficientpose(
        args.phi, generator.num_classes(), scale_subnet=args.scale_subnet, norm=args.norm,
        scale_activation=args.scale_activation, score_threshold=args.score_threshold,
        freeze_bn=not args.no_freeze_bn, input_size=args.image_size, scale_offset=args.scale_offset,
        translation_scale_norm=float(generator.translation_scale_norm),
    )


def imagenet_weights_path(phi) -> str:
    """The original's ImageNet EfficientNet-B<phi> (no top) file, downloaded once into ~/.keras/models."""

    name = f"efficientnet-b{phi}_weights_tf_dim_ordering_tf_kernels_autoaugment_notop.h5"
    try:
        return keras.utils.get_file(name, IMAGENET_URL + name, cache_subdir="models",
                                    file_hash=IMAGENET_NOTOP_SHA256[phi])
    except Exception as error:  # no network, bad hash, ...
        raise BadInput(f"--weights imagenet: cannot download {IMAGENET_URL + name} ({error}); "
                       "download it yourself and pass the file with --weights") from error


def load_initial_weights(model, weights) -> None:
    """Loads ``--weights`` by layer name; raises ``BadInput`` if the file does not fit.

    Layers of another shape are tolerated only in the classification head
    (a file trained with another class count, e.g. EfficientDet COCO), as
    the original's ``skip_mismatch=True``.
    """
    from efficientpose.weights import WeightsMismatchError, load_weights

    path = imagenet_weights_path(model.config.phi) if weights == "imagenet" else weights
    try:
        report = load_weights(model, path, skip_mismatch=True, verbose=True)
    except (WeightsMismatchError, ValueError, OSError) as error:
        raise BadInput(f"--weights {weights}: {error}") from error
    foreign = [name for name, _, _ in report.skipped if not str(name).startswith("class")]
    if foreign:
        raise BadInput(
            f"--weights {weights} does not fit this model (phi {model.config.phi}, "
            f"scale_subnet={model.config.scale_subnet}, norm={model.config.norm}): {len(foreign)} layers differ "
            f"in shape, e.g. {foreign[:3]}; use weights of the same phi and heads")


def freeze_backbone(model) -> int:
    """Marks the EfficientNet layers (``stem_*``, ``block*``) not trainable; returns their count."""
    count = 0
    for layer in model.training.layers:
        if layer.name.startswith(BACKBONE_PREFIXES):
            layer.trainable = False
            count += 1
    return count


@keras.saving.register_keras_serializable(package="efficientpose")
class ReplicaMeanLoss(keras.losses.Loss):
    """A batch-scalar loss divided by the number of replicas of the tf.distribute strategy.

    Keras scales per-sample losses by 1 / replicas before the replicas'
    gradients are summed, but leaves a loss that already returns a scalar
    (the focal, smooth L1 and transformation losses, normalised by their
    positive anchors) as it is: under MirroredStrategy its gradient and its
    reported value would be ``replicas`` times too large. This wrapper
    applies the missing factor; with one replica it changes nothing.

    Args:
        loss: keras.losses.Loss returning a scalar per batch.
    """

    def __init__(self, loss, name=None, **kwargs):
        if isinstance(loss, dict):
            loss = keras.saving.deserialize_keras_object(loss)
        super().__init__(name=name or loss.name, **kwargs)
        self.loss = loss

    def call(self, y_true, y_pred):
        import tensorflow as tf

        replicas = tf.distribute.get_strategy().num_replicas_in_sync
        value = self.loss.call(y_true, y_pred)
        return value / replicas if replicas > 1 else value

    def get_config(self):
        config = super().get_config()
        config.update(loss=keras.saving.serialize_keras_object(self.loss))
        return config


def compile_model(model, generator, args) -> None:
    """Adam (lr, clipnorm 0.001) with the focal, smooth L1 and transformation losses (1 / 1 / 0.02)."""

    from efficientpose.losses import DEFAULT_LOSS_WEIGHTS, ORIGINAL_FOCAL_GAMMA, build_losses

    losses = build_losses(generator.get_all_3d_model_points_array_for_loss(), scale_subnet=args.scale_subnet,
                          symmetric_loss=args.symmetric_loss, volume_weight=args.volume_weight,
                          focal_gamma=ORIGINAL_FOCAL_GAMMA)
    losses = {name: ReplicaMeanLoss(loss) for name, loss in losses.items()}
    optimizer = keras.optimizers.Adam(learning_rate=args.lr, clipnorm=ORIGINAL_CLIPNORM)
    model.training.compile(optimizer=optimizer, loss=losses, loss_weights=dict(DEFAULT_LOSS_WEIGHTS),
                           run_eagerly=bool(args.run_eagerly))


# === Callbacks ===


def monitors(args, validation_generator) -> dict:
    """Metrics of the best checkpoint and of ReduceLROnPlateau, as the original chooses.

    Linemod: ADD, or ADD-S for a symmetric object; Occlusion and the driving
    datasets: ADD(-S); the learning rate follows the mean ADD(-S) distance.
    Without evaluation both follow the (validation) loss.
    """
    if not args.evaluation:
        loss = "val_loss" if args.compute_val_loss else "loss"
        return {"best": loss, "best_mode": "min", "plateau": loss}
    if args.dataset_type == "linemod":
        best = "ADD-S" if validation_generator.is_symmetric_object(args.object_id) else "ADD"
    else:
        best = "ADD(-S)"
    return {"best": best, "best_mode": "max", "plateau": MEAN_ADD_S_KEY}


class NaNGuard(keras.callbacks.Callback):
    """Stops training (raises ``NaNLossError``) as soon as a batch loss is NaN or infinite.

    Raising, rather than setting ``stop_training``, skips the epoch's
    remaining callbacks, so no checkpoint of the broken weights is written.
    """

    def __init__(self):
        super().__init__()
        self.epoch = 0

    def on_epoch_begin(self, epoch, logs=None):
        self.epoch = epoch

    def on_train_batch_end(self, batch, logs=None):
        loss = (logs or {}).get("loss")
        if loss is not None and not np.isfinite(float(loss)):
            raise NaNLossError(f"the training loss became {float(loss)} at epoch {self.epoch + 1}, "
                               f"batch {batch + 1}")

class BestCheckpoint(keras.callbacks.Callback):
    """Saves the weights (legacy HDF5 layout, atomic) when ``monitor`` improves.

    Args:
        path: the .h5 file. monitor: log key. mode: "max" or "min".
        best: the best value so far (resume), or None.
    """

    def __init__(self, path, monitor, mode, best=None, enabled=True):
        super().__init__()
        self.path, self.monitor, self.mode, self.best, self.enabled = str(path), monitor, mode, best, enabled

    def on_epoch_end(self, epoch, logs=None):
        value = (logs or {}).get(self.monitor)
        if value is None or not np.isfinite(float(value)):
            return
        value = float(value)
        better = self.best is None or (value > self.best if self.mode == "max" else value < self.best)
        if not better:
            print(f"\nEpoch {epoch + 1}: {self.monitor} = {value:.4f}, best so far {self.best:.4f}")
            return
        previous, self.best = self.best, value
        if self.enabled:
            from efficientpose.weights import save_weights

            save_weights(self.model, self.path)
        was = "" if previous is None else f" from {previous:.4f}"
        print(f"\nEpoch {epoch + 1}: {self.monitor} improved{was} to {value:.4f}"
              + (f", saved {self.path}" if self.enabled else ""))


class ResumableReduceLROnPlateau(keras.callbacks.ReduceLROnPlateau):
    """ReduceLROnPlateau whose counters can be restored after ``on_train_begin`` resets them."""

    def __init__(self, state=None, **kwargs):
        super().__init__(**kwargs)
        self.initial_state = state

    def on_train_begin(self, logs=None):
        super().on_train_begin(logs)
        if self.initial_state:
            self.wait = int(self.initial_state["wait"])
            self.cooldown_counter = int(self.initial_state["cooldown_counter"])
            if self.initial_state.get("best") is not None:
                self.best = float(self.initial_state["best"])

    def on_epoch_end(self, epoch, logs=None):
        value = (logs or {}).get(self.monitor)
        if value is None or not np.isfinite(float(value)):
            return  # not evaluated this epoch, or nothing detected yet: no plateau step
        super().on_epoch_end(epoch, logs)

    def state(self):
        best = None if self.best is None else float(self.best)
        return {"wait": int(self.wait), "cooldown_counter": int(self.cooldown_counter),
                "best": best if best is not None and np.isfinite(best) else None}


class ResumeCheckpoint(keras.callbacks.Callback):
    """After each epoch: model + optimizer variables and a JSON state, both atomic.

    Writes ``checkpoints/epoch-NNNN.weights.h5`` (Keras 3 format: every
    model and optimizer variable), then ``checkpoints/state.json`` naming
    it, then removes the previous epoch's file; so state.json always names
    a complete file.
    """

    def __init__(self, run_dir, best, plateau, write=True):
        super().__init__()
        self.folder = pathlib.Path(run_dir) / CHECKPOINT_DIR
        self.best, self.plateau, self.write = best, plateau, write

    def on_epoch_end(self, epoch, logs=None):
        if not self.write:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        name = f"epoch-{epoch + 1:04d}.weights.h5"
        fd, tmp = tempfile.mkstemp(prefix="tmp-", suffix=".weights.h5", dir=self.folder)
        os.close(fd)
        os.remove(tmp)
        try:
            self.model.save_weights(tmp)
            os.replace(tmp, self.folder / name)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
        previous = read_state(self.folder.parent)
        optimizer = self.model.optimizer
        state = {
            "epoch": epoch + 1,
            "weights": name,
            "iterations": int(optimizer.iterations.numpy()),
            "learning_rate": float(np.asarray(optimizer.learning_rate)),
            "best": {"monitor": self.best.monitor, "value": self.best.best},
            "plateau": self.plateau.state(),
            "logs": {k: float(v) for k, v in (logs or {}).items()
                     if isinstance(v, (int, float, np.floating)) and np.isfinite(float(v))},
            "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        write_atomically(self.folder / STATE_FILE, json.dumps(state, indent=2))
        if previous and previous.get("weights") != name:
            old = self.folder / previous["weights"]
            if old.exists():
                old.unlink()


def create_callbacks(model, validation_generator, args, run_dir, config, state, write_files=True) -> list:
    """The training callbacks, in the order they must run at the end of an epoch.

    NaN guard -> evaluation (adds ADD, ADD-S, ADD(-S), ... to the logs) ->
    best checkpoint -> ReduceLROnPlateau -> history CSV -> TensorBoard ->
    resume checkpoint (which records the others' state).
    """

    run_dir = pathlib.Path(run_dir)
    chosen = config["monitors"]
    callbacks = [NaNGuard()]

    tensorboard_dir = args.tensorboard_dir
    if tensorboard_dir is None:
        tensorboard_dir = str(run_dir / TENSORBOARD_DIR)
    if tensorboard_dir and importlib.util.find_spec("tensorboard") is None:
        print("TensorBoard logging is off: the 'tensorboard' package is not installed (pip install tensorboard); "
              f"losses and metrics are written to {run_dir / HISTORY_FILE}.")
        tensorboard_dir = None
    if not write_files:
        tensorboard_dir = None

    if args.evaluation:
        from eval.callback import EvaluateCallback

        save_path = args.validation_image_save_path
        if save_path and args.dataset_type == "linemod":
            save_path = os.path.join(save_path, f"object_{args.object_id}")
        callbacks.append(EvaluateCallback(model.prediction, validation_generator, every=1,
                                          tensorboard_dir=tensorboard_dir, verbose=1,
                                          score_threshold=args.score_threshold, save_path=save_path))
    best_state = (state or {}).get("best") or {}
    best = BestCheckpoint(run_dir / config["files"]["best"], chosen["best"], chosen["best_mode"],
                          best=best_state.get("value"), enabled=args.snapshots and write_files)
    callbacks.append(best)
    plateau = ResumableReduceLROnPlateau(state=(state or {}).get("plateau"), monitor=chosen["plateau"], mode="min", verbose=1,
                      **PLATEAU)
    callbacks.append(plateau)
    if write_files:
        callbacks.append(keras.callbacks.CSVLogger(str(run_dir / HISTORY_FILE), append=state is not None))
    if tensorboard_dir:
        callbacks.append(keras.callbacks.TensorBoard(log_dir=tensorboard_dir, histogram_freq=0, write_graph=False))
    callbacks.append(ResumeCheckpoint(run_dir, best, plateau, write=write_files))
    return callbacks


# === Distribution and precision ===


def create_strategy(name):
    """The tf.distribute strategy of ``--strategy`` (the default strategy for "none")."""
    import tensorflow as tf

    if name == "mirrored":
        return tf.distribute.MirroredStrategy()
    if name == "multi_worker":
        return tf.distribute.MultiWorkerMirroredStrategy()
    return tf.distribute.get_strategy()


def is_chief() -> bool:
    """Whether this process writes the run folder: yes, except on non-chief multi-worker tasks (TF_CONFIG)."""
    tf_config = json.loads(os.environ.get("TF_CONFIG") or "{}")
    task = tf_config.get("task") or {}
    if task.get("type", "chief") == "chief":
        return True
    has_chief = "chief" in (tf_config.get("cluster") or {})
    return task.get("type") == "worker" and int(task.get("index", 0)) == 0 and not has_chief


def set_precision(enabled) -> str:
    """Sets the global Keras dtype policy (``mixed_float16`` or ``float32``); returns its name.

    float16 rather than bfloat16 also on CPU: the prediction model's NMS
    (tf.image.non_max_suppression) accepts float16 and float32 only. Keras
    wraps the optimizer in a LossScaleOptimizer. Meant for GPUs; on CPU it
    is slower than float32.
    """
    name = "mixed_float16" if enabled else "float32"
    keras.mixed_precision.set_global_policy(name)
    return name


# === The run ===


@dataclasses.dataclass
class TrainResult:
    """What ``train`` did.

    Attributes:
        exit_code: 0, or ``EXIT_NAN`` when the loss became NaN.
        run_dir: pathlib.Path of the run folder.
        model: EfficientPose (training and prediction models).
        history: {log key: [value per epoch run here]}.
        initial_epoch: epochs finished before this call (resume).
        message: what stopped the run, for a NaN stop.
    """

    exit_code: int
    run_dir: pathlib.Path
    model: object
    history: dict
    initial_epoch: int
    message: str = ""


def _arguments_record(args) -> dict:
    record = {k: v for k, v in vars(args).items() if k != "resume"}
    return json.loads(json.dumps(record, default=str))


def prepare_run_folder(args):
    """Chooses the run folder and reads its resume state; raises ``BadInput`` if it is taken or broken."""
    if args.resume is not None:
        run_dir = pathlib.Path(args.resume)
        state = read_state(run_dir)
        if state is None:
            print(f"{run_dir} has no finished epoch yet (no {CHECKPOINT_DIR}/{STATE_FILE}); starting it from epoch 1.")
        return run_dir, state
    run_dir = pathlib.Path(args.snapshot_path) / run_name(args)
    if (run_dir / CONFIG_FILE).exists():
        raise BadInput(f"{run_dir} already holds a run; continue it with --resume {run_dir} "
                       "or choose another --snapshot-path")
    return run_dir, None


def train(argv=None, extra_callbacks=()) -> TrainResult:
    """Runs the whole training; ``main`` wraps it with exit codes.

    Args:
        argv: command-line arguments (without the program name); None: sys.argv.
        extra_callbacks: further keras callbacks (tests), run after the others.
    Returns:
        TrainResult. Raises ``BadInput`` for bad input.
    """
    args = parse_args(argv)
    if args.dataset_type == "linemod" and args.object_id is None:
        args.object_id = ORIGINAL_OBJECT_ID
        print(f"--object-id not given: training on object {args.object_id}")
    if args.seed is None:
        args.seed = int.from_bytes(os.urandom(4), "little") & 0x7FFFFFFF
    run_dir, state = prepare_run_folder(args)
    print(f"Run folder: {run_dir}")


    keras.utils.set_random_seed(args.seed)
    strategy = create_strategy(args.strategy)
    replicas = strategy.num_replicas_in_sync
    if args.batch_size % replicas:
        raise BadInput(f"--batch-size {args.batch_size} must be a multiple of the {replicas} replicas of "
                       f"--strategy {args.strategy} (it is the global batch)")
    policy = set_precision(args.mixed_precision)

    # === Generators ===
    print("Creating the generators ...", flush=True)
    synthetic = args.dataset_type == "linemod" and args.linemod_path is None
    generators = create_generators(args)
    train_generator, validation_generator = generators["train"], generators["validation"]
    if args.steps is None:
        args.steps = len(train_generator) if synthetic else ORIGINAL_STEPS
        print(f"--steps not given: {args.steps} steps per epoch"
              + (f" (one pass over the {train_generator.size()} training images)" if synthetic else ""))
    if args.compute_val_loss and validation_generator.size() == 0:
        raise BadInput("--compute-val-loss needs validation images, but the evaluation split is empty")

    # === Model ===
    print(f"Building EfficientPose phi {args.phi} ({train_generator.num_classes()} classes, input "
          f"{train_generator.image_size} px, {replicas} replica(s), {policy}) ...", flush=True)
    with strategy.scope():
        model = create_model(args, train_generator)
        if args.weights and state is None:
            load_initial_weights(model, args.weights)
        if args.freeze_backbone:
            print(f"Froze {freeze_backbone(model)} backbone layers.")
        compile_model(model, train_generator, args)
        initial_epoch = 0
        if state is not None:
            initial_epoch = restore_checkpoint(model, run_dir, state, args)

    chosen = monitors(args, validation_generator)
    config = {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        "model": model.config.to_dict(),
        "dataset": {"type": args.dataset_type, "path": str(pathlib.Path(dataset_path(args)).resolve())
                    if dataset_path(args) else None, "class_to_name": train_generator.class_to_name,
                    "image_size": train_generator.image_size, "loss_points": args.loss_points,
                    "translation_scale_norm": train_generator.translation_scale_norm},
        "arguments": _arguments_record(args),
        "monitors": chosen,
        "files": {"best": f"phi_{args.phi}_{args.dataset_type}_best_{chosen['best']}.h5",
                  "state": f"{CHECKPOINT_DIR}/{STATE_FILE}", "history": HISTORY_FILE},
    }
    write_files = is_chief()
    if write_files:
        write_atomically(run_dir / CONFIG_FILE, json.dumps(config, indent=2, default=str))

    callbacks = create_callbacks(model, validation_generator, args, run_dir, config, state, write_files)
    callbacks += list(extra_callbacks)
    data = keras_dataset.StepDataset(train_generator, args.steps, epoch=initial_epoch, workers=max(args.workers, 1),
                       use_multiprocessing=args.multiprocessing, max_queue_size=args.max_queue_size)
    if initial_epoch >= args.epochs:
        print(f"{run_dir} finished {initial_epoch} epochs already (--epochs {args.epochs}); nothing to do.")
        return TrainResult(EXIT_OK, run_dir, model, {}, initial_epoch)
    try:
        history = model.training.fit(
            data, epochs=args.epochs, initial_epoch=initial_epoch, verbose=1, callbacks=callbacks,
            validation_data=validation_generator if args.compute_val_loss else None,
        )
    except NaNLossError as error:
        last = read_state(run_dir)
        where = (f"the last good checkpoint is {run_dir / CHECKPOINT_DIR / last['weights']} (after epoch "
                 f"{last['epoch']}); continue with --resume {run_dir} --lr <smaller>") if last else \
            "no epoch finished, so there is no checkpoint"
        message = f"Training stopped: {error}; {where}."
        print(message, file=sys.stderr)
        return TrainResult(EXIT_NAN, run_dir, model, {}, initial_epoch, message)
    return TrainResult(EXIT_OK, run_dir, model, dict(history.history), initial_epoch)


def restore_checkpoint(model, run_dir, state, args) -> int:
    """Loads the resume checkpoint (model and optimizer variables) and the learning rate; returns the epoch."""
    path = pathlib.Path(run_dir) / CHECKPOINT_DIR / state["weights"]
    if not path.is_file():
        raise BadInput(f"{run_dir}/{CHECKPOINT_DIR}/{STATE_FILE} names {path.name}, which does not exist")
    optimizer = model.training.optimizer
    optimizer.build(model.training.trainable_variables)
    model.training.load_weights(str(path))
    iterations = int(optimizer.iterations.numpy())
    if iterations != state["iterations"]:
        raise BadInput(f"{path} holds optimizer iteration {iterations}, but {STATE_FILE} says "
                       f"{state['iterations']}: the optimizer state did not load (another configuration?)")
    saved_lr = read_run_config(run_dir)["arguments"]["lr"]
    # The saved rate (with the plateau reductions) unless --lr was given anew.
    lr = state["learning_rate"] if args.lr == saved_lr else args.lr
    optimizer.learning_rate.assign(lr)
    print(f"Resumed {run_dir} after epoch {state['epoch']} (optimizer iteration {iterations}, learning rate {lr:g}).")
    return int(state["epoch"])


def main(argv=None) -> int:
    """Entry point of ``train.py``; returns the exit code (0, 2 bad input, 3 NaN loss)."""
    try:
        return train(argv).exit_code
    except BadInput as error:
        print(f"train.py: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
