"""Atomic writes: a crash or a full disk never leaves a half-written file or folder in place of a good one.

``write_atomically`` replaces one file. The writers of an output that takes
longer (``atomic_directory`` and ``replace_directory`` for a folder,
``atomic_files`` for one file or several that belong together) also hold the
output's writer lock, the file ``.NAME.lock`` beside it
(``epose.core.locks.FolderLock``: it names its owner, and a dead owner's lock
is taken over), so one process at a time writes an output. Their scratch is
named after the output, beside it: temporaries ``.NAME.XXXX.tmp`` (file or
folder, as ``write_atomically``'s), backups ``.NAME.XXXX.old`` and complete
replacements still being moved into place ``.NAME.XXXX.new``. A writer that
is killed leaves them there; the next writer of the output, holding the lock
and so knowing that nobody else writes it, clears them first
(``clear_leftovers``).
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import re
import shutil
import tempfile

from epose.core import locks
from epose.core.cli import InputError

LOCK_SUFFIX = ".lock"


class OutputLocked(locks.FolderLocked, InputError):
    """``target`` is being written by a live process (``owner``: its record; ``path``: the lock file)."""

    def __init__(self, target, locked):
        super().__init__(locked.path, locked.owner)
        self.target = pathlib.Path(target)
        pid, host = self.owner.get("pid", "?"), self.owner.get("host", "?")
        since = f" since {self.owner['started']}" if self.owner.get("started") else ""
        self.args = (f"{self.target} is being written by process {pid} on {host}{since}; wait until it ends or "
                     f"stop it, or write elsewhere (if no such process writes it, remove the lock file {self.path})",)


def _umask() -> int:
    """The process's file-creation mask.

    Read from /proc where Linux shows it; elsewhere by setting it and putting it back, which
    for that instant would apply to files other threads create.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomically(path, data) -> pathlib.Path:
    """Writes ``data`` to ``path`` through a temporary file in the same folder, then renames it.

    Args:
        path: file to write; its folder is created if missing.
        data: ``bytes``, or ``str`` (written as UTF-8).
    Returns:
        pathlib.Path of the written file. On any error the temporary file is
        removed and an existing ``path`` is left as it was.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(payload)
        # mkstemp makes the file private (0600); the written file gets the mode any new file gets.
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise
    return path


# === Leftovers of killed writers ===


def _scratch(path, kind) -> list:
    """The ``.NAME.XXXX.KIND`` entries beside ``path`` (kind "tmp", "old" or "new"), oldest change first.

    XXXX is tempfile's random part, which has no dot: ``.saved.v2.XXXX.tmp``
    belongs to ``saved.v2``, not to ``saved``.
    """
    path = pathlib.Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[^.]+\.{kind}")
    try:
        names = [name for name in os.listdir(path.parent) if pattern.fullmatch(name)]
    except FileNotFoundError:
        return []
    return sorted((path.parent / name for name in names), key=_changed)


def _changed(entry) -> float:
    try:
        return entry.lstat().st_ctime
    except FileNotFoundError:  # removed meanwhile by its writer (a reader holds no lock)
        return 0.0


def _remove(path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def _move_in(pending, path) -> None:
    """Moves the files of the complete replacement ``pending`` beside it under their names, ``path``'s last."""
    for name in sorted(os.listdir(pending), key=lambda name: name == path.name):
        os.replace(pending / name, path.parent / name)
    os.rmdir(pending)


def _clear(path, others=(), keep=()) -> list:
    """``clear_leftovers`` for a writer that holds the lock of ``path``; ``keep``: entries left alone."""
    path = pathlib.Path(path)
    keep = {os.path.abspath(entry) for entry in keep}
    targets = [*(pathlib.Path(other) for other in others), path]
    cleared = []
    for pending in _scratch(path, "new"):  # killed while moving a complete replacement in: finish it
        _move_in(pending, path)
        cleared.append(pending)
    for target in targets:
        backups = [entry for entry in _scratch(target, "old") if os.path.abspath(entry) not in keep]
        if backups and not os.path.lexists(target):  # killed between replace_directory's two renames
            os.replace(backups[-1], target)
            cleared.append(backups.pop())
        legacy = target.with_name(f".{target.name}.old")  # the fixed backup name of earlier OpenVINO writers
        leftovers = [*_scratch(target, "tmp"), *backups, *([legacy] if os.path.lexists(legacy) else [])]
        for entry in leftovers:
            if os.path.abspath(entry) not in keep:
                _remove(entry)
                cleared.append(entry)
    return cleared


@contextlib.contextmanager
def _writer_lock(path):
    """Holds the writer lock ``.NAME.lock`` beside ``path``; OutputLocked if a live process holds it."""
    lock = locks.FolderLock(pathlib.Path(path).parent, f".{pathlib.Path(path).name}{LOCK_SUFFIX}")
    try:
        lock.acquire()
    except locks.FolderLocked as error:
        raise OutputLocked(path, error) from None
    try:
        yield
    finally:
        lock.release()


def clear_leftovers(path, others=()) -> list:
    """Clears what killed writers of ``path`` (and of the files ``others`` written with it) left beside it.

    Under ``path``'s writer lock, which it takes for the moment: a complete
    replacement ``.NAME.XXXX.new`` whose moves a kill interrupted is moved in
    (the new files replace the old ones, ``atomic_files``); if ``path`` is
    missing, its newest backup ``.NAME.XXXX.old`` is renamed back (a kill
    between ``replace_directory``'s two renames); then every other temporary
    and backup of ``path`` and ``others`` is removed. A writer that is alive
    holds the lock, so nothing of its own is touched: OutputLocked is raised
    instead.

    Returns:
        list of pathlib.Path: the leftovers moved in, restored or removed.
    """
    path = pathlib.Path(path)
    if not path.parent.is_dir():
        return []
    with _writer_lock(path):
        return _clear(path, others)


def unfinished_replacement(path):
    """The complete replacement ``.NAME.XXXX.new`` that a killed ``atomic_files`` left beside ``path``, or None.

    While it is there, the files written together with ``path`` (an OpenVINO
    ``.xml`` and its ``.bin``) may be part old, part new; the next writer of
    ``path`` moves the rest in (``clear_leftovers``).
    """
    for pending in reversed(_scratch(path, "new")):
        try:
            if os.listdir(pending):  # empty: every file was moved in, only the folder's removal was left
                return pending
        except FileNotFoundError:  # its writer finished meanwhile
            continue
    return None


# === Writers of an output ===


def _temporary(path) -> pathlib.Path:
    return pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))


@contextlib.contextmanager
def atomic_directory(path):
    """Yields an empty temporary folder beside ``path`` that replaces ``path`` when the block succeeds.

    The old folder is renamed to a backup, the new one renamed into place and
    only then is the backup removed. A kill at any point leaves the old folder
    or the complete new one at ``path``, or, between the two renames, the old
    one as a backup beside it, which the next writer renames back
    (``clear_leftovers``, run on entry under ``path``'s writer lock). If the
    block raises, the temporary folder is removed and ``path`` is left as it was.

    Args:
        path: folder to write; its parent is created if missing. An existing
            file (not a folder) at ``path`` is an error.
    Yields:
        pathlib.Path of the temporary folder to fill.
    Raises:
        OutputLocked: another live process writes ``path``.
    """
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path} is a file; atomic_directory replaces only a folder or nothing.")
    with _writer_lock(path):
        _clear(path)
        temporary = _temporary(path)
        try:
            yield temporary
            _swap_directory(temporary, path)
        finally:
            if temporary.exists():
                shutil.rmtree(temporary)


def replace_directory(source, target) -> pathlib.Path:
    """Moves the complete folder ``source`` to ``target``, replacing any folder there.

    Both must be on the same file system (``source`` beside ``target``): each
    step is one rename. Holds ``target``'s writer lock, clearing first what
    killed writers of it left (``clear_leftovers``; ``source`` is kept).
    Returns pathlib.Path of ``target``; OutputLocked if another live process
    writes it.
    """
    source, target = pathlib.Path(source), pathlib.Path(target)
    with _writer_lock(target):
        _clear(target, keep=[source])
        return _swap_directory(source, target)


def _swap_directory(source, target) -> pathlib.Path:
    if not target.exists():
        os.replace(source, target)
        return target
    backup = pathlib.Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
    os.rmdir(backup)  # a unique name for the rename below; os.replace cannot move onto a non-empty folder
    os.replace(target, backup)
    try:
        os.replace(source, target)
    except BaseException:
        os.replace(backup, target)
        raise
    shutil.rmtree(backup)
    return target


@contextlib.contextmanager
def atomic_files(path, *others):
    """Yields a temporary folder beside ``path``; the files the block writes there replace ``path`` and ``others``.

    The block writes each file under its target's name (``path.name``, and
    ``other.name`` for each of ``others``, files beside ``path``) and may keep
    scratch of its own in the folder. When it succeeds, the scratch is
    removed, the folder is renamed to ``.NAME.XXXX.new``, from then on the
    complete replacement, and its files are renamed onto their targets,
    ``path`` last. A kill before that rename leaves the old files and a temporary; a kill
    during the moves leaves the ``.new`` folder, beside which the files may be
    part old, part new (``unfinished_replacement`` tells a reader so), and the
    next writer of ``path`` moves the rest in first (``clear_leftovers``, run on
    entry under ``path``'s writer lock). If the block raises, the folder is
    removed and the old files are left as they were.

    Raises:
        OutputLocked: another live process writes ``path``.
        IsADirectoryError: a target is a folder.
        FileNotFoundError: the block wrote no file for a target (nothing is replaced).
    """
    path = pathlib.Path(path)
    others = [pathlib.Path(other) for other in others]
    targets = [*others, path]
    for target in targets:
        if target.parent != path.parent:
            raise ValueError(f"{target} is not beside {path}; atomic_files replaces files of one folder.")
        if target.is_dir():
            raise IsADirectoryError(f"{target} is a folder; atomic_files replaces only a file or nothing.")
    path.parent.mkdir(parents=True, exist_ok=True)
    with _writer_lock(path):
        _clear(path, others)
        temporary = _temporary(path)
        try:
            yield temporary
            missing = [target.name for target in targets if not (temporary / target.name).is_file()]
            if missing:
                raise FileNotFoundError(f"The writer of {path} wrote no {', '.join(missing)}; nothing was replaced.")
            for entry in temporary.iterdir():  # the block's scratch: a complete replacement holds only the files
                if entry.name not in {target.name for target in targets}:
                    _remove(entry)
            pending = temporary.with_suffix(".new")
            os.replace(temporary, pending)
            _move_in(pending, path)
        finally:
            if temporary.exists():
                shutil.rmtree(temporary)
