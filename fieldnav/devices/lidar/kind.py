"""The SICK LMS111 LiDAR as a device kind (see :mod:`fieldnav.devices.kind`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from fieldnav.devices.kind import Converter, DeviceKind, DriverContext, RawSamples, Sample, SiteFrame
from fieldnav.devices.lidar.cola import ColaDecoder, Scan
from fieldnav.devices.lidar.driver import LidarConfig, LidarDriver
from fieldnav.devices.samples import RobotState, ScanSample
from fieldnav.log import TrialLogWriter

NAME = "lidar"


def _driver(cfg: LidarConfig, ctx: DriverContext) -> LidarDriver:
    return LidarDriver(cfg, ctx.on_message, ctx.clock, name=NAME, observer=ctx.observer)


def beam_angles(cfg: LidarConfig, start_angle_deg: float, step_deg: float,
                count: int) -> npt.NDArray[np.float64]:
    """The robot-frame angles (rad) of ``count`` beams from the sensor's start and step."""
    start = float(cfg.robot_angles_deg([start_angle_deg])[0])
    return np.deg2rad(start + step_deg * np.arange(count))


ANGLE_SETS_KEPT = 8
"""Beam geometries a converter keeps: a scanner streams one all day; noise could make many."""


def _converter(cfg: LidarConfig, frame: SiteFrame) -> Converter:
    # every scan of a geometry shares one read-only angle array: fifty scans a second would
    # otherwise each work out the same 541 angles (the same values either way)
    kept: dict[tuple[float, float, int], npt.NDArray[np.float64]] = {}

    def convert(t: float, msg: Any) -> tuple[Sample, ...]:
        if not isinstance(msg, Scan):
            return ()
        ranges = np.asarray(msg.ranges_m, dtype=np.float64)
        key = (msg.start_angle_deg, msg.step_deg, ranges.size)
        angles = kept.get(key)
        if angles is None:
            if len(kept) >= ANGLE_SETS_KEPT:
                kept.clear()
            angles = kept[key] = beam_angles(cfg, *key)
            angles.flags.writeable = False
        return (ScanSample(t, ranges, angles),)
    return convert


def _raw_samples(cfg: LidarConfig, frame: SiteFrame) -> RawSamples:
    decoder = ColaDecoder(cfg.framing)  # the framing the session recorded
    convert = _converter(cfg, frame)

    def decode(t: float, raw: bytes) -> tuple[Sample, ...]:
        return tuple(s for m in decoder.feed(raw) for s in convert(t, m))
    return decode


def _check(last: dict[str, Any], state: RobotState) -> tuple[bool, list[str]]:
    scan = last.get("scan")
    if scan is None:
        return False, ["no scan"]
    beams = len(scan.ranges_m)
    return beams > 0, [f"{beams} beams, {scan.frequency_hz:g} Hz configured"]


def _log(log: TrialLogWriter, t_ns: int, msg: Any, samples: tuple[Sample, ...]) -> None:
    for s in samples:
        if isinstance(s, ScanSample):
            log.laser_scan(s.ranges_m, float(s.angles_rad[0]), float(s.angles_rad[-1]),
                           frame_id="base_link", log_time_ns=t_ns, timestamp_ns=t_ns)


KIND = DeviceKind(
    name=NAME, title="LiDAR (SICK LMS111, CoLa)", parse=LidarConfig.from_section,
    driver=_driver, converter=_converter, raw_samples=_raw_samples,
    is_epoch=lambda m: isinstance(m, Scan), expected_hz=lambda cfg: float(cfg.expected_hz),
    check=_check, log=_log,
)
