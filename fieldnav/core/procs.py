"""Worker processes that die with their parent: a SIGKILL of ``replay`` or ``retrain`` must
not leave ~200 MB workers running, reparented to PID 1 (issue 12).

Two guards, because each has a gap: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (Linux) kills the
worker the moment the process that forked it dies, which under the ``forkserver`` start method
is the fork server, not the command; a watch thread also polls the command's PID and exits the
worker once it is gone.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1
WATCH_PERIOD_S = 0.25


def _set_pdeathsig() -> None:
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def proc_stat(pid: int) -> list[bytes] | None:
    """The fields of ``/proc/PID/stat`` after the command name (which may hold spaces and
    parentheses), so field 3 of proc(5), the state, is ``[0]``; None without one."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):  # no /proc (not Linux), or the process went meanwhile
        return None


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (one we may not signal counts as alive; one
    that ended and waits to be reaped does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    fields = proc_stat(pid)  # a process that ended, not reaped yet (a zombie), takes signals
    return fields is None or fields[0] not in (b"Z", b"X")


def _watch(parent: int) -> None:
    while True:
        time.sleep(WATCH_PERIOD_S)
        if not pid_alive(parent) or os.getppid() == 1:
            os._exit(1)  # the command is gone: nobody will read this worker's result


def die_with_parent(parent: int) -> None:
    """Pool initializer: the worker ends when process ``parent`` (the command) does."""
    _set_pdeathsig()
    if not pid_alive(parent):  # it died before the guard was in place
        os._exit(1)
    threading.Thread(target=_watch, args=(parent,), name="parent-watch", daemon=True).start()


def worker_pool(max_workers: int) -> ProcessPoolExecutor:
    """A process pool whose workers die with this process."""
    return ProcessPoolExecutor(max_workers=max_workers, initializer=die_with_parent,
                               initargs=(os.getpid(),))
