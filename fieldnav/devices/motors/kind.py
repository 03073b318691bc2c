"""The motor controllers on CAN (Puma or a DBC) as a device kind (see
:mod:`fieldnav.devices.kind`)."""

from __future__ import annotations

import math
from typing import Any

from fieldnav.clock import Clock
from fieldnav.devices.base import CodecStats
from fieldnav.devices.kind import Converter, DeviceKind, RawSamples, Sample, SiteFrame
from fieldnav.devices.motors.driver import (
    MotorsConfig,
    MotorsDriver,
    MotorStatus,
    StatusAssembler,
    load_dbc,
)
from fieldnav.devices.motors.puma import FrameStream
from fieldnav.devices.samples import MotorSample, RobotState
from fieldnav.devices.transport import OnMessage, TransportObserver
from fieldnav.log import TrialLogWriter
from fieldnav.log.schemas import Topic
from fieldnav.log.writer import to_time

NAME = "motors"


def _driver(cfg: MotorsConfig, on_message: OnMessage, clock: Clock,
            observer: TransportObserver) -> MotorsDriver:
    return MotorsDriver(cfg, on_message, clock, name=NAME)  # CAN: answers come synchronously


def motor_sample(t: float, status: MotorStatus) -> MotorSample:
    return MotorSample(t, status.left_current_a, status.right_current_a,
                       status.left_speed_m_s, status.right_speed_m_s)


def _converter(cfg: MotorsConfig, frame: SiteFrame) -> Converter:
    def convert(t: float, msg: Any) -> tuple[Sample, ...]:
        return (motor_sample(t, msg),) if isinstance(msg, MotorStatus) else ()
    return convert


def _raw_samples(cfg: MotorsConfig, frame: SiteFrame) -> RawSamples:
    """The logged frames of each status, through the driver's own assembler and the protocol
    (Puma or the DBC) the session recorded."""
    assembler = StatusAssembler(cfg, load_dbc(cfg.dbc, cfg.prefix) if cfg.dbc else None)
    frames = FrameStream(CodecStats())

    def decode(t: float, raw: bytes) -> tuple[Sample, ...]:
        for f in frames.feed(raw):
            assembler.absorb(f)
        if not assembler.complete:
            assembler.reset()
            return ()
        status, _ = assembler.take(t)
        return (motor_sample(t, status),)
    return decode


def _check(last: dict[str, Any], state: RobotState) -> tuple[bool, list[str]]:
    status = last.get("motor_status")
    if status is None:
        return False, ["no motor status"]
    return True, [f"current L {status.left_current_a:.2f} A, R {status.right_current_a:.2f} A"]


def _rpm(rad_s: float) -> float:
    return rad_s * 60.0 / (2 * math.pi)


def _log(log: TrialLogWriter, t_ns: int, msg: Any, samples: tuple[Sample, ...]) -> None:
    if isinstance(msg, MotorStatus):
        log.write(Topic.MOTOR_STATUS, "fieldnav.MotorStatus", {
            "timestamp": to_time(t_ns), "left_current_a": msg.left_current_a,
            "right_current_a": msg.right_current_a,
            "left_speed_rpm": _rpm(msg.left_speed_rad_s),
            "right_speed_rpm": _rpm(msg.right_speed_rad_s),
        }, t_ns)


KIND = DeviceKind(
    name=NAME, title="motor controllers (CAN: Puma or DBC)", parse=MotorsConfig.from_section,
    driver=_driver, converter=_converter, raw_samples=_raw_samples,
    is_epoch=lambda m: isinstance(m, MotorStatus), expected_hz=lambda cfg: float(cfg.expected_hz),
    check=_check, log=_log, drives=True,
)
