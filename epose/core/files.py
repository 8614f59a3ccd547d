"""Atomic file writes: a crash or a full disk never leaves a half-written file in place of a good one."""

from __future__ import annotations

import os
import pathlib
import tempfile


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
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise
    return path
