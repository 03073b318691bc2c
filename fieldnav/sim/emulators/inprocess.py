"""The simulator's in-process lines: a device's bytes handed to its driver without the OS.

On the OS transports (a pseudo-terminal, a loopback TCP socket) every burst an emulator writes
wakes the driver's reader thread, and the lockstep waits for it: about 300 thread hand-offs per
simulated second, most of the simulator's cost. An :class:`InProcessLine` is what the emulator
offers its driver instead (:meth:`fieldnav.devices.transport.TransportObserver.stand_in`): the
driver opens, writes, reads and closes it as it would its port, and once the driver asks for
pushes (:meth:`push_to`) a burst goes straight into the driver's own receive path — the same
decode, stamp, deliver and count as after a read — on the emulator's thread, at the simulated
instant it is sent. Only the OS transport is left out; the driver code above it is the robot's.

The line has two ends: the driver's (the :class:`fieldnav.devices.transport.Line` protocol)
and the device's (:attr:`InProcessLine.far_end`, with the methods of a
:class:`fieldnav.sim.emulators.base.PtyPort`, so a serial emulator uses either).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from fieldnav.core.errors import FieldnavError
from fieldnav.devices.transport import Receiver, TransportObserver

READ_SLICE_S = 0.05  # real-time slice of a pulling read, so close() is noticed (decides nothing)


class InProcessLine:
    """The driver's end of an in-process line (see the module docstring)."""

    def __init__(self, device: str, observer: TransportObserver, *, what: str,
                 on_open: Callable[[], None] | None = None,
                 on_host: Callable[[bytes], None] | None = None) -> None:
        self.device = device
        self.observer = observer
        self.what = what  # "the LiDAR", for the error sentences
        self.path = f"in-process:{device}"  # what the driver's settings name as the port
        self._on_open = on_open  # the device's side of a new connection (the LiDAR's accept)
        self._on_host = on_host  # the device handles host bytes in the sender's thread, or None
        self._cond = threading.Condition(threading.Lock())
        self._push_lock = threading.Lock()  # one push at a time; taken before _cond, always
        self._receiver: Receiver | None = None  # set under both locks: _cond's waiters see it
        self._open = False
        self._broken = False  # the device hung up: reads raise until the driver re-opens
        self._shut = False  # the device is gone (the emulator closed)
        self._inbox = bytearray()  # device -> driver, while nothing is pushed
        self._host = bytearray()  # driver -> device, until the device takes it
        self.reader_ident: int | None = None  # the driver thread that last read (or waited)
        self.far_end = FarEnd(self)

    # -- the driver's end (fieldnav.devices.transport.Line) -------------------------------------
    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        with self._cond:
            if self._shut:
                raise FieldnavError(f"{self.device}: cannot open {self.path} ({self.what} is "
                                    f"gone: the simulator was closed)")
            self._open = True
            self._broken = False
            self._inbox.clear()
        if self._on_open is not None:
            self._on_open()
        self.observer.opened()

    def read(self, max_bytes: int = 65536) -> bytes:
        """While bytes are pushed, a read waits for what only a read can report (the line
        lost or closed, pushing stopped), with no time slice: a reader that woke every slice
        would make the lockstep wait for it, which on a busy CPU costs a scheduling delay."""
        self.reader_ident = threading.get_ident()
        with self._cond:
            if self._receiver is not None:
                while (self._receiver is not None and self._open and not self._broken
                       and not self._inbox):
                    self._cond.wait()
            elif not self._inbox and not self._broken and self._open:
                self._cond.wait(READ_SLICE_S)
            if self._inbox:
                data = bytes(self._inbox[:max_bytes])
                del self._inbox[:max_bytes]
                return data
            if self._broken:
                raise FieldnavError(f"{self.device}: connection closed by {self.what}")
            if not self._open:
                raise FieldnavError(f"{self.device}: {self.path} is not open")
            return b""

    def write(self, data: bytes, *, awaited: bool = True) -> None:
        if not self._open:
            raise FieldnavError(f"{self.device}: {self.path} is not open")
        if self._broken:
            raise ConnectionError(f"connection closed by {self.what}")
        if awaited:
            self.observer.sending(data)
        if self._on_host is not None:
            self._on_host(data)
            return
        with self._cond:
            self._host += data
            self._cond.notify_all()

    def close(self) -> None:
        """Closed: nothing more is pushed, and what was queued is lost (as on a real line)."""
        with self._push_lock, self._cond:
            self._receiver = None
            was_open, self._open = self._open, False
            self._inbox.clear()
            self._cond.notify_all()
        if was_open:
            self.observer.closed()

    def push_to(self, receive: Receiver | None) -> None:
        with self._push_lock:
            with self._cond:
                self._receiver = receive
                self._cond.notify_all()  # a reader blocked while pushing: re-check
                waiting = b""
                if receive is not None:  # what was queued first, then every burst as sent
                    waiting = bytes(self._inbox)
                    self._inbox.clear()
            if receive is not None and waiting:
                receive(waiting)

    # -- the device's end (used through far_end) ------------------------------------------------
    def _send(self, data: bytes) -> int:
        if not self._open or self._broken:
            return 0
        with self._push_lock:
            receive = self._receiver
            if receive is not None:
                receive(data)
            else:
                with self._cond:
                    self._inbox += data
                    self._cond.notify_all()
        return len(data)

    def _take_host(self) -> bytes:
        with self._cond:
            data = bytes(self._host)
            self._host.clear()
            return data

    def _wait_host(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._host) or not self._open, timeout_s) \
                and bool(self._host)

    def _discard(self) -> None:
        with self._cond:
            self._inbox.clear()

    def _hang_up(self) -> None:
        with self._push_lock, self._cond:
            self._receiver = None
            self._broken = True
            self._inbox.clear()
            self._cond.notify_all()

    def _shut_down(self) -> None:
        self._hang_up()
        with self._cond:
            self._shut = True


class FarEnd:
    """The device's end of an :class:`InProcessLine`, with a :class:`PtyPort`'s methods."""

    def __init__(self, line: InProcessLine) -> None:
        self._line = line
        self.path = line.path

    def write(self, data: bytes) -> int:
        """Bytes to the driver: into its receive path if it asked for pushes, else queued."""
        return self._line._send(data)

    def read(self) -> bytes:
        """Whatever the driver wrote, without blocking."""
        return self._line._take_host()

    def wait_readable(self, timeout_s: float) -> bool:
        return self._line._wait_host(timeout_s)

    def discard_input(self) -> None:
        self._line._discard()

    def hang_up(self) -> None:
        """Cut the connection (a dropped TCP link): the driver's next read reports it."""
        self._line._hang_up()

    def close(self) -> None:
        self._line._shut_down()
