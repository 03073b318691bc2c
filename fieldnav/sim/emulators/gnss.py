"""NovAtel receiver emulator: NMEA GGA + RMC (and optional #BESTPOSA) on a pseudo-terminal.

Honours the receiver's set-up lines the driver sends (``unlogall``, ``unlog <log>``,
``log [port] <log> ontime <period>``); it starts with GGA and RMC at 10 Hz, as a receiver with
saved settings does. Epochs fall on whole multiples of each log's period. Faults: silence and
"no fix" (GGA quality 0, RMC V) for an interval, garbage bytes.
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.devices.gnss.nmea import BestPos, encode_bestposa, encode_gga, encode_rmc
from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import SerialEmulator, WorldSnapshot
from fieldnav.sim.emulators.kind import EmulatorContext, EmulatorKind, SimDevice
from fieldnav.sim.sensors import Datum, GnssErrorModel, GnssFix, GnssParams

KNOWN_LOGS = ("gpgga", "gprmc", "bestposa")
DEFAULT_LOGS = {"gpgga": 0.1, "gprmc": 0.1}
START_UTC = dt.datetime(2026, 6, 1, 16, 0, 0, tzinfo=dt.UTC)  # simulated t = 0
GPS_EPOCH = dt.datetime(1980, 1, 6, tzinfo=dt.UTC)
GPS_LEAP_S = 18


class GnssEmulator(SerialEmulator):
    def __init__(self, clock: SimClock, datum: Datum, rng: np.random.Generator, *,
                 params: GnssParams | None = None, bestpos: bool = False,
                 tick_s: float = 0.01, record: bool = False, in_process: bool = False) -> None:
        super().__init__(clock, "gnss", record, in_process)
        self.datum = datum
        self.rng = rng
        self.model = GnssErrorModel(params)
        self.logs: dict[str, float] = dict(DEFAULT_LOGS)
        if bestpos:
            self.logs["bestposa"] = 0.1
        self.tick_s = tick_s
        self._line = b""
        self._last_fix_t: float | None = None
        self.silent_until = -math.inf
        self.no_fix_until = -math.inf
        self.epochs = 0
        self.last_fix: GnssFix | None = None
        self._quiet_until = -math.inf  # no log can be due before this time (a fast path)

    # -- host commands ------------------------------------------------------------------------
    def on_host_bytes(self, t: float, data: bytes) -> None:
        self._quiet_until = -math.inf  # the logs may change
        buf = self._line + data
        *lines, self._line = buf.split(b"\n")
        for raw in lines:
            self._command(raw.strip().decode("ascii", "replace").lower())

    def _command(self, line: str) -> None:
        words = line.split()
        if not words:
            return
        if words[0] == "unlogall":
            self.logs.clear()
        elif words[0] == "unlog" and len(words) >= 2:
            self.logs.pop(words[-1], None)
        elif words[0] == "log" and "ontime" in words:
            i = words.index("ontime")
            if i >= 2 and i + 1 < len(words) and words[i - 1] in KNOWN_LOGS:
                try:
                    period = float(words[i + 1])
                except ValueError:
                    return
                if period > 0:
                    self.logs[words[i - 1]] = period

    # -- output ---------------------------------------------------------------------------------
    def _due(self, t: float, period: float) -> bool:
        """Whether ``t`` is the first tick at or after a whole multiple of ``period``."""
        k = math.floor(t / period + 1e-9)
        return t - k * period < self.tick_s - 1e-9

    def _next_multiple(self, t: float) -> float:
        """The first whole multiple of any log's period after ``t`` (inf without logs)."""
        return min(((math.floor(t / p + 1e-9) + 1) * p for p in self.logs.values()),
                   default=math.inf)

    def step(self, t: float, world: WorldSnapshot) -> None:
        if t < self._quiet_until:
            return
        due = [name for name, period in self.logs.items() if self._due(t, period)]
        self._quiet_until = self._next_multiple(t) - 1e-6  # nothing is due before it
        if not due:
            return
        last = self._last_fix_t
        fix = self.model.fix(world.state, t, 0.1 if last is None else t - last, self.datum,
                             self.rng)
        self._last_fix_t = t
        self.last_fix = fix
        if t < self.silent_until:
            return
        self.epochs += 1
        when = START_UTC + dt.timedelta(seconds=round(t, 6))
        utc_s = when.hour * 3600 + when.minute * 60 + when.second + when.microsecond / 1e6
        valid = t >= self.no_fix_until
        out = b""
        for name in due:
            if name == "gpgga":
                out += encode_gga(
                    utc_s=utc_s, lat=fix.lat_deg if valid else None,
                    lon=fix.lon_deg if valid else None, alt=fix.alt_m if valid else None,
                    quality=fix.quality if valid else 0, sats=fix.satellites if valid else 0,
                    hdop=fix.hdop if valid else None)
            elif name == "gprmc":
                out += encode_rmc(
                    utc_s=utc_s, valid=valid, lat=fix.lat_deg if valid else None,
                    lon=fix.lon_deg if valid else None,
                    speed_m_s=fix.speed_mps if valid else None,
                    course_deg=fix.course_deg if valid else None, date=when.date().isoformat())
            elif name == "bestposa":
                out += encode_bestposa(self._bestpos(fix, when, valid))
        self.send(out)

    def _bestpos(self, fix: GnssFix, when: dt.datetime, valid: bool) -> BestPos:
        gps = (when - GPS_EPOCH).total_seconds() + GPS_LEAP_S
        week, sow = divmod(gps, 7 * 86400)
        sigma = self.model.axis_sigma
        return BestPos(
            port="COM1", gps_week=int(week), gps_seconds=round(sow, 3), time_status="FINESTEERING",
            solution_status="SOL_COMPUTED" if valid else "INSUFFICIENT_OBS",
            position_type="SINGLE" if valid else "NONE", lat=fix.lat_deg, lon=fix.lon_deg,
            height=fix.alt_m, undulation=0.0, datum="WGS84", lat_std_m=float(sigma[1]),
            lon_std_m=float(sigma[0]), height_std_m=float(sigma[2]), diff_age_s=0.0,
            solution_age_s=0.0, sats_tracked=fix.satellites, sats_used=fix.satellites)

    # -- faults ---------------------------------------------------------------------------------
    def silence(self, t: float, seconds: float) -> None:
        self.silent_until = t + seconds

    def lose_fix(self, t: float, seconds: float) -> None:
        self.no_fix_until = t + seconds


# -- the emulator kind ------------------------------------------------------------------------------
def _prepare(settings: dict[str, Any], site_dir: Path) -> None:
    if settings.get("source", "port") == "port":
        settings["port"] = "<pty>"
    else:  # relayed by another device (a stock Jackal's MCU): no port of its own
        settings.pop("port", None)


def _build(ctx: EmulatorContext, settings: dict[str, Any]) -> SimDevice:
    em = GnssEmulator(ctx.clock, ctx.datum, ctx.rng, bestpos=bool(ctx.options.get("bestpos")),
                      tick_s=ctx.tick_s, record=ctx.record, in_process=ctx.in_process)
    settings["port"] = em.path
    return SimDevice("gnss", em, em.close, lambda: {"gnss_epochs": em.epochs}, link=em.link,
                     serial=em)


KIND = EmulatorKind("gnss", _prepare, _build)
"""Options: ``bestpos`` (also send #BESTPOSA at 10 Hz without being asked)."""
