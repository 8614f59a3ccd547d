"""Helpers of the tests of processes: a process that has ended, a lock file one owns, a child bound by permissions."""

import ctypes
import json
import os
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


# Linux capabilities that let root ignore file permissions (linux/capability.h, linux/prctl.h).
_CAP_DAC_OVERRIDE, _CAP_DAC_READ_SEARCH, _PR_CAPBSET_DROP = 1, 2, 24


def permissions_apply():
    """``preexec_fn`` for a child that file permissions bind even when it runs as root.

    Root passes every permission check through two capabilities; dropped from the
    bounding set before ``exec``, the child starts without them, as any user would.
    Does nothing for another user, whom the permissions bind already.
    """
    if os.geteuid() != 0:
        return
    libc = ctypes.CDLL(None, use_errno=True)
    for capability in (_CAP_DAC_OVERRIDE, _CAP_DAC_READ_SEARCH):
        if libc.prctl(_PR_CAPBSET_DROP, capability, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "cannot drop the capability to override file permissions")
