"""Continuing a run: its saved arguments, its run folder and its last checkpoint.

A run folder (``epose.apps.runs``) keeps the arguments it was started with
in ``config.json`` and, after every finished epoch, the model and optimizer
variables with ``checkpoints/state.json``; ``--resume RUN`` continues at
the next epoch with the same optimizer state, learning rate and data order.

A run folder is written by one process at a time: ``locked_run_folder``
holds ``RUN/.lock`` (``epose.core.locks``: the owner's PID, created with
O_EXCL; a dead owner's lock is taken over) while the run lasts, and a second
run into the folder stops with the PID holding it. Under the lock, the
leftovers of a killed run are removed (a partial ``checkpoints/tmp-*.weights.h5``,
the temporary files of atomic writes, an epoch file that ``state.json`` does
not name) and ``history.csv`` keeps only whole rows of the epochs that
``state.json`` counts, so a resumed run never writes a duplicate or glued row.
"""

from __future__ import annotations

import argparse
import contextlib
import pathlib

from epose.apps.runs import (CHECKPOINT_DIR, CONFIG_FILE, HISTORY_FILE, STATE_FILE, BadInput, check_weights_file,
                             read_run_config, read_state)
from epose.core import cli
from epose.core.files import write_atomically
from epose.core.locks import FolderLock, FolderLocked
from generators.registry import dataset_entry

# Options a resumed run may change; everything else comes from its config.json.
RESUME_OVERRIDES = ("epochs", "lr", "workers", "multiprocessing", "max_queue_size", "run_eagerly",
                    "validation_image_save_path", "strategy", "log_every")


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


def prepare_run_folder(args, writer=True):
    """(run folder, resume state or None); raises ``BadInput`` if a new run's folder is taken.

    A new run goes to ``--snapshot-path`` / the dataset's run name
    (``object_NN``, ``occlusion``, ...). A process that does not write the
    folder (``writer`` False: a multi-worker task other than the chief) takes
    it as it is, since the chief may have begun writing it.
    """
    if args.resume is not None:
        run_dir = pathlib.Path(args.resume)
        with cli.reading(f"--resume {run_dir}", f"the resume state is damaged; restore {STATE_FILE} or delete it "
                                                "to restart the run from epoch 1"):
            state = read_state(run_dir)
        if state is not None:
            # A damaged checkpoint is found here, before the data and the model are built.
            with cli.reading(f"--resume {run_dir}: the checkpoint {CHECKPOINT_DIR}/{state['weights']}",
                             f"it is damaged; delete {CHECKPOINT_DIR}/{STATE_FILE} and the checkpoint to "
                             "restart the run from epoch 1"):
                check_weights_file(run_dir / CHECKPOINT_DIR / state["weights"])
        else:
            print(f"{run_dir} has no finished epoch yet (no {CHECKPOINT_DIR}/{STATE_FILE}); starting it from epoch 1.")
        return run_dir, state
    run_dir = pathlib.Path(args.snapshot_path) / dataset_entry(args.dataset_type).run_name(args)
    if writer and (run_dir / CONFIG_FILE).exists():
        raise BadInput(f"{run_dir} already holds a run; continue it with --resume {run_dir} "
                       "or choose another --snapshot-path")
    return run_dir, None


def _folder_option(args):
    return f"--resume {args.resume}" if args.resume is not None else f"--snapshot-path {args.snapshot_path}"


@contextlib.contextmanager
def locked_run_folder(args, write=True):
    """(run folder, resume state or None), the folder locked and cleaned for the block.

    Args:
        args: the checked arguments (``--resume`` or ``--snapshot-path``).
        write: whether this process writes the folder (False for a non-chief
            multi-worker task: no lock, nothing removed).
    Raises:
        BadInput: another live process holds the folder (the message names its
            PID), the folder cannot be written, or a new run's folder is taken.
    """
    if not write:
        yield prepare_run_folder(args, writer=False)
        return
    if args.resume is not None:
        run_dir = pathlib.Path(args.resume)
    else:
        run_dir = pathlib.Path(args.snapshot_path) / dataset_entry(args.dataset_type).run_name(args)
    # The folders the lock creates: removed again if the run ends before writing anything.
    created = [folder for folder in (run_dir, *run_dir.parents) if not folder.exists()]
    lock = FolderLock(run_dir)
    try:
        lock.acquire()
    except FolderLocked as error:
        raise BadInput(f"{error}; wait until that run ends or stop it, or choose another --snapshot-path") from None
    except OSError as error:
        raise BadInput(f"{_folder_option(args)}: cannot write the run folder {run_dir} ({cli.describe(error)})") \
            from error
    try:
        run_dir, state = prepare_run_folder(args)
        remove_leftovers(run_dir, state)
        trim_history(run_dir / HISTORY_FILE, 0 if state is None else int(state["epoch"]))
        yield run_dir, state
    finally:
        lock.release()
        for folder in created:  # deepest first; rmdir removes only an empty folder
            with contextlib.suppress(OSError):
                folder.rmdir()


def remove_leftovers(run_dir, state) -> list:
    """Removes what a killed run left in ``run_dir``; returns the removed paths.

    Partial resume checkpoints (``checkpoints/tmp-*.weights.h5``), the
    temporary files of atomic writes (``.NAME.*.tmp``), and epoch files that
    ``state`` does not name (written just before a kill, or all of them when
    no epoch is recorded). Only call it holding the folder's lock.
    """
    run_dir = pathlib.Path(run_dir)
    checkpoints = run_dir / CHECKPOINT_DIR
    keep = None if state is None else state.get("weights")
    leftovers = [*checkpoints.glob("tmp-*.weights.h5"), *checkpoints.glob(".*.tmp"), *run_dir.glob(".*.tmp")]
    leftovers += [path for path in checkpoints.glob("epoch-*.weights.h5") if path.name != keep]
    for path in leftovers:
        path.unlink(missing_ok=True)
    return leftovers


def _epoch_of(row):
    """The epoch index (history.csv's first column, from 0) of a row, or None."""
    try:
        return int(row.split(",", 1)[0])
    except ValueError:
        return None


def trim_history(path, epochs) -> None:
    """Keeps in a ``history.csv`` the header and one whole row per epoch index below ``epochs``.

    Rows of epochs that ``state.json`` does not count (written just before a
    kill), a last row cut off by a kill (no line end) and repeated epochs (the
    last one wins) go; the file is rewritten atomically, and removed when no
    epoch is kept.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        return
    text = path.read_text(encoding="utf-8")
    lines = [line for line in text.splitlines(keepends=True) if line.endswith("\n")]
    rows = {}
    for row in lines[1:]:
        epoch = _epoch_of(row)
        if epoch is not None and 0 <= epoch < epochs:
            rows[epoch] = row
    if not rows:
        path.unlink()
        return
    trimmed = lines[0] + "".join(rows[epoch] for epoch in sorted(rows))
    if trimmed != text:
        write_atomically(path, trimmed)


def restore_checkpoint(model, run_dir, state, args) -> int:
    """Loads the resume checkpoint (model and optimizer variables) and the learning rate; returns the epoch."""
    path = pathlib.Path(run_dir) / CHECKPOINT_DIR / state["weights"]
    if not path.is_file():
        raise BadInput(f"{run_dir}/{CHECKPOINT_DIR}/{STATE_FILE} names {path.name}, which does not exist")
    optimizer = model.training.optimizer
    optimizer.build(model.training.trainable_variables)
    with cli.reading(f"--resume {run_dir}: the checkpoint {path}", "it is damaged; delete "
                     f"{CHECKPOINT_DIR}/{STATE_FILE} and the checkpoint to restart the run from epoch 1"):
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
