"""The network of a training run: built for the dataset's classes, initial weights, frozen backbone, compiled."""

from __future__ import annotations

import keras

from efficientpose.model import build_efficientpose, original_optimizer
from efficientpose.schedules import WarmupCosine
from efficientpose.weights import WeightsMismatchError, load_weights
from epose.apps.runs import BadInput
from epose.core.config import (DEFAULT_LOSS_WEIGHTS, IMAGENET_NOTOP_SHA256, IMAGENET_URL, ROTATION_PARAMETERS,
                               ModelConfig)

# Names of the backbone layers (EfficientNet naming, fixed by the weight contract).
BACKBONE_PREFIXES = ("stem_", "block")


def create_model(args, generator, input_size=None):
    """Builds the EfficientPose / ePose model for the generator's classes (no weights loaded).

    ``input_size``: its input side in pixels; None: ``--image-size`` (or the phi's).
    """
    return build_efficientpose(
        args.phi, generator.num_classes(), scale_subnet=args.scale_subnet, norm=args.norm,
        scale_activation=args.scale_activation, score_threshold=args.score_threshold,
        freeze_bn=not args.no_freeze_bn, input_size=input_size or args.image_size, scale_offset=args.scale_offset,
        translation_scale_norm=float(generator.translation_scale_norm),
        num_rotation_parameters=ROTATION_PARAMETERS[args.rotation],
        depth_form=args.depth, depth_reference=depth_reference(generator),
        drop_connect_rate=args.drop_connect_rate,
    )


def depth_reference(generator) -> float:
    """The mean diameter of the generator's objects (dataset units), the anchor depth form's object size."""
    diameters = [float(d) for d in generator.get_objects_diameter_dict().values() if d and float(d) > 0]
    return sum(diameters) / len(diameters) if diameters else ModelConfig.depth_reference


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


def optimizer_of(args):
    """The original's Adam (clipnorm 0.001) at ``--lr``, or with ``--lr-schedule cosine`` a warm-up + cosine rate.

    With ``--ema M`` the optimizer also keeps an exponential moving average of the trained weights
    (momentum M, updated in every step); ``callbacks.AveragedWeights`` puts it into the model
    between epochs.
    """
    rate = args.lr
    if args.lr_schedule == "cosine":
        total = args.epochs * args.steps
        rate = WarmupCosine(args.lr, total, warmup_steps=min(args.warmup_steps, total))
    average = dict(use_ema=True, ema_momentum=args.ema) if args.ema else {}
    return original_optimizer(rate, **average)


def trace_training_step(model, batch) -> None:
    """Traces the compiled training step on one batch before ``fit``, leaving every variable as it was.

    On a CPU, the step that ``fit`` traces first from its dataset iterator
    runs markedly slower for the whole run than the same step traced first
    from a batch of arrays; tracing it here from ``batch`` gives ``fit`` the
    fast graph. The step really runs once, so the model's and the
    optimizer's variables (weights, BatchNorm statistics, Adam moments, the
    step counter) are saved before and put back after: training then goes on
    exactly as without this call.

    Args:
        model: a compiled EfficientPose (``model.training`` is traced).
        batch: (inputs, targets) of one training batch, as the training dataset yields them.
    """
    training = model.training
    if not training.optimizer.built:
        training.optimizer.build(training.trainable_variables)
    variables = list(training.variables) + list(training.optimizer.variables)
    saved = [variable.numpy() for variable in variables]
    training.train_on_batch(*batch)
    for variable, value in zip(variables, saved):
        variable.assign(value)
    training.reset_metrics()


def compile_model(model, generator, args) -> None:
    """The model's own compile: Adam (``optimizer_of``) and the original's losses, weighted 1 / 1 / ``--transformation-weight``.

    The loss points are the generator's ((C, P, 3) per class, dataset units).
    """
    weights = dict(DEFAULT_LOSS_WEIGHTS, transformation=args.transformation_weight)
    model.compile(optimizer=optimizer_of(args), loss_weights=weights,
                  model_points=generator.get_all_3d_model_points_array_for_loss(),
                  symmetric_loss=args.symmetric_loss, volume_weight=args.volume_weight,
                  pose_loss=args.pose_loss,
                  rotation_weight=args.rotation_weight, pose_weighting=args.pose_weighting,
                  scale_loss=args.scale_loss, run_eagerly=bool(args.run_eagerly))
