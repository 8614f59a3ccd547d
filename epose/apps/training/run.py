"""A training run: parse -> validate -> generators -> model -> compile -> callbacks -> fit.

The run folder is ``--snapshot-path`` plus the dataset's run name
(``object_NN``, ``occlusion``, ``nuscenes``, ``kitti``, as the original);
``config.json`` there holds the model configuration (ModelConfig), the
dataset and the training arguments, and ``epose.apps.runs.load_run_model``
rebuilds the model from it. The callbacks write the rest
(``epose.apps.training.callbacks``).

Bad input (a missing dataset folder or weights file, an object id the
dataset lacks, ``--batch-size 0``, an ``--image-size`` that is not a
multiple of 128, incompatible weights, ...) ends with a message and exit
code 2 (``EXIT_BAD_INPUT``), checked before any model is built where
possible; a loss that becomes NaN or infinite stops training with exit
code 3 (``EXIT_NAN``) and leaves the last good checkpoint in place. Ctrl-C
ends it at the end of the step in progress (a second one at once,
``callbacks.InterruptBetweenSteps``) with code 130 and one line saying how
to resume; the run folder is
locked while the run lasts (``resume.locked_run_folder``), and a resumed run
rewrites ``config.json`` only once an epoch has finished, so a resume that
fails leaves it as it was.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import pathlib
import shlex
import sys
import time

import keras

from epose.apps.runs import (CHECKPOINT_DIR, CONFIG_FILE, HISTORY_FILE, RUN_FORMAT, RUN_VERSION, STATE_FILE, BadInput,
                             cubes_record, priors_record, read_state)
from epose.apps.training import network
from epose.apps.training.callbacks import (InterruptBetweenSteps, NaNLossError, Progress, copy_weights, create_callbacks,
                                          monitors)
from epose.apps.training.cli import ORIGINAL_STEPS, parse_args
from epose.apps.training.distribute import (create_strategy, is_chief, precision_policy, set_precision,
                                            sharded_batches)
from epose.apps.training.recipe import warmup_steps
from epose.apps.training.resume import locked_run_folder, restore_checkpoint
from epose.core.cli import EXIT_BAD_INPUT, EXIT_OK, Interrupted
from epose.core.files import write_atomically
from generators import registry
from generators.keras_dataset import StepDataset

EXIT_NAN = 3
# Runs of at least this many steps trace the step once more before fit
# (network.trace_training_step): the second trace costs about as much as the
# first, and the faster steps repay it within this many steps on a CPU.
TRACE_FIRST_MIN_STEPS = 100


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


# === Data ===


def create_generators(args, augment=True) -> dict:
    """Training and evaluation generators of the arguments.

    ``augment`` False gives a training split without any augmentation (to
    look at the training images as they are, not to train on).

    Returns:
        dict ``train`` (augmented unless ``augment`` is False, shuffled; windows with
        ``--train-crop``, whose whole images its ``whole_image_inputs`` gives) and
        ``validation`` (test split, in order, no
        augmentation), the latter with the training split's class priors where the
        dataset has no meshes. Raises
        ``registry.DatasetError`` for a dataset that cannot be read.
    """
    # The built-in dataset's folder goes into args once, so config.json records it.
    registry.resolve_dataset_path(args)
    options = dict(phi=args.phi, image_size=args.image_size, batch_size=args.batch_size, points=args.loss_points,
                   num_points=args.num_loss_points, scale_targets=args.scale_subnet, seed=args.seed)
    if getattr(args, "loss_model_from", None) is not None:
        options["loss_model_from"] = args.loss_model_from
    augmentation = {}
    # Unset (also in the configurations of older runs): the original's full circle, (0, 360).
    if getattr(args, "rotation_augmentation", None) is not None:
        augmentation["rotation_range"] = (-args.rotation_augmentation, args.rotation_augmentation)
    train = registry.create_generator(
        args, "train", shuffle=True, use_6dof_augmentation=augment and not args.no_6dof_augmentation,
        use_color_augmentation=augment and not args.no_color_augmentation, train_crop=getattr(args, "train_crop", None),
        **options, **augmentation)
    generators = {"train": train}
    if not registry.dataset_entry(args.dataset_type).has_meshes:
        options["size_priors"] = train.size_priors_m
    generators["validation"] = registry.create_generator(args, "test", shuffle=False, use_6dof_augmentation=False,
                                                         use_color_augmentation=False, **options)
    return generators


def _complete_arguments(args) -> None:
    """Fills the defaults that depend on the dataset, and the seed, printing each."""
    for name, value in registry.fill_defaults(args).items():
        print(f"--{name.replace('_', '-')} not given: using {value}")
    if args.recipe and args.resume is None:
        chosen = ", ".join(f"--{name.replace('_', '-')}" + ("" if value is True else f" {value}")
                           for name, value in args.recipe.items())
        print(f"No dataset folder: training from random weights on the built-in synthetic data with the "
              f"from-scratch recipe ({chosen}; see epose/apps/training/recipe.py). Give a dataset folder "
              "for the original's settings.")
    if args.seed is None:
        args.seed = int.from_bytes(os.urandom(4), "little") & 0x7FFFFFFF


def run_config(args, model, generator, chosen) -> dict:
    """The ``config.json`` of a run (format ``RUN_FORMAT``)."""
    path = registry.dataset_entry(args.dataset_type).dataset_path(args)
    arguments = {k: v for k, v in vars(args).items() if k != "resume"}
    return {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        "model": model.config.to_dict(),
        "dataset": {"type": args.dataset_type, "path": str(pathlib.Path(path).resolve()) if path else None,
                    "class_to_name": generator.class_to_name, "image_size": generator.image_size,
                    "loss_points": args.loss_points, "translation_scale_norm": generator.translation_scale_norm,
                    # inference.py and the exports draw each class with its own cube.
                    "cubes": cubes_record(generator.get_bbox_3d_dict()),
                    # what a predicted scale multiplies: not the class's cube with --loss-model-from
                    "class_priors": priors_record(generator.get_class_priors())},
        "arguments": json.loads(json.dumps(arguments, default=str)),
        "monitors": chosen,
        "files": {"best": f"phi_{args.phi}_{args.dataset_type}_best_{chosen['best']}.h5",
                  "state": f"{CHECKPOINT_DIR}/{STATE_FILE}", "history": HISTORY_FILE},
    }


def _data(args, synthetic):
    """The generators, with ``--steps`` filled in; raises ``BadInput`` for an unusable dataset."""
    print("Creating the generators ...", flush=True)
    try:
        generators = create_generators(args)
    except registry.DatasetError as error:
        raise BadInput(str(error)) from error
    train_generator = generators["train"]
    if args.steps is None:
        args.steps = len(train_generator) if synthetic else ORIGINAL_STEPS
        print(f"--steps not given: {args.steps} steps per epoch"
              + (f" (one pass over the {train_generator.size()} training images)" if synthetic else ""))
    if args.compute_val_loss and generators["validation"].size() == 0:
        raise BadInput("--compute-val-loss needs validation images, but the evaluation split is empty")
    return generators


def _model(args, strategy, generator, run_dir, state):
    """(model, trainer, first epoch to run), built in the strategy's scope.

    ``model`` has the run's input size: it is evaluated, saved and returned.
    ``trainer`` is what ``fit`` trains, loaded, frozen and compiled: the model
    itself, or with ``--train-crop`` a model of the same layers and weights at
    the window's size (``CopyWeights`` hands its weights to ``model``).
    """
    with strategy.scope():
        model = network.create_model(args, generator)
        trainer = model
        if getattr(args, "train_crop", None):
            trainer = network.create_model(args, generator, input_size=args.train_crop)
        if args.weights and state is None:
            network.load_initial_weights(trainer, args.weights)
        if args.freeze_backbone:
            print(f"Froze {network.freeze_backbone(trainer)} backbone layers.")
        network.compile_model(trainer, generator, args)
        initial_epoch = 0 if state is None else restore_checkpoint(trainer, run_dir, state, args)
    if trainer is not model:
        copy_weights(trainer, model)
    return model, trainer, initial_epoch


def _fit(model, data, validation_generator, args, callbacks, run_dir, initial_epoch) -> TrainResult:
    """Runs ``fit``; a NaN loss ends it with ``EXIT_NAN`` and a message naming the last good checkpoint."""
    # Progress replaces Keras's bar (which writes a line per step and colour codes into a log file).
    verbose = 0 if any(isinstance(callback, Progress) for callback in callbacks) else 1
    remaining = (args.epochs - initial_epoch) * args.steps
    if remaining >= TRACE_FIRST_MIN_STEPS and not args.run_eagerly and \
            model.training.distribute_strategy.num_replicas_in_sync == 1:
        print("Tracing the training step on one batch (the fast graph on a CPU; the weights are kept) ...",
              flush=True)
        start = time.monotonic()
        network.trace_training_step(model, data[0])
        print(f"Traced in {time.monotonic() - start:.1f} s.", flush=True)
    try:
        with InterruptBetweenSteps() as interrupt:
            history = model.training.fit(
                data, epochs=args.epochs, initial_epoch=initial_epoch, verbose=verbose,
                callbacks=[*callbacks, interrupt],
                # A PyDataset knows its length; the sharded multi-worker stream is endless.
                steps_per_epoch=None if isinstance(data, StepDataset) else args.steps,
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
    finally:
        _close_stopped_epoch(data)
    return TrainResult(EXIT_OK, run_dir, model, dict(history.history), initial_epoch)


def _close_stopped_epoch(data) -> int:
    """Closes the epoch generators that a ``fit`` on ``data`` left suspended; returns how many it closed.

    A ``fit`` stopped inside an epoch (a budget, Ctrl-C, a NaN loss) leaves Keras's generator of
    that epoch suspended, in a reference cycle with the tf.data iterator it reads. The garbage
    collector frees such a cycle in no set order; where it frees the dataset's generator function
    before the iterator, the iterator's finalizer fails and TensorFlow prints a "Could not find
    callback with key=pyfunc_N" trace, long after the run ended well. Closed here, the generator
    lets go of the iterator at once, while its dataset still lives.

    Args:
        data: what ``fit`` was given (a ``keras.utils.PyDataset`` such as ``StepDataset``; anything
            else is left alone).
    """
    if not isinstance(data, keras.utils.PyDataset):
        return 0
    try:
        from keras.src.trainers.epoch_iterator import EpochIterator
    except ImportError:  # a Keras laid out otherwise: nothing here knows what its fit leaves behind
        return 0
    closed = 0
    for thing in gc.get_objects():
        if isinstance(thing, EpochIterator) and \
                getattr(getattr(thing, "data_adapter", None), "py_dataset", None) is data:
            suspended = getattr(thing, "_epoch_iterator", None)
            if suspended is not None and hasattr(suspended, "close"):
                suspended.close()
                closed += 1
    return closed


def train(argv=None, extra_callbacks=()) -> TrainResult:
    """Runs the whole training; ``main`` wraps it with exit codes.

    Args:
        argv: command-line arguments (without the program name); None: sys.argv.
        extra_callbacks: further keras callbacks (tests), run after the others.
    Returns:
        TrainResult. Raises ``BadInput`` for bad input, ``epose.core.cli.Interrupted``
        (a KeyboardInterrupt naming the resume command) on Ctrl-C.
    """
    return train_with(parse_args(argv), extra_callbacks)


def train_with(args, extra_callbacks=()) -> TrainResult:
    """``train`` of arguments that ``epose.apps.training.cli.parse_args`` has parsed and checked."""
    _complete_arguments(args)
    with locked_run_folder(args, write=is_chief()) as (run_dir, state):
        try:
            return _train(args, run_dir, state, extra_callbacks)
        except KeyboardInterrupt:
            raise Interrupted(_resume_hint(run_dir)) from None


def _resume_hint(run_dir) -> str:
    """The line printed on Ctrl-C: how to continue the run, if there is one to continue."""
    if (pathlib.Path(run_dir) / CONFIG_FILE).is_file():
        return f"stopped; resume with python train.py --resume {shlex.quote(str(run_dir))}"
    return f"stopped before the run started in {run_dir}; there is nothing to resume, run the command again"


def _train(args, run_dir, state, extra_callbacks) -> TrainResult:
    """``train`` in the locked run folder."""
    print(f"Run folder: {run_dir}")

    keras.utils.set_random_seed(args.seed)
    strategy = create_strategy(args.strategy)
    replicas = strategy.num_replicas_in_sync
    if args.batch_size % replicas:
        raise BadInput(f"--batch-size {args.batch_size} must be a multiple of the {replicas} replicas of "
                       f"--strategy {args.strategy} (it is the global batch)")
    if args.ema and precision_policy(args.mixed_precision) == "mixed_float16":
        # Under float16 Keras wraps the optimizer in a loss-scale optimizer, which hides the average's slots.
        raise BadInput(f"--ema {args.ema:g} does not combine with float16, which --mixed-precision chose here: "
                       "train in float32, give --mixed-precision bf16, or drop --ema")
    policy = set_precision(args.mixed_precision)

    synthetic = registry.dataset_entry(args.dataset_type).dataset_path(args) is None
    generators = _data(args, synthetic)
    train_generator, validation_generator = generators["train"], generators["validation"]
    if args.recipe and args.lr_schedule == "cosine" and args.warmup_steps == 0:
        args.warmup_steps = warmup_steps(args.epochs, args.steps)
    print(f"Building EfficientPose phi {args.phi} ({train_generator.num_classes()} classes, input "
          f"{train_generator.image_size} px, {replicas} replica(s), {policy}) ...", flush=True)
    start = time.monotonic()
    model, trainer, initial_epoch = _model(args, strategy, train_generator, run_dir, state)
    print(f"Built in {time.monotonic() - start:.1f} s: {model.training.count_params():,} parameters.", flush=True)
    if trainer is not model:
        print(f"Training on {args.train_crop} px windows of the {train_generator.image_size} px input (--train-crop); "
              f"evaluated, saved and exported at {train_generator.image_size} px.", flush=True)

    config = run_config(args, model, train_generator, monitors(args, validation_generator))
    write_files = is_chief()
    # A resumed run keeps its config.json until an epoch has finished (ResumeCheckpoint writes it).
    if write_files and args.resume is None:
        write_atomically(run_dir / CONFIG_FILE, json.dumps(config, indent=2, default=str))
    callbacks = create_callbacks(model, validation_generator, args, run_dir, config, state, write_files,
                                 train_generator=train_generator, write_config=args.resume is not None,
                                 trainer=trainer)
    callbacks += list(extra_callbacks)
    if initial_epoch >= args.epochs:
        print(f"{run_dir} finished {initial_epoch} epochs already (--epochs {args.epochs}); nothing to do.")
        return TrainResult(EXIT_OK, run_dir, model, {}, initial_epoch)
    if args.strategy == "multi_worker":
        data = sharded_batches(strategy, StepDataset(train_generator, args.steps), initial_epoch * args.steps)
    else:
        data = StepDataset(train_generator, args.steps, epoch=initial_epoch, workers=max(args.workers, 1),
                           use_multiprocessing=args.multiprocessing, max_queue_size=args.max_queue_size)
    result = _fit(trainer, data, validation_generator, args, callbacks, run_dir, initial_epoch)
    if trainer is not model:
        copy_weights(trainer, model)
        result = dataclasses.replace(result, model=model)
    return result

