"""Ctrl-C and SIGTERM held back for the few milliseconds a trial's files are being made.

A session stops on either at once, the robot stopped and the trial's log ended with why. Only
while the log is being opened and while a trial that has ended is being written down (its end,
its log's rename, its checkpoint) would an interrupt leave a log with no end or a trial half
recorded; there the interrupt waits and is raised as the section ends. A second one while the
first waits is raised at once: whoever presses Ctrl-C twice means now (a device that hangs).

Signal handlers run in the main thread between two bytecodes, so the state is the main
thread's and every step below is ordered so that a signal between any two of them is either
raised at once or held, never lost and never left over for a later section.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

_state = threading.local()


def _depth() -> int:
    return int(getattr(_state, "depth", 0))


def raise_or_defer(exc: BaseException) -> None:
    """From a signal handler: raise ``exc`` now, or at the end of the section holding it back;
    a second one while the first waits is raised now."""
    if _depth() > 0 and getattr(_state, "pending", None) is None:
        _state.pending = exc
        return
    # not held, or insisted on: every section is left as this propagates, so none holds any
    # more (not even one whose release this signal cut short before it could lower the depth),
    # and a held one is this same stop
    _state.depth = 0
    _state.pending = None
    raise exc


def hold_interrupts() -> None:
    """Start holding back interrupts (sections nest); :func:`release_interrupts` ends it."""
    _state.depth = _depth() + 1


def release_interrupts() -> BaseException | None:
    """End a section: at the outermost, the interrupt that waited, for the caller to raise once
    it has done what must follow the section (None: none came)."""
    _state.depth = max(0, _depth() - 1)  # 0 already: an interrupt went through (see above)
    if _depth() > 0:
        return None
    pending: BaseException | None = getattr(_state, "pending", None)
    _state.pending = None
    return pending


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold back interrupts that arrive through :func:`raise_or_defer` until the block ends,
    then raise the one that waited. An error of the block's own goes on instead: it fails the
    session anyway."""
    hold_interrupts()
    try:
        yield
    except BaseException:
        release_interrupts()
        raise
    pending = release_interrupts()
    if pending is not None:
        raise pending
