"""Ctrl-C and SIGTERM held back for the few milliseconds a trial's files are being made.

A session stops on either at once, the robot stopped and the trial's log ended with why. Only
while the log is being opened and while a trial that has ended is being written down (its end,
its log's rename, its checkpoint) would an interrupt leave a log with no end or a trial half
recorded; there the interrupt waits and is raised as the section ends.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

_state = threading.local()


def _depth() -> int:
    return int(getattr(_state, "depth", 0))


def raise_or_defer(exc: BaseException) -> None:
    """From a signal handler: raise ``exc`` now, or at the end of the section holding it back
    (the first one waits; a second Ctrl-C in those milliseconds adds nothing)."""
    if _depth() == 0:
        raise exc
    if getattr(_state, "pending", None) is None:
        _state.pending = exc


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold back interrupts that arrive through :func:`raise_or_defer` until the block ends.

    An error of the block's own goes on as it is (it fails the session anyway); an interrupt
    that waited is raised when the block ends normally."""
    _state.depth = _depth() + 1
    ok = False
    try:
        yield
        ok = True
    finally:
        _state.depth = _depth() - 1
        if _depth() == 0:
            pending, _state.pending = getattr(_state, "pending", None), None
            if pending is not None and ok:
                raise pending
