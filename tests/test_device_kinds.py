"""The device kinds and the robot facade's conventions, directly (not only end to end): the
registry, each kind's converter (frames, units, heading offset), the motors' raw decoding shared
with the driver, and the typed trial records round-tripped through a real MCAP file."""

from __future__ import annotations

import math
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from fieldnav.clock import PolledClock
from fieldnav.core.geo import to_geodetic
from fieldnav.core.site import load_site
from fieldnav.devices.gnss.nmea import Fix
from fieldnav.devices.imu.driver import ImuConfig, ImuDriver
from fieldnav.devices.imu.mip import SET_FILTER, SET_IMU, MipData, MipDecoder, encode_packet
from fieldnav.devices.kind import SiteFrame
from fieldnav.devices.motors.driver import MotorsConfig, MotorStatus, StatusAssembler
from fieldnav.devices.motors.puma import pack_frames, status_frame
from fieldnav.devices.registry import KINDS, NAMES, kind
from fieldnav.devices.samples import HeadingSample, ImuSample, MotorSample, PositionSample
from fieldnav.log import TrialLogWriter
from fieldnav.rig.robot import DevicesConfig, SampleConverter, parse_devices
from fieldnav.trial.record import TrialEnd, TrialStart, write_end, write_start
from fieldnav.trial.replay import read_trial

from .conftest import SITES
from .helpers import Received

DATUM = (33.6459, -117.8427)


class StillClock(PolledClock):
    def now(self) -> float:
        return 0.0

    def sleep(self, seconds: float) -> None:
        pass


def devices():  # type: ignore[no-untyped-def]
    site = load_site(SITES / "aldrich-park.yaml")
    return parse_devices(site.devices, str(site.source))


def fix(lat: float | None, lon: float | None, quality: int = 1) -> Fix:
    return Fix(None, None, lat, lon, 10.0, quality, 9, 0.9, None, None, "A", quality > 0, "GP",
               ("GGA",))


def test_the_registry_names_each_kind_once_and_parses_the_shipped_site() -> None:
    assert NAMES == ("gnss", "imu", "lidar", "motors")
    assert len({k.name for k in KINDS}) == len(KINDS)
    assert [k.name for k in KINDS if k.drives] == ["motors"]
    d = devices()
    assert set(d.configs) == set(NAMES) and d.settings["motors"]["protocol"] == "puma"
    with pytest.raises(Exception, match="unknown device 'sonar'"):
        kind("sonar")


def test_gnss_fixes_become_site_metres_and_no_fix_is_invalid() -> None:
    conv = SampleConverter(devices(), SiteFrame(DATUM, 0.0))
    lat, lon = to_geodetic(3.0, 4.0, DATUM)
    (p,) = conv.samples("gnss", 1.5, fix(float(lat), float(lon)))
    assert isinstance(p, PositionSample) and p.valid and p.t == 1.5
    assert (p.east, p.north) == pytest.approx((3.0, 4.0), abs=1e-6)
    (q,) = conv.samples("gnss", 2.0, fix(None, None, quality=0))
    assert not q.valid and math.isnan(q.east)


def test_imu_frame_is_x_forward_y_left_z_up_and_heading_gets_the_site_offset() -> None:
    conv = SampleConverter(devices(), SiteFrame(DATUM, 10.0))
    msg = MipData(SET_IMU, {"accel_g": [0.1, 0.2, -1.0], "gyro_rad_s": [0.01, 0.02, 0.03],
                            "euler_rad": [0.0, 0.0, math.radians(90.0)]}, (), ())
    out = conv.samples("imu", 1.0, msg)
    heading = next(s for s in out if isinstance(s, HeadingSample))
    imu = next(s for s in out if isinstance(s, ImuSample))
    assert imu.accel_g == (0.1, -0.2, 1.0)  # MicroStrain is x forward, y right, z down
    assert imu.gyro_rad_s == (0.01, -0.02, -0.03)
    assert math.degrees(heading.heading) == pytest.approx(100.0)  # AHRS yaw + offset
    # a valid filter yaw wins over the AHRS yaw
    filt = MipData(SET_FILTER, {"filter_euler_rad": [0.0, 0.0, math.radians(-30.0)],
                                "filter_euler_valid": True}, (), ())
    (h,) = conv.samples("imu", 1.1, filt)
    assert math.degrees(h.heading) == pytest.approx(340.0)


MIP_CAPTURE = (Path(__file__).parent.parent / "fixtures"
               / "microstrain-mip-stream.bin").read_bytes()
NAN, INF = float("nan"), float("inf")


def mip(dset: int, *fields: tuple[int, str, tuple[float, ...]]) -> bytes:
    return encode_packet(dset, [(desc, struct.pack(fmt, *v)) for desc, fmt, v in fields])


def ahrs(euler: tuple[float, ...], accel: tuple[float, ...] = (0.0, 0.0, -1.0)) -> bytes:
    """An AHRS packet as the driver asks for it: accel, gyro, Euler."""
    return mip(SET_IMU, (0x04, ">3f", accel), (0x05, ">3f", (0.0, 0.0, 0.1)),
               (0x0C, ">3f", euler))


def filt(euler: tuple[float, ...], valid: int = 1) -> bytes:
    return mip(SET_FILTER, (0x05, ">3fH", (*euler, valid)))


# the fuzzed packets of /tmp/fuzzB/nanmip.bin, then a valid filter yaw of 1e38
NAN_AHRS = ahrs((NAN, INF, -INF))
NAN_FILTER = filt((NAN, 0.0, 1e38))
HUGE_YAW = filt((0.0, 0.0, 1e38))
BAD_ACCEL = ahrs((0.0, 0.0, 0.3), accel=(NAN, 0.0, -1.0))


def shipped_devices() -> DevicesConfig:
    """``devices()``, typed."""
    site = load_site(SITES / "aldrich-park.yaml")
    return parse_devices(site.devices, str(site.source))


def imu_samples(data: bytes, offset_deg: float = 0.0) -> tuple[list[object], MipDecoder]:
    """``data`` through the decoder and the robot's converter, one message at a time."""
    conv = SampleConverter(shipped_devices(), SiteFrame(DATUM, offset_deg))
    dec = MipDecoder()
    msgs = dec.feed(data) + dec.flush()
    return [s for k, m in enumerate(msgs) for s in conv.samples("imu", float(k), m)], dec


def test_imu_impossible_angles_make_no_heading_and_the_good_packets_still_do() -> None:
    """NaN, infinite or out-of-range Euler angles (the fuzzed file's) give no heading, and are
    counted; the valid packets between them convert as they would alone. A rejected filter
    field also forgets the filter's last yaw: the next AHRS packet's yaw is the heading, not
    the old filter yaw again."""
    data = (ahrs((0.0, 0.0, 0.5)) + NAN_AHRS * 3 + filt((0.1, 0.0, -0.5)) + NAN_FILTER * 3
            + ahrs((0.0, 0.0, 0.7)) + filt((0.1, 0.0, -0.4)) + HUGE_YAW + ahrs((0.0, 0.0, 0.9))
            + BAD_ACCEL)
    samples, dec = imu_samples(data, offset_deg=10.0)
    headings = [s for s in samples if isinstance(s, HeadingSample)]
    assert [(h.t, round(math.degrees(h.heading), 3)) for h in headings] == [
        (t, round((10.0 + math.degrees(yaw)) % 360.0, 3)) for t, yaw in [
            (0.0, 0.5), (4.0, -0.5),
            (8.0, 0.7),  # the AHRS yaw: the filter's -0.5 was forgotten
            (9.0, -0.4), (11.0, 0.9),
            (12.0, 0.3),  # a bad accel takes only the ImuSample
        ]]
    assert all(math.isfinite(x) for h in headings for x in (h.heading, h.roll, h.pitch))
    # the bad Euler field's packet still gives its accel and gyro; the bad accel's does not
    imu_t = [s.t for s in samples if isinstance(s, ImuSample)]
    assert imu_t == [0.0, 1.0, 2.0, 3.0, 8.0, 11.0]
    assert dec.stream_stats.reasons == {"impossible_euler_rad": 3,
                                        "impossible_filter_euler_rad": 4,
                                        "impossible_accel_g": 1}
    # replay decodes logged bytes with the kind's own decoder: the same samples
    replay = kind("imu").raw_samples(shipped_devices().of("imu"), SiteFrame(DATUM, 10.0))
    assert [type(s) for s in replay(0.0, data)] == [type(s) for s in samples]


def test_imu_impossible_values_are_counted_in_the_driver_health() -> None:
    """What doctor and the live display report: the driver's health errors (its reader turns
    new drops into errors naming the reasons) and its decoder's drop counts. Every packet is
    still delivered, and the driver's heading is the last good one."""
    got = Received()
    driver = ImuDriver(ImuConfig(port="/dev/fieldnav-test-no-such-port"), got,
                       clock=StillClock())
    good = ahrs((0.0, 0.0, 0.25))
    driver.reader.receive(good + NAN_AHRS + HUGE_YAW + good)
    assert driver.stats.reasons == {"impossible_euler_rad": 1, "impossible_filter_euler_rad": 1}
    h = driver.health
    assert h.errors == 1 and h.last_error is not None
    assert "impossible_euler_rad=1" in h.last_error and "impossible_filter_euler_rad=1" in (
        h.last_error)
    assert len(got.messages(MipData)) == 4 and h.messages == 4
    head = driver.heading()
    assert head is not None and (head.source, head.yaw_rad) == ("ahrs", 0.25)
    driver.reader.receive(NAN_AHRS)  # the AHRS angles are unknown now: no heading at all
    assert driver.heading() is None and driver.health.errors == 2


def test_the_real_mip_capture_converts_as_before() -> None:
    """The recorded 3DM-GX5 stream: no value rejected, the same samples as before the check
    (counted on the code before it: 4473 inertial, 2502 heading samples)."""
    samples, dec = imu_samples(MIP_CAPTURE)
    assert dec.stream_stats.dropped == 0
    assert Counter(type(s).__name__ for s in samples) == {"ImuSample": 4473,
                                                           "HeadingSample": 2502}
    assert all(math.isfinite(s.heading) for s in samples if isinstance(s, HeadingSample))
    replay = kind("imu").raw_samples(shipped_devices().of("imu"), SiteFrame(DATUM, 0.0))
    assert len(replay(0.0, MIP_CAPTURE)) == len(samples)


def test_lidar_beams_are_in_the_robot_frame() -> None:
    from fieldnav.devices.lidar.cola import Scan

    conv = SampleConverter(devices(), SiteFrame(DATUM, 0.0))
    scan = Scan.from_ranges([1.0, 2.0, 3.0], start_angle_deg=90.0 - 0.5, step_deg=0.5)
    (s,) = conv.samples("lidar", 0.0, scan)  # the sensor's ahead is 90 deg
    assert np.degrees(s.angles_rad) == pytest.approx([-0.5, 0.0, 0.5])


def test_lidar_scans_of_one_geometry_share_one_read_only_angle_array() -> None:
    from fieldnav.devices.lidar.cola import Scan
    from fieldnav.devices.lidar.kind import ANGLE_SETS_KEPT, beam_angles

    cfg = devices().of("lidar")
    conv = SampleConverter(devices(), SiteFrame(DATUM, 0.0))
    a = Scan.from_ranges([1.0] * 541, start_angle_deg=-45.0, step_deg=0.5)
    b = Scan.from_ranges([2.0] * 541, start_angle_deg=-45.0, step_deg=0.5)
    (sa,), (sb,) = conv.samples("lidar", 0.0, a), conv.samples("lidar", 0.02, b)
    assert sa.angles_rad is sb.angles_rad and not sa.angles_rad.flags.writeable
    assert np.array_equal(sa.angles_rad, beam_angles(cfg, -45.0, 0.5, 541))  # the same bits
    assert sb.ranges_m.tolist() == [2.0] * 541
    # another geometry gets its own angles; many geometries (noise) do not grow the cache
    for k in range(3 * ANGLE_SETS_KEPT):
        c = Scan.from_ranges([1.0] * (10 + k), start_angle_deg=-45.0, step_deg=0.5)
        (sc,) = conv.samples("lidar", 0.04, c)
        assert np.array_equal(sc.angles_rad, beam_angles(cfg, -45.0, 0.5, 10 + k))
    (again,) = conv.samples("lidar", 0.06, a)
    assert np.array_equal(again.angles_rad, sa.angles_rad)


def test_motor_raw_frames_decode_as_the_driver_assembles_them() -> None:
    cfg = MotorsConfig(interface="virtual", channel="x", gear_ratio=2.0)
    frames = [status_frame("current", 1, 1.25), status_frame("current", 2, 2.5),
              status_frame("speed", 1, 120.0), status_frame("speed", 2, -60.0)]
    live = StatusAssembler(cfg)
    for f in frames:
        live.absorb(f)
    assert live.complete
    status, used = live.take(3.0)
    assert isinstance(status, MotorStatus) and used == frames
    assert status.left_speed_rad_s == pytest.approx(120.0 / 2.0 * 2 * math.pi / 60.0)
    decode = kind("motors").raw_samples(cfg, SiteFrame(DATUM, 0.0))
    (s,) = decode(3.0, pack_frames(frames))
    assert s == MotorSample(3.0, 1.25, 2.5, status.left_speed_m_s, status.right_speed_m_s)
    assert decode(4.0, pack_frames(frames[:3])) == ()  # an incomplete status gives nothing


def test_trial_records_round_trip_through_a_real_log(tmp_path: Path) -> None:
    start = TrialStart(trial=3, session="s", parameters={"learning": {"rate": 0.5}},
                       weights_hash="abc", previous_checkpoint="trial-0002.weights.npz",
                       start=(1, 2), goal=(5, 6), cost_map="current",
                       rng_state={"bit_generator": "PCG64", "state": {}}, seed=7,
                       software_version="0.1.0")
    end = TrialEnd(3, "waypoint_timeout", "stuck", [[1, 2], [2, 2]], [2, 2])
    assert TrialStart.from_message(start.message()) == start
    assert TrialEnd.from_message(end.message()) == end
    path = tmp_path / "trial-0003.mcap"
    w = TrialLogWriter(path, StillClock())
    write_start(w, start, 1.0)
    from fieldnav.core.planner import plan
    from fieldnav.core.weights import Weights
    from fieldnav.trial.record import write_plan, write_weights

    g = load_site(SITES / "aldrich-park.yaml").grid
    weights = Weights.uniform(g, ("current",), 1.0, "x")
    write_weights(w, 3, weights, 1.0)
    write_plan(w, 3, g, plan(g, weights.of("current"), g.index(1, 2), g.index(5, 6)), "current",
               25.0, 1.0)
    write_end(w, end, 2_000_000_000)
    w.close()
    td = read_trial(path, 3)
    assert td.start == start and td.end == end and td.ended_early
