"""The transport seam: what every driver's bytes pass through, and who may watch them.

:class:`TransportObserver` is the one place a stand-in for the hardware (the simulator) joins a
driver: the driver reports what it writes, when its end opens and closes, what it read and
decoded, and each message it delivered. The simulator's lockstep is built on those reports
alone; nothing outside a driver reaches into it.

Every driver moves its bytes through a :class:`Line`: a serial port (:class:`SerialPort`, a thin
pyserial wrapper with one clear error naming the device and the setting to fix), a TCP connection
(:class:`TcpLine`), or the line a stand-in offers in their place (:meth:`TransportObserver.stand_in`:
the simulator's in-process lines). A line that *pushes* (:meth:`Line.push_to`) calls the driver's
receive path itself as bytes arrive, so no reader thread has to wake for them; the receive path
(decode, stamp, deliver, count) is the same function either way. :class:`SerialReader` is the
reader both serial drivers share: it feeds the codec, stamps every message with the injected
clock, keeps the device's health and reconnects with a back-off on the clock.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import socket
import threading
from collections.abc import Callable
from typing import Any, Protocol

import serial

from fieldnav.clock import Clock
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import Decoder, DeviceHealth, HealthMeter

OnMessage = Callable[[str, float, Any, bytes], None]
"""``on_message(device_name, timestamp, message, raw_bytes)``, called on the reader thread."""


class TransportObserver(Protocol):
    """What a driver tells whoever stands in for its device (all calls on the driver's threads)."""

    def opened(self) -> None:
        """The driver's end of the transport is open (a new connection)."""

    def closed(self) -> None:
        """The driver's end is closed: bytes sent to it now are lost, as on a real line."""

    def sending(self, data: bytes) -> None:
        """``data`` is about to go to the device (reported first: the answer may be quick)."""

    def send_failed(self, data: bytes) -> None:
        """What :meth:`sending` announced did not go out."""

    def decoded(self, n_bytes: int, n_messages: int) -> None:
        """``n_bytes`` read were fed to the codec, which made ``n_messages`` to deliver."""

    def delivered(self) -> None:
        """One decoded message was handed to ``on_message`` (or its handler failed)."""

    def stand_in(self, device: str) -> Line | None:
        """A line for the driver of ``device`` to use instead of the configured port or socket
        (the simulator's in-process line), or None: the driver opens what its settings name."""


Receiver = Callable[[bytes], object]
"""A driver's receive path: one burst of bytes as read (decode, stamp, deliver)."""


class Line(Protocol):
    """A byte stream to one device, as a driver uses it."""

    device: str
    observer: TransportObserver

    @property
    def is_open(self) -> bool: ...

    def open(self) -> None:
        """Open (connect); raises FieldnavError naming the device and the setting to fix."""

    def read(self, max_bytes: int = 65536) -> bytes:
        """What has arrived, waiting at most a short real-time slice (b"" if nothing did; a
        line that pushes waits until it is lost or stops pushing); raises FieldnavError or
        ConnectionError when the line is lost."""

    def write(self, data: bytes, *, awaited: bool = True) -> None:
        """Send ``data``; ``awaited=False``: no answer will be read (the observer is not told)."""

    def close(self) -> None:
        """Close (disconnect); a line that pushed stops pushing."""

    def push_to(self, receive: Receiver | None) -> None:
        """Ask the line to call ``receive(burst)`` itself for every burst from now on (None:
        stop), if it can (then reads only report a lost line); a line that cannot ignores it
        and the driver's reads bring the bytes."""


class NoObserver:
    """Nobody watches (the robot)."""

    def opened(self) -> None:
        pass

    def closed(self) -> None:
        pass

    def sending(self, data: bytes) -> None:
        pass

    def send_failed(self, data: bytes) -> None:
        pass

    def decoded(self, n_bytes: int, n_messages: int) -> None:
        pass

    def delivered(self) -> None:
        pass

    def stand_in(self, device: str) -> Line | None:
        return None


NO_OBSERVER: TransportObserver = NoObserver()

LOG_FIRST_ERRORS = 5  # log the first few errors of a device; count all of them
RECONNECT_S = 0.5


class SerialPort:
    """pyserial with the device name attached, so every failure says which setting to fix."""

    def __init__(self, device: str, port: str, baud: int, read_timeout_s: float = 0.05,
                 observer: TransportObserver = NO_OBSERVER) -> None:
        self.device = device
        self.port = port
        self.baud = baud
        self.read_timeout_s = read_timeout_s  # a real-time slice, so close() is noticed
        self.observer = observer
        self._serial: serial.Serial | None = None

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def open(self) -> None:
        try:
            self._serial = serial.Serial(
                self.port, self.baud, timeout=self.read_timeout_s, write_timeout=1.0
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or str(exc)
            raise FieldnavError(
                f"{self.device}: cannot open serial port {self.port!r} at {self.baud} baud "
                f"({reason}); check devices.{self.device}.port in the site file"
            ) from None
        self.observer.opened()

    def _require(self) -> serial.Serial:
        if self._serial is None:
            raise FieldnavError(f"{self.device}: serial port {self.port!r} is not open")
        return self._serial

    def read(self, max_bytes: int = 4096) -> bytes:
        """Whatever has arrived (one burst, one decode), waiting at most ``read_timeout_s``.

        On POSIX this waits on the port's descriptor and reads what is there in one call:
        pyserial's ``read(n)`` asks for an exact count, so "whatever has arrived" costs it an
        ``in_waiting`` query and a lone first byte before the rest of the burst.
        """
        ser = self._require()
        try:
            fd = ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException):
            fd = -1
        try:
            if fd < 0:  # no descriptor (not POSIX): pyserial's own calls
                return bytes(ser.read(min(max(ser.in_waiting, 1), max_bytes)))
            ready, _, _ = select.select([fd], [], [], self.read_timeout_s)
            if not ready:
                return b""
            try:
                data = os.read(fd, max_bytes)
            except BlockingIOError:
                return b""
            if not data:  # readable yet empty: the device went away (as pyserial reports it)
                raise serial.SerialException("device reports readiness to read but returned "
                                             "no data (device disconnected?)")
            return data
        except (serial.SerialException, OSError, ValueError) as exc:
            raise FieldnavError(
                f"{self.device}: reading serial port {self.port!r} failed ({exc}); "
                f"check the cable and devices.{self.device}.port"
            ) from None

    def push_to(self, receive: Receiver | None) -> None:
        pass  # the OS does not call us: the reader thread reads

    def write(self, data: bytes, *, awaited: bool = True) -> None:
        ser = self._require()
        if awaited:
            self.observer.sending(data)
        try:
            ser.write(data)
            ser.flush()
        except (serial.SerialException, OSError) as exc:
            if awaited:
                self.observer.send_failed(data)
            raise FieldnavError(
                f"{self.device}: writing serial port {self.port!r} failed ({exc}); "
                f"check the cable and devices.{self.device}.port"
            ) from None

    def close(self) -> None:
        ser, self._serial = self._serial, None
        if ser is not None:
            self.observer.closed()
            with contextlib.suppress(serial.SerialException, OSError):
                ser.close()  # a port that vanished: nothing left to release


class TcpLine:
    """A TCP client connection (e.g. to a LiDAR); every failure names the device and settings."""

    def __init__(self, device: str, host: str, port: int, *, connect_timeout_s: float,
                 what: str, hint: str, recv_slice_s: float = 0.1,
                 observer: TransportObserver = NO_OBSERVER) -> None:
        self.device = device
        self.host = host
        self.port = port
        self.connect_timeout_s = connect_timeout_s
        self.what = what  # "the LiDAR": for the error sentences
        self.hint = hint  # "check devices.lidar.host and devices.lidar.port"
        self.recv_slice_s = recv_slice_s  # a real-time slice, so close() is noticed
        self.observer = observer
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port),
                                            timeout=self.connect_timeout_s)
        except OSError as exc:
            raise FieldnavError(f"{self.device}: cannot connect to {self.what} at "
                                f"{self.host}:{self.port} ({exc}); {self.hint}") from None
        sock.settimeout(self.recv_slice_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        self.observer.opened()

    def read(self, max_bytes: int = 65536) -> bytes:
        sock = self._sock
        if sock is None:
            raise ConnectionError("not connected")
        try:
            data = sock.recv(max_bytes)
        except TimeoutError:
            return b""
        if not data:
            raise ConnectionError(f"connection closed by {self.what}")
        return data

    def write(self, data: bytes, *, awaited: bool = True) -> None:
        sock = self._sock
        if sock is None:
            raise ConnectionError("not connected")
        if awaited:
            self.observer.sending(data)
        try:
            with self._send_lock:
                sock.sendall(data)
        except BaseException:
            if awaited:
                self.observer.send_failed(data)
            raise

    def push_to(self, receive: Receiver | None) -> None:
        pass  # the reader thread reads

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            self.observer.closed()
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()


def serial_line(device: str, port: str, baud: int,
                observer: TransportObserver = NO_OBSERVER) -> Line:
    """The line a serial driver uses: its stand-in's, if it has one, else the serial port."""
    return observer.stand_in(device) or SerialPort(device, port, baud, observer=observer)


def tcp_line(device: str, host: str, port: int, *, connect_timeout_s: float, what: str,
             hint: str, observer: TransportObserver = NO_OBSERVER) -> Line:
    """The line a TCP driver uses: its stand-in's, if it has one, else a TCP connection."""
    return observer.stand_in(device) or TcpLine(device, host, port,
                                          connect_timeout_s=connect_timeout_s, what=what,
                                          hint=hint, observer=observer)


class SerialReader:
    """Reader thread: bytes -> codec -> ``on_message``; keeps :class:`DeviceHealth`.

    ``rate_kind`` picks the messages that count towards ``rate_hz`` (e.g. only fixes), so the
    rate compares directly with the device's ``expected_hz``. A read error marks the device
    disconnected and the thread retries opening the port until closed; ``on_reconnect`` (called
    on the reader thread once the port is open again) lets the driver set the device up anew,
    since a device that was unplugged has usually lost its configuration.
    """

    def __init__(
        self,
        port: Line,
        decoder: Decoder,
        clock: Clock,
        on_message: OnMessage,
        *,
        rate_kind: Callable[[Any], bool] = lambda m: True,
        logger: logging.Logger | None = None,
        on_reconnect: Callable[[], None] | None = None,
    ) -> None:
        self.port = port
        self.on_reconnect = on_reconnect
        self.decoder = decoder
        self.clock = clock
        self.on_message = on_message
        self.rate_kind = rate_kind
        self.log = logger or logging.getLogger(f"fieldnav.devices.{port.device}")
        self.meter = HealthMeter(port.device, clock)
        self._stop = clock.event()
        self._thread: threading.Thread | None = None
        self._dropped_seen = 0
        self._feed_lock = threading.Lock()  # one burst at a time, whichever thread brings it

    # -- health -----------------------------------------------------------------------------
    def health(self) -> DeviceHealth:
        """A snapshot, with the rate over the last couple of seconds as of now."""
        return self.meter.snapshot()

    def error(self, what: str) -> None:
        n = self.meter.error(what)
        if n <= LOG_FIRST_ERRORS:
            # the lines' errors name their device already ("gnss: gnss: ..." otherwise)
            prefix = f"{self.port.device}: "
            self.log.warning("%s", what if what.startswith(prefix) else prefix + what)
            if n == LOG_FIRST_ERRORS:
                self.log.warning("%s: further errors are counted, not logged", self.port.device)

    # -- thread -----------------------------------------------------------------------------
    def start(self) -> None:
        self.meter.connected(self.port.is_open)
        if self.port.is_open:
            self.port.push_to(self.receive)
        self._thread = threading.Thread(
            target=self._run, name=f"fieldnav-{self.port.device}-reader", daemon=True
        )
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        """Stop the thread, then deliver what the codec still holds (nothing is lost)."""
        self._stop.set()
        self.port.push_to(None)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._feed_lock:
            msgs = self.decoder.flush()
        # a sentence cut short by closing the port is not a device error: count it, don't report it
        self._dropped_seen = self.decoder.stats.dropped
        self.port.observer.decoded(0, len(msgs))
        self._deliver(msgs, self.clock.now())
        self.meter.connected(False)

    def receive(self, data: bytes) -> None:
        """The receive path: one burst read -> codec -> stamped, delivered messages."""
        with self._feed_lock:
            msgs = self.decoder.feed(data)
            self.port.observer.decoded(len(data), len(msgs))
            self._deliver(msgs, self.clock.now())

    def _run(self) -> None:
        """Open (and re-open) the port and read it; a line that pushes brings its bursts to
        :meth:`receive` itself, and its reads only report that it was lost."""
        while not self._stop.is_set():
            if not self.port.is_open:
                if self._stop.wait(RECONNECT_S):
                    break
                try:
                    self.port.open()
                except FieldnavError as exc:
                    self.error(str(exc))
                    continue
                self.meter.reconnected()
                self.port.push_to(self.receive)
                if self.on_reconnect is not None:
                    try:
                        self.on_reconnect()
                    except Exception as exc:  # the next read reports a dead port again
                        self.error(f"setting the device up after reconnecting failed: {exc}")
            try:
                with self.clock.io_wait():
                    data = self.port.read()
            except FieldnavError as exc:
                if self._stop.is_set():
                    break
                self.error(str(exc))
                self.meter.connected(False)
                self.port.close()
                continue
            if data:
                self.receive(data)

    def _deliver(self, msgs: list[Any], now: float) -> None:
        stats = self.decoder.stats
        if stats.dropped != self._dropped_seen:
            new = stats.dropped - self._dropped_seen
            self._dropped_seen = stats.dropped
            reasons = ", ".join(f"{k}={v}" for k, v in sorted(stats.reasons.items()))
            self.error(f"dropped {new} bad frame(s) (so far: {reasons})")
        for msg in msgs:
            self.meter.message(now, self.rate_kind(msg))
            try:
                self.on_message(self.port.device, now, msg, getattr(msg, "raw", b""))
            except Exception as exc:  # a consumer's bug must not kill the device's reader
                self.error(f"on_message raised {type(exc).__name__}: {exc}")
            finally:
                self.port.observer.delivered()
