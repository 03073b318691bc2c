"""LiDAR driver against a real TCP server on 127.0.0.1 that speaks CoLa with our encoders."""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import numpy as np
import pytest

from fieldnav.clock import PolledClock
from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.lidar.cola import ColaDecoder, Framing, Reply, Scan, encode
from fieldnav.devices.lidar.driver import LidarConfig, LidarDriver
from tests.helpers import Received, wait_until

pytestmark = pytest.mark.timeout(60)


class FakeLms111:
    """A minimal LMS111: answers the start-up telegrams, then streams scans in odd chunks."""

    def __init__(self, framing: Framing = "b", not_ready_polls: int = 2,
                 drop_after_scans: int | None = None, never_ready: bool = False,
                 refuse_login: bool = False, error_for: str | None = None,
                 longer_length_scan: int | None = None) -> None:
        self.framing = framing
        self.longer_length_scan = longer_length_scan  # that scan's CoLa B length + 32768
        self.not_ready_polls = not_ready_polls
        self.drop_after_scans = drop_after_scans
        self.never_ready = never_ready
        self.refuse_login = refuse_login
        self.error_for = error_for
        self.requests: list[Reply] = []
        self.connections = 0
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        t = threading.Thread(target=self._accept, daemon=True)
        t.start()
        self.threads.append(t)

    def close(self) -> None:
        self.stop.set()
        self.sock.close()
        for t in self.threads:
            t.join(timeout=5)

    def _accept(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.connections += 1
            t = threading.Thread(target=self._serve, args=(conn, self.connections), daemon=True)
            t.start()
            self.threads.append(t)

    def _serve(self, conn: socket.socket, nth: int) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        dec = ColaDecoder(self.framing)
        polls = 0
        streaming = threading.Event()
        send_lock = threading.Lock()

        def send(msg: Any, longer: bool = False) -> None:
            data = bytearray(encode(msg, self.framing))
            if longer:
                data[6] ^= 0x80
            with send_lock:
                # split the telegram in two segments to exercise the reassembly
                cut = len(data) // 3
                conn.sendall(data[:cut])
                conn.sendall(data[cut:])

        def stream() -> None:
            n = 0
            while not self.stop.is_set():
                if streaming.is_set():
                    n += 1
                    scan = Scan.from_ranges(np.full(541, 1.5 + nth), scan_counter=n,
                                            telegram_counter=n)
                    try:
                        send(scan, nth == 1 and n == self.longer_length_scan)
                    except OSError:
                        return
                    if nth == 1 and self.drop_after_scans is not None and \
                            n >= self.drop_after_scans:
                        conn.close()
                        return
                time.sleep(0.002)

        st = threading.Thread(target=stream, daemon=True)
        st.start()
        conn.settimeout(0.1)
        try:
            while not self.stop.is_set():
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                if not data:
                    break
                for req in dec.feed(data):
                    assert isinstance(req, Reply)
                    self.requests.append(req)
                    name = req.name
                    if name == self.error_for:
                        send(Reply("sFA", "", {"extra": "05"}))
                    elif name == "SetAccessMode":
                        send(Reply("sAN", name, {"success": 0 if self.refuse_login else 1}))
                    elif name == "LMPscancfg":
                        send(Reply("sRA", name, {"scan_frequency": 5000, "sectors": [
                            {"resolution": 5000, "start_angle": -450000,
                             "stop_angle": 2250000}]}))
                    elif name == "LMCstartmeas":
                        send(Reply("sAN", name, {"error_code": 0}))
                    elif name == "STlms":
                        polls += 1
                        ready = not self.never_ready and polls > self.not_ready_polls
                        send(Reply("sRA", name, {"status": 7 if ready else 3}))
                    elif name == "Run":
                        send(Reply("sAN", name, {"success": 1}))
                    elif name == "LMDscandata" and req.method == "sEN":
                        send(Reply("sEA", name, {"enable": req.params["enable"]}))
                        if req.params["enable"]:
                            streaming.set()
                        else:
                            streaming.clear()
        except OSError:
            pass
        finally:
            streaming.clear()
            conn.close()


class CountingClock(PolledClock):
    """An injected clock: 1000 s + real elapsed time, so timestamps are provably from it."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.calls = 0

    def now(self) -> float:
        self.calls += 1
        return 1000.0 + time.monotonic() - self.t0

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, min(seconds, 0.05)))


def make_config(port: int, **kw: Any) -> LidarConfig:
    base: dict[str, Any] = {"host": "127.0.0.1", "port": port, "ready_poll_s": 0.01,
                            "reconnect_backoff_s": 0.05, "reply_timeout_s": 2.0}
    base.update(kw)
    return LidarConfig(**base)


@pytest.mark.parametrize("framing", ["b", "a"])
def test_startup_sequence_and_streaming(framing: Framing) -> None:
    server = FakeLms111(framing)
    sink = Received()
    clock = CountingClock()
    driver = LidarDriver(make_config(server.port, cola=framing), sink, clock)
    try:
        driver.start()
        wait_until(lambda: len(sink.messages(Scan)) >= 10)
        names = [(r.method, r.name) for r in server.requests]
        assert names[:3] == [("sMN", "SetAccessMode"), ("sRN", "LMPscancfg"),
                             ("sMN", "LMCstartmeas")]
        assert names[3:6] == [("sRN", "STlms")] * 3  # 3, 3, then 7
        assert names[6:8] == [("sMN", "Run"), ("sEN", "LMDscandata")]
        assert server.requests[0].params == {"user_level": 3, "password_hash": 0xF4724744}
        assert driver.scan_config is not None
        assert driver.scan_config.params["frequency_hz"] == 50.0
        name, ts, msg, raw = next(i for i in sink.items if isinstance(i[2], Scan))
        assert name == "lidar" and ts >= 1000.0
        assert ColaDecoder(framing).feed(raw) == [msg]
        scans = sink.messages(Scan)
        counters = [s.scan_counter for s in scans]
        assert counters == sorted(counters) and counters[0] == 1
        assert scans[0].ranges_m[0] == pytest.approx(2.5)
        assert driver.health.connected and driver.health.messages >= 10
        assert driver.health.last_message_at is not None and driver.health.rate_hz > 0
        assert driver.decoder.stats.dropped == 0
    finally:
        driver.close()
        server.close()
    assert driver._thread is None and not driver.health.connected
    assert ("sEN", "LMDscandata", 0) in [
        (r.method, r.name, r.params.get("enable")) for r in server.requests]


def test_reconnects_after_a_dropped_connection() -> None:
    server = FakeLms111("b", not_ready_polls=0, drop_after_scans=5)
    sink = Received()
    driver = LidarDriver(make_config(server.port), sink, CountingClock())
    try:
        driver.start()
        wait_until(lambda: any(s.ranges_m[0] == pytest.approx(3.5) for s in sink.messages(Scan)))
        assert server.connections == 2
        assert driver.health.reconnects == 1
        assert driver.health.errors >= 1 and "connection lost" in (driver.health.last_error or "")
        logins = [r for r in server.requests if r.name == "SetAccessMode"]
        assert len(logins) == 2  # the start-up sequence ran again
        first = [s for s in sink.messages(Scan) if s.ranges_m[0] == pytest.approx(2.5)]
        assert len(first) == 5
        assert driver.health.connected
    finally:
        driver.close()
        server.close()



def test_scans_behind_a_corrupted_length_are_delivered_when_the_connection_drops() -> None:
    """Scan 3's length claims 32 KiB more than it holds: the decoder waits for it, the server
    drops the connection after scan 8, and scans 4-8, whole behind it, still arrive."""
    server = FakeLms111("b", not_ready_polls=0, drop_after_scans=8, longer_length_scan=3)
    sink = Received()
    driver = LidarDriver(make_config(server.port), sink, CountingClock())
    try:
        driver.start()
        wait_until(lambda: any(s.ranges_m[0] == pytest.approx(3.5) for s in sink.messages(Scan)))
        first = [s.scan_counter for s in sink.messages(Scan)
                 if s.ranges_m[0] == pytest.approx(2.5)]
        assert first == [1, 2, 4, 5, 6, 7, 8]
        assert driver.decoder.stats.reasons.get("truncated") == 1
    finally:
        driver.close()
        server.close()


def test_refused_host_names_device_and_settings() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    driver = LidarDriver(make_config(port), Received())
    with pytest.raises(FieldnavError) as exc:
        driver.start()
    msg = str(exc.value)
    assert "lidar" in msg and "devices.lidar.host" in msg and "devices.lidar.port" in msg
    assert f"127.0.0.1:{port}" in msg


def test_never_ready_times_out_with_a_clear_error() -> None:
    server = FakeLms111("b", never_ready=True)
    driver = LidarDriver(make_config(server.port, ready_timeout_s=0.1), Received())
    try:
        with pytest.raises(FieldnavError, match="did not become ready"):
            driver.start()
    finally:
        driver.close()
        server.close()


def test_refused_login() -> None:
    server = FakeLms111("b", refuse_login=True)
    driver = LidarDriver(make_config(server.port), Received())
    try:
        with pytest.raises(FieldnavError, match="refused the login"):
            driver.start()
    finally:
        driver.close()
        server.close()


def test_wrong_framing_gives_no_answer_error() -> None:
    server = FakeLms111("a")
    driver = LidarDriver(make_config(server.port, cola="b", reply_timeout_s=0.3), Received())
    try:
        with pytest.raises(FieldnavError, match=r"devices\.lidar\.cola"):
            driver.start()
    finally:
        driver.close()
        server.close()


def test_config_from_section() -> None:
    cfg = LidarConfig.from_section(Section({"host": "192.0.2.1"}, "site.yaml", "devices.lidar."))
    assert (cfg.port, cfg.cola, cfg.mount_yaw_deg, cfg.expected_hz) == (2111, "b", 0.0, 50.0)
    assert cfg.robot_angles_deg([90.0, -45.0, 225.0]).tolist() == [0.0, -135.0, 135.0]
    cfg2 = LidarConfig.from_section(Section(
        {"host": "h", "cola": "a", "mount_yaw_deg": 10, "port": 2112}, "s.yaml",
        "devices.lidar."))
    assert cfg2.framing == "a" and cfg2.robot_angles_deg([90.0]).tolist() == [10.0]
    with pytest.raises(FieldnavError, match=r"s.yaml: devices.lidar.cola must be one of"):
        LidarConfig.from_section(Section({"host": "h", "cola": "c"}, "s.yaml", "devices.lidar."))
    with pytest.raises(FieldnavError, match=r"unknown field devices\.lidar\.hots"):
        LidarConfig.from_section(Section({"host": "h", "hots": 1}, "s.yaml", "devices.lidar."))
    with pytest.raises(FieldnavError, match=r"missing field devices\.lidar\.host"):
        LidarConfig.from_section(Section({}, "s.yaml", "devices.lidar."))


@pytest.mark.parametrize("framing", ["b", "a"])
def test_sensor_error_reply_names_the_request(framing: Framing) -> None:
    server = FakeLms111(framing, error_for="LMCstartmeas")
    driver = LidarDriver(make_config(server.port, cola=framing), Received())
    try:
        with pytest.raises(FieldnavError, match=r"rejected 'sMN LMCstartmeas' \(sFA 05\)"):
            driver.start()
    finally:
        driver.close()
        server.close()


class SimClock(PolledClock):
    """Simulated time: only sleep() advances it (as in the simulator)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)


def test_timeouts_hold_in_simulated_time() -> None:
    server = FakeLms111("b", never_ready=True)
    clock = SimClock()
    driver = LidarDriver(make_config(server.port, ready_timeout_s=5.0, ready_poll_s=0.5),
                         Received(), clock)
    try:
        with pytest.raises(FieldnavError, match="did not become ready"):
            driver.start()
        assert clock.t >= 5.0  # the ready timeout was measured on the injected clock
        polls = [r for r in server.requests if r.name == "STlms"]
        assert 10 <= len(polls) <= 12
    finally:
        driver.close()
        server.close()
