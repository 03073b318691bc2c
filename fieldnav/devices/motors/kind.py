"""The drive as a device kind (see :mod:`fieldnav.devices.kind`): motor controllers on CAN
(Puma, or a DBC), or a stock Jackal's MCU over its USB serial link (rosserial, protocol
``jackal-mcu``, :mod:`fieldnav.devices.jackal_mcu`). Either delivers
:class:`~fieldnav.devices.motors.driver.MotorStatus`, so eq. 7 works unchanged."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import CodecStats
from fieldnav.devices.jackal_mcu import ros1
from fieldnav.devices.jackal_mcu.driver import (
    PROTOCOL as MCU,
)
from fieldnav.devices.jackal_mcu.driver import (
    JackalMcuConfig,
    JackalMcuDriver,
    motor_status,
)
from fieldnav.devices.jackal_mcu.topics import McuStreamDecoder
from fieldnav.devices.kind import Converter, DeviceKind, DriverContext, RawSamples, Sample, SiteFrame
from fieldnav.devices.motors.driver import (
    MotorsConfig,
    MotorsDriver,
    MotorStatus,
    StatusAssembler,
    load_dbc,
)
from fieldnav.devices.motors.puma import FrameStream, PumaSetting
from fieldnav.devices.motors.puma_setup import MODE_NAMES
from fieldnav.devices.samples import MotorSample, RobotState
from fieldnav.log import TrialLogWriter
from fieldnav.log.schemas import Topic
from fieldnav.log.writer import to_time

NAME = "motors"
PROTOCOLS = ("puma", "dbc", MCU)


def _parse(sec: Section) -> MotorsConfig | JackalMcuConfig:
    if sec.string("protocol", "puma", choices=PROTOCOLS) == MCU:
        return JackalMcuConfig.from_section(sec)
    return MotorsConfig.from_section(sec)


def _driver(cfg: MotorsConfig | JackalMcuConfig,
            ctx: DriverContext) -> MotorsDriver | JackalMcuDriver:
    if isinstance(cfg, JackalMcuConfig):  # the MCU asks for the time: the session's Unix time
        return JackalMcuDriver(cfg, ctx.on_message, clock=ctx.clock, name=NAME,
                               observer=ctx.observer, time_source=ctx.unix_time)
    return MotorsDriver(cfg, ctx.on_message, ctx.clock, name=NAME)  # CAN: answers in-thread


def _carry(cfg: MotorsConfig | JackalMcuConfig, device: str) -> JackalMcuConfig:
    """A stock Jackal's MCU relays the GPS option's NMEA (devices.gnss.source: jackal-mcu)."""
    if isinstance(cfg, JackalMcuConfig) and device == "gnss":
        return dataclasses.replace(cfg, gnss=True)
    raise FieldnavError(f"devices.{device}.source: {MCU} needs devices.motors.protocol: {MCU} "
                        f"(the GNSS can only come through a stock Jackal's MCU)")


def motor_sample(t: float, status: MotorStatus) -> MotorSample:
    return MotorSample(t, status.left_current_a, status.right_current_a,
                       status.left_speed_m_s, status.right_speed_m_s)


def _converter(cfg: MotorsConfig, frame: SiteFrame) -> Converter:
    def convert(t: float, msg: Any) -> tuple[Sample, ...]:
        return (motor_sample(t, msg),) if isinstance(msg, MotorStatus) else ()
    return convert


def _raw_samples(cfg: MotorsConfig | JackalMcuConfig, frame: SiteFrame) -> RawSamples:
    """The logged bytes again, in the protocol the session recorded: CAN frames of each status
    through the driver's own assembler (Puma or the DBC), or the MCU's rosserial stream."""
    if isinstance(cfg, JackalMcuConfig):
        return _mcu_raw_samples(cfg)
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


def _mcu_raw_samples(cfg: JackalMcuConfig) -> RawSamples:
    decoder = McuStreamDecoder()

    def decode(t: float, raw: bytes) -> tuple[Sample, ...]:
        out: list[Sample] = []
        for m in decoder.feed(raw):
            if isinstance(m.msg, ros1.Feedback):
                out.append(motor_sample(t, motor_status(t, m.msg, cfg.wheel_radius_m)))
        return tuple(out)
    return decode


def _check(last: dict[str, Any], state: RobotState) -> tuple[bool, list[str]]:
    status = last.get("motor_status")
    if status is None:
        return False, ["no motor status"]
    details = [f"current L {status.left_current_a:.2f} A, R {status.right_current_a:.2f} A"]
    details.extend(_set_up(last))
    ok = True
    mcu_status = last.get("jackal_status")  # a stock Jackal's MCU: its own report too
    if mcu_status is not None and isinstance(mcu_status.msg, ros1.Status):
        st = mcu_status.msg
        details.append(f"MCU {st.hardware_id or '?'}: battery {st.measured_battery:.1f} V, "
                       f"drivers {'active' if st.drivers_active else 'inactive'}")
        if st.driver_external_stop_stopped:
            ok = False
            details.append("the external stop is engaged: release it to drive")
    feedback = last.get("jackal_feedback")
    if feedback is not None and isinstance(feedback.msg, ros1.Feedback):
        fb = feedback.msg
        faults = [side for side, d in (("left", fb.left), ("right", fb.right)) if d.driver_fault]
        if faults:
            ok = False
            details.append(f"motor driver fault on the {' and '.join(faults)} side")
    return ok, details


def _set_up(last: dict[str, Any]) -> list[str]:
    """What each Puma controller's set-up read back (mode, encoder, gains), one line each: the
    values it drives with, as the controller itself answered them."""
    out = []
    devices = sorted({int(k.rsplit(".", 1)[1]) for k in last if k.startswith("puma_setting.")})
    for dev in devices:
        got = {item: msg for item in ("mode", "encoder_lines", "speed_p", "speed_i", "speed_d")
               if isinstance(msg := last.get(f"puma_setting.{item}.{dev}"), PumaSetting)}
        mode = got.get("mode")
        mode_name = "?" if mode is None else MODE_NAMES.get(mode.raw, f"mode {mode.raw}")
        lines = got.get("encoder_lines")
        gains = "/".join(f"{g.value:.3g}" if (g := got.get(k)) else "?"
                         for k in ("speed_p", "speed_i", "speed_d"))
        out.append(f"controller {dev}: {mode_name} mode, "
                   f"{'?' if lines is None else lines.raw} encoder lines, "
                   f"speed gains P/I/D {gains} (read back)")
    return out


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
    name=NAME, title="drive (CAN motor controllers, or a stock Jackal's MCU)", parse=_parse,
    driver=_driver, converter=_converter, raw_samples=_raw_samples,
    is_epoch=lambda m: isinstance(m, MotorStatus), expected_hz=lambda cfg: float(cfg.expected_hz),
    check=_check, log=_log, drives=True, carry=_carry,
)
