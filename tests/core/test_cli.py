"""The command-line contract (epose.core.cli) and the folder locks (epose.core.locks), in process."""

import argparse
import errno
import json
import os
import socket
import subprocess
import sys

import pytest

from epose.core import cli, locks


def _dead_pid():
    """The PID of a process that has ended (and been reaped)."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


# === run_command ===


def test_exit_codes_and_one_line_messages(capsys):
    def bad(argv):
        raise cli.InputError("--x 3: must be even\n(got an odd one)")

    assert cli.run_command(bad, prog="t.py") == cli.EXIT_BAD_INPUT == 2
    assert capsys.readouterr().err == "t.py: error: --x 3: must be even (got an odd one)\n"

    def denied(argv):
        raise PermissionError(errno.EACCES, "Permission denied", "/ro/report.json")

    assert cli.run_command(denied, prog="t.py") == 2
    assert capsys.readouterr().err == ("t.py: error: /ro/report.json: permission denied; choose a path you may use, "
                                       "or change its permissions\n")

    def interrupted(argv):
        raise cli.Interrupted("stopped; resume with python train.py --resume RUN")

    assert cli.run_command(interrupted, prog="train.py") == cli.EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "train.py: stopped; resume with python train.py --resume RUN\n"

    def ctrl_c(argv):
        raise KeyboardInterrupt

    assert cli.run_command(ctrl_c, prog="t.py") == 130
    assert capsys.readouterr().err == "t.py: stopped (interrupted)\n"
    assert cli.run_command(lambda argv: None, prog="t.py") == 0
    assert cli.run_command(lambda argv: 3, ["a"], prog="t.py") == 3


def test_a_bug_keeps_its_traceback_and_argparse_its_exit():
    def bug(argv):
        raise ZeroDivisionError("a bug")

    with pytest.raises(ZeroDivisionError):
        cli.run_command(bug, prog="t.py")
    with pytest.raises(SystemExit):
        cli.run_command(lambda argv: argparse.ArgumentParser().parse_args(["--nope"]), prog="t.py")


def test_reading_names_the_input(tmp_path):
    damaged = tmp_path / "state.json"
    damaged.write_text('{"epoch": 1, "weig')
    with pytest.raises(cli.InputError, match=r"^--resume RUN: not valid JSON \(.*\); restore it$"):
        with cli.reading("--resume RUN", "restore it"):
            json.loads(damaged.read_text())
    with pytest.raises(cli.InputError, match="--weights w.h5: Unable to open file"):
        with cli.reading("--weights w.h5"):
            raise OSError("Unable to open file (truncated file: eof = 10)")  # h5py names no file


def test_output_checks(tmp_path):
    a_file = tmp_path / "taken.json"
    a_file.write_text("{}")
    cli.check_output_folder(tmp_path / "new" / "deeper", "--output")
    cli.check_output_file(tmp_path / "new" / "report.json", "--report")
    with pytest.raises(cli.InputError, match=r"--output .*taken.json is a file; give a folder"):
        cli.check_output_folder(a_file, "--output")
    with pytest.raises(cli.InputError, match=r"--report .* is a folder; give a file name \(e\.g\. .*report.json\)"):
        cli.check_output_file(tmp_path, "--report", "report.json")
    with pytest.raises(cli.InputError, match=r"taken.json is a file, not a folder"):
        cli.check_output_file(a_file / "report.json", "--report")
    with pytest.raises(argparse.ArgumentTypeError, match="expected an integer >= 1, got -1"):
        cli.positive_int("-1")


def test_options_after_the_subcommand_and_required_on_either_side(capsys):
    parser = argparse.ArgumentParser(prog="t.py")
    subcommands = parser.add_subparsers(dest="dataset_type")
    linemod = subcommands.add_parser("linemod")
    linemod.add_argument("path", nargs="?")
    linemod.add_argument("--object-id", type=int)
    parser.add_argument("--weights", required=True)
    parser.add_argument("--epochs", type=int, default=5)
    cli.share_options(parser)
    args = cli.parse_args(parser, ["linemod", "P", "--object-id", "8", "--weights", "w", "--epochs", "2"])
    assert (args.path, args.object_id, args.weights, args.epochs) == ("P", 8, "w", 2)
    args = cli.parse_args(parser, ["--weights", "w", "--epochs", "3", "linemod"])
    assert (args.weights, args.epochs, args.path) == ("w", 3, None)
    with pytest.raises(SystemExit) as stop:
        cli.parse_args(parser, ["linemod", "P"])
    assert stop.value.code == 2 and "required: --weights" in capsys.readouterr().err
    assert "--epochs" in linemod.format_help() and "before or after the dataset" in linemod.format_help()


# === Locks ===


def test_folder_lock_refuses_a_live_owner_and_takes_over_a_dead_one(tmp_path):
    with locks.FolderLock(tmp_path / "run") as lock:
        record = json.loads(lock.path.read_text())
        assert record["pid"] == os.getpid() and record["host"] == socket.gethostname()
        with pytest.raises(locks.FolderLocked, match=rf"in use by process {os.getpid()} on "):
            locks.FolderLock(tmp_path / "run").acquire()
    assert not (tmp_path / "run" / locks.LOCK_FILE).exists()

    stale = tmp_path / "run" / locks.LOCK_FILE
    stale.write_text(json.dumps({"pid": _dead_pid(), "host": socket.gethostname(), "started": "then"}))
    with locks.FolderLock(tmp_path / "run"):
        assert json.loads(stale.read_text())["pid"] == os.getpid()
    stale.write_text(json.dumps({"pid": 1, "host": "another-host"}))  # cannot be checked: counts as held
    with pytest.raises(locks.FolderLocked, match="process 1 on another-host"):
        locks.FolderLock(tmp_path / "run").acquire()


def test_only_dead_writers_folders_are_removed_and_their_records_with_them(tmp_path):
    dead, alive, unowned, renamed = (tmp_path / f"ds.tmp-{name}" for name in ("dead", "alive", "unowned", "renamed"))
    for folder in (dead, alive, unowned):
        folder.mkdir()
    dead_record = {"pid": _dead_pid(), "host": socket.gethostname()}
    locks.owner_file(dead).write_text(json.dumps(dead_record))
    # A writer killed after renaming its folder, before removing its record: only the record is left.
    locks.owner_file(renamed).write_text(json.dumps(dead_record))
    assert locks.claim_folder(alive) == tmp_path / ".ds.tmp-alive.owner"
    (tmp_path / "other.tmp-x").mkdir()
    locks.owner_file(tmp_path / "other.tmp-x").write_text(json.dumps(dead_record))  # another prefix: not ours
    assert locks.remove_dead_writers(tmp_path, "ds.tmp-") == [dead]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".ds.tmp-alive.owner", ".other.tmp-x.owner", "ds.tmp-alive", "ds.tmp-unowned", "other.tmp-x"]
