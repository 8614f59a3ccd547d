"""Atomic writes: a crash or a full disk never leaves a half-written file or folder in place of a good one."""

from __future__ import annotations

import contextlib
import os
import pathlib
import shutil
import tempfile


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


@contextlib.contextmanager
def atomic_directory(path):
    """Yields an empty temporary folder beside ``path`` that replaces ``path`` when the block succeeds.

    The old folder is renamed to a backup, the new one renamed into place and
    only then is the backup removed, so a crash at any point leaves either the
    old folder or the complete new one at ``path`` (at worst with the backup
    beside it). If the block raises, the temporary folder is removed and
    ``path`` is left as it was.

    Args:
        path: folder to write; its parent is created if missing. An existing
            file (not a folder) at ``path`` is an error.
    Yields:
        pathlib.Path of the temporary folder to fill.
    """
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path} is a file; atomic_directory replaces only a folder or nothing.")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield temporary
        replace_directory(temporary, path)
    finally:
        if temporary.exists():
            shutil.rmtree(temporary)


def replace_directory(source, target) -> pathlib.Path:
    """Moves the complete folder ``source`` to ``target``, replacing any folder there.

    Both must be on the same file system (``source`` beside ``target``): each
    step is one rename. Returns pathlib.Path of ``target``.
    """
    source, target = pathlib.Path(source), pathlib.Path(target)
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
