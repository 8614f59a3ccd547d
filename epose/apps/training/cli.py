"""The command line of ``train.py``: the parser, ``--resume`` merging and the checks before any build.

The original EfficientPose options come first (subcommands ``linemod`` /
``occlusion``, ``--phi``, ``--weights``, ``--batch-size``, ...), then
ePose's (``--scale-subnet``, ``--norm``, ``--scale-activation``,
``--loss-points``, ``--one-class``, ``--symmetric-loss``), then what the
original lacked (``--image-size``, ``--resume``, ``--strategy``,
``--mixed-precision``, ``--seed``). The datasets and their arguments come
from ``generators.registry``; the options are accepted before and after the
dataset subcommand (``epose.core.cli.share_options``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from epose.apps.runs import BadInput, check_weights_file
from epose.apps.training.recipe import apply_recipe, given_options
from epose.apps.training.resume import resumed_arguments
from epose.core.cli import InputError, check_output_folder, positive_float, positive_int, reading, share_options
from epose.core.cli import parse_args as parse_shared_options
from epose.core.config import (DEFAULT_LOSS_WEIGHTS, DEPTH_FORMS, IMAGENET_NOTOP_SHA256, ORIGINAL_LEARNING_RATE,
                               POSE_LOSSES, POSE_WEIGHTINGS, ROTATION_PARAMETERS, SCALE_LOSSES, ModelConfig)
from epose.core.outputs import INFERENCE_SCORE_THRESHOLD
from epose.core.preprocessing import input_size_for_phi
from generators.crop import check_train_crop
from generators.registry import (DATASET_USAGE, DATASETS, DatasetError, add_dataset_subcommands, check_dataset_path,
                                 dataset_entry)

# The original's defaults that depend on nothing else.
ORIGINAL_TRANSFORMATION_WEIGHT = DEFAULT_LOSS_WEIGHTS["transformation"]
ORIGINAL_STEPS = 179 * 10  # ten passes over Linemod's ~179 training images per epoch
ORIGINAL_EPOCHS = 500
LR_SCHEDULES = ("plateau", "cosine")
# tf.distribute strategies of --strategy (epose.apps.training.distribute builds them).
STRATEGIES = ("none", "mirrored", "multi_worker")
# ``--mixed-precision`` values and the Keras dtype policy each one sets.
PRECISION_POLICIES = {"bf16": "mixed_bfloat16", "fp16": "mixed_float16"}
MIXED_PRECISION_CHOICES = ("auto", *PRECISION_POLICIES)


def explicit_mixed_precision(argv):
    """``argv`` (list of str) with a bare ``--mixed-precision`` written ``--mixed-precision=auto``.

    The flag takes an optional value; argparse would otherwise take the
    dataset subcommand that follows a bare flag (``--mixed-precision linemod
    PATH``) for its value. A flag followed by anything else (``--mixed-precision
    bf61``) keeps that as its value, so that argparse names the flag in its error.
    """
    def bare(k):
        follower = argv[k + 1] if k + 1 < len(argv) else None
        return follower is None or follower.startswith("-") or follower in DATASETS

    return ["--mixed-precision=auto" if item == "--mixed-precision" and bare(k) else item
            for k, item in enumerate(argv)]


# === Value types ===


def _image_size(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a multiple of 128 (e.g. 256, 512), got {text!r}") from None
    if value < 128 or value % 128:
        raise argparse.ArgumentTypeError(f"expected a positive multiple of 128 (e.g. 256, 512), got {value}")
    return value


def _angle_degrees(text):
    value = float(text)
    if not 0 <= value <= 180:
        raise argparse.ArgumentTypeError(f"expected an angle in degrees from 0 to 180, got {text}")
    return value


# === Parser ===


def _original_options(parser):
    stamp = time.strftime("%d_%m_%Y_%H_%M_%S")
    parser.add_argument("--weights", help="initial weights: 'imagenet' (backbone) or an .h5 file "
                                          "(EfficientPose, ePose, EfficientDet or this project's)")
    parser.add_argument("--freeze-backbone", action="store_true", help="do not train the backbone layers")
    parser.add_argument("--no-freeze-bn", action="store_true", help="train the BatchNormalization layers")
    parser.add_argument("--batch-size", type=positive_int, default=1, help="images per batch (default 1)")
    parser.add_argument("--lr", type=positive_float, default=ORIGINAL_LEARNING_RATE,
                        help=f"Adam learning rate (default {ORIGINAL_LEARNING_RATE:g})")
    parser.add_argument("--no-color-augmentation", action="store_true", help="no colour augmentation")
    parser.add_argument("--no-6dof-augmentation", action="store_true", help="no 6DoF augmentation")
    parser.add_argument("--rotation-augmentation", type=_angle_degrees, default=None, metavar="DEG",
                        help="6DoF augmentation turns each image in its plane by an angle drawn from "
                             "[-DEG, DEG] degrees (default: the original's full circle; 30 for the built-in data)")
    parser.add_argument("--phi", type=int, default=0, choices=range(7), help="scaling coefficient 0..6 (default 0)")
    parser.add_argument("--epochs", type=positive_int, default=ORIGINAL_EPOCHS, help="epochs (default 500)")
    parser.add_argument("--steps", type=positive_int, default=None,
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
    parser.add_argument("--score-threshold", type=float, default=INFERENCE_SCORE_THRESHOLD,
                        help=f"score threshold of the detections ({INFERENCE_SCORE_THRESHOLD})")
    parser.add_argument("--validation-image-save-path", default=None,
                        help="folder for evaluation images with drawn cubes, each epoch")
    parser.add_argument("--workers", type=int, default=4,
                        help="data loading workers (default 4; 0: in the main thread)")
    parser.add_argument("--multiprocessing", action="store_true", help="workers are processes, not threads")
    parser.add_argument("--max-queue-size", type=positive_int, default=10, help="batches queued by the workers")


def _epose_options(parser):
    parser.add_argument("--scale-subnet", action="store_true", help="ePose scaling subnet (learned cube size)")
    parser.add_argument("--norm", choices=("group", "batch"), default="group",
                        help="normalization of the pose heads: group (EfficientPose) or batch (ePose)")
    parser.add_argument("--scale-activation", choices=("linear", "exp_offset"), default="linear",
                        help="scale = raw (ePose) or exp(raw) + offset (bounded below)")
    parser.add_argument("--scale-offset", type=float, default=0.2, help="offset of exp_offset (default 0.2)")
    parser.add_argument("--rotation", choices=tuple(ROTATION_PARAMETERS), default="axis_angle",
                        help="form of the rotation head: axis_angle (original) or 6d (two matrix columns, "
                             "continuous; outputs and exports stay axis-angle)")
    parser.add_argument("--depth", choices=DEPTH_FORMS, default="raw",
                        help="form of the translation head's depth: raw (original: the head's value times "
                             "the translation scale) or anchor (the log of a factor of the depth at which an "
                             "object of the dataset's mean diameter fills the anchor, as the box deltas are "
                             "anchor-relative) or box (the same with the box that the box head predicts at "
                             "the anchor)")
    parser.add_argument("--loss-points", choices=("mesh", "cube"), default=None,
                        help="loss points: mesh samples (original; the default for Linemod and Occlusion) "
                             "or the 8 cube corners (ePose; the default with --one-class, nuScenes and KITTI)")
    parser.add_argument("--loss-model-from", type=int, default=None, metavar="OBJECT_ID",
                        help="take the loss points (cube or mesh) of this object of the dataset instead of "
                             "each class's own (ePose's swapped-model experiment); Linemod and Occlusion")
    parser.add_argument("--num-loss-points", type=positive_int, default=500,
                        help="mesh points of the loss with --loss-points mesh (default 500)")
    parser.add_argument("--one-class", action="store_true", help="occlusion: all objects one class (ePose)")
    parser.add_argument("--symmetric-loss", choices=("add_s", "add_s_volume"), default="add_s",
                        help="loss of symmetric objects; add_s_volume adds an extent term (needs --scale-subnet)")
    parser.add_argument("--volume-weight", type=float, default=1.0, help="weight of the add_s_volume term")
    parser.add_argument("--pose-loss", choices=POSE_LOSSES, default="joint",
                        help="joint: the original's one point loss of the pose; disentangled: the rotation's "
                             "point loss at the true translation plus the translation's own error")
    parser.add_argument("--rotation-weight", type=positive_float, default=1.0,
                        help="factor of the rotation term against the translation term of --pose-loss "
                             "disentangled (default 1: a mm of either weighs the same; 10 for the built-in data)")
    parser.add_argument("--pose-weighting", choices=POSE_WEIGHTINGS, default="anchor",
                        help="anchor: the original's mean of the pose loss over positive anchors (an object near "
                             "the camera covers more of them and weighs more); instance: every object alike")
    parser.add_argument("--scale-loss", choices=SCALE_LOSSES, default="shared",
                        help="with --scale-subnet: shared (ePose: the predicted size in the pose's point loss, "
                             "where a smaller object scores better while the rotation is off) or apart (the "
                             "point loss at the true size, the size its own point loss at the true pose)")


def _run_options(parser):
    parser.add_argument("--image-size", type=_image_size, default=None,
                        help="network input side, a multiple of 128 (default: the phi's, 512 at phi 0)")
    parser.add_argument("--train-crop", type=_image_size, default=None, metavar="PX",
                        help="train on PX x PX windows of the input at --image-size (a multiple of 128 below it), "
                             "each holding an object; the model is evaluated, saved and exported at --image-size")
    parser.add_argument("--resume", metavar="RUN", default=None,
                        help="continue the run in folder RUN (holding config.json) at its next epoch")
    parser.add_argument("--strategy", choices=STRATEGIES, default="none",
                        help="tf.distribute strategy: several GPUs (mirrored) or hosts (multi_worker, TF_CONFIG)")
    parser.add_argument("--mixed-precision", nargs="?", const="auto", default=None, choices=MIXED_PRECISION_CHOICES,
                        help="mixed precision: bf16 (mixed_bfloat16, CPUs with AMX), fp16 (mixed_float16, GPUs); "
                             "bare: fp16 on a GPU, bf16 on a CPU with AMX, else float32 (it says why)")
    parser.add_argument("--seed", type=int, default=None, help="seed of weights, data order and augmentation")
    parser.add_argument("--lr-schedule", choices=LR_SCHEDULES, default="plateau",
                        help="plateau: --lr lowered when the evaluation stalls (original); cosine: linear "
                             "warm-up to --lr over --warmup-steps, then cosine decay to 0 at the last step")
    parser.add_argument("--warmup-steps", type=int, default=0,
                        help="steps of the linear warm-up of --lr-schedule cosine (default 0)")
    parser.add_argument("--transformation-weight", type=positive_float, default=ORIGINAL_TRANSFORMATION_WEIGHT,
                        help=f"weight of the transformation (pose) loss (default {ORIGINAL_TRANSFORMATION_WEIGHT:g}, "
                             "the original's; classification and box losses weigh 1)")
    parser.add_argument("--ema", type=float, default=0.0, metavar="MOMENTUM",
                        help="evaluate, checkpoint and keep an exponential moving average of the trained weights, "
                             "updated every step with this momentum (e.g. 0.998: about the last 500 steps); "
                             "training itself goes on from the trained weights (default 0: off, the original's)")
    parser.add_argument("--drop-connect-rate", type=float, default=ModelConfig.drop_connect_rate, metavar="RATE",
                        help="stochastic depth of the backbone: the last block's residual branch is dropped with this "
                             "probability in a training step, the earlier blocks' with less (default "
                             f"{ModelConfig.drop_connect_rate:g}, the original's; 0: off)")
    parser.add_argument("--run-eagerly", action="store_true", help="no tf.function (debugging; slow per step)")
    parser.add_argument("--log-every", type=positive_int, default=None, metavar="N",
                        help="steps between progress lines when the output is not a terminal (a log file, a "
                             "pipe; default: a quarter of an epoch)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``train.py`` (the original's options first, then ePose's and ours)."""
    parser = argparse.ArgumentParser(
        prog="train.py", description="Train EfficientPose / ePose (Keras 3) on Linemod, Occlusion, nuScenes or KITTI.")
    add_dataset_subcommands(parser, "train.py")
    _original_options(parser)
    _epose_options(parser)
    _run_options(parser)
    return share_options(parser)


# === Parsing and checks ===


def parse_args(argv=None) -> argparse.Namespace:
    """Parses and checks the command line; exits with code 2 on a bad option.

    With ``--resume RUN`` the arguments saved in ``RUN/config.json`` are
    used, except those of ``resume.RESUME_OVERRIDES`` given on the command line.
    """
    parser = build_parser()
    argv = explicit_mixed_precision(list(sys.argv[1:] if argv is None else argv))
    args = parse_shared_options(parser, argv)
    args.recipe = {}
    try:
        if args.resume is not None:
            if args.dataset_type is not None:
                raise BadInput(f"--resume {args.resume} takes the dataset from its config.json; "
                               f"drop the '{args.dataset_type} ...' arguments")
            args = resumed_arguments(args, parser)
        elif args.dataset_type is None:
            raise BadInput(f"choose a dataset: {DATASET_USAGE} (or --resume RUN)")
        if args.resume is None and dataset_entry(args.dataset_type).dataset_path(args) is None:
            given = given_options(parser, argv) | ({"object_id"} if getattr(args, "object_id", None) else set())
            args.recipe = apply_recipe(args, given)
        # After the recipe, so that its values are checked with the rest.
        validate_args(args)
    except (BadInput, DatasetError, InputError) as error:
        parser.error(str(error))
    return args


def validate_args(args) -> None:
    """Checks what can be checked without TensorFlow, fills dataset-dependent defaults.

    Raises ``BadInput``, or ``epose.core.cli.InputError`` for an output folder that cannot be written.
    """
    entry = dataset_entry(args.dataset_type)
    if args.loss_points is None:
        args.loss_points = entry.default_loss_points(args)
    if args.train_crop is not None:
        size = args.image_size or input_size_for_phi(args.phi)
        try:
            check_train_crop(args.train_crop, size)
        except ValueError as error:
            raise BadInput(f"--train-crop {args.train_crop} (the input is {size} px, --image-size or the phi's): "
                           f"{error} Give a larger --image-size or drop --train-crop.") from error
    if not 0.0 <= args.drop_connect_rate < 1.0:
        raise BadInput(f"--drop-connect-rate must be a probability in [0, 1) (0: off), got {args.drop_connect_rate:g}")
    if not 0.0 <= args.ema < 1.0:
        raise BadInput(f"--ema must be a momentum in [0, 1) (0: off), got {args.ema:g}; e.g. --ema 0.998")
    if args.warmup_steps < 0:
        raise BadInput(f"--warmup-steps must be >= 0, got {args.warmup_steps}")
    if args.warmup_steps and args.lr_schedule != "cosine":
        raise BadInput("--warmup-steps applies to --lr-schedule cosine; add --lr-schedule cosine or drop it")
    if args.workers < 0:
        raise BadInput(f"--workers must be >= 0, got {args.workers}")
    if not 0.0 <= args.score_threshold <= 1.0:
        raise BadInput(f"--score-threshold must be in [0, 1], got {args.score_threshold}")
    if args.scale_activation == "exp_offset" and not args.scale_offset >= 0:
        raise BadInput(f"--scale-offset must be >= 0, got {args.scale_offset}")
    if not args.volume_weight >= 0.0 or args.volume_weight == float("inf"):
        raise BadInput(f"--volume-weight must be a finite number >= 0, got {args.volume_weight}")
    if args.symmetric_loss == "add_s_volume" and not args.scale_subnet:
        raise BadInput("--symmetric-loss add_s_volume needs --scale-subnet (without a predicted scale "
                       "the extent term is always 0)")
    if args.rotation_weight != 1.0 and args.pose_loss != "disentangled":
        raise BadInput(f"--rotation-weight {args.rotation_weight:g} weighs the rotation against the translation "
                       f"term of --pose-loss disentangled; --pose-loss {args.pose_loss} has one term: add "
                       "--pose-loss disentangled or drop --rotation-weight")
    if args.scale_loss != "shared" and not args.scale_subnet:
        raise BadInput(f"--scale-loss {args.scale_loss} gives the predicted size its own loss term, which needs "
                       "--scale-subnet: add --scale-subnet or drop --scale-loss")
    if args.one_class and not entry.one_class:
        one_class_datasets = [name for name, other in DATASETS.items() if other.one_class]
        raise BadInput(f"--one-class applies to {' and '.join(one_class_datasets)}, not to {entry.name}")
    if args.one_class and args.loss_points != "cube":
        raise BadInput("--one-class joins 8 objects into one class whose prior is their average cube: "
                       "use --loss-points cube")
    if not entry.has_meshes and args.loss_points != "cube":
        raise BadInput(f"{entry.name} has no meshes: use --loss-points cube")
    check_dataset_path(args)
    if args.resume is None:
        check_output_folder(args.snapshot_path, "--snapshot-path")
    for option, folder in (("--validation-image-save-path", args.validation_image_save_path),
                           ("--tensorboard-dir", args.tensorboard_dir)):
        if folder:
            check_output_folder(folder, option)
    if args.weights not in (None, "imagenet"):
        if not os.path.isfile(args.weights):
            raise BadInput(f"--weights {args.weights!r}: no such file (give an .h5 weights file or 'imagenet')")
        with reading(f"--weights {args.weights}", "give a complete weights file"):
            check_weights_file(args.weights)
    if args.weights == "imagenet" and args.phi not in IMAGENET_NOTOP_SHA256:
        raise BadInput(f"--weights imagenet is known here for phi {sorted(IMAGENET_NOTOP_SHA256)}, not {args.phi}; "
                       "download efficientnet-b<phi> notop weights and pass the file")
