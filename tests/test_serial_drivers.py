"""GNSS and IMU drivers over real pseudo-terminals: the test plays the device on the master side."""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from fieldnav.clock import MonotonicClock, PolledClock
from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.gnss.driver import DEFAULT_SETUP, GnssConfig, GnssDriver
from fieldnav.devices.gnss.nmea import BestPos, Fix, encode_gga, encode_rmc
from fieldnav.devices.imu.driver import ImuConfig, ImuDriver, select_heading
from fieldnav.devices.imu.mip import (
    MipCommand,
    MipData,
    MipDecoder,
    MipReply,
    encode_ack,
    encode_data,
)
from tests.helpers import GUARD_S, Received, wait_until

FIXTURES = Path(__file__).parent.parent / "fixtures"
NMEA = (FIXTURES / "novatel-nmea-and-ascii.txt").read_bytes()
MIP = (FIXTURES / "microstrain-mip-stream.bin").read_bytes()

pytestmark = pytest.mark.timeout(60)


class Pty:
    """A pseudo-terminal: the driver opens ``path`` (the slave), the test is the device."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.received = bytearray()

    def write(self, data: bytes) -> None:
        for i in range(0, len(data), 256):
            os.write(self.master, data[i : i + 256])

    def read_some(self, timeout: float = 0.05) -> bytes:
        ready, _, _ = select.select([self.master], [], [], timeout)
        if not ready:
            return b""
        try:
            data = os.read(self.master, 4096)
        except OSError:
            return b""
        self.received += data
        return data

    def read_until(self, pred: Callable[[bytes], bool]) -> bytes:
        deadline = time.monotonic() + GUARD_S
        while not pred(bytes(self.received)) and time.monotonic() < deadline:
            self.read_some()
        return bytes(self.received)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)


@pytest.fixture
def pty_pair() -> Iterator[Pty]:
    p = Pty()
    yield p
    p.close()


class ManualClock(PolledClock):
    """Time set by the test; ``sleep`` advances it without waiting (simulated time)."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t
        self.lock = threading.Lock()

    def now(self) -> float:
        with self.lock:
            return self.t

    def sleep(self, seconds: float) -> None:
        with self.lock:
            self.t += max(seconds, 0.0)
        time.sleep(0.0005)  # yield to other threads, not to measure anything


# -- configuration ------------------------------------------------------------------------------


def test_gnss_config_from_section_defaults_and_errors() -> None:
    sec = Section({"port": "/dev/ttyUSB0"}, "sites/x.yaml", "devices.gnss.")
    cfg = GnssConfig.from_section(sec)
    assert cfg == GnssConfig(port="/dev/ttyUSB0", baud=115200, setup=DEFAULT_SETUP,
                             expected_hz=10.0)
    assert cfg.setup == ("unlogall thisport_all", "log gpgga ontime 0.1", "log gprmc ontime 0.1")
    with pytest.raises(FieldnavError, match=r"sites/x.yaml: devices.gnss.baud"):
        GnssConfig.from_section(Section({"port": "p", "baud": "fast"}, "sites/x.yaml",
                                        "devices.gnss."))
    with pytest.raises(FieldnavError, match=r"devices.gnss.setup"):
        GnssConfig.from_section(Section({"port": "p", "setup": ["a\r\nb"]}, "s.yaml",
                                        "devices.gnss."))
    with pytest.raises(FieldnavError, match=r"missing field devices.gnss.port"):
        GnssConfig.from_section(Section({}, "s.yaml", "devices.gnss."))


def test_imu_config_from_section_decimation() -> None:
    cfg = ImuConfig.from_section(Section({"port": "/dev/ttyACM0"}, "s.yaml", "devices.imu."))
    assert (cfg.baud, cfg.expected_hz, cfg.imu_decimation, cfg.filter_decimation) == (
        115200, 100.0, 10, 5)
    cfg = ImuConfig.from_section(Section({"port": "p", "rate_hz": 50}, "s.yaml", "devices.imu."))
    assert (cfg.imu_decimation, cfg.filter_decimation) == (20, 10)
    with pytest.raises(FieldnavError, match=r"devices.imu.rate_hz must divide"):
        ImuConfig.from_section(Section({"port": "p", "rate_hz": 300}, "s.yaml", "devices.imu."))


@pytest.mark.parametrize("kind", ["gnss", "imu"])
def test_port_that_cannot_be_opened_gives_clear_error(kind: str, tmp_path: Path) -> None:
    missing = str(tmp_path / "no-such-tty")
    driver: GnssDriver | ImuDriver
    if kind == "gnss":
        driver = GnssDriver(GnssConfig(port=missing), Received(), clock=MonotonicClock())
    else:
        driver = ImuDriver(ImuConfig(port=missing), Received(), clock=MonotonicClock())
    with pytest.raises(FieldnavError) as err:
        driver.start()
    msg = str(err.value)
    assert msg.startswith(f"{kind}: cannot open serial port")
    assert missing in msg and f"devices.{kind}.port" in msg
    assert not driver.reader.running


# -- GNSS ---------------------------------------------------------------------------------------


def test_gnss_sends_setup_lines_and_streams_the_capture(pty_pair: Pty) -> None:
    clock = ManualClock(500.0)
    got = Received()
    driver = GnssDriver(GnssConfig(port=pty_pair.path), got, clock=clock)
    driver.start()
    try:
        want = b"".join(line.encode() + b"\r\n" for line in DEFAULT_SETUP)
        assert pty_pair.read_until(lambda b: len(b) >= len(want)) == want
        pty_pair.write(NMEA)
        msgs = got.wait_for(lambda m: len(m) >= 80)
    finally:
        driver.close()
    assert not driver.reader.running
    assert sum(isinstance(m, Fix) for m in msgs) == 40
    assert sum(isinstance(m, BestPos) for m in msgs) == 40
    assert len(msgs) == 80  # nothing duplicated by close()'s flush
    for name, t, msg, raw in got.items:
        assert name == "gnss" and t == 500.0 and raw == msg.raw and raw
    timea = sum(len(x) for x in NMEA.splitlines(keepends=True) if x.startswith(b"#TIMEA"))
    assert sum(len(r) for *_, r in got.items) == len(NMEA) - timea
    h = driver.health
    assert h.messages == 80 and h.errors == 0 and h.last_message_at == 500.0
    assert not h.connected
    assert driver.latest_fix is not None and driver.latest_fix.has_position
    assert driver.stats.counts["TIMEA"] == 2


def test_gnss_garbage_and_bad_checksums_dropped_counted_logged(
    pty_pair: Pty, caplog: pytest.LogCaptureFixture
) -> None:
    got = Received()
    driver = GnssDriver(GnssConfig(port=pty_pair.path, setup=()), got, clock=MonotonicClock())
    caplog.set_level(logging.WARNING)
    driver.start()
    try:
        gga = encode_gga(utc_s=1.0, lat=1.0, lon=2.0, alt=3.0, quality=1, sats=5, hdop=1.0)
        bad = gga.replace(b",05,", b",06,")
        pty_pair.write(b"\x00\x13line noise\r\n" + bad + NMEA)
        msgs = got.wait_for(lambda m: len(m) >= 80)
    finally:
        driver.close()
    assert sum(isinstance(m, Fix) for m in msgs) == 40
    assert not any(isinstance(m, Fix) and m.sats == 6 for m in msgs)
    assert driver.stats.reasons == {"nmea_checksum": 1}  # line noise is skipped, not a frame
    assert driver.stats.accounted() == len(b"\x00\x13line noise\r\n" + bad + NMEA)
    h = driver.health
    assert h.errors >= 1 and h.last_error is not None and "dropped" in h.last_error
    assert any("gnss" in r.getMessage() and "dropped" in r.getMessage() for r in caplog.records)


def test_gnss_rate_from_the_injected_clock(pty_pair: Pty) -> None:
    clock = ManualClock(0.0)
    got = Received()
    driver = GnssDriver(GnssConfig(port=pty_pair.path, setup=()), got, clock=clock)
    driver.start()
    try:
        for k in range(10):
            clock.t = k * 0.1
            pty_pair.write(
                encode_gga(utc_s=k / 10, lat=1.0, lon=2.0, alt=3.0, quality=1, sats=5, hdop=1.0)
                + encode_rmc(utc_s=k / 10, valid=True, lat=1.0, lon=2.0, speed_m_s=0.0,
                             course_deg=0.0, date="2020-01-01"))
            got.wait_for(lambda m, k=k: sum(isinstance(x, Fix) for x in m) >= k + 1)
        clock.t = 1.0
        h = driver.health
        assert h.rate_hz == pytest.approx(10.0)
        clock.t = 10.0  # no fixes for a while: the rate decays to zero
        assert driver.health.rate_hz == 0.0
    finally:
        driver.close()


# -- IMU ----------------------------------------------------------------------------------------


class Responder(threading.Thread):
    """Plays the 3DM-GX5: ACKs commands (or NACKs / ignores some), streams data after resume."""

    def __init__(self, pty: Pty, codes: dict[str, int | None] | None = None,
                 stream: bytes = b"") -> None:
        super().__init__(daemon=True)
        self.pty = pty
        self.codes = codes or {}
        self.stream = stream
        self.commands: list[MipCommand] = []
        self.stop = threading.Event()

    def run(self) -> None:
        dec = MipDecoder()
        while not self.stop.is_set():
            data = self.pty.read_some(0.02)
            for msg in dec.feed(data):
                assert isinstance(msg, MipCommand)
                self.commands.append(msg)
                code = self.codes.get(msg.name, 0)
                if code is None:
                    continue  # never answer this one
                self.pty.write(encode_ack(msg.descriptor_set, msg.descriptor, code))
                if msg.name == "resume" and self.stream:
                    self.pty.write(self.stream)

    def __enter__(self) -> Responder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.join(GUARD_S)


STARTUP = ["set_idle", "imu_message_format", "filter_message_format", "enable_stream",
           "enable_stream", "resume"]


def test_imu_startup_handshake_then_stream(pty_pair: Pty) -> None:
    n = 400
    stream_end = 0
    for _ in range(n):
        stream_end += MIP[stream_end + 3] + 6
    stream = MIP[10:stream_end]  # the capture starts with a resume ACK of its own: leave it out
    n -= 1
    got = Received()
    driver = ImuDriver(ImuConfig(port=pty_pair.path, ack_timeout_s=GUARD_S), got,
                       clock=MonotonicClock())
    with Responder(pty_pair, stream=stream) as dev:
        driver.start()
        try:
            msgs = got.wait_for(lambda m: len(m) >= len(STARTUP) + n)
        finally:
            driver.close()
    assert [c.name for c in dev.commands] == STARTUP
    fmt = {c.name: c.fields[0].data for c in dev.commands}
    assert fmt["imu_message_format"] == bytes.fromhex("01 05 04000a 05000a 06000a 0c000a d5000a")
    assert fmt["filter_message_format"] == bytes.fromhex("01 03 050005 100005 d50005")
    assert [c.fields[0].data for c in dev.commands if c.name == "enable_stream"] == [
        b"\x01\x01\x01", b"\x01\x03\x01"]
    replies = [m for m in msgs if isinstance(m, MipReply)]
    assert [r.command_name for r in replies] == STARTUP and all(r.ok for r in replies)
    data = [m for m in msgs if not isinstance(m, MipReply)]
    assert b"".join(m.raw for m in data) == stream  # the captured packets, 1:1
    assert driver.stats.dropped == 0
    # heading: the newest filter yaw when valid, else the AHRS yaw
    last_f = [m for m in data if isinstance(m, MipData) and "filter_euler_rad" in m.values][-1]
    head = driver.heading()
    assert head is not None
    if last_f.values["filter_euler_valid"]:
        assert (head.source, head.yaw_rad) == ("filter", last_f.values["filter_euler_rad"][2])
    else:
        assert head.source == "ahrs"
    assert driver.health.messages == len(msgs)


def test_imu_nack_names_the_command_and_code(pty_pair: Pty) -> None:
    driver = ImuDriver(ImuConfig(port=pty_pair.path, ack_timeout_s=GUARD_S), Received(),
                       clock=MonotonicClock())
    with Responder(pty_pair, codes={"filter_message_format": 3}) as dev, \
            pytest.raises(FieldnavError) as err:
        driver.start()
    assert str(err.value) == (
        "imu: the device rejected the filter_message_format command with code 3 "
        "(invalid parameter); check the devices.imu settings")
    assert [c.name for c in dev.commands] == STARTUP[:3]
    assert not driver.reader.running and not driver.port.is_open


def test_imu_ack_timeout_by_the_injected_clock(pty_pair: Pty) -> None:
    clock = ManualClock()
    driver = ImuDriver(ImuConfig(port=pty_pair.path, ack_timeout_s=1.0), Received(),
                       clock=clock)
    with Responder(pty_pair, codes={"set_idle": None}), pytest.raises(FieldnavError) as err:
        driver.start()  # the simulated second passes as fast as the polls run
    assert "no reply to the set_idle command within 1 s" in str(err.value)
    assert "devices.imu.port" in str(err.value)
    assert clock.now() >= 1001.0
    assert not driver.reader.running


def test_imu_ack_timeout_mid_startup_real_clock(pty_pair: Pty) -> None:
    driver = ImuDriver(ImuConfig(port=pty_pair.path, ack_timeout_s=0.3), Received(),
                       clock=MonotonicClock())
    with Responder(pty_pair, codes={"enable_stream": None}) as dev, \
            pytest.raises(FieldnavError, match="no reply to the enable_stream command"):
        driver.start()
    assert [c.name for c in dev.commands] == STARTUP[:4]


def test_imu_garbage_and_bad_packets_dropped_and_counted(pty_pair: Pty) -> None:
    good = encode_data(0x80, {"euler_rad": [0.0, 0.0, 1.25], "ref_time_ns": 7})
    bad = bytearray(good)
    bad[8] ^= 0xFF
    stream = b"\x00\x75junk" + bytes(bad) + good
    got = Received()
    driver = ImuDriver(ImuConfig(port=pty_pair.path, ack_timeout_s=GUARD_S), got,
                       clock=MonotonicClock())
    with Responder(pty_pair, stream=stream):
        driver.start()
        try:
            got.wait_for(lambda m: any(isinstance(x, MipData) for x in m))
        finally:
            driver.close()
    assert driver.stats.reasons == {"checksum": 1}
    assert driver.stats.bytes_skipped > 0
    assert driver.health.errors >= 1
    head = driver.heading()
    assert head is not None and (head.source, head.yaw_rad) == ("ahrs", 1.25)


def test_select_heading() -> None:
    assert select_heading([0.1, 0.2, 0.3], True, [0.0, 0.0, 0.9]) == (0.3, "filter")
    assert select_heading([0.1, 0.2, 0.3], False, [0.0, 0.0, 0.9]) == (0.9, "ahrs")
    assert select_heading(None, False, [0.0, 0.0, 0.9]) == (0.9, "ahrs")
    assert select_heading([0.1, 0.2, 0.3], False, None) is None


def test_gnss_close_delivers_the_pending_epoch(pty_pair: Pty) -> None:
    got = Received()
    driver = GnssDriver(GnssConfig(port=pty_pair.path, setup=()), got, clock=MonotonicClock())
    driver.start()
    gga = encode_gga(utc_s=7.5, lat=1.0, lon=2.0, alt=3.0, quality=1, sats=5, hdop=1.0)
    try:
        pty_pair.write(gga)  # its RMC never comes: held until the epoch can be closed
        deadline = time.monotonic() + GUARD_S
        while driver.stats.counts.get("GGA", 0) < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert got.messages() == []
    finally:
        driver.close()
    (fix,) = got.messages()
    assert isinstance(fix, Fix) and fix.sentences == ("GGA",) and fix.raw == gga


def test_device_unplugged_is_counted_and_close_still_returns(pty_pair: Pty) -> None:
    got = Received()
    driver = GnssDriver(GnssConfig(port=pty_pair.path, setup=()), got, clock=MonotonicClock())
    driver.start()
    try:
        pty_pair.write(NMEA[:300])
        got.wait_for(lambda m: len(m) >= 1)
        os.close(pty_pair.master)  # the far end vanishes: reads fail
        pty_pair.master = -1  # never close a number another open may have reused
        deadline = time.monotonic() + GUARD_S
        while driver.health.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        h = driver.health
        assert not h.connected and h.errors >= 1 and h.last_error is not None
        assert "gnss" in h.last_error
    finally:
        driver.close()
    assert not driver.reader.running


def test_serial_port_reads_a_burst_at_once_and_returns_empty_on_silence(pty_pair: Pty) -> None:
    from fieldnav.devices.transport import SerialPort

    port = SerialPort("imu", pty_pair.path, 115200, read_timeout_s=0.02)
    port.open()
    try:
        assert port.read() == b""  # nothing within the timeout
        burst = bytes(range(200))
        os.write(pty_pair.master, burst)
        got = b""
        deadline = time.monotonic() + GUARD_S
        while len(got) < len(burst) and time.monotonic() < deadline:
            got += port.read()
        assert got == burst
        os.write(pty_pair.master, burst)
        select.select([port._require().fileno()], [], [], GUARD_S)
        time.sleep(0.05)  # the whole burst has crossed the pty
        assert port.read(max_bytes=150) == burst[:150]  # one call, capped
        assert port.read() == burst[150:]
        # a read already waiting when the burst comes takes all of it (not a lone first byte)
        port.read_timeout_s = GUARD_S
        result: list[bytes] = []
        reader = threading.Thread(target=lambda: result.append(port.read()))
        reader.start()
        time.sleep(0.05)
        os.write(pty_pair.master, burst)
        reader.join(GUARD_S)
        assert result == [burst]
    finally:
        port.close()
    with pytest.raises(FieldnavError, match=r"imu: serial port .* is not open"):
        port.read()


# -- unplugged and plugged back in --------------------------------------------------------------


class Replug:
    """A device path that is a symlink (as /dev/serial/by-id/... is): unplug closes the pty,
    plug points the link at a fresh one, as a USB adapter coming back does."""

    def __init__(self, tmp: Path) -> None:
        self.link = tmp / "device"
        self.pty = Pty()
        self.link.symlink_to(self.pty.path)

    @property
    def path(self) -> str:
        return str(self.link)

    def unplug(self) -> None:
        os.close(self.pty.master)
        self.pty.master = -1  # never close a number another open may have reused
        self.link.unlink()

    def plug(self) -> Pty:
        old = self.pty
        self.pty = Pty()
        self.link.symlink_to(self.pty.path)
        with contextlib.suppress(OSError):
            os.close(old.slave)
        old.slave = -1
        return self.pty

    def close(self) -> None:
        self.pty.close()


@pytest.fixture
def replug(tmp_path: Path) -> Iterator[Replug]:
    r = Replug(tmp_path)
    yield r
    r.close()


def test_gnss_sends_its_setup_again_after_a_replug(replug: Replug) -> None:
    setup = ("unlogall", "log gpgga ontime 0.1")
    got = Received()
    driver = GnssDriver(GnssConfig(port=replug.path, setup=setup), got, clock=MonotonicClock())
    driver.start()
    try:
        first = replug.pty.read_until(lambda b: b.count(b"\r\n") >= 2)
        assert first == b"unlogall\r\nlog gpgga ontime 0.1\r\n"
        replug.unplug()
        wait_until(lambda: not driver.health.connected)
        fresh = replug.plug()
        again = fresh.read_until(lambda b: b.count(b"\r\n") >= 2)
        assert again == first  # the receiver is told its logs anew
        assert driver.health.reconnects == 1
        fresh.write(NMEA[:400])
        assert got.wait_for(lambda m: any(isinstance(x, Fix) for x in m))
    finally:
        driver.close()


def test_imu_runs_its_start_up_again_after_a_replug(replug: Replug) -> None:
    stream_end = 10
    for _ in range(20):
        stream_end += MIP[stream_end + 3] + 6
    stream = MIP[10:stream_end]
    got = Received()
    driver = ImuDriver(ImuConfig(port=replug.path, ack_timeout_s=GUARD_S), got,
                       clock=MonotonicClock())
    with Responder(replug.pty, stream=stream) as first:
        driver.start()
        assert got.wait_for(lambda m: sum(isinstance(x, MipData) for x in m) >= 20)
    try:
        assert [c.name for c in first.commands] == STARTUP
        replug.unplug()
        wait_until(lambda: not driver.health.connected)
        before = sum(isinstance(x, MipData) for x in got.messages())
        with Responder(replug.plug(), stream=stream) as second:
            assert got.wait_for(lambda m: sum(isinstance(x, MipData) for x in m) >= before + 20)
        assert [c.name for c in second.commands] == STARTUP  # configured from scratch
        h = driver.health
        assert h.connected and h.reconnects == 1
    finally:
        driver.close()
    assert not driver.reader.running


def test_imu_replug_into_a_silent_device_is_reported_not_raised(replug: Replug) -> None:
    driver = ImuDriver(ImuConfig(port=replug.path, ack_timeout_s=0.3), Received(),
                       clock=MonotonicClock())
    with Responder(replug.pty):
        driver.start()
    try:
        replug.unplug()
        wait_until(lambda: not driver.health.connected)
        replug.plug()  # nobody answers on the new port
        wait_until(lambda: "start-up after reconnecting failed" in (driver.health.last_error or ""))
        assert "no reply to the set_idle command" in (driver.health.last_error or "")
    finally:
        driver.close()
    assert not driver.reader.running


def test_a_lost_port_is_logged_with_its_device_once(
    pty_pair: Pty, caplog: pytest.LogCaptureFixture
) -> None:
    """The lines' errors start with their device, and the reader added it again:
    "gnss: gnss: reading serial port ... failed"."""
    got = Received()
    driver = GnssDriver(GnssConfig(port=pty_pair.path, setup=()), got, clock=MonotonicClock())
    caplog.set_level(logging.WARNING)
    driver.start()
    try:
        pty_pair.close()  # the far end goes away: the next read fails
        wait_until(lambda: driver.health.errors >= 1)
    finally:
        driver.close()
    said = [r.getMessage() for r in caplog.records if r.name.startswith("fieldnav.devices")]
    assert said and all(m.startswith("gnss: ") and not m.startswith("gnss: gnss:")
                        for m in said), said
