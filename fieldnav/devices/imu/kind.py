"""The MicroStrain IMU as a device kind (see :mod:`fieldnav.devices.kind`)."""

from __future__ import annotations

import math
from typing import Any

from fieldnav.devices.imu.driver import ImuConfig, ImuDriver, select_heading
from fieldnav.devices.imu.mip import SET_FILTER, SET_IMU, MipData, MipDecoder
from fieldnav.devices.kind import Converter, DeviceKind, DriverContext, RawSamples, Sample, SiteFrame
from fieldnav.devices.samples import HeadingSample, ImuSample, RobotState
from fieldnav.log import TrialLogWriter
from fieldnav.log.schemas import Topic
from fieldnav.log.writer import to_time

NAME = "imu"


def _driver(cfg: ImuConfig, ctx: DriverContext) -> ImuDriver:
    return ImuDriver(cfg, ctx.on_message, clock=ctx.clock, name=NAME, observer=ctx.observer)


class ImuConverter:
    """MIP data -> heading and inertial samples. Stateful: the heading comes from the latest
    filter or AHRS angles, so the robot and replay turn the same messages into the same samples.

    Values the decoder rejected as impossible (``MipData.rejected``: NaN, infinite, an angle out
    of its range) make no sample; they were counted where the decoder's drops are reported. A
    rejected Euler field also forgets that source's last angles: its current attitude is unknown,
    and its old angles must not come back as a fresh heading with the next packet's time.
    """

    def __init__(self, frame: SiteFrame) -> None:
        self.heading_offset = math.radians(frame.heading_offset_deg)
        self._filter: tuple[list[float], bool] | None = None
        self._ahrs: list[float] | None = None

    def __call__(self, t: float, msg: Any) -> tuple[Sample, ...]:
        if not isinstance(msg, MipData):
            return ()
        dset, v = msg.descriptor_set, msg.values
        out: list[Sample] = []
        if msg.rejected:
            if dset == SET_FILTER and "filter_euler_rad" in msg.rejected:
                self._filter = None
            if dset == SET_IMU and "euler_rad" in msg.rejected:
                self._ahrs = None
        if dset == SET_FILTER and "filter_euler_rad" in v:
            self._filter = (list(v["filter_euler_rad"]), bool(v.get("filter_euler_valid", False)))
        if dset == SET_IMU and "euler_rad" in v:
            self._ahrs = list(v["euler_rad"])
        if ("filter_euler_rad" in v) or ("euler_rad" in v):
            f_euler, f_valid = self._filter if self._filter else (None, False)
            chosen = select_heading(f_euler, f_valid, self._ahrs)
            if chosen is not None:
                euler = f_euler if chosen[1] == "filter" and f_euler else self._ahrs or [0, 0, 0]
                heading = (chosen[0] + self.heading_offset) % (2 * math.pi)
                out.append(HeadingSample(t, heading, float(euler[0]), float(euler[1])))
        if dset == SET_IMU and "accel_g" in v and "gyro_rad_s" in v:
            ax, ay, az = (float(x) for x in v["accel_g"])
            gx, gy, gz = (float(x) for x in v["gyro_rad_s"])
            # MicroStrain's frame is x forward, y right, z down; ours is x forward, y left, z up
            out.append(ImuSample(t, (ax, -ay, -az), (gx, -gy, -gz)))
        return tuple(out)


def _converter(cfg: ImuConfig, frame: SiteFrame) -> Converter:
    return ImuConverter(frame)


def _raw_samples(cfg: ImuConfig, frame: SiteFrame) -> RawSamples:
    decoder = MipDecoder()
    convert = ImuConverter(frame)

    def decode(t: float, raw: bytes) -> tuple[Sample, ...]:
        return tuple(s for m in decoder.feed(raw) for s in convert(t, m))
    return decode


def _check(last: dict[str, Any], state: RobotState) -> tuple[bool, list[str]]:
    if state.heading is None:
        return False, ["no heading (neither filter nor AHRS Euler angles)"]
    shown = round(math.degrees(state.heading.heading) % 360.0, 1) % 360.0  # 359.96: "0.0"
    return True, [f"heading {shown:.1f} deg"]


def _log(log: TrialLogWriter, t_ns: int, msg: Any, samples: tuple[Sample, ...]) -> None:
    for s in samples:
        if isinstance(s, ImuSample):
            ax, ay, az = s.accel_g
            gx, gy, gz = s.gyro_rad_s
            log.write(Topic.IMU, "fieldnav.ImuSample", {
                "timestamp": to_time(t_ns), "frame_id": "base_link",
                "linear_acceleration_g": {"x": ax, "y": ay, "z": az},
                "angular_velocity_rad_s": {"x": gx, "y": gy, "z": gz},
            }, t_ns)


KIND = DeviceKind(
    name=NAME, title="IMU (MicroStrain MIP)", parse=ImuConfig.from_section, driver=_driver,
    converter=_converter, raw_samples=_raw_samples,
    is_epoch=lambda m: isinstance(m, MipData) and m.descriptor_set == SET_IMU,
    expected_hz=lambda cfg: float(cfg.expected_hz), check=_check, log=_log,
)
