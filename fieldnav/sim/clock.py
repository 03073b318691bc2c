"""Simulated time in lockstep with the world: time moves only when every participant is idle.

A *participant* is any thread that has slept on the clock (or called :meth:`SimClock.register`).
It is *busy* from the moment the runtime wakes it until it sleeps again (or exits, or calls
:meth:`SimClock.release`, or blocks in :meth:`SimClock.io_wait`). The runtime
(:class:`fieldnav.sim.runtime.SimRuntime`, or a test) drives the clock with
:meth:`SimClock.wait_idle`, :meth:`SimClock.next_wake` and :meth:`SimClock.advance_to`; nothing
else ever moves time, so the same inputs give the same timestamps however fast the CPU is.

Nothing here looks at threads from outside: a thread says what it waits for through the
:class:`fieldnav.clock.Clock` interface (a sleep, a stop event, an I/O wait), and a stop event
set by one participant wakes its waiter at once, so ``close()`` joining a driver's thread never
needs time to move.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TypeVar

from fieldnav.core.errors import FieldnavError

T = TypeVar("T")
SLOW_PATH_S = 0.005  # wall seconds between checks for exited participants
POLL_IO_STEP_S = 0.001  # simulated seconds between attempts of poll_io
STALL_WALL_FACTOR = 20  # on a machine with no idle CPU, a stall is called after this x timeout


def idle_cpu_seconds() -> float | None:
    """CPU seconds the whole machine has spent idle since boot (Linux ``/proc/stat``: idle +
    iowait over all CPUs), or None where that cannot be read."""
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
        return (int(fields[4]) + int(fields[5])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class StallWatch:
    """When waiting for a busy participant has become a stall, not a slow machine.

    A participant that works needs CPU: if the machine had ``0.9 x timeout_s`` CPU-seconds idle
    while we waited (counted from a tenth of the timeout on, so that the many short waits of a
    running simulation never read ``/proc/stat``), it was not starved but stuck. On a machine
    with no idle CPU (other jobs on every core) a wait is called a stall only after
    ``STALL_WALL_FACTOR x timeout_s`` of wall time, so a loaded machine slows a simulation down
    but does not kill it. Without ``/proc/stat``: after ``timeout_s`` of wall time.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.t0 = time.monotonic()
        self.idle0: float | None = None  # read once the wait is long (not on every tick's wait)
        self.marked = False

    def stalled(self) -> bool:
        waited = time.monotonic() - self.t0
        if not self.marked:
            if waited < 0.1 * self.timeout_s:
                return False
            self.marked = True
            self.idle0 = idle_cpu_seconds()
        if waited < self.timeout_s:
            return False
        if self.idle0 is None:
            return True
        idle = idle_cpu_seconds()
        return idle is None or idle - self.idle0 >= 0.9 * self.timeout_s \
            or waited >= STALL_WALL_FACTOR * self.timeout_s


class SimStallError(FieldnavError):
    """A participant never became idle: simulated time cannot move on."""


def _held_lock() -> threading.Lock:
    lock = threading.Lock()
    lock.acquire()
    return lock


@dataclass(slots=True)
class _Sleeper:
    """A sleeping thread: it blocks acquiring ``gate``, which its waker releases, once (a
    sleeper leaves ``_sleepers`` exactly once). A bare lock, not a ``threading.Event``: the
    Event's condition costs microseconds of Python on every sleep and wake."""

    wake: float
    until: SimEvent | None = None  # a stop event that ends the sleep early when set
    gate: threading.Lock = field(default_factory=_held_lock)


class SimEvent:
    """A stop flag of the simulated clock: ``wait(timeout)`` sleeps in simulated time and
    ``set()`` wakes the waiter at once (it becomes busy at the current simulated time)."""

    def __init__(self, clock: SimClock) -> None:
        self._clock = clock
        self._flag = False

    def set(self) -> None:
        self._clock._set_event(self)

    def clear(self) -> None:
        with self._clock.lock:
            self._flag = False

    def is_set(self) -> bool:
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        if not self._flag:
            self._clock._sleep(timeout, self)
        return self._flag


class SimClock:
    """The :class:`fieldnav.clock.Clock` of the simulator."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        # shared with the runtime's links (one lock, one wait); ``with clock.lock`` takes the
        # condition's own lock without the Python-level ``Condition.__enter__`` (hot paths)
        self.lock = threading.RLock()
        self.cond = threading.Condition(self.lock)
        self._sleepers: dict[int, _Sleeper] = {}
        self._busy: set[int] = set()
        self._threads: dict[int, threading.Thread] = {}
        self._closed = False

    # -- Clock protocol -------------------------------------------------------------------------
    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        """Block until the runtime has moved time ``seconds`` on (returns at once if <= 0)."""
        if seconds > 0:
            self._sleep(seconds, None)

    def event(self) -> SimEvent:
        return SimEvent(self)

    def poll_io(self, attempt: Callable[[float], T | None], timeout_s: float) -> T | None:
        """Attempts that never block, ``POLL_IO_STEP_S`` of simulated time apart.

        For transports whose simulated device answers in the sender's thread (the CAN
        emulators): an answer is there at the first attempt or never, so the outcome and the
        time it takes are the same on any host.
        """
        deadline = round(self._now + timeout_s, 9)
        while True:
            got = attempt(0.0)
            if got is not None or self._now >= deadline or self._closed:
                return got
            self.sleep(min(POLL_IO_STEP_S, deadline - self._now))

    @contextlib.contextmanager
    def io_wait(self) -> Iterator[None]:
        """Not busy while blocked on I/O: the runtime's byte accounting (see
        :mod:`fieldnav.sim.emulators.base`) keeps time still until what arrives is handled."""
        self.release()
        try:
            yield
        finally:
            self.register()

    def _sleep(self, seconds: float | None, until: SimEvent | None) -> None:
        ident = threading.get_ident()
        with self.lock:
            if until is not None and until.is_set():
                return
            if self._closed:
                closed = True
            else:
                closed = False
                self._threads.setdefault(ident, threading.current_thread())
                wake = float("inf") if seconds is None else round(self._now + seconds, 9)
                rec = _Sleeper(wake, until)
                self._sleepers[ident] = rec
                self._busy.discard(ident)
                self.cond.notify_all()
        if closed:  # after close: behave like a frozen clock that still lets threads exit
            time.sleep(0.05 if seconds is None else min(seconds, 0.05))
            return
        rec.gate.acquire()

    def _set_event(self, ev: SimEvent) -> None:
        with self.lock:
            ev._flag = True
            for ident, rec in list(self._sleepers.items()):
                if rec.until is ev:
                    del self._sleepers[ident]
                    self._busy.add(ident)
                    rec.gate.release()
            self.cond.notify_all()

    # -- participants ---------------------------------------------------------------------------
    def register(self) -> None:
        """Make the calling thread a busy participant now (before its first sleep)."""
        ident = threading.get_ident()
        with self.lock:
            self._threads[ident] = threading.current_thread()
            self._busy.add(ident)

    def release(self) -> None:
        """The calling thread stops being a participant until it next sleeps."""
        ident = threading.get_ident()
        with self.lock:
            self._threads.pop(ident, None)
            self._busy.discard(ident)
            self.cond.notify_all()

    @contextlib.contextmanager
    def released(self) -> Iterator[None]:
        """Not a participant inside the block (e.g. while waiting on something else)."""
        self.release()
        try:
            yield
        finally:
            self.register()

    def busy_threads(self) -> list[str]:
        with self.lock:
            return sorted(self._threads[i].name for i in self._busy if i in self._threads)

    @property
    def sleeping(self) -> int:
        with self.lock:
            return len(self._sleepers)

    def is_sleeping(self, ident: int) -> bool:
        return ident in self._sleepers

    # -- driving (the runtime's side) -------------------------------------------------------------
    def _prune(self) -> None:
        """Slow path: forget participants whose thread has exited."""
        for ident in list(self._busy):
            th = self._threads.get(ident)
            if th is None or not th.is_alive():
                self._busy.discard(ident)
                self._threads.pop(ident, None)

    def wait_idle(self, extra: Callable[[], bool] | None = None, timeout_s: float = 30.0,
                  what: Callable[[], str] | None = None) -> None:
        """Block (wall time) until no participant is busy and ``extra()`` holds.

        Call with ``cond`` held or not; raises :class:`SimStallError` naming the busy
        participants once the wait is a stall (see :class:`StallWatch`: ``timeout_s`` of wall
        time during which the machine also had ``timeout_s`` of idle CPU).
        """
        with self.lock:
            if not self._busy and (extra is None or extra()):
                return
            watch = StallWatch(timeout_s)
            while True:
                if self._closed:
                    return
                self.cond.wait(SLOW_PATH_S)
                if not self._busy and (extra is None or extra()):
                    return
                self._prune()
                if not self._busy and (extra is None or extra()):
                    return
                if watch.stalled():
                    names = [self._threads[i].name for i in self._busy if i in self._threads]
                    detail = what() if what is not None else ""
                    raise SimStallError(
                        f"simulated time is stuck at t={self._now:.3f} s: "
                        f"{', '.join(names) or 'no thread'} stayed busy for {timeout_s:g} s "
                        f"without sleeping on the clock{detail}"
                    )

    def next_wake(self) -> float | None:
        """The earliest wake time of a sleeping thread, or None if nobody sleeps."""
        with self.lock:
            if not self._sleepers:
                return None
            return min(s.wake for s in self._sleepers.values())

    def wait_sleeper(self, timeout_s: float) -> bool:
        """Wait (wall time) until some thread sleeps on the clock; False on timeout/close."""
        with self.lock:
            return self.cond.wait_for(lambda: bool(self._sleepers) or self._closed, timeout_s) \
                and not self._closed

    def set_time(self, t: float) -> None:
        """Move time to ``t`` (never backwards) without waking anybody yet."""
        with self.lock:
            if t > self._now:
                self._now = t

    def advance_to(self, t: float) -> int:
        """Set the time to ``t`` (never backwards) and wake every sleeper due by then."""
        with self.lock:
            if t > self._now:
                self._now = t
            due = [i for i, s in self._sleepers.items() if s.wake <= self._now]
            for ident in due:
                rec = self._sleepers.pop(ident)
                self._busy.add(ident)
                rec.gate.release()
            return len(due)

    def close(self) -> None:
        """Wake everybody; later sleeps no longer block on simulated time."""
        with self.lock:
            self._closed = True
            for rec in self._sleepers.values():
                rec.gate.release()
            self._sleepers.clear()
            self._busy.clear()
            self.cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
