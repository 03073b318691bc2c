"""What the emulators share: the world snapshot they read, byte accounting, a pty port.

A serial emulator's line is a pseudo-terminal (:class:`PtyPort`), or with ``in_process`` an
:class:`fieldnav.sim.emulators.inprocess.InProcessLine` that its link offers the driver in place
of the port. The lockstep barrier needs to know when a driver has *read and decoded* every byte
an emulator wrote. Each driver reports that through its transport seam
(:class:`fieldnav.devices.transport.TransportObserver`): a :class:`Link` is the observer the
simulator hands to the driver it builds. A link is idle when the bytes the driver decoded equal
the bytes written to it and every decoded message has been delivered.
"""

from __future__ import annotations

import contextlib
import os
import select
import termios
import threading
import tty
from collections.abc import Callable
from dataclasses import dataclass, field

from fieldnav.devices.transport import Line
from fieldnav.sim.clock import SimClock, SimStallError, StallWatch
from fieldnav.sim.emulators.inprocess import FarEnd, InProcessLine
from fieldnav.sim.physics import JackalState, MotorCurrents

# a pty full this long (with idle CPU, see StallWatch) is a stuck driver: SimRuntime's default
LINE_STALL_TIMEOUT_S = 30.0
LINE_WAIT_SLICE_S = 0.05  # real-time slice while a pty is full, so a closed port is noticed


@dataclass
class WorldSnapshot:
    """The simulated robot as of the last physics step (emulators read, the runtime writes)."""

    t: float
    state: JackalState
    currents: MotorCurrents = field(default_factory=lambda: MotorCurrents(0.0, 0.0))


class Link:
    """Byte accounting between one emulator and the driver attached to it.

    All counters are guarded by the clock's condition, whose waiters (the runtime) are woken
    whenever the link may have become idle.
    """

    def __init__(self, clock: SimClock, name: str, count_requests: bool = False,
                 connected: Callable[[], bool] | None = None) -> None:
        self.clock = clock
        self.name = name
        # a request-answering device (the LiDAR): idle also needs every request answered
        self.count_requests = count_requests
        # a device that tracks its connections itself (a TCP server) says whether one is up;
        # otherwise the line is active while the driver's port is open (else bytes are lost)
        self._connected = connected
        self.attached = False
        self.open = False
        self.sent = 0  # bytes written that the driver is expected to decode
        self.fed = 0  # bytes the driver fed to its codec
        self.pending = 0  # messages decoded but not yet delivered to on_message
        self.reader_ident: int | None = None  # the driver thread that feeds the codec
        self.reaction_pending = False  # we cut the connection: wait for the driver to notice
        self.host_sent = 0  # bytes (serial) or requests (LiDAR) the driver sent the device
        self.host_answered = 0  # LiDAR requests answered
        self.line: InProcessLine | None = None  # an in-process line offered to the driver

    def active(self) -> bool:
        """Is the driver's end open?"""
        return self._connected() if self._connected is not None else self.open

    def attach(self) -> Link:
        """A driver is about to be built with this link as its observer: count from zero."""
        with self.clock.lock:
            self.sent = self.fed = self.pending = 0
            self.host_sent = self.host_answered = 0
            self.open = False
            self.attached = True
        return self

    # -- TransportObserver (called on the driver's threads) -------------------------------------
    def opened(self) -> None:
        with self.clock.lock:
            self.open = True
            self.clock.cond.notify_all()

    def closed(self) -> None:
        with self.clock.lock:
            self.open = False
            self.clock.cond.notify_all()

    def sending(self, data: bytes) -> None:
        with self.clock.lock:  # counted first: the answer may come before the write returns
            self.host_sent += 1 if self.count_requests else len(data)

    def send_failed(self, data: bytes) -> None:
        with self.clock.lock:
            self.host_sent -= 1 if self.count_requests else len(data)

    def decoded(self, n_bytes: int, n_messages: int) -> None:
        cond = self.clock.cond
        with self.clock.lock:
            self.fed += n_bytes
            self.pending += n_messages
            self.reader_ident = threading.get_ident()
            if self.pending == 0 and self.fed >= self.sent:
                cond.notify_all()

    def delivered(self) -> None:
        cond = self.clock.cond
        with self.clock.lock:
            self.pending -= 1
            if self.pending <= 0 and self.fed >= self.sent:
                self.pending = max(0, self.pending)
                cond.notify_all()

    def stand_in(self, device: str) -> Line | None:
        if self.line is not None:
            self.line.device = device  # the driver's name for its device (messages, errors)
        return self.line

    # -- the barrier's side ---------------------------------------------------------------------
    def idle(self) -> bool:
        """Call with the clock's condition held."""
        if not self.attached:
            return True
        if self.reaction_pending:
            # pushed bytes are decoded on the emulator's thread: the driver's reads tell who
            ident = self.reader_ident if self.line is None else self.line.reader_ident
            if ident is not None and self.clock.is_sleeping(ident):
                self.reaction_pending = False
            else:
                return False
        if self.count_requests and self.host_answered < self.host_sent:
            return False
        if not self.active():
            return True
        return self.fed >= self.sent and self.pending == 0

    def describe(self) -> str:
        return (f"{self.name}: {self.sent - self.fed} byte(s) unread, {self.pending} message(s) "
                f"undelivered, {self.host_sent - self.host_answered} request(s) unanswered"
                f"{', waiting for a reconnect' if self.reaction_pending else ''}")

    def add_sent(self, n: int) -> None:
        with self.clock.lock:
            self.sent += n

    def rebase(self) -> None:
        """A new connection: nothing of the old one is still expected."""
        with self.clock.lock:
            self.sent = self.fed
            self.pending = 0
            self.reaction_pending = False
            self.clock.cond.notify_all()


class PtyPort:
    """The device end of a pseudo-terminal; the driver opens ``path`` (the slave) with pyserial.

    Raw mode so bytes pass unchanged (no echo, no CR/LF translation). We keep our own slave
    descriptor open so the pty survives the driver closing and re-opening its port.

    ``wanted()`` says whether a driver has the line open. While it does, :meth:`write` never
    drops a byte: the lockstep lets only one tick's burst into the line, so a full line means
    the driver's reader is slow (a loaded machine) or stuck, and a stuck one is a
    :class:`SimStallError` (:class:`StallWatch`), not bytes silently lost and a session that
    differs from the same seed's.
    """

    def __init__(self, wanted: Callable[[], bool] = lambda: True,
                 stall_timeout_s: float = LINE_STALL_TIMEOUT_S, name: str = "pty") -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave, termios.TCSANOW)
        tty.setraw(self.master, termios.TCSANOW)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.wanted = wanted
        self.stall_timeout_s = stall_timeout_s
        self.name = name

    def write(self, data: bytes) -> int:
        """Write all of ``data``; fewer bytes only once nobody has the line open (a real
        device's bytes are lost then too). Returns the bytes written."""
        view = memoryview(data)
        done = 0
        watch: StallWatch | None = None
        while done < len(view):
            try:
                done += os.write(self.master, view[done:])
                watch = None  # the driver read something: not stuck
            except BlockingIOError:
                if not self.wanted():
                    break
                if watch is None:
                    watch = StallWatch(self.stall_timeout_s)
                elif watch.stalled():
                    raise SimStallError(
                        f"the {self.name} emulator's pseudo-terminal {self.path} stayed full "
                        f"for {self.stall_timeout_s:g} s: its driver read none of the "
                        f"{len(view) - done} byte(s) still to write") from None
                select.select([], [self.master], [], LINE_WAIT_SLICE_S)
            except OSError:
                break
        return done

    def wait_readable(self, timeout_s: float) -> bool:
        """Wait until the driver has written something (or ``timeout_s`` wall seconds)."""
        r, _, _ = select.select([self.master], [], [], timeout_s)
        return bool(r)

    def read(self) -> bytes:
        """Whatever the driver wrote (host -> device), without blocking."""
        out = b""
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except (BlockingIOError, OSError):
                return out
            if not chunk:
                return out
            out += chunk

    def discard_input(self) -> None:
        """Drop bytes queued for the driver (it closed its port: a real device's bytes are lost)."""
        with contextlib.suppress(termios.error):
            termios.tcflush(self._slave, termios.TCIFLUSH)

    def close(self) -> None:
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class SerialEmulator:
    """A device on a pty (or an in-process line): counts what it writes for the barrier;
    optional byte recording."""

    def __init__(self, clock: SimClock, name: str, record: bool = False,
                 in_process: bool = False) -> None:
        self.name = name
        self.clock = clock
        self.link = Link(clock, name)
        self.port: PtyPort | FarEnd
        if in_process:
            line = InProcessLine(name, self.link, what=f"the {name} emulator")
            self.link.line = line
            self.port = line.far_end
        else:
            self.port = PtyPort(wanted=lambda: self.link.attached and self.link.active(),
                                name=name)
        self.record: bytearray | None = bytearray() if record else None
        self.bytes_written = 0
        self.host_read = 0
        self.hold = False  # collect what send() gets until flush(): one write per tick
        self._outbox = bytearray()

    @property
    def path(self) -> str:
        return self.port.path

    def send(self, data: bytes) -> None:
        if not data:
            return
        if self.hold:
            self._outbox += data
            return
        self._write(data)

    def flush(self) -> None:
        """Write what was held (see ``hold``)."""
        self.hold = False
        if self._outbox:
            data = bytes(self._outbox)
            self._outbox.clear()
            self._write(data)

    def _write(self, data: bytes) -> None:
        link = self.link
        if link.attached and not link.active():
            self.port.discard_input()
            return
        if self.record is not None:
            self.record += data
        if link.attached:
            link.add_sent(len(data))
        n = self.port.write(data)
        self.bytes_written += n
        if n < len(data) and link.attached:
            link.add_sent(n - len(data))

    def host_pending(self) -> bool:
        """Whether host bytes may be waiting (always, when no driver is attached to count)."""
        return not self.link.attached or self.host_read < self.link.host_sent

    def poll_host(self, t: float) -> bool:
        """Handle every byte the driver has written so far; True if any came.

        An attached driver's writes are counted, so this waits for bytes still in the pty's
        buffers (a pty hands them over asynchronously) and the result does not depend on timing.
        """
        got = False
        while True:
            data = self.port.read()
            if data:
                self.host_read += len(data)
                self.on_host_bytes(t, data)
                got = True
            if not self.link.attached or self.host_read >= self.link.host_sent:
                return got
            if not self.port.wait_readable(1.0):
                return got  # the driver closed its end with bytes in flight

    def step(self, t: float, world: WorldSnapshot) -> None:
        """Override: send what is due at simulated time ``t`` (one physics tick)."""

    def on_host_bytes(self, t: float, data: bytes) -> None:
        """Override: what the device does with bytes from the host."""

    def close(self) -> None:
        self.port.close()
