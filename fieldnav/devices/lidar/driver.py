"""SICK LMS111 driver over TCP: start-up sequence, reader thread, reconnect with back-off.

The driver owns its line only (a TCP connection, or the line a stand-in offers: see
:mod:`fieldnav.devices.transport`); every byte goes through :class:`ColaDecoder`. Each decoded
telegram (scans and replies) is delivered as ``on_message(device_name, timestamp, message, raw)``
with ``raw`` = that telegram's bytes as received and ``timestamp`` from the injected clock.

Start-up (also re-run after every reconnect): log in (``sMN SetAccessMode 03 F4724744``), read
the scan config (``sRN LMPscancfg``), start measuring (``sMN LMCstartmeas``), poll ``sRN STlms``
until 7 (ready), ``sMN Run``, then ``sEN LMDscandata 1``.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fieldnav.clock import Clock, MonotonicClock
from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import DeviceHealth, HealthMeter
from fieldnav.devices.lidar.cola import (
    LOGIN_PASSWORD_AUTHORIZED_CLIENT,
    SCAN_NAME,
    STLMS_READY,
    ColaDecoder,
    Framing,
    Message,
    Reply,
    encode,
)
from fieldnav.devices.transport import (
    NO_OBSERVER,
    Line,
    OnMessage,
    TransportObserver,
    tcp_line,
)

_ANSWER = {"sMN": "sAN", "sRN": "sRA", "sEN": "sEA", "sWN": "sWA"}


@dataclass(frozen=True, slots=True)
class LidarConfig:
    host: str
    port: int = 2111
    cola: str = "b"
    mount_yaw_deg: float = 0.0  # robot-frame angle of the sensor's 90-deg beam (CCW positive)
    expected_hz: float = 50.0
    connect_timeout_s: float = 3.0
    reply_timeout_s: float = 2.0
    ready_timeout_s: float = 30.0
    ready_poll_s: float = 0.2
    stale_after_s: float = 1.0  # streaming but silent this long = connection lost
    reconnect_backoff_s: float = 0.5
    reconnect_backoff_max_s: float = 5.0
    prefix: str = "devices.lidar."

    @property
    def framing(self) -> Framing:
        return "a" if self.cola == "a" else "b"

    @staticmethod
    def from_section(sec: Section) -> LidarConfig:
        def pos(key: str, default: float) -> float:
            return sec.number(key, default, minimum=0, exclusive_minimum=True)

        cfg = LidarConfig(
            host=sec.string("host"),
            port=sec.integer("port", 2111, minimum=1, maximum=65535),
            cola=sec.string("cola", "b", choices=("a", "b")),
            mount_yaw_deg=sec.number("mount_yaw_deg", 0.0, minimum=-360.0, maximum=360.0),
            expected_hz=pos("expected_hz", 50.0),
            connect_timeout_s=pos("connect_timeout_s", 3.0),
            reply_timeout_s=pos("reply_timeout_s", 2.0),
            ready_timeout_s=pos("ready_timeout_s", 30.0),
            ready_poll_s=pos("ready_poll_s", 0.2),
            stale_after_s=pos("stale_after_s", 1.0),
            reconnect_backoff_s=pos("reconnect_backoff_s", 0.5),
            reconnect_backoff_max_s=pos("reconnect_backoff_max_s", 5.0),
            prefix=sec.prefix,
        )
        sec.reject_unknown()
        return cfg

    def robot_angles_deg(
        self, sensor_angles_deg: Sequence[float] | npt.NDArray[np.floating[Any]]
    ) -> npt.NDArray[np.float64]:
        """Sensor angles (0 = its right, 90 = its front) -> robot frame (0 = forward, CCW+)."""
        return np.asarray(sensor_angles_deg, dtype=np.float64) - 90.0 + self.mount_yaw_deg


class LidarDriver:
    """Connects, runs the start-up sequence, streams scans, reconnects on drops.

    Scans are read on the driver's thread, or brought to :meth:`receive` by a line that pushes;
    the thread then only notices a lost connection and reconnects."""

    def __init__(self, config: LidarConfig, on_message: OnMessage, clock: Clock | None = None,
                 name: str = "lidar", observer: TransportObserver = NO_OBSERVER) -> None:
        self.config = config
        self.on_message = on_message
        self.clock: Clock = clock or MonotonicClock()
        self.observer = observer
        self.name = name
        self.meter = HealthMeter(name, self.clock)
        self.decoder = ColaDecoder(config.framing)
        self.scan_config: Reply | None = None
        self._line: Line | None = None
        self._feed_lock = threading.Lock()  # one burst at a time, whichever thread brings it
        self._stop = self.clock.event()
        self._thread: threading.Thread | None = None
        self._last_data_at = 0.0

    # -- life cycle

    def start(self) -> None:
        """Connect and start streaming; FieldnavError if the sensor is unreachable or refuses."""
        self._connect()
        try:
            self._startup()
        except BaseException:
            self._drop_line()
            raise
        self._stream()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-reader",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stream off (best effort), close the line, join the reader thread."""
        self._stop.set()
        line = self._line
        if line is not None:  # best effort, and no answer awaited: not reported as a request
            line.push_to(None)
            with contextlib.suppress(OSError, ConnectionError):
                line.write(encode(Reply("sEN", SCAN_NAME, {"enable": 0}), self.config.framing),
                           awaited=False)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._drop_line()

    def __enter__(self) -> LidarDriver:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- connection

    def _where(self) -> str:
        c = self.config
        return f"{c.host}:{c.port}"

    def _connect(self) -> None:
        c = self.config
        line = tcp_line(self.name, c.host, c.port, connect_timeout_s=c.connect_timeout_s,
                        what="the LiDAR", hint=f"check {c.prefix}host and {c.prefix}port",
                        observer=self.observer)
        line.open()
        self._line = line
        self._last_data_at = self.clock.now()
        self.meter.connected(True)

    def _stream(self) -> None:
        """Started up: from now on a line that pushes brings the scans to :meth:`receive`."""
        line = self._line
        if line is not None:
            line.push_to(self.receive)

    def _drop_line(self) -> None:
        line, self._line = self._line, None
        self.meter.connected(False)
        if line is not None:
            line.close()  # a line that pushed stops with it
        with self._feed_lock:
            # a telegram cut by the drop is counted, not glued to the next; whole ones behind a
            # corrupted length it waited on are delivered
            self._deliver_decoded(self.clock.now(), 0, self.decoder.flush_raw())

    def _send(self, msg: Reply) -> None:
        line = self._line
        if line is None:
            raise ConnectionError("not connected")
        line.write(encode(msg, self.config.framing))

    def _pump(self) -> list[tuple[Message, bytes]]:
        """Read once (up to the line's slice) and deliver every decoded telegram."""
        line = self._line
        if line is None:
            raise ConnectionError("not connected")
        try:
            with self.clock.io_wait():
                data = line.read()
        except FieldnavError as exc:
            raise ConnectionError(str(exc)) from None
        return self.receive(data) if data else []

    def receive(self, data: bytes) -> list[tuple[Message, bytes]]:
        """The receive path: one burst read -> codec -> stamped, delivered telegrams."""
        with self._feed_lock:
            now = self.clock.now()
            self._last_data_at = now
            got = self.decoder.feed_raw(data)
            if self._stop.is_set():
                # read once close() has begun (the answer to its stream-off): whether the reader
                # gets to it before it stops is the scheduler's choice, so it is never delivered
                self.observer.decoded(len(data), 0)
                return []
            self._deliver_decoded(now, len(data), got)
            return got

    def _deliver_decoded(self, now: float, nbytes: int, got: list[tuple[Message, bytes]]) -> None:
        """Count what ``nbytes`` decoded into for the observer, then deliver each telegram
        (call with ``_feed_lock`` held)."""
        self.observer.decoded(nbytes, len(got))
        for msg, raw in got:
            try:
                self._deliver(now, msg, raw)
            finally:
                self.observer.delivered()

    def _deliver(self, now: float, msg: Message, raw: bytes) -> None:
        self.meter.message(now, msg.kind == "scan")
        self.on_message(self.name, now, msg, raw)

    @property
    def health(self) -> DeviceHealth:
        return self.meter.snapshot()

    # -- start-up sequence

    def _request(self, method: str, command: str, **params: Any) -> Reply:
        """Send one request and wait for its answer (other telegrams are still delivered)."""
        self._send(Reply(method, command, params))
        answer = _ANSWER[method]
        timeout = self.config.reply_timeout_s
        start = self.clock.now()
        while True:
            for msg, _ in self._pump():
                if isinstance(msg, Reply):
                    if msg.method == answer and msg.name == command:
                        return msg
                    if msg.method == "sFA":
                        raise FieldnavError(
                            f"{self.name}: the LiDAR at {self._where()} rejected "
                            f"'{method} {command}' (sFA {msg.params.get('extra', '')})"
                        )
            if self.clock.now() - start > timeout:
                raise FieldnavError(
                    f"{self.name}: no answer to '{method} {command}' from the LiDAR at "
                    f"{self._where()} within {timeout:g} s; check {self.config.prefix}host and "
                    f"that it speaks CoLa {self.config.cola.upper()} "
                    f"({self.config.prefix}cola)"
                )

    def _startup(self) -> None:
        c = self.config
        r = self._request("sMN", "SetAccessMode", user_level=3,
                          password_hash=LOGIN_PASSWORD_AUTHORIZED_CLIENT)
        if r.params.get("success") != 1:
            raise FieldnavError(f"{self.name}: the LiDAR at {self._where()} refused the login")
        self.scan_config = self._request("sRN", "LMPscancfg")
        r = self._request("sMN", "LMCstartmeas")
        if r.params.get("error_code", 0) != 0:
            raise FieldnavError(f"{self.name}: the LiDAR at {self._where()} cannot start "
                                f"measuring (error {r.params.get('error_code')})")
        start = self.clock.now()
        while True:
            r = self._request("sRN", "STlms")
            if r.params.get("status") == STLMS_READY:
                break
            if self.clock.now() - start > c.ready_timeout_s:
                raise FieldnavError(
                    f"{self.name}: the LiDAR at {self._where()} did not become ready "
                    f"(STlms {r.params.get('status')}) within {c.ready_timeout_s:g} s; "
                    f"check {c.prefix}ready_timeout_s"
                )
            if self._stop.wait(c.ready_poll_s):
                raise FieldnavError(f"{self.name}: closed while waiting for the LiDAR to be ready")
        r = self._request("sMN", "Run")
        if r.params.get("success") != 1:
            raise FieldnavError(f"{self.name}: the LiDAR at {self._where()} refused 'Run'")
        self._request("sEN", SCAN_NAME, enable=1)

    # -- reader thread

    def _run(self) -> None:
        c = self.config
        while not self._stop.is_set():
            try:
                self._pump()
                if self.clock.now() - self._last_data_at > c.stale_after_s:
                    raise ConnectionError(f"no data for {c.stale_after_s:g} s")
            except (OSError, ConnectionError) as exc:
                if self._stop.is_set():
                    break
                self._lost(str(exc) or type(exc).__name__)
                self._reconnect()

    def _lost(self, why: str) -> None:
        self.meter.error(f"connection lost: {why}")
        self._drop_line()

    def _reconnect(self) -> None:
        c = self.config
        backoff = c.reconnect_backoff_s
        while not self._stop.is_set():
            if self._stop.wait(backoff):
                return
            try:
                self._connect()
                self._startup()
            except (FieldnavError, OSError, ConnectionError) as exc:
                self.meter.error(str(exc))
                self._drop_line()
                backoff = min(backoff * 2.0, c.reconnect_backoff_max_s)
                continue
            self._stream()
            self.meter.reconnected()
            return
