"""The GNSS receiver as a device kind (see :mod:`fieldnav.devices.kind`)."""

from __future__ import annotations

from typing import Any

from fieldnav.core.geo import to_local
from fieldnav.devices.gnss.driver import GnssConfig, GnssDriver
from fieldnav.devices.gnss.nmea import Fix, NmeaDecoder
from fieldnav.devices.kind import (
    Converter,
    DeviceKind,
    DriverContext,
    RawSamples,
    RelayedDriver,
    Sample,
    SiteFrame,
)
from fieldnav.devices.samples import PositionSample, RobotState
from fieldnav.log import TrialLogWriter
from fieldnav.log.schemas import Topic
from fieldnav.log.timebase import unix_ns
from fieldnav.log.writer import to_time

NAME = "gnss"
UERE_M = 1.2  # user equivalent range error: horizontal sigma = UERE * HDOP (at least 1)


RELAYS = {"jackal-mcu": "motors"}  # devices.gnss.source -> the device whose link carries it


def _driver(cfg: GnssConfig, ctx: DriverContext) -> GnssDriver | RelayedDriver:
    relay = RELAYS.get(cfg.source)
    if relay is not None:
        return RelayedDriver(NAME, relay)
    return GnssDriver(cfg, ctx.on_message, clock=ctx.clock, name=NAME, observer=ctx.observer)


def position(frame: SiteFrame, t: float, fix: Fix) -> PositionSample:
    """A fix as a position in the site frame (invalid without a position: the navigator stops)."""
    if fix.has_position and fix.lat is not None and fix.lon is not None:
        e, n = (float(v) for v in to_local(fix.lat, fix.lon, frame.datum))
        hdop = float(fix.hdop) if fix.hdop is not None else float("nan")
        return PositionSample(t, e, n, True, hdop)
    return PositionSample(t, float("nan"), float("nan"), False)


def _converter(cfg: GnssConfig, frame: SiteFrame) -> Converter:
    def convert(t: float, msg: Any) -> tuple[Sample, ...]:
        return (position(frame, t, msg),) if isinstance(msg, Fix) else ()
    return convert


def _raw_samples(cfg: GnssConfig, frame: SiteFrame) -> RawSamples:
    decoder = NmeaDecoder()
    convert = _converter(cfg, frame)

    def decode(t: float, raw: bytes) -> tuple[Sample, ...]:
        return tuple(s for m in decoder.feed(raw) for s in convert(t, m))
    return decode


def _check(last: dict[str, Any], state: RobotState) -> tuple[bool, list[str]]:
    fix = last.get("fix")
    if fix is None:
        return False, ["no position fix"]
    details = [f"fix quality {fix.quality}, {fix.sats} satellites, HDOP {fix.hdop}"]
    if not fix.has_position:
        return False, [*details, "the receiver reports no position (quality 0 or RMC 'V')"]
    return True, details


def _log(log: TrialLogWriter, t_ns: int, msg: Any, samples: tuple[Sample, ...]) -> None:
    if isinstance(msg, Fix) and (msg.utc_s is not None or msg.date is not None):
        utc = msg.utc_datetime
        log.write(Topic.GNSS_TIME, "fieldnav.GnssTime", {
            "timestamp": to_time(t_ns), "utc_of_day_s": msg.utc_s, "date": msg.date,
            "date_trusted": bool(msg.date_trusted),
            "utc_ns": None if utc is None else unix_ns(utc),
        }, t_ns)
    if isinstance(msg, Fix) and msg.lat is not None and msg.lon is not None:
        hdop = msg.hdop if msg.hdop is not None else 0.0
        var = (UERE_M * max(hdop, 1.0)) ** 2
        log.location_fix(msg.lat, msg.lon, msg.alt or 0.0,
                         position_covariance=[var, 0, 0, 0, var, 0, 0, 0, 4 * var],
                         position_covariance_type=1 if msg.has_position else 0,
                         log_time_ns=t_ns, timestamp_ns=t_ns)


KIND = DeviceKind(
    name=NAME, title="GNSS receiver (NMEA 0183 / NovAtel ASCII)",
    parse=GnssConfig.from_section, driver=_driver, converter=_converter,
    raw_samples=_raw_samples, is_epoch=lambda m: isinstance(m, Fix),
    expected_hz=lambda cfg: float(cfg.expected_hz), check=_check, log=_log, costs_from=False,
    relayed_by=lambda cfg: RELAYS.get(cfg.source),
)
