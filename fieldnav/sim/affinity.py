"""Run a simulation's threads on one CPU (Linux; elsewhere nothing happens).

A lockstep simulated second is hundreds of hand-offs between threads (over the OS transports
about 400: the runtime wakes a driver's reader, the reader wakes the runtime, ...; over the
in-process lines about 60 wake-ups, the motor poll's and the control loop's, which with the GIL
passed back and forth come to about 340 context switches, counted in ``/proc``),
and under the GIL only one of them runs at a time anyway. Across cores every hand-off is a
cross-CPU wake-up onto cold caches; on one core it is a plain context switch. Measured with
``benchmarks/sim.py`` on the 2-core development machine (``comparison_all_cpus``): about 40 ms of
CPU per simulated second on one core against about 60 ms spread over two, 1.4x, before issue 17's
fifth round; 31.5 against 35.1 ms after it, with fewer hand-offs left.

Pinning is reference-counted and undone when the last simulation closes: every thread of the
process gets its own affinity back, and threads started meanwhile get the process's former one.

Simulations in other processes (a sweep's Dask workers, test workers) pick their CPUs together:
each takes the CPU the fewest live simulations of this user are pinned to, from a small
registry file in the user's runtime directory (else the temporary directory), locked while it
is read and written. The pid alone
had picked CPUs that collided whenever the workers' pids did (two of a sweep's workers on one
CPU run at half speed with the other CPU idle). Where the registry cannot be used, the pid
picks, as before; a pin's CPU never changes what a simulation computes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import stat
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from fieldnav.core.procs import proc_stat

_lock = threading.Lock()
_users = 0
_saved: dict[int, set[int]] = {}  # thread id -> its affinity before pinning
_former: set[int] = set()  # the pinning thread's affinity: for threads born while pinned
_cpu: int | None = None
_log = logging.getLogger(__name__)
_warned: set[Path] = set()  # registries already reported unusable (once per process each)


def _tasks() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def supported() -> bool:
    return hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task")


def pin() -> int | None:
    """Put every thread of the process on one CPU (the least used by other simulations);
    returns it, or None."""
    global _users, _cpu, _former
    with _lock:
        _users += 1
        if _users > 1 or not supported():
            return _cpu
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except OSError:
            return None
        if len(cpus) < 2:
            return None
        try:
            cpu = _claim(cpus)  # parallel simulations spread over the CPUs
        except BaseException:  # Ctrl-C while waiting for the registry: this pin never happened
            _users -= 1
            raise
        _former = set(cpus)
        for tid in _tasks():
            try:
                _saved[tid] = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, {cpu})
            except OSError:  # the thread is gone, or we may not touch it
                _saved.pop(tid, None)
        _cpu = cpu
        return cpu


def unpin() -> None:
    """Undo :func:`pin` once every simulation that asked for it has closed."""
    global _users, _cpu
    with _lock:
        if _users == 0:
            return
        _users -= 1
        if _users or _cpu is None:
            return
        for tid in _tasks():
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                os.sched_setaffinity(tid, _saved.get(tid, _former))
        _saved.clear()
        _cpu = None
        _release()


# -- the user's registry of pinned simulations ------------------------------------------------
REGISTRY: Path | None = None  # None: fieldnav-<uid>-pinned-cpus (see _registry_path)
_MAX_REGISTRY_BYTES = 1 << 16
_LOCK_WAIT_S = 1.0  # a holder stopped with the lock (SIGSTOP, a debugger) must not stop us


def _registry_path() -> Path:
    """In the user's own runtime directory if there is one (nobody else can put a file there),
    else in the temporary directory."""
    if REGISTRY is not None:
        return REGISTRY
    runtime = os.environ.get("XDG_RUNTIME_DIR", "")
    base = Path(runtime) if runtime and os.path.isdir(runtime) else Path(tempfile.gettempdir())
    return base / f"fieldnav-{os.getuid()}-pinned-cpus"


def _started(pid: int) -> str | None:
    """The process's start time (clock ticks since boot), which a reused pid does not share."""
    fields = proc_stat(pid)
    if fields is None or len(fields) <= 19:
        return None
    return fields[19].decode("ascii", "replace")  # field 22 of proc(5): digits


@contextlib.contextmanager
def _registry() -> Iterator[dict[int, tuple[str, int]] | None]:
    """The live entries {pid: (start time, cpu)}, locked; what the caller leaves in the dict is
    written back. None when the file cannot be used (not ours, not a file, no locks, no space)."""
    path = _registry_path()
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    except OSError as exc:
        _unusable(path, exc.strerror or str(exc))
        yield None
        return
    try:
        try:
            found = _read_locked(fd)
        except OSError as exc:
            found = exc.strerror or str(exc)
        entries = None
        if isinstance(found, str):
            _unusable(path, found)
        else:
            entries = found
        yield entries
        if entries is not None:
            text = "".join(f"{pid} {started} {cpu}\n" for pid, (started, cpu) in entries.items())
            with contextlib.suppress(OSError):  # a full disk: the next claim sees fewer pins
                os.ftruncate(fd, 0)
                os.pwrite(fd, text.encode("ascii"), 0)
    finally:
        os.close(fd)  # and with it the lock


def _unusable(path: Path, why: str) -> None:
    """Say once per process that a registry is left alone: balancing is off until it is fixed."""
    if path not in _warned:
        _warned.add(path)
        _log.warning("the CPU registry %s cannot be used (%s): simulations in several "
                     "processes may share a CPU", path, why)


def _read_locked(fd: int) -> dict[int, tuple[str, int]] | str:
    """Lock the registry and read its live entries, or say why not: it is not this user's
    plain file with one name (a hard link another user made in /tmp to a file of ours must not
    be truncated), is too large, or stays locked for a second."""
    import fcntl  # Linux (pinning is): imported here so the module loads anywhere

    info = os.fstat(fd)
    why = ("it is not a plain file" if not stat.S_ISREG(info.st_mode)
           else "it has another name, a hard link" if info.st_nlink != 1
           else "it belongs to another user" if info.st_uid != os.getuid()
           else "it is too large to be one" if info.st_size > _MAX_REGISTRY_BYTES
           else None)
    if why is not None:
        return why
    give_up = time.monotonic() + _LOCK_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released when the file is closed
            break
        except BlockingIOError:
            if time.monotonic() > give_up:
                return f"another process kept it locked for {_LOCK_WAIT_S:g} s"
            time.sleep(0.005)
    entries: dict[int, tuple[str, int]] = {}
    for line in os.pread(fd, _MAX_REGISTRY_BYTES, 0).decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].isdigit() and parts[2].isdigit():
            pid, started, cpu = int(parts[0]), parts[1], int(parts[2])
            if _started(pid) == started:  # a process that ended (or a reused pid) is no pin
                entries[pid] = (started, cpu)
    return entries


def _claim(cpus: list[int]) -> int:
    """The CPU the fewest other live simulations are pinned to (ties: by pid), registered."""
    me = os.getpid()
    cpu = cpus[me % len(cpus)]  # the pid's pick, where the registry cannot be used
    with _registry() as entries:
        if entries is not None:
            entries.pop(me, None)
            users = {c: 0 for c in cpus}
            for _started_at, c in entries.values():
                if c in users:
                    users[c] += 1
            fewest = min(users.values())
            tied = [c for c in cpus if users[c] == fewest]
            cpu = tied[me % len(tied)]
            started = _started(me)
            if started is not None:
                entries[me] = (started, cpu)
    return cpu


def _release() -> None:
    """Take this process's pin out of the registry."""
    with _registry() as entries:
        if entries is not None:
            entries.pop(os.getpid(), None)


def pinned_cpu() -> int | None:
    """The CPU simulations run on now, or None when they are not pinned."""
    return _cpu
