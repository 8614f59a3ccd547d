"""Training of EfficientPose / ePose; ``train.py`` is a thin wrapper around ``main``.

One module per concern:

* ``cli``: the command line (``build_parser``, ``parse_args``, the checks before any build);
* ``entry``: ``main``, which checks the command line before it imports TensorFlow;
* ``resume``: ``--resume`` (saved arguments, run folder, last checkpoint);
* ``distribute``: the tf.distribute strategy, the chief process, mixed precision;
* ``network``: the model of a run (build, initial weights, frozen backbone, compile);
* ``callbacks``: NaN guard, evaluation, best and resume checkpoints, learning rate, logs;
* ``run``: ``train`` (the whole run).

Nothing runs at import time, and the names below are imported on first use:
``cli`` and ``resume`` import no TensorFlow, so the command line is checked
before TensorFlow, any model or any dataset is touched.
"""

import importlib

# Public name -> the module that defines it.
_EXPORTS = {
    "load_run_model": "epose.apps.runs", "read_state": "epose.apps.runs",
    "build_parser": "epose.apps.training.cli", "parse_args": "epose.apps.training.cli",
    "main": "epose.apps.training.entry",
    "compile_model": "epose.apps.training.network", "create_model": "epose.apps.training.network",
    "EXIT_BAD_INPUT": "epose.apps.training.run", "EXIT_NAN": "epose.apps.training.run",
    "EXIT_OK": "epose.apps.training.run", "TrainResult": "epose.apps.training.run",
    "create_generators": "epose.apps.training.run", "train": "epose.apps.training.run",
    "train_with": "epose.apps.training.run",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
