"""What the four emulators share: the world snapshot they read, byte accounting, a pty port.

The lockstep barrier needs to know when a driver has *read and decoded* every byte an emulator
wrote. The drivers already funnel every received byte through their codec object and every
decoded message through one callback, so :func:`attach_serial` / :func:`attach_lidar` wrap those
two (from the simulator's side, without touching the driver's code): the wrapped decoder counts
bytes fed and messages produced, the wrapped callback counts messages delivered. A link is idle
when bytes fed == bytes written and every produced message has been delivered.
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
from typing import Any

from fieldnav.sim.clock import SimClock
from fieldnav.sim.physics import JackalState, MotorCurrents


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

    def __init__(self, clock: SimClock, name: str, count_requests: bool = False) -> None:
        self.clock = clock
        self.name = name
        self.count_requests = count_requests  # idle also needs every request answered
        self.attached = False
        self.sent = 0  # bytes written that the driver is expected to decode
        self.fed = 0  # bytes the driver fed to its codec
        self.pending = 0  # messages decoded but not yet delivered to on_message
        self.active: Callable[[], bool] = lambda: True  # is the driver's end open?
        self.reader_ident: int | None = None  # the driver thread that feeds the codec
        self.reaction_pending = False  # we cut the connection: wait for the driver to notice
        self.host_sent = 0  # bytes (serial) or requests (LiDAR) the driver sent the device
        self.host_answered = 0  # LiDAR requests answered

    def idle(self) -> bool:
        """Call with the clock's condition held."""
        if not self.attached:
            return True
        if self.reaction_pending:
            ident = self.reader_ident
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
        with self.clock.cond:
            self.sent += n

    def rebase(self) -> None:
        """A new connection: nothing of the old one is still expected."""
        with self.clock.cond:
            self.sent = self.fed
            self.pending = 0
            self.reaction_pending = False
            self.clock.cond.notify_all()

    def _fed(self, n: int, msgs: int) -> None:
        cond = self.clock.cond
        with cond:
            self.fed += n
            self.pending += msgs
            self.reader_ident = threading.get_ident()
            if self.pending == 0 and self.fed >= self.sent:
                cond.notify_all()

    def _delivered(self) -> None:
        cond = self.clock.cond
        with cond:
            self.pending -= 1
            if self.pending <= 0 and self.fed >= self.sent:
                self.pending = max(0, self.pending)
                cond.notify_all()


class _CountingDecoder:
    """Wraps a driver's codec: counts bytes fed and messages produced, changes nothing else."""

    def __init__(self, inner: Any, link: Link, deliver_flush: bool) -> None:
        self._inner = inner
        self._link = link
        self._deliver_flush = deliver_flush

    @property
    def stats(self) -> Any:
        return self._inner.stats

    def feed(self, data: bytes) -> list[Any]:
        msgs: list[Any] = self._inner.feed(data)
        self._link._fed(len(data), len(msgs))
        return msgs

    def feed_raw(self, data: bytes) -> list[tuple[Any, bytes]]:
        got: list[tuple[Any, bytes]] = self._inner.feed_raw(data)
        self._link._fed(len(data), len(got))
        return got

    def flush(self) -> list[Any]:
        msgs: list[Any] = self._inner.flush()
        if self._deliver_flush and msgs:
            self._link._fed(0, len(msgs))
        return msgs

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


OnMessage = Callable[[str, float, Any, bytes], None]


def _counting_callback(inner: OnMessage, link: Link) -> OnMessage:
    def on_message(name: str, t: float, msg: Any, raw: bytes) -> None:
        try:
            inner(name, t, msg, raw)
        finally:
            link._delivered()
    return on_message


def attach_serial(link: Link, driver: Any) -> None:
    """Hook a GnssDriver/ImuDriver (their SerialReader) into ``link``'s accounting."""
    reader = driver.reader
    if isinstance(reader.decoder, _CountingDecoder):
        return
    with link.clock.cond:
        reader.decoder = _CountingDecoder(reader.decoder, link, deliver_flush=True)
        reader.on_message = _counting_callback(reader.on_message, link)
        port = driver.port
        link.active = lambda: bool(port.is_open)
        write = port.write

        def counted_write(data: bytes) -> None:
            write(data)
            with link.clock.cond:
                link.host_sent += len(data)

        setattr(port, "write", counted_write)  # noqa: B010 - an instance hook, not a rebinding
        link.sent = link.fed = link.pending = 0
        link.attached = True


def attach_lidar(link: Link, driver: Any) -> None:
    """Hook a LidarDriver (its ColaDecoder and on_message) into ``link``'s accounting."""
    if isinstance(driver.decoder, _CountingDecoder):
        return
    with link.clock.cond:
        driver.decoder = _CountingDecoder(driver.decoder, link, deliver_flush=False)
        driver.on_message = _counting_callback(driver.on_message, link)
        send = driver._send

        def counted_send(msg: Any) -> None:
            with link.clock.cond:  # counted first: the answer may come before sendall returns
                link.host_sent += 1
            try:
                send(msg)
            except BaseException:
                with link.clock.cond:
                    link.host_sent -= 1
                raise

        setattr(driver, "_send", counted_send)  # noqa: B010 - an instance hook
        link.sent = link.fed = link.pending = 0
        link.host_sent = link.host_answered = 0
        link.attached = True


class PtyPort:
    """The device end of a pseudo-terminal; the driver opens ``path`` (the slave) with pyserial.

    Raw mode so bytes pass unchanged (no echo, no CR/LF translation). We keep our own slave
    descriptor open so the pty survives the driver closing and re-opening its port.
    """

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave, termios.TCSANOW)
        tty.setraw(self.master, termios.TCSANOW)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.overflow = 0  # bytes lost because the driver did not read (a full line buffer)

    def write(self, data: bytes) -> int:
        """Write all of ``data`` unless the line stays full for a second; returns bytes written."""
        view = memoryview(data)
        done = 0
        while done < len(view):
            try:
                done += os.write(self.master, view[done:])
            except BlockingIOError:
                _, w, _ = select.select([], [self.master], [], 1.0)
                if not w:
                    break
            except OSError:
                break
        self.overflow += len(data) - done
        return done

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
    """A device on a pty: counts what it writes for the barrier; optional byte recording."""

    def __init__(self, clock: SimClock, name: str, record: bool = False) -> None:
        self.name = name
        self.clock = clock
        self.port = PtyPort()
        self.link = Link(clock, name)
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
            r, _, _ = select.select([self.port.master], [], [], 1.0)
            if not r:
                return got  # the driver closed its end with bytes in flight

    def on_host_bytes(self, t: float, data: bytes) -> None:
        """Override: what the device does with bytes from the host."""

    def close(self) -> None:
        self.port.close()
