"""No-echo beams do not draw: what a Foxglove/Lichtblick 3D panel would draw for a logged scan,
on the real LMS111 capture, and replay reading the scan back to the sensor's values."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.params import ObstacleCostParams
from fieldnav.devices.lidar.cola import ColaDecoder
from fieldnav.devices.samples import ScanSample
from fieldnav.log import TrialLogWriter, read_trial_log
from fieldnav.log.reader import scan_fields
from fieldnav.log.schemas import Topic, validate_message
from fieldnav.trial.costs import obstacle_in_scan
from fieldnav.trial.record import TrialStart, write_start
from fieldnav.trial.replay import read_trial

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "sick-lms111-colab.hex"
ROS_LASERSCAN = {"sensor_msgs/LaserScan", "sensor_msgs/msg/LaserScan", "ros.sensor_msgs.LaserScan"}


class Clock:
    def now(self) -> float:
        return 0.0

    def sleep(self, seconds: float) -> None:
        return None


def drawn_points(schema_name: str, msg: dict[str, Any]) -> list[tuple[float, float]]:
    """The points a Foxglove (or Lichtblick) 3D panel draws for a LaserScan message.

    Mirrors `panels/ThreeDeeRender/renderables/LaserScans.ts`: a message with a `header` (the ROS
    datatypes) keeps its `range_min`/`range_max`, a foxglove.LaserScan gets -inf/+inf; ranges
    become a Float32Array (JSON null -> 0); the vertex shader gives a beam point size 0 when
    `range < rangeMin || range > rangeMax` and otherwise draws it at (r cos a, r sin a).
    """
    if "header" in msg and schema_name in ROS_LASERSCAN:
        lo, hi = msg.get("range_min", -math.inf), msg.get("range_max", math.inf)
        a0, a1 = msg["angle_min"], msg["angle_max"]
    else:
        lo, hi = -math.inf, math.inf
        a0, a1 = msg["start_angle"], msg["end_angle"]
    ranges = np.asarray([0.0 if r is None else r for r in msg["ranges"]], dtype=np.float32)
    n = len(ranges)
    step = (a1 - a0) / (n - 1) if n > 1 else 0.0
    out = []
    for i, r in enumerate(ranges.tolist()):
        if r < np.float32(lo) or r > np.float32(hi):
            continue
        a = a0 + i * step
        out.append((r * math.cos(a), r * math.sin(a)))
    return out


def capture_scans() -> list[Any]:
    dec = ColaDecoder("auto")
    msgs: list[Any] = []
    for line in FIXTURE.read_text().splitlines():
        if line.strip() and line.split()[0] == "<":
            msgs.extend(dec.feed(bytes.fromhex(line.split()[1])))
    return [m for m in msgs if getattr(m, "kind", "") == "scan"]


def check_drawing(schema_name: str, msg: dict[str, Any]) -> tuple[int, int]:
    """Every echo draws, no beam draws closer than range_min; returns (beams, no-echo beams)."""
    pts = drawn_points(schema_name, msg)
    r = np.asarray([0.0 if v is None else v for v in msg["ranges"]])
    assert len(pts) == int(np.count_nonzero(r > 0.0))
    if pts:
        assert min(math.hypot(x, y) for x, y in pts) >= msg["range_min"] * (1 - 1e-6)
    return r.size, int(np.count_nonzero(r == 0.0))


def test_every_echo_of_the_real_capture_draws(tmp_path: Path) -> None:
    scans = capture_scans()
    assert len(scans) == 175
    path = tmp_path / "t.mcap"
    with TrialLogWriter(path, Clock(), validate=True) as w:
        for k, s in enumerate(scans):
            angles = np.deg2rad(s.start_angle_deg + s.step_deg * np.arange(len(s.ranges_m)))
            w.laser_scan(s.ranges_m, float(angles[0]), float(angles[-1]), frame_id="base_link",
                         log_time_ns=k * 20_000_000)
    logged = [m for m in read_trial_log(path) if m.topic == Topic.LIDAR_SCAN]
    assert len(logged) == 175
    for m in logged:
        validate_message(m.schema_name, m.message)
        check_drawing(m.schema_name, m.message)


def test_no_echo_beams_of_a_simulated_trial_do_not_draw(sim_session: Path) -> None:
    beams = zeros = 0
    first = None
    for m in read_trial_log(sim_session / "trial-0001.mcap").messages(topics=[Topic.LIDAR_SCAN]):
        assert m.schema_name == "sensor_msgs/msg/LaserScan"
        n, z = check_drawing(m.schema_name, m.message)
        beams, zeros = beams + n, zeros + z
        if first is None and z:
            first = m.message
    assert zeros > 0.1 * beams  # open ground: many beams see nothing
    # the representation before this one (foxglove.LaserScan, no range limits) drew every
    # no-echo beam as a point at the sensor: the check above would have failed on it
    assert first is not None
    old = {"start_angle": first["angle_min"], "end_angle": first["angle_max"],
           "ranges": first["ranges"]}
    at_origin = [p for p in drawn_points("foxglove.LaserScan", old) if p == (0.0, 0.0)]
    assert len(at_origin) == first["ranges"].count(0.0) > 0


def test_replay_reads_the_sensor_values_back_and_the_obstacle_test_agrees(tmp_path: Path) -> None:
    scans = capture_scans()[:20]
    path = tmp_path / "trial-0001.mcap"
    samples = []
    with TrialLogWriter(path, Clock()) as w:
        # read_trial wants a trial's opening messages; their content plays no part here
        write_start(w, TrialStart(1, "s", {}, "", None, (0, 0), (0, 1), "obstacle", {}, 0, ""),
                    0.0)
        w.write(Topic.WEIGHTS, "fieldnav.Weights", {"trial": 1}, 0)
        w.write(Topic.WAVE, "fieldnav.Wave", {"trial": 1}, 0)
        for k, s in enumerate(scans):
            ranges = np.asarray(s.ranges_m, dtype=np.float64)
            ranges[:40] = 0.5  # something close, so the obstacle test has a case to find
            angles = np.deg2rad(s.start_angle_deg - 135.0 + s.step_deg * np.arange(ranges.size))
            samples.append(ScanSample(k * 0.02, ranges, angles))
            w.laser_scan(ranges, float(angles[0]), float(angles[-1]), frame_id="base_link",
                         log_time_ns=k * 20_000_000)
    back = read_trial(path, 1).scans
    assert len(back) == len(samples)
    params = ObstacleCostParams(fov_deg=360.0)
    for a, b in zip(samples, back, strict=True):
        assert a.t == b.t
        np.testing.assert_array_equal(a.ranges_m, b.ranges_m)  # 0.0 stays 0.0, bit for bit
        np.testing.assert_array_equal(np.linspace(a.angles_rad[0], a.angles_rad[-1], a.angles_rad.size),
                                      b.angles_rad)
        assert obstacle_in_scan(a, params) == obstacle_in_scan(b, params)
    assert any(obstacle_in_scan(b, params) for b in back)


def test_scan_fields_reads_both_logged_shapes() -> None:
    new = {"header": {"stamp": {"sec": 2, "nsec": 5}, "frame_id": "base_link"},
           "angle_min": -1.0, "angle_max": 1.0, "ranges": [0.0, 1.0]}
    old = {"timestamp": {"sec": 2, "nsec": 5}, "start_angle": -1.0, "end_angle": 1.0,
           "ranges": [0.0, 1.0]}
    assert scan_fields(new) == scan_fields(old) == (2_000_000_005, [0.0, 1.0], -1.0, 1.0)
