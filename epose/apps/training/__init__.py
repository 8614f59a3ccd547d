"""Training of EfficientPose / ePose; ``train.py`` is a thin wrapper around ``main``.

One module per concern:

* ``cli``: the command line (``build_parser``, ``parse_args``, the checks before any build);
* ``resume``: ``--resume`` (saved arguments, run folder, last checkpoint);
* ``distribute``: the tf.distribute strategy, the chief process, mixed precision;
* ``network``: the model of a run (build, initial weights, frozen backbone, compile);
* ``callbacks``: NaN guard, evaluation, best and resume checkpoints, learning rate, logs;
* ``run``: ``train`` (the whole run) and ``main`` (with exit codes).

Nothing runs at import time; the command line is checked before any model
or dataset is touched.
"""

from epose.apps.runs import load_run_model, read_state
from epose.apps.training.cli import build_parser, parse_args
from epose.apps.training.network import compile_model, create_model
from epose.apps.training.run import EXIT_BAD_INPUT, EXIT_NAN, EXIT_OK, TrainResult, create_generators, main, train

__all__ = [
    "EXIT_BAD_INPUT", "EXIT_NAN", "EXIT_OK", "TrainResult", "build_parser", "compile_model", "create_generators",
    "create_model", "load_run_model", "main", "parse_args", "read_state", "train",
]
