"""The device kinds and the robot facade's conventions, directly (not only end to end): the
registry, each kind's converter (frames, units, heading offset), the motors' raw decoding shared
with the driver, and the typed trial records round-tripped through a real MCAP file."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fieldnav.clock import PolledClock
from fieldnav.core.geo import to_geodetic
from fieldnav.core.site import load_site
from fieldnav.devices.gnss.nmea import Fix
from fieldnav.devices.imu.mip import SET_FILTER, SET_IMU, MipData
from fieldnav.devices.kind import SiteFrame
from fieldnav.devices.motors.driver import MotorsConfig, MotorStatus, StatusAssembler
from fieldnav.devices.motors.puma import pack_frames, status_frame
from fieldnav.devices.registry import KINDS, NAMES, kind
from fieldnav.devices.samples import HeadingSample, ImuSample, MotorSample, PositionSample
from fieldnav.log import TrialLogWriter
from fieldnav.rig.robot import SampleConverter, parse_devices
from fieldnav.trial.record import TrialEnd, TrialStart, write_end, write_start
from fieldnav.trial.replay import read_trial

from .conftest import SITES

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
