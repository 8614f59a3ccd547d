"""The command-line contract (``epose.core.cli``) with the input errors of the applications' layers.

Every script's ``main(argv=None)`` returns ``run_cli(_main, argv, prog=...)``:
exit 0, 2 with one message for bad input, 130 with one line for Ctrl-C, and
a traceback only for a bug. The errors that mean bad input are listed here
once: ``epose.core.cli.InputError`` and the read / write errors of
``epose.core.cli.READ_WRITE_ERRORS``, plus the applications' ``BadInput``,
the data layer's ``DatasetError`` and the meshes' ``MeshError``.
"""

from __future__ import annotations

from epose.apps.runs import BadInput
from epose.core.cli import run_command
from epose.core.meshes import MeshError
from generators.registry import DatasetError

APP_INPUT_ERRORS = (BadInput, DatasetError, MeshError)


def run_cli(main, argv=None, *, prog) -> int:
    """``epose.core.cli.run_command`` with ``APP_INPUT_ERRORS``; returns the exit code."""
    return run_command(main, argv, prog=prog, input_errors=APP_INPUT_ERRORS)
