"""One injectable clock: the monotonic wall clock on the robot, simulated time in the simulator.

Every wait a driver makes goes through its clock, so in simulation nothing depends on how fast
the host runs:

- ``sleep(s)`` and ``event().wait(s)``: periods, back-offs and poll intervals. A stop event
  made by the clock wakes its waiter at once when set, so ``close()`` never has to wait for a
  period to run out (nor the simulator for a thread it cannot see).
- ``poll_io(attempt, timeout)``: a reply awaited on a transport that answers in the sender's
  thread (CAN): the timeout is clock time.
- ``io_wait()``: around a blocking read whose bytes only the device (or the simulator) can
  bring; the thread is not counted as busy while it waits.

Blocking reads keep a short real-time slice (so ``close()`` is noticed); that slice is not a
timeout of the protocol and never decides anything a log records.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Protocol, TypeVar

T = TypeVar("T")


class StopEvent(Protocol):
    """``threading.Event``'s interface, with ``wait`` measured on the clock that made it."""

    def set(self) -> None: ...

    def clear(self) -> None: ...

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class Clock(Protocol):
    """Seconds since an arbitrary epoch, never going backwards; and every wait on them."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def event(self) -> StopEvent:
        """A stop flag whose ``wait(timeout)`` is a sleep on this clock, cut short by ``set()``."""
        ...

    def poll_io(self, attempt: Callable[[float], T | None], timeout_s: float) -> T | None:
        """``attempt(max_block_s)`` until it returns a value or ``timeout_s`` pass on the clock."""
        ...

    def io_wait(self) -> contextlib.AbstractContextManager[None]:
        """The calling thread blocks on I/O that another party completes (not on time)."""
        ...


class MonotonicClock:
    """The robot's clock."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def event(self) -> StopEvent:
        return threading.Event()

    def poll_io(self, attempt: Callable[[float], T | None], timeout_s: float) -> T | None:
        deadline = time.monotonic() + timeout_s
        while True:
            got = attempt(max(0.0, deadline - time.monotonic()))
            if got is not None or time.monotonic() >= deadline:
                return got

    @contextlib.contextmanager
    def io_wait(self) -> Iterator[None]:
        yield


class PolledEvent:
    """A stop flag for a :class:`PolledClock`: waits in its clock's sleeps, a step at a time."""

    def __init__(self, clock: PolledClock) -> None:
        self._clock = clock
        self._flag = threading.Event()

    def set(self) -> None:
        self._flag.set()

    def clear(self) -> None:
        self._flag.clear()

    def is_set(self) -> bool:
        return self._flag.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        end = None if timeout is None else self._clock.now() + timeout
        while not self._flag.is_set():
            left = self._clock.STEP_S if end is None else end - self._clock.now()
            if left <= 0:
                break
            self._clock.sleep(min(left, self._clock.STEP_S))
        return self._flag.is_set()


class PolledClock:
    """Every wait derived from ``now()`` and ``sleep()`` alone, in steps of ``STEP_S``.

    For clocks that a test sets by hand (time that moves only when something sleeps, or an
    offset wall clock): subclass and define ``now`` and ``sleep``.
    """

    STEP_S = 0.001

    def now(self) -> float:
        raise NotImplementedError

    def sleep(self, seconds: float) -> None:
        raise NotImplementedError

    def event(self) -> StopEvent:
        return PolledEvent(self)

    def poll_io(self, attempt: Callable[[float], T | None], timeout_s: float) -> T | None:
        deadline = self.now() + timeout_s
        while True:
            got = attempt(0.0)
            if got is not None or self.now() >= deadline:
                return got
            self.sleep(min(self.STEP_S, deadline - self.now()))

    @contextlib.contextmanager
    def io_wait(self) -> Iterator[None]:
        yield
