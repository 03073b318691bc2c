"""SICK LMS111 emulator: a CoLa A or B TCP server on 127.0.0.1 with the sensor's start-up states.

Requests are answered at once on the connection's own thread (their answers depend only on the
request and the frozen simulated time), as the sensor does: log in, scan config, start
measurement (STlms reports 7 "ready" ``warmup_s`` simulated seconds later), Run, stream on/off,
one scan. Scans are streamed by the runtime at 50 Hz while the client has streaming enabled.
One client at a time: a new connection replaces the old one, like the sensor's single CoLa port.
With ``in_process`` there is no socket: the driver gets an in-process line
(:mod:`fieldnav.sim.emulators.inprocess`), requests are answered in the sender's thread, and
scans go straight into the driver's receive path.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.config import Section
from fieldnav.devices.base import CodecError
from fieldnav.devices.lidar.cola import (
    LOGIN_PASSWORD_AUTHORIZED_CLIENT,
    SCAN_NAME,
    STLMS_READY,
    ColaDecoder,
    Framing,
    Reply,
    Scan,
    encode,
    encode_scan_b,
)
from fieldnav.devices.lidar.driver import LidarConfig
from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import Link, WorldSnapshot
from fieldnav.sim.emulators.inprocess import InProcessLine
from fieldnav.sim.emulators.kind import EmulatorContext, EmulatorKind, SimDevice, every_ticks
from fieldnav.sim.sensors import LidarModel, LidarParams
from fieldnav.sim.world import World

STLMS_BUSY = 5  # "in preparation"
SERIAL_NUMBER = 11310001
MAINTENANCE_HASH = 0xB21ACE26  # the documented hash of "main" (user level 2)
PASSWORDS = {3: LOGIN_PASSWORD_AUTHORIZED_CLIENT, 2: MAINTENANCE_HASH}
_ANSWER = {"sMN": "sAN", "sRN": "sRA", "sEN": "sEA", "sWN": "sWA"}
# what the LMS111 of the real capture (fixtures/sick-lms111-colab.hex) answers to these
_FIXED_ANSWERS: dict[tuple[str, str], dict[str, Any]] = {
    ("sRN", "FirmwareVersion"): {"version": "V1.80.2  "},
    ("sRN", "DeviceIdent"): {"name": "LMS1xx", "version": "V1.80.2"},
    ("sRN", "SCdevicestate"): {"state": 1},
    ("sRN", "ODoprh"): {"operating_hours_tenths": 1110},
    ("sRN", "ODpwrc"): {"power_on_count": 63},
    ("sRN", "LocationName"): {"name": "fieldnav sim"},
}
DEFAULT_SCANDATACFG = {"output_channel": 256, "remission": 0, "resolution": 0, "unit": 0,
                       "encoder": 0, "position": 0, "device_name": 0, "comment": 0, "time": 0,
                       "output_rate": 1}


SERVE_THREAD = "fieldnav-sim-lidar-conn"  # one per TCP connection: reads and answers requests


class _Connection:
    """One client: a TCP socket, or the device's end of an in-process line."""

    def __init__(self, sendall: Callable[[bytes], object], hang_up: Callable[[], None],
                 framing: Framing) -> None:
        self.sendall = sendall
        self.hang_up = hang_up
        self.decoder = ColaDecoder(framing)  # the requests
        self.sock: socket.socket | None = None  # a TCP client's socket (read by _serve)
        self.lock = threading.Lock()
        self.logged_in = False
        self.streaming = False
        self.closed = False

    @staticmethod
    def of_socket(sock: socket.socket, framing: Framing) -> _Connection:
        def hang_up() -> None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()

        conn = _Connection(sock.sendall, hang_up, framing)
        conn.sock = sock
        return conn


class LidarEmulator:
    def __init__(self, clock: SimClock, world: World, rng: np.random.Generator, *,
                 framing: Framing = "b", params: LidarParams | None = None,
                 rate_hz: float = 50.0, warmup_s: float = 0.4, record: bool = False,
                 in_process: bool = False) -> None:
        self.name = "lidar"
        self.clock = clock
        self.framing: Framing = framing
        self.rng = rng
        self.model = LidarModel(world, params)
        self.rate_hz = rate_hz
        self.warmup_s = warmup_s
        self.link = Link(clock, "lidar", count_requests=True, connected=self._active)
        self.record: bytearray | None = bytearray() if record else None
        self._record_lock = threading.Lock()
        self._conn: _Connection | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self.measuring_since: float | None = None
        self.running = False  # left configuration mode with 'Run'
        self.scandatacfg: dict[str, Any] = dict(DEFAULT_SCANDATACFG)
        self.scans = 0
        self.telegrams = 0
        self.connections = 0
        self.last_ranges: np.ndarray[Any, Any] | None = None
        self._outgoing: tuple[_Connection, bytes] | None = None
        self.server: socket.socket | None = None
        self.line: InProcessLine | None = None
        if in_process:
            self.line = InProcessLine("lidar", self.link, what="the LiDAR",
                                      on_open=self._accept_line, on_host=self._on_line_bytes)
            self.link.line = self.line
            self.port = 2111  # the sensor's own port, for the settings (nothing listens)
            return
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.server.getsockname()[1])
        t = threading.Thread(target=self._accept, name="fieldnav-sim-lidar-accept", daemon=True)
        t.start()
        self._threads.append(t)

    def _active(self) -> bool:
        c = self._conn
        return c is not None and not c.closed

    # -- connections ----------------------------------------------------------------------------
    def _connected(self, conn: _Connection) -> None:
        old, self._conn = self._conn, conn
        if old is not None:
            self._close_conn(old)
        self.connections += 1
        self.link.rebase()

    def _accept(self) -> None:
        assert self.server is not None
        while not self._stop.is_set():
            try:
                sock, _ = self.server.accept()
            except OSError:
                return
            if self._stop.is_set():
                sock.close()
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = _Connection.of_socket(sock, self.framing)
            self._connected(conn)
            t = threading.Thread(target=self._serve, args=(conn,), name=SERVE_THREAD,
                                 daemon=True)
            t.start()
            self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _accept_line(self) -> None:
        """The driver opened the in-process line: a new connection."""
        assert self.line is not None
        far = self.line.far_end
        self._connected(_Connection(far.write, far.hang_up, self.framing))

    def _on_line_bytes(self, data: bytes) -> None:
        conn = self._conn
        if conn is not None and not conn.closed:
            self._requests(conn, data)

    def _serve(self, conn: _Connection) -> None:
        assert conn.sock is not None
        while not self._stop.is_set() and not conn.closed:
            try:
                data = conn.sock.recv(65536)
            except OSError:
                break
            if not data:
                break
            self._requests(conn, data)
        self._close_conn(conn)

    def _requests(self, conn: _Connection, data: bytes) -> None:
        """Answer every request in ``data`` (the connection's own thread, or the sender's)."""
        for msg in conn.decoder.feed(data):
            if isinstance(msg, Reply) and msg.is_request:
                self._answer(conn, msg)
                with self.clock.cond:
                    self.link.host_answered += 1
                    self.clock.cond.notify_all()

    def _close_conn(self, conn: _Connection) -> None:
        with conn.lock:
            if conn.closed:
                return
            conn.closed = True
            conn.streaming = False
        conn.hang_up()
        with self.clock.cond:  # requests still unanswered died with the connection
            self.link.host_answered = self.link.host_sent
            self.clock.cond.notify_all()

    def _send(self, conn: _Connection, data: bytes) -> None:
        with conn.lock:
            if conn.closed:
                return
            if conn is self._conn:
                self.link.add_sent(len(data))
            if self.record is not None:
                with self._record_lock:
                    self.record += data
            try:
                conn.sendall(data)
            except OSError:
                if conn is self._conn:
                    self.link.add_sent(-len(data))

    # -- requests -------------------------------------------------------------------------------
    def _answer(self, conn: _Connection, req: Reply) -> None:
        now = self.clock.now()
        m, name, p = req.method, req.name, req.params
        reply: Reply | Scan
        if (m, name) == ("sMN", "SetAccessMode"):
            ok = PASSWORDS.get(int(p.get("user_level", -1))) == p.get("password_hash")
            conn.logged_in = conn.logged_in or ok
            reply = Reply("sAN", name, {"success": int(ok)})
        elif (m, name) == ("sRN", "LMPscancfg"):
            lp = self.model.params
            reply = Reply("sRA", name, {
                "scan_frequency": round(self.rate_hz * 100),
                "sectors": [{"resolution": round(lp.step_deg * 10000),
                             "start_angle": round(lp.start_deg * 10000),
                             "stop_angle": round((lp.start_deg + lp.step_deg * (lp.beams - 1))
                                                 * 10000)}]})
        elif (m, name) == ("sMN", "LMCstartmeas"):
            if not conn.logged_in:
                reply = self._error(2)  # access denied
            else:
                if self.measuring_since is None:
                    self.measuring_since = now
                reply = Reply("sAN", name, {"error_code": 0})
        elif (m, name) == ("sMN", "LMCstopmeas"):
            self.measuring_since = None
            self.running = False
            reply = Reply("sAN", name, {"error_code": 0})
        elif (m, name) == ("sRN", "STlms"):
            ready = self.measuring_since is not None and now - self.measuring_since >= \
                self.warmup_s - 1e-9
            reply = Reply("sRA", name, {"status": STLMS_READY if ready else STLMS_BUSY})
        elif (m, name) == ("sMN", "Run"):
            self.running = True
            reply = Reply("sAN", name, {"success": 1})
        elif (m, name) == ("sEN", SCAN_NAME):
            with conn.lock:
                conn.streaming = bool(p.get("enable"))
            reply = Reply("sEA", name, {"enable": int(conn.streaming)})
        elif (m, name) == ("sRN", SCAN_NAME):
            ranges = self.last_ranges if self.last_ranges is not None else \
                np.zeros(self.model.params.beams)
            reply = self._scan(ranges, now, "sRA")
        elif (m, name) in _FIXED_ANSWERS:
            reply = Reply(_ANSWER[m], name, _FIXED_ANSWERS[(m, name)])
        elif (m, name) == ("sRN", "LMPoutputRange"):
            reply = Reply("sRA", name, self._output_range())
        elif (m, name) == ("sRN", "LMDscandatacfg"):
            reply = Reply("sRA", name, dict(self.scandatacfg))
        elif m == "sWN" and name in ("LMPoutputRange", "LMDscandatacfg", "EIHstCola"):
            if name == "LMDscandatacfg":
                self.scandatacfg = {k: v for k, v in p.items() if k != "extra"}
            reply = Reply("sWA", name, {})  # accepted (the emulator's scans keep their format)
        elif m == "sEN" and name in ("LFErec", "LIDoutputstate", "LIDinputstate"):
            reply = Reply("sEA", name, {"enable": int(p.get("enable", 0))})
        else:
            reply = self._error(1)  # unknown method/name
        try:
            data = encode(reply, self.framing)
        except CodecError:
            data = encode(self._error(3), self.framing)
        self._send(conn, data)

    def _output_range(self) -> dict[str, int]:
        lp = self.model.params
        return {"sectors": 1, "resolution": round(lp.step_deg * 10000),
                "start_angle": round(lp.start_deg * 10000),
                "stop_angle": round((lp.start_deg + lp.step_deg * (lp.beams - 1)) * 10000)}

    def _error(self, code: int) -> Reply:
        return Reply("sFA", "", {"extra": f"{code:04X}" if self.framing == "b" else f"{code:X}"})

    def _scan(self, ranges: np.ndarray[Any, Any], t: float, method: str = "sSN") -> Scan:
        return Scan.from_ranges(ranges, method=method, **self._next_telegram(t))

    def _next_telegram(self, t: float) -> dict[str, Any]:
        """What a scan telegram sent at ``t`` says besides its ranges (counted as sent)."""
        lp = self.model.params
        self.telegrams += 1
        return {"start_angle_deg": lp.start_deg, "step_deg": lp.step_deg,
                "frequency_hz": self.rate_hz, "scan_counter": self.scans,
                "telegram_counter": self.telegrams, "time_us": round(t * 1e6),
                "serial_number": SERIAL_NUMBER}

    # -- streaming ------------------------------------------------------------------------------
    def step(self, t: float, world: WorldSnapshot) -> None:
        conn = self._conn
        if conn is None or conn.closed or not conn.streaming or not self.running:
            return
        ranges = self.model.scan(world.state, t, self.rng)
        self.last_ranges = ranges
        self.scans += 1
        self._outgoing = (conn, self._scan_telegram(ranges, t))

    def _scan_telegram(self, ranges: np.ndarray[Any, Any], t: float) -> bytes:
        """The streamed scan's bytes; in CoLa B straight from the ranges (cola.encode_scan_b:
        the bytes of encode(self._scan(...)) without the Scan)."""
        if self.framing != "b":
            return encode(self._scan(ranges, t), self.framing)
        return encode_scan_b(ranges, **self._next_telegram(t))

    def flush(self) -> None:
        """Send the scan of this tick (computed in ``step``, sent with the other devices')."""
        out, self._outgoing = self._outgoing, None
        if out is not None:
            self._send(*out)

    # -- faults ---------------------------------------------------------------------------------
    def drop_connection(self) -> bool:
        """Cut the client's socket; the barrier then waits for the driver to notice."""
        conn = self._conn
        if conn is None or conn.closed:
            return False
        with self.clock.cond:
            self.link.reaction_pending = self.link.attached
        self._close_conn(conn)
        return True

    def close(self) -> None:
        # a driver that closed first hung up after its last request (close()'s stream-off):
        # its connection's thread answers that, then reads the end and stops, before the
        # connection goes, so whether the answer is in the record is not the scheduler's choice
        # (a driver still connected leaves its thread in recv: the wait is bounded)
        for t in list(self._threads):
            if t.name == SERVE_THREAD:
                t.join(timeout=1.0)
        self._stop.set()
        if self.server is not None:
            with contextlib.suppress(OSError):
                self.server.shutdown(socket.SHUT_RDWR)  # wakes the accept() call on Linux
            with contextlib.suppress(OSError):
                self.server.close()
        if self.line is not None:
            self.line.far_end.close()
        conn = self._conn
        if conn is not None:
            self._close_conn(conn)
        for t in self._threads:
            t.join(timeout=2.0)


# -- the emulator kind ------------------------------------------------------------------------------
def _prepare(settings: dict[str, Any], site_dir: Path) -> None:
    settings.setdefault("cola", "b")
    settings["host"] = "127.0.0.1"


def _build(ctx: EmulatorContext, settings: dict[str, Any]) -> SimDevice:
    cfg = LidarConfig.from_section(Section(settings, ctx.source, "devices.lidar."))
    em = LidarEmulator(ctx.clock, ctx.world, ctx.rng, framing=cfg.framing,
                       params=LidarParams(mount_yaw_deg=cfg.mount_yaw_deg), record=ctx.record,
                       in_process=ctx.in_process)
    settings["host"] = "in-process" if em.line is not None else "127.0.0.1"  # as recorded
    settings["port"] = em.port
    every = every_ticks(em.rate_hz, ctx.tick_s)

    def tick(k: int, t: float, snap: WorldSnapshot) -> None:
        if k % every == 0:  # after the serial lines: their drivers decode while this ray-casts
            em.step(t, snap)
            em.flush()

    return SimDevice("lidar", em, em.close, lambda: {"lidar_scans": em.scans}, link=em.link,
                     tick=tick)


KIND = EmulatorKind("lidar", _prepare, _build)
