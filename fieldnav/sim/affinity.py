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
"""

from __future__ import annotations

import contextlib
import os
import threading

_lock = threading.Lock()
_users = 0
_saved: dict[int, set[int]] = {}  # thread id -> its affinity before pinning
_former: set[int] = set()  # the pinning thread's affinity: for threads born while pinned
_cpu: int | None = None


def _tasks() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def supported() -> bool:
    return hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task")


def pin() -> int | None:
    """Put every thread of the process on one CPU (picked by pid); returns it, or None."""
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
        cpu = cpus[os.getpid() % len(cpus)]  # parallel simulations spread over the CPUs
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


def pinned_cpu() -> int | None:
    """The CPU simulations run on now, or None when they are not pinned."""
    return _cpu
