"""One writer per folder: lock files that hold their owner's PID, and the leftovers of dead writers.

A lock is a file created with ``O_CREAT | O_EXCL`` (of two processes creating
it at once, exactly one succeeds) that holds its owner's record
``{"pid", "host", "started"}``. A lock whose owner is gone (same host, PID not
running) is stale and is taken over; the owner of another host cannot be
checked and counts as alive. The same record, beside it, marks the temporary
folder of a writer (``claim_folder``), so that the next writer removes only the
folders of dead ones (``remove_dead_writers``), never those of a writer still at work.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import pathlib
import shutil
import socket
import time

LOCK_FILE = ".lock"
OWNER_FILE = ".owner"
# A lock file that is still empty may be one its owner is writing this instant.
EMPTY_LOCK_GRACE_S = 10.0


class FolderLocked(RuntimeError):
    """The folder is locked by a live process; ``owner`` is its record, ``path`` the lock file."""

    def __init__(self, path, owner):
        self.path, self.owner = pathlib.Path(path), owner or {}
        pid, host = self.owner.get("pid", "?"), self.owner.get("host", "?")
        since = f" since {self.owner['started']}" if self.owner.get("started") else ""
        super().__init__(f"{self.path.parent} is in use by process {pid} on {host}{since} (lock file {self.path})")


def owner_record() -> dict:
    """This process's record: ``{"pid": int, "host": str, "started": "YYYY-MM-DD HH:MM:SS"}``."""
    return {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}


def _read(path):
    """(text, record or None) of an owner file; ("", None) when it is gone or unreadable."""
    try:
        text = pathlib.Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return "", None
    try:
        record = json.loads(text)
    except json.JSONDecodeError:
        return text, None
    return text, record if isinstance(record, dict) and "pid" in record else None


def read_owner(path):
    """The owner record in ``path``, or None (no file, or not a record)."""
    return _read(path)[1]


def process_alive(record) -> bool:
    """Whether the process of an owner record may still run (another host's always may)."""
    if record.get("host") != socket.gethostname():
        return True
    try:
        pid = int(record["pid"])
    except (KeyError, TypeError, ValueError):
        return False
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)  # signal 0: only checks that the process exists
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, as another user's process
        return True
    return True


def _held(path, record) -> bool:
    if record is not None:
        return process_alive(record)
    try:  # empty or garbled: its owner may be writing it now, or died while writing it
        return time.time() - os.path.getmtime(path) < EMPTY_LOCK_GRACE_S
    except OSError:
        return False


class FolderLock:
    """An exclusive lock on a folder while a process writes it (``with FolderLock(folder): ...``).

    Args:
        folder: the folder (created if missing).
        name: the lock file's name inside it.
    Raises (on entering):
        FolderLocked: a live process holds the lock.
        OSError: the folder cannot be created or written.
    """

    def __init__(self, folder, name=LOCK_FILE):
        self.path = pathlib.Path(folder) / name
        self.record = None

    def acquire(self) -> "FolderLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            try:
                handle = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                text, record = _read(self.path)
                if _held(self.path, record):
                    raise FolderLocked(self.path, record) from None
                # Stale: removed only if unchanged, so that a lock another process
                # took over meanwhile stays; the next O_EXCL create decides.
                if _read(self.path)[0] == text:
                    with contextlib.suppress(FileNotFoundError):
                        self.path.unlink()
                continue
            self.record = owner_record()
            with os.fdopen(handle, "w", encoding="utf-8") as stream:
                stream.write(json.dumps(self.record))
            return self
        raise FolderLocked(self.path, read_owner(self.path))

    def release(self) -> None:
        """Removes the lock file if it is still this process's."""
        if self.record is not None and read_owner(self.path) == self.record:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        self.record = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc_info):
        self.release()
        return False


def owner_file(folder) -> pathlib.Path:
    """Where the record of the writer of ``folder`` lives: ``.NAME.owner`` beside it.

    Beside, not inside: the record is written before the folder exists and removed
    after the folder has been renamed to its final name, so that at no moment is
    there a folder without a record or a finished folder that still holds one.
    """
    folder = pathlib.Path(folder)
    return folder.parent / f".{folder.name}{OWNER_FILE}"


def claim_folder(folder) -> pathlib.Path:
    """Marks ``folder`` (not yet created, or empty) as this process's temporary folder; returns the record.

    The caller creates the folder after this call and removes the record after the
    folder has been renamed or removed.
    """
    path = owner_file(folder)
    path.write_text(json.dumps(owner_record()), encoding="utf-8")
    return path


def remove_dead_writers(parent, prefix) -> list:
    """Removes the temporary folders ``parent/PREFIX*`` of writers that are gone; returns those removed.

    A writer is gone when its record (``owner_file``) names a process that no
    longer runs; its record goes too, also when its folder is gone already (a
    writer killed after renaming its folder, or before creating it). A folder
    without a record is left alone: it is not a writer's.
    """
    parent = pathlib.Path(parent)
    removed = []
    for record_path in sorted(parent.glob(f".{glob.escape(prefix)}*{OWNER_FILE}")):
        record = read_owner(record_path)
        if record is None or process_alive(record):
            continue
        folder = parent / record_path.name[1:-len(OWNER_FILE)]
        if folder.exists():
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
        record_path.unlink(missing_ok=True)
    return removed
