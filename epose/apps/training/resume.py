"""Continuing a run: its saved arguments, its run folder and its last checkpoint.

A run folder (``epose.apps.runs``) keeps the arguments it was started with
in ``config.json`` and, after every finished epoch, the model and optimizer
variables with ``checkpoints/state.json``; ``--resume RUN`` continues at
the next epoch with the same optimizer state, learning rate and data order.
"""

from __future__ import annotations

import argparse
import pathlib

from epose.apps.runs import CHECKPOINT_DIR, CONFIG_FILE, STATE_FILE, BadInput, read_run_config, read_state
from generators.registry import dataset_entry

# Options a resumed run may change; everything else comes from its config.json.
RESUME_OVERRIDES = ("epochs", "lr", "workers", "multiprocessing", "max_queue_size", "run_eagerly",
                    "validation_image_save_path", "strategy")


def resumed_arguments(args, parser) -> argparse.Namespace:
    """The arguments saved in ``args.resume``'s config.json, with the ``RESUME_OVERRIDES`` given anew.

    An override counts as given when it differs from the parser's default.
    Raises ``BadInput`` when ``args.resume`` is not a run folder.
    """
    saved = read_run_config(args.resume)
    defaults = {action.dest: action.default for action in parser._actions if action.dest != "help"}
    # Options newer than the run's config.json take their defaults.
    merged = {**defaults, "recipe": {}, **saved["arguments"]}
    for name in RESUME_OVERRIDES:
        value = getattr(args, name)
        if value != defaults.get(name):
            merged[name] = value
    merged["resume"] = args.resume
    return argparse.Namespace(**merged)


def prepare_run_folder(args):
    """(run folder, resume state or None); raises ``BadInput`` if a new run's folder is taken.

    A new run goes to ``--snapshot-path`` / the dataset's run name
    (``object_NN``, ``occlusion``, ...).
    """
    if args.resume is not None:
        run_dir = pathlib.Path(args.resume)
        state = read_state(run_dir)
        if state is None:
            print(f"{run_dir} has no finished epoch yet (no {CHECKPOINT_DIR}/{STATE_FILE}); starting it from epoch 1.")
        return run_dir, state
    run_dir = pathlib.Path(args.snapshot_path) / dataset_entry(args.dataset_type).run_name(args)
    if (run_dir / CONFIG_FILE).exists():
        raise BadInput(f"{run_dir} already holds a run; continue it with --resume {run_dir} "
                       "or choose another --snapshot-path")
    return run_dir, None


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
    if args.lr_schedule != "plateau":
        # The schedule computes the rate from the restored iteration count.
        print(f"Resumed {run_dir} after epoch {state['epoch']} (optimizer iteration {iterations}, "
              f"--lr-schedule {args.lr_schedule}).")
        return int(state["epoch"])
    saved_lr = read_run_config(run_dir)["arguments"]["lr"]
    # The saved rate (with the plateau reductions) unless --lr was given anew.
    lr = state["learning_rate"] if args.lr == saved_lr else args.lr
    optimizer.learning_rate.assign(lr)
    print(f"Resumed {run_dir} after epoch {state['epoch']} (optimizer iteration {iterations}, learning rate {lr:g}).")
    return int(state["epoch"])
