"""Simulated time in lockstep with the world: time moves only when every participant is idle.

A *participant* is any thread that has slept on the clock (or called :meth:`SimClock.register`).
It is *busy* from the moment the runtime wakes it until it sleeps again (or exits, or calls
:meth:`SimClock.release`). The runtime (:class:`fieldnav.sim.runtime.SimRuntime`, or a test)
drives the clock with :meth:`SimClock.wait_idle`, :meth:`SimClock.next_wake` and
:meth:`SimClock.advance_to`; nothing else ever moves time, so the same inputs give the same
timestamps however fast the CPU is.

A participant blocked in ``Thread.join`` on a thread that sleeps on this clock counts as idle:
a driver's ``close()`` joins its poll thread, which needs time to move to notice it should stop.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

from fieldnav.core.errors import FieldnavError

_THREADING_FILE = threading.__file__
_JOIN_FUNCS = frozenset({"join", "_wait_for_tstate_lock"})
SLOW_PATH_S = 0.005  # wall seconds between checks for exited or joining participants


class SimStallError(FieldnavError):
    """A participant never became idle: simulated time cannot move on."""


@dataclass(slots=True)
class _Sleeper:
    wake: float
    event: threading.Event = field(default_factory=threading.Event)


class SimClock:
    """The :class:`fieldnav.clock.Clock` of the simulator."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self.cond = threading.Condition()  # shared with the runtime's links (one lock, one wait)
        self._sleepers: dict[int, _Sleeper] = {}
        self._busy: set[int] = set()
        self._threads: dict[int, threading.Thread] = {}
        self._closed = False
        self._probes: list[Callable[[FrameType], bool]] = []
        self._joining: dict[int, threading.Thread] = {}  # joiner -> the clock sleeper it joins

    # -- Clock protocol -------------------------------------------------------------------------
    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        """Block until the runtime has moved time ``seconds`` on (returns at once if <= 0)."""
        if seconds <= 0:
            return
        ident = threading.get_ident()
        with self.cond:
            if self._closed:
                closed = True
            else:
                closed = False
                self._threads.setdefault(ident, threading.current_thread())
                rec = _Sleeper(round(self._now + seconds, 9))
                self._sleepers[ident] = rec
                self._busy.discard(ident)
                self.cond.notify_all()
        if closed:  # after close: behave like a frozen clock that still lets threads exit
            time.sleep(min(seconds, 0.05))
            return
        rec.event.wait()

    # -- participants ---------------------------------------------------------------------------
    def register(self) -> None:
        """Make the calling thread a busy participant now (before its first sleep)."""
        ident = threading.get_ident()
        with self.cond:
            self._threads[ident] = threading.current_thread()
            self._busy.add(ident)

    def release(self) -> None:
        """The calling thread stops being a participant until it next sleeps."""
        ident = threading.get_ident()
        with self.cond:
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

    def add_idle_probe(self, probe: Callable[[FrameType], bool]) -> None:
        """``probe(innermost frame)`` (called with ``cond`` held) may declare a busy thread idle.

        For a participant that, after sleeping once, waits on a socket for data only the
        runtime will send (the LiDAR driver's reader after a reconnect).
        """
        self._probes.append(probe)

    def busy_threads(self) -> list[str]:
        with self.cond:
            return sorted(self._threads[i].name for i in self._busy if i in self._threads)

    @property
    def sleeping(self) -> int:
        with self.cond:
            return len(self._sleepers)

    def is_sleeping(self, ident: int) -> bool:
        return ident in self._sleepers

    # -- driving (the runtime's side) -------------------------------------------------------------
    def _prune(self) -> None:
        """Slow path: forget exited threads; a thread joining another counts as idle."""
        frames = sys._current_frames()
        for joiner, joined in list(self._joining.items()):
            if not joined.is_alive():  # the join is over: the joiner works again, in lockstep
                del self._joining[joiner]
                th = self._threads.get(joiner)
                if th is not None and th.is_alive():
                    self._busy.add(joiner)
        for ident in list(self._busy):
            th = self._threads.get(ident)
            if th is None or not th.is_alive():
                self._busy.discard(ident)
                self._threads.pop(ident, None)
                continue
            f = frames.get(ident)
            if f is not None and any(probe(f) for probe in self._probes):
                self._busy.discard(ident)
                continue
            while f is not None:
                code = f.f_code
                if code.co_filename == _THREADING_FILE and code.co_name in _JOIN_FUNCS:
                    target: Any = f.f_locals.get("self")
                    # only a join on a thread that waits for simulated time lets time move:
                    # one blocked on I/O ends by itself, and time standing still meanwhile
                    # keeps shutdown deterministic too
                    if isinstance(target, threading.Thread) and target.ident in self._sleepers:
                        self._busy.discard(ident)  # busy again once the joined thread is gone
                        self._joining[ident] = target
                    break
                f = f.f_back

    def wait_idle(self, extra: Callable[[], bool] | None = None, timeout_s: float = 30.0,
                  what: Callable[[], str] | None = None) -> None:
        """Block (wall time) until no participant is busy and ``extra()`` holds.

        Call with ``cond`` held or not; raises :class:`SimStallError` naming the busy
        participants after ``timeout_s`` wall seconds.
        """
        with self.cond:
            if not self._busy and (extra is None or extra()):
                return
            deadline = time.monotonic() + timeout_s
            while True:
                if self._closed:
                    return
                self.cond.wait(SLOW_PATH_S)
                if not self._busy and (extra is None or extra()):
                    return
                self._prune()
                if not self._busy and (extra is None or extra()):
                    return
                if time.monotonic() > deadline:
                    names = [self._threads[i].name for i in self._busy if i in self._threads]
                    detail = what() if what is not None else ""
                    raise SimStallError(
                        f"simulated time is stuck at t={self._now:.3f} s: "
                        f"{', '.join(names) or 'no thread'} stayed busy for {timeout_s:g} s "
                        f"without sleeping on the clock{detail}"
                    )

    def next_wake(self) -> float | None:
        """The earliest wake time of a sleeping thread, or None if nobody sleeps."""
        with self.cond:
            if not self._sleepers:
                return None
            return min(s.wake for s in self._sleepers.values())

    def wait_sleeper(self, timeout_s: float) -> bool:
        """Wait (wall time) until some thread sleeps on the clock; False on timeout/close."""
        with self.cond:
            return self.cond.wait_for(lambda: bool(self._sleepers) or self._closed, timeout_s) \
                and not self._closed

    def set_time(self, t: float) -> None:
        """Move time to ``t`` (never backwards) without waking anybody yet."""
        with self.cond:
            if t > self._now:
                self._now = t

    def advance_to(self, t: float) -> int:
        """Set the time to ``t`` (never backwards) and wake every sleeper due by then."""
        with self.cond:
            if t > self._now:
                self._now = t
            due = [i for i, s in self._sleepers.items() if s.wake <= self._now]
            for ident in due:
                rec = self._sleepers.pop(ident)
                self._busy.add(ident)
                rec.event.set()
            return len(due)

    def close(self) -> None:
        """Wake everybody; later sleeps no longer block on simulated time."""
        with self.cond:
            self._closed = True
            for rec in self._sleepers.values():
                rec.event.set()
            self._sleepers.clear()
            self._busy.clear()
            self.cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
