"""The entry point of ``train.py``: the command line is checked before TensorFlow is imported.

``cli`` parses and checks the command line without TensorFlow; ``run``, which
trains, imports it. Nothing imports this module but ``train.py`` (and the
package's ``main``), so the late import below closes no cycle.
"""

from __future__ import annotations

from epose.apps.cli_contract import run_cli
from epose.apps.training.cli import parse_args


def main(argv=None) -> int:
    """Parses ``argv`` (default sys.argv[1:]) and trains; returns the exit code (0, 2 bad input, 3 NaN loss,
    130 on Ctrl-C). A mistake in the command line is answered in about a second."""
    return run_cli(_train, argv, prog="train.py")


def _train(argv) -> int:
    args = parse_args(argv)
    # Only once the command line holds: the training modules import TensorFlow.
    from epose.apps.training.run import train_with

    return train_with(args).exit_code
