"""What the command-line scripts set before TensorFlow loads.

TensorFlow's C++ runtime logs INFO lines at start-up (CPU instruction sets,
oneDNN, and on a GPU machine a dozen device lines) that say nothing about
the user's run. ``quiet_tensorflow_startup`` hides that level only, so
warnings and errors still show, and only where the user has not chosen a
level: an exported ``TF_CPP_MIN_LOG_LEVEL`` (``0`` shows everything) wins.
This module imports nothing, so a script can call it before anything loads
TensorFlow.
"""

from __future__ import annotations

import os

# TF_CPP_MIN_LOG_LEVEL: 0 all, 1 no INFO, 2 no WARNING, 3 no ERROR.
TENSORFLOW_LOG_DEFAULTS = {"TF_CPP_MIN_LOG_LEVEL": "1"}


def quiet_tensorflow_startup(environ=None) -> dict:
    """Sets ``TENSORFLOW_LOG_DEFAULTS`` in ``environ`` (default os.environ) where unset; returns what it set.

    Has an effect only before TensorFlow is first imported in the process.
    """
    environ = os.environ if environ is None else environ
    chosen = {name: value for name, value in TENSORFLOW_LOG_DEFAULTS.items() if name not in environ}
    environ.update(chosen)
    return chosen
