"""Helpers of the tests of locks and leftovers: a process that has ended, and a lock file one owns."""

import json
import socket
import subprocess
import sys


def dead_pid() -> int:
    """The PID of a process that has ended (and been reaped)."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def owned_lock(path, pid):
    """A lock file as ``epose.core.locks.FolderLock`` writes it, owned by ``pid`` on this host; returns ``path``."""
    path.write_text(json.dumps({"pid": pid, "host": socket.gethostname(), "started": "then"}))
    return path
