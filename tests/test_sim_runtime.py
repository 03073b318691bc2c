"""The runtime end to end through the four real drivers: terrain, determinism, faults, shutdown."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest

from fieldnav.devices.gnss.nmea import Fix
from fieldnav.devices.imu.mip import SET_IMU, MipData
from fieldnav.devices.lidar.cola import Scan
from fieldnav.devices.motors.driver import MotorStatus
from fieldnav.sim.clock import SimStallError
from fieldnav.sim.runtime import rng_for
from tests.helpers import GUARD_S
from tests.test_emulators import Recorder, aldrich, sim

# the OS transports (pseudo-terminals, a loopback TCP socket) and the in-process lines
TRANSPORTS = pytest.mark.parametrize("in_process", [False, True], ids=["os", "in-process"])


def test_in_process_settings_name_the_lines_and_no_port_is_opened() -> None:
    with sim(in_process=True) as rt:
        s = rt.device_settings()
        assert s["gnss"]["port"] == "in-process:gnss" and s["imu"]["port"] == "in-process:imu"
        assert rt.emulator("lidar").server is None  # nothing listens
        assert s["lidar"]["host"] == "in-process"
        assert s["motors"]["interface"] == "fieldnav-sim"  # CAN: the simulator's own bus


def test_device_settings_point_the_drivers_at_the_emulators() -> None:
    with sim() as rt:
        s = rt.device_settings()
        assert s["gnss"]["port"] == rt.emulator("gnss").path and s["gnss"]["port"].startswith("/dev/pts/")
        assert s["imu"]["port"] == rt.emulator("imu").path != rt.emulator("gnss").path
        assert s["lidar"]["host"] == "127.0.0.1" and s["lidar"]["port"] == rt.emulator("lidar").port
        assert s["motors"]["interface"] == "virtual"
        assert s["motors"]["channel"] == rt.emulator("motors").channel
        assert s["imu"]["rate_hz"] == aldrich()[0].devices["imu"]["rate_hz"]  # kept
        with sim() as other:
            # parallel runtimes do not share a bus
            assert other.emulator("motors").channel != rt.emulator("motors").channel


def mean_min_current(start: tuple[float, float, float], seconds: float = 6.0) -> float:
    rec = Recorder()
    with sim(seed=3, start=start) as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            rt.run_for(seconds, lambda t: drivers.drive.command(0.5, 0.0))
    currents = [min(s.left_current_a, s.right_current_a)
                for t, s in rec.of(MotorStatus) if t > 1.0]
    assert len(currents) > 200
    return float(np.mean(currents))


def test_dirt_road_draws_more_current_than_grass() -> None:
    dirt = mean_min_current((19.2, -1.5, 0.0))  # north along the rutted dirt road
    grass = mean_min_current((12.5, -7.0, 0.0))  # north across open lawn
    assert dirt > 1.3 * grass
    assert (grass * 10) ** 2 < 3.0  # eq. 7 on grass is about 1-2


def run_recorded(seed: int, in_process: bool = False
                 ) -> tuple[dict[str, bytes], list[tuple[str, float, str]]]:
    rec = Recorder()
    with sim(seed=seed, start=(2.0, 2.0, 30.0), record=True, in_process=in_process,
             emulator_options={"gnss": {"bestpos": True}}) as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            def control(t: float) -> None:
                drivers.drive.command(0.6, 0.4 * math.sin(t))
            rt.run_for(3.0, control)
        wire = {name: bytes(rt.emulator(name).record or b"")
                for name in ("gnss", "imu", "lidar", "motors")}
    stamps = [(name, t, type(m).__name__) for name, t, m, _ in rec.items]
    return wire, sorted(stamps)


def test_same_seed_same_bytes_and_timestamps() -> None:
    a_wire, a_stamps = run_recorded(7)
    b_wire, b_stamps = run_recorded(7)
    for dev in a_wire:
        assert len(a_wire[dev]) > 1000, dev
        assert a_wire[dev] == b_wire[dev], dev
    assert a_stamps == b_stamps
    c_wire, _ = run_recorded(8)
    assert c_wire["gnss"] != a_wire["gnss"] and c_wire["lidar"] != a_wire["lidar"]


def test_in_process_lines_carry_the_same_bytes_at_the_same_instants() -> None:
    """The transport changes nothing a driver sees: same bytes, same messages, same stamps."""
    os_wire, os_stamps = run_recorded(7)
    ip_wire, ip_stamps = run_recorded(7, in_process=True)
    for dev in os_wire:
        assert len(ip_wire[dev]) > 1000, dev
        assert ip_wire[dev] == os_wire[dev], dev
    assert ip_stamps == os_stamps


def test_named_rng_streams_are_independent() -> None:
    a = rng_for(5, "gnss").random(4)
    assert np.array_equal(a, rng_for(5, "gnss").random(4))
    assert not np.array_equal(a, rng_for(5, "imu").random(4))
    assert not np.array_equal(a, rng_for(6, "gnss").random(4))


@TRANSPORTS
def test_lidar_socket_dropped_driver_reconnects(in_process: bool) -> None:
    rec = Recorder()
    with sim(in_process=in_process) as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            rt.run_for(1.0)
            before = len(rec.of(Scan))
            assert rt.emulator("lidar").drop_connection()
            rt.run_for(3.0)
            health = drivers["lidar"].health
            assert health.reconnects == 1 and health.connected
        assert rt.emulator("lidar").connections == 2
    scans = rec.of(Scan)
    times = [t for t, _ in scans]
    gap = max(np.diff(times))
    assert before >= 40 and len(scans) > before + 100
    assert 0.5 <= gap < 2.0  # back-off, log-in and warm-up, then streaming again


@TRANSPORTS
def test_gnss_fix_lost_and_garbage_through_all_drivers(in_process: bool) -> None:
    rec = Recorder()
    with sim(in_process=in_process) as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            rt.run_for(0.5)
            t0 = rt.now()
            rt.emulator("gnss").lose_fix(rt.now(), 0.5)
            rt.garbage("imu", 300)
            rt.run_for(1.0)
            assert drivers["imu"].stats.bytes_skipped + drivers["imu"].stats.bytes_dropped > 0
    fixes = rec.of(Fix)
    lost = [f.has_position for t, f in fixes if t0 + 0.05 < t < t0 + 0.5 - 0.05]
    assert lost == [False] * 4
    assert fixes[-1][1].has_position


@TRANSPORTS
def test_close_is_clean_and_leaves_no_threads(in_process: bool) -> None:
    before = set(threading.enumerate())
    rec = Recorder()
    rt = sim(in_process=in_process)
    drivers = rt.make_drivers(rec)
    drivers.connect()
    rt.run_for(0.5, lambda t: drivers.drive.command(0.3, 0.0))
    drivers.close()
    rt.close()
    rt.close()  # idempotent
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert left == []


@TRANSPORTS
def test_runtime_close_with_drivers_still_open_does_not_hang(in_process: bool) -> None:
    rec = Recorder()
    rt = sim(in_process=in_process)
    drivers = rt.make_drivers(rec)
    drivers.connect()
    rt.run_for(0.2)
    done = threading.Event()

    def close_both() -> None:
        rt.close()  # the drivers' clock sleeps now return: they can still be closed
        drivers.close()
        done.set()

    # in a thread with its own guard, so a hang fails this test (not the suite's timeout)
    closer = threading.Thread(target=close_both, name="closer", daemon=True)
    closer.start()
    closer.join(GUARD_S)
    assert done.is_set(), "closing the runtime, then its drivers, hung"


def test_a_participant_that_never_sleeps_is_reported() -> None:
    with sim(stall_timeout_s=0.2) as rt:
        hold = threading.Event()

        def hog(clock: Any) -> None:
            clock.sleep(0.01)  # becomes a participant
            hold.wait(10.0)  # then works without ever sleeping on the clock again

        t = threading.Thread(target=hog, args=(rt.clock,), name="hog")
        t.start()
        with pytest.raises(SimStallError, match="hog"):
            rt.run_for(1.0)
        hold.set()
        t.join(5.0)


def test_skip_to_and_teleport_between_trials() -> None:
    rec = Recorder()
    with sim() as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            rt.run_for(1.0, lambda t: drivers.drive.command(0.5, 0.0))
            rt.teleport(5.0, 20.0, math.pi / 2)
            rt.skip_to(10.0)
            assert rt.now() == 10.0
            rt.run_for(1.0)
            assert rt.state.x == pytest.approx(5.0) and rt.state.y == pytest.approx(20.0)
            assert rt.state.v == 0.0
    fixes = [t for t, _ in rec.of(Fix)]
    imu = [t for t, m in rec.of(MipData) if m.descriptor_set == SET_IMU]
    assert len([t for t in imu if t >= 10.0]) == 101  # no burst replaying the skipped span
    assert not [t for t in fixes if 1.6 < t < 9.95]  # nothing emitted in the skipped span
    assert [t for t in fixes if t >= 10.0] == pytest.approx([10.0 + 0.1 * k for k in range(11)])


def run_with_drop(seed: int, in_process: bool = False
                  ) -> tuple[bytes, list[tuple[str, float, str]]]:
    rec = Recorder()
    with sim(seed=seed, record=True, in_process=in_process) as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            rt.run_for(0.7, lambda t: drivers.drive.command(0.4, 0.0))
            rt.emulator("lidar").drop_connection()
            rt.garbage("gnss", 50)
            rt.run_for(2.0, lambda t: drivers.drive.command(0.4, 0.2))
        wire = bytes(rt.emulator("lidar").record or b"") + bytes(rt.emulator("gnss").record or b"")
    return wire, sorted((n, t, type(m).__name__) for n, t, m, _ in rec.items)


def test_faults_are_deterministic_too() -> None:
    a = run_with_drop(11)
    b = run_with_drop(11)
    assert a[0] == b[0]
    assert a[1] == b[1]
    assert any(n == "lidar" and kind == "Reply" and t > 0.7 for n, t, kind in a[1])


def test_the_lidar_delivers_nothing_once_it_is_closing() -> None:
    """close() turns the stream off; the LiDAR's answer came in the same simulated instant, and
    whether the reader delivered it before it stopped was the scheduler's choice (CI saw one run
    with it and one without). Nothing is delivered once close() has begun."""
    rec = Recorder()
    with sim(seed=3) as rt:
        drivers = rt.make_drivers(rec)
        with drivers:
            rt.run_for(1.0)
            closing = rt.now()
    replies = [(t, m.params) for n, t, m, _ in rec.items
               if n == "lidar" and type(m).__name__ == "Reply"]
    assert replies and all(t < closing for t, _ in replies), replies


def test_faults_over_in_process_lines_match_the_os_transports() -> None:
    """A dropped LiDAR connection and garbage on a serial line: the same bytes and messages
    at the same instants over in-process lines as over the pseudo-terminals and TCP."""
    assert run_with_drop(11, in_process=True) == run_with_drop(11)


def test_every_device_kind_has_one_emulator() -> None:
    """The simulator stands in for every device the robot starts, once each."""
    from fieldnav.devices.registry import NAMES
    from fieldnav.sim.emulators.registry import EMULATORS
    names = [em.name for em in EMULATORS]
    assert sorted(names) == sorted(NAMES) and len(set(names)) == len(names)


def test_the_lidar_record_holds_the_answer_to_the_last_request_whatever_the_scheduler(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The stream-off a closing driver sends is answered by the emulator's connection thread:
    starved until the runtime closed, it found its connection gone and the recorded wire (which
    runs compare) lacked the answer. The emulator's close now lets that thread finish first."""
    import time

    from fieldnav.devices.lidar.cola import SCAN_NAME, Reply, encode
    from fieldnav.sim.emulators.lidar import LidarEmulator

    real = LidarEmulator._requests

    def starved(self: LidarEmulator, conn: Any, data: bytes) -> None:
        if data == encode(Reply("sEN", SCAN_NAME, {"enable": 0}), self.framing):
            time.sleep(0.3)  # as a thread the scheduler has not run yet
        real(self, conn, data)

    monkeypatch.setattr(LidarEmulator, "_requests", starved)
    with sim(seed=3, record=True) as rt:
        drivers = rt.make_drivers(Recorder())
        with drivers:
            rt.run_for(0.5)
        emulator = rt.emulator("lidar")
    answer = encode(Reply("sEA", SCAN_NAME, {"enable": 0}), emulator.framing)
    assert bytes(emulator.record or b"").endswith(answer)
