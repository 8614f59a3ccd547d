"""The contract of every command line: exit codes, one message for bad input, Ctrl-C, options anywhere.

Every script (``train.py``, ``evaluate.py``, ``inference.py``, ``debug.py``,
``benchmark.py``, ``python -m generators.synthetic``) ends in one of three ways:

* ``EXIT_OK`` (0): done;
* ``EXIT_BAD_INPUT`` (2): bad input; one line ``PROG: error: MESSAGE`` on stderr
  that names the input, what is wrong with it and what would be right (argparse's
  own errors exit with 2 too);
* ``EXIT_INTERRUPTED`` (130, 128 + SIGINT, as shells report Ctrl-C): one line
  ``PROG: stopped ...`` saying what is left (training: how to resume).

Anything else is a bug and keeps its traceback. ``run_command`` maps the
exceptions to these codes; ``share_options`` and ``parse_args`` let a script
with dataset subcommands take its options before and after the subcommand.
Nothing here imports TensorFlow or the project's other modules.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import errno
import json
import math
import os
import sys

import yaml

EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130

# Errors of reading or writing what the user named: a file missing or unreadable, a
# truncated HDF5 file (h5py raises OSError), a file that is not JSON, YAML or text, a
# folder that cannot be written.
READ_WRITE_ERRORS = (OSError, json.JSONDecodeError, UnicodeDecodeError, yaml.YAMLError)

# What would be right, for the system errors a user can cause by the paths they give.
_ERRNO_HINTS = {
    errno.EACCES: "permission denied; choose a path you may use, or change its permissions",
    errno.EPERM: "operation not permitted; choose a path you may use, or change its permissions",
    errno.EROFS: "the file system is read-only; choose a folder on a writable one",
    errno.ENOSPC: "the disk is full; free some space or choose a folder on another disk",
    errno.EISDIR: "is a folder; give a file here",
    errno.ENOTDIR: "a part of the path is a file, not a folder; give a path made of folders",
    errno.ENOENT: "does not exist",
    errno.EEXIST: "exists already; remove it or choose another name",
}


class InputError(ValueError):
    """Input the user can fix; ``run_command`` prints it as one line and returns ``EXIT_BAD_INPUT``."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with the line to print instead of the traceback (e.g. how to resume)."""


def describe(error) -> str:
    """One line for an input error: the message, or for a system error its path and what would be right."""
    if isinstance(error, OSError) and error.errno in _ERRNO_HINTS:
        where = error.filename if error.filename is not None else error.strerror
        return f"{where}: {_ERRNO_HINTS[error.errno]}"
    if isinstance(error, json.JSONDecodeError):
        return f"not valid JSON ({error})"
    if isinstance(error, UnicodeDecodeError):
        return f"not a text file ({error})"
    if isinstance(error, yaml.YAMLError):
        return f"not valid YAML ({error})"
    return str(error) or type(error).__name__


def _one_line(text) -> str:
    return " ".join(str(text).split())


def run_command(main, argv=None, *, prog, input_errors=()) -> int:
    """Runs ``main(argv)`` under the contract; returns the exit code.

    Args:
        main: callable(argv) -> exit code (None counts as ``EXIT_OK``).
        argv: the arguments without the program name (None: sys.argv[1:], as ``main`` reads it).
        prog: the script's name for the messages (``"train.py"``).
        input_errors: exception classes that mean bad input besides ``InputError`` and
            ``READ_WRITE_ERRORS`` (e.g. a dataset error of the data layer).
    Returns:
        ``main``'s code, ``EXIT_BAD_INPUT`` after one line ``PROG: error: ...`` on stderr, or
        ``EXIT_INTERRUPTED`` after one line ``PROG: stopped ...``. argparse's ``SystemExit``
        and any other exception (a bug, with its traceback) pass through.
    """
    try:
        code = main(argv)
    except KeyboardInterrupt as error:
        message = str(error) if isinstance(error, Interrupted) and str(error) else "stopped (interrupted)"
        print(f"{prog}: {_one_line(message)}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    except (InputError, *input_errors, *READ_WRITE_ERRORS) as error:
        print(f"{prog}: error: {_one_line(describe(error))}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT
    return EXIT_OK if code is None else int(code)


@contextlib.contextmanager
def reading(what, right=None):
    """Turns a read or write error inside the block into an ``InputError`` that names ``what``.

    For files whose errors do not name them (h5py's ``OSError`` of a truncated file,
    ``json.JSONDecodeError``):

        with reading(f"--weights {path}", "give a complete .h5 weights file"):
            load_weights(model, path)
    """
    try:
        yield
    except READ_WRITE_ERRORS as error:
        raise InputError(f"{what}: {describe(error)}" + (f"; {right}" if right else "")) from error


# === Values and paths ===


def positive_int(text) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def positive_float(text) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {value}")
    return value


def _existing_ancestor(path) -> str:
    """``path`` itself if it exists, else its nearest existing parent folder (or file)."""
    current = os.path.abspath(os.fspath(path))
    while not os.path.lexists(current):
        parent = os.path.dirname(current)
        if parent == current:
            break
        current = parent
    return current


def _check_creatable(folder, option, path) -> None:
    """Raises ``InputError`` (naming ``option`` and ``path``) unless ``folder`` can be written or created."""
    base = _existing_ancestor(folder)
    if not os.path.isdir(base):
        raise InputError(f"{option} {os.fspath(path)}: {base} is a file, not a folder; give a path under a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"{option} {os.fspath(path)}: the folder {base} cannot be written (no permission or a "
                         "read-only file system); choose a folder you can write")


def check_output_folder(path, option) -> None:
    """Raises ``InputError`` unless ``path`` is a folder that can be written, or can be created.

    Checked before any work, so that a run does not fail at its end; ``option``
    (``"--output"``) names the flag in the message.
    """
    if os.path.exists(path) and not os.path.isdir(path):
        raise InputError(f"{option} {os.fspath(path)} is a file; give a folder (a new one, or an existing folder)")
    _check_creatable(path, option, path)


def check_output_file(path, option, example="out") -> None:
    """Raises ``InputError`` unless ``path`` is a file that can be (over)written, or created.

    ``example``: a file name the message proposes inside a folder given by mistake (``"report.json"``).
    """
    if os.path.isdir(path):
        raise InputError(f"{option} {os.fspath(path)} is a folder; give a file name "
                         f"(e.g. {os.path.join(os.fspath(path), example)})")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise InputError(f"{option} {os.fspath(path)} cannot be written (no permission); choose another file")
    _check_creatable(os.path.dirname(os.path.abspath(os.fspath(path))), option, path)


# === Options before and after a subcommand ===


def share_options(parser, title=None) -> argparse.ArgumentParser:
    """Makes every subcommand of ``parser`` accept ``parser``'s own options too.

    ``evaluate.py --weights W linemod PATH --object-id 8 --report r.json`` then
    parses as ``evaluate.py --weights W --report r.json linemod PATH --object-id 8``.
    Each subcommand gets a copy of each top-level option whose flags it does not
    use itself, with the default ``argparse.SUPPRESS``: the copy sets its attribute
    only when given after the subcommand, and then wins over the same option
    before it. A required option becomes required on either side (checked by
    ``parse_args``). Call it after the last ``add_argument``.
    """
    subcommands = [action for action in parser._actions if isinstance(action, argparse._SubParsersAction)]
    required = [action for action in parser._actions if action.required and action.option_strings]
    for action in required:
        action.required = False
    parser.required_anywhere = getattr(parser, "required_anywhere", []) + required
    title = title or f"options of {parser.prog} (accepted before or after the dataset too)"
    for subcommand in subcommands:
        for subparser in subcommand.choices.values():
            group = subparser.add_argument_group(title)
            for action in parser._actions:
                if not action.option_strings or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
                    continue
                if any(flag in subparser._option_string_actions for flag in action.option_strings):
                    continue  # the subcommand's own option of that name wins
                shared = copy.copy(action)
                shared.default, shared.required = argparse.SUPPRESS, False
                group._add_action(shared)
    return parser


def parse_args(parser, argv=None) -> argparse.Namespace:
    """``parser.parse_args(argv)`` with the required options of ``share_options`` checked on either side."""
    args = parser.parse_args(argv)
    missing = [action for action in getattr(parser, "required_anywhere", ()) if getattr(args, action.dest) is None]
    if missing:
        parser.error("the following arguments are required: " + ", ".join("/".join(a.option_strings) for a in missing))
    return args
