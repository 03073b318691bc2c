"""GNSS codec: NMEA 0183 (GGA + RMC merged into one fix per epoch) and NovAtel ASCII logs.

Bytes in, messages out, no IO. The stream is cut into lines at ``\\n``; each line is one frame:

* ``$...*hh``  an NMEA sentence. The XOR checksum is verified here first (a cheap pre-filter that
  also lets us count bad sentences ourselves); GGA and RMC of any talker (GP, GN, GL, ...) are then
  parsed by ``pynmeagps`` (told not to verify the checksum a second time: its per-character loop
  cost 5-10% of the throughput). Other sentence types are valid but ignored, and counted.
* ``#...*crc32``  a NovAtel ASCII log; its CRC-32 is verified, BESTPOSA is parsed (position with
  standard deviations), any other log (TIMEA, ...) is ignored and counted.
* anything else is garbage: dropped and counted. Noise in front of a ``$``/``#`` on the same line
  is skipped (counted in ``bytes_skipped``) and the frame after it is still used.

**When a fix is emitted.** GGA and RMC of the same UTC time are one epoch and become one
:class:`Fix`. The fix is emitted as soon as the epoch has both sentences; an epoch that is still
incomplete is emitted (with the fields of the sentence it has) when a GGA/RMC of another time, or a
second sentence of a type it already holds, arrives, and at :meth:`NmeaDecoder.flush`. So every
valid GGA/RMC ends up in exactly one fix, and no fix is emitted twice. NovAtel's RMC carries
lat/lon with 7 decimals of minutes against 4 in GGA (0.2 m), so a fix takes lat/lon from a valid
RMC when it has one, else from GGA. ``has_position`` is false for GGA quality 0 (or empty) or RMC
status ``V``: the navigator must treat such a fix as stale.
"""

from __future__ import annotations

import datetime as _dt
import zlib
from dataclasses import dataclass, field
from typing import Any

from pynmeagps import VALNONE, NMEAReader

from fieldnav.devices.base import CodecStats
from fieldnav.devices.framing import StreamStats

KNOT_M_S = 1852.0 / 3600.0
MAX_LINE = 4096  # longer "lines" are dropped whole (NMEA allows 82 bytes; NovAtel logs < 2 kB)

_HEX2: dict[bytes, int] = {}
for _i in range(256):
    _HEX2[f"{_i:02X}".encode()] = _i
    _HEX2[f"{_i:02x}".encode()] = _i
_HEXCHARS = frozenset(b"0123456789abcdefABCDEF")


def nmea_checksum(content: bytes) -> int:
    """XOR of ``content`` (the bytes between ``$`` and ``*``), by folding one big integer.

    Folding halves of an int is ~3x faster than a byte loop, and this runs on every sentence.
    """
    x = int.from_bytes(content, "little")
    n = len(content)
    while n > 1:
        half = (n + 1) // 2
        shift = 8 * half
        x = (x >> shift) ^ (x & ((1 << shift) - 1))
        n = half
    return x


def novatel_crc32(content: bytes) -> int:
    """NovAtel's CRC-32 (reflected 0xEDB88320, init 0, no final XOR) of the bytes between # and *.

    zlib computes the same polynomial with init and final XOR 0xFFFFFFFF; starting it from the
    complement of 0 and complementing the result cancels both.
    """
    return zlib.crc32(content, 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass(frozen=True, slots=True)
class Fix:
    """One epoch of GGA and/or RMC. ``raw`` holds the sentences it came from, in arrival order."""

    utc_s: float | None  # seconds since UTC midnight
    date: str | None  # ISO date from RMC
    lat: float | None
    lon: float | None
    alt: float | None  # metres above mean sea level (GGA)
    quality: int | None  # GGA fix quality (0 = invalid)
    sats: int | None
    hdop: float | None
    speed_m_s: float | None
    course_deg: float | None
    rmc_status: str | None  # "A" valid, "V" void
    has_position: bool  # false means "no position": stale for the navigator
    talker: str
    sentences: tuple[str, ...]  # e.g. ("GGA", "RMC")
    raw: bytes = field(default=b"", repr=False)

    @property
    def kind(self) -> str:
        return "fix"

    @property
    def utc_time(self) -> str | None:
        if self.utc_s is None:
            return None
        micro = round(self.utc_s * 1e6)
        sec, us = divmod(micro, 1_000_000)
        return _dt.time(sec // 3600 % 24, sec // 60 % 60, sec % 60, us).isoformat()

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "fix",
            "lat": self.lat,
            "lon": self.lon,
            "alt": self.alt,
            "quality": self.quality,
            "sats": self.sats,
            "hdop": self.hdop,
            "speed_m_s": self.speed_m_s,
            "course_deg": self.course_deg,
            "utc_s": self.utc_s,
            "utc_time": self.utc_time,
            "date": self.date,
            "rmc_status": self.rmc_status,
            "has_position": self.has_position,
            "talker": self.talker,
            "sentences": list(self.sentences),
        }


@dataclass(frozen=True, slots=True)
class BestPos:
    """NovAtel BESTPOSA: the receiver's position with its standard deviations."""

    port: str
    gps_week: int
    gps_seconds: float
    time_status: str
    solution_status: str  # SOL_COMPUTED when the position is usable
    position_type: str  # SINGLE, PSRDIFF, NARROW_INT, ...
    lat: float
    lon: float
    height: float  # above mean sea level
    undulation: float
    datum: str
    lat_std_m: float
    lon_std_m: float
    height_std_m: float
    diff_age_s: float
    solution_age_s: float
    sats_tracked: int
    sats_used: int
    raw: bytes = field(default=b"", repr=False)

    @property
    def kind(self) -> str:
        return "bestpos"

    @property
    def has_position(self) -> bool:
        return self.solution_status == "SOL_COMPUTED"

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "bestpos",
            "port": self.port,
            "gps_week": self.gps_week,
            "gps_seconds": self.gps_seconds,
            "time_status": self.time_status,
            "solution_status": self.solution_status,
            "position_type": self.position_type,
            "lat": self.lat,
            "lon": self.lon,
            "height": self.height,
            "undulation": self.undulation,
            "datum": self.datum,
            "lat_std_m": self.lat_std_m,
            "lon_std_m": self.lon_std_m,
            "height_std_m": self.height_std_m,
            "diff_age_s": self.diff_age_s,
            "solution_age_s": self.solution_age_s,
            "sats_tracked": self.sats_tracked,
            "sats_used": self.sats_used,
            "has_position": self.has_position,
        }


NmeaMessage = Fix | BestPos


def _opt_float(v: Any) -> float | None:
    return None if v == "" or v is None else float(v)


def _opt_int(v: Any) -> int | None:
    return None if v == "" or v is None else int(v)


def _seconds_of_day(t: Any) -> float | None:
    if isinstance(t, _dt.time):
        return t.hour * 3600 + t.minute * 60 + t.second + t.microsecond / 1e6
    return None


@dataclass(slots=True)
class _Gga:
    utc_s: float | None
    lat: float | None
    lon: float | None
    quality: int | None
    sats: int | None
    hdop: float | None
    alt: float | None


@dataclass(slots=True)
class _Rmc:
    utc_s: float | None
    status: str | None
    lat: float | None
    lon: float | None
    speed_m_s: float | None
    course_deg: float | None
    date: str | None


@dataclass(slots=True)
class _Epoch:
    utc_s: float | None
    talker: str
    gga: _Gga | None = None
    rmc: _Rmc | None = None
    raw: list[bytes] = field(default_factory=list)
    order: list[str] = field(default_factory=list)

    def to_fix(self) -> Fix:
        g, r = self.gga, self.rmc
        lat = lon = None
        if r is not None and r.status == "A" and r.lat is not None and r.lon is not None:
            lat, lon = r.lat, r.lon
        elif g is not None:
            lat, lon = g.lat, g.lon
        elif r is not None:
            lat, lon = r.lat, r.lon
        has_position = (
            lat is not None
            and lon is not None
            and (g is None or (g.quality is not None and g.quality != 0))
            and (r is None or r.status == "A")
        )
        return Fix(
            utc_s=self.utc_s,
            date=r.date if r else None,
            lat=lat,
            lon=lon,
            alt=g.alt if g else None,
            quality=g.quality if g else None,
            sats=g.sats if g else None,
            hdop=g.hdop if g else None,
            speed_m_s=r.speed_m_s if r else None,
            course_deg=r.course_deg if r else None,
            rmc_status=r.status if r else None,
            has_position=has_position,
            talker=self.talker,
            sentences=tuple(self.order),
            raw=b"".join(self.raw),
        )


class NmeaDecoder:
    """Incremental decoder for a NovAtel serial port: ``feed(bytes) -> list[Fix | BestPos]``."""

    def __init__(self) -> None:
        self.stream_stats = StreamStats()
        self.stats: CodecStats = self.stream_stats  # the shared Decoder contract's view
        self._buf = bytearray()
        self._discarding = False  # inside an overlong line: drop up to the next newline
        self._pending: _Epoch | None = None

    # -- public interface -------------------------------------------------------------------
    def feed(self, data: bytes) -> list[NmeaMessage]:
        out: list[NmeaMessage] = []
        buf = self._buf
        if self._discarding:
            nl = data.find(b"\n")
            if nl < 0:
                self.stream_stats.bytes_dropped += len(data)
                return out
            self.stream_stats.bytes_dropped += nl + 1
            data = data[nl + 1 :]
            self._discarding = False
        buf += data
        start = 0
        find = buf.find
        while True:
            nl = find(b"\n", start)
            if nl < 0:
                break
            self._line(bytes(buf[start : nl + 1]), out, final=False)
            start = nl + 1
        if start:
            del buf[:start]
        if len(buf) > MAX_LINE:
            self.stream_stats.drop("overlong")
            self.stream_stats.bytes_dropped += len(buf)
            buf.clear()
            self._discarding = True
        return out

    def flush(self) -> list[NmeaMessage]:
        """End of stream: a last line without newline is tried, then the pending epoch emitted."""
        out: list[NmeaMessage] = []
        if self._buf:
            rest = bytes(self._buf)
            self._buf.clear()
            self._line(rest, out, final=True)
        self._discarding = False
        self._emit_pending(out)
        return out

    # -- frames -----------------------------------------------------------------------------
    def _drop(self, reason: str, nbytes: int) -> None:
        self.stream_stats.drop(reason)
        self.stream_stats.bytes_dropped += nbytes

    def _line(self, line: bytes, out: list[NmeaMessage], final: bool) -> None:
        stats = self.stream_stats
        if len(line) > MAX_LINE:
            self._drop("overlong", len(line))
            return
        body = line.rstrip(b"\r\n")
        if not body.strip():
            stats.bytes_skipped += len(line)  # blank line or bare terminator: noise, not a frame
            return
        first = body[0]
        if first != 0x24 and first != 0x23:  # "$", "#"
            d, h = body.find(b"$"), body.find(b"#")
            idx = min(i for i in (d, h) if i >= 0) if (d >= 0 or h >= 0) else -1
            if idx < 0:
                self._drop("truncated" if final else "garbage", len(line))
                return
            stats.bytes_skipped += idx
            line = line[idx:]
            body = body[idx:]
            first = body[0]
        if first == 0x24:
            self._nmea(body, line, out, final)
        else:
            self._novatel(body, line, out, final)

    def _nmea(self, body: bytes, line: bytes, out: list[NmeaMessage], final: bool) -> None:
        stats = self.stream_stats
        n = len(body)
        if n < 4 or body[n - 3] != 0x2A:  # "*"
            self._drop("truncated" if final else "nmea_malformed", len(line))
            return
        want = _HEX2.get(body[n - 2 :])
        content = body[1 : n - 3]
        if want is None:
            self._drop("nmea_malformed", len(line))
            return
        if nmea_checksum(content) != want:
            self._drop("truncated" if final else "nmea_checksum", len(line))
            return
        comma = content.find(b",")
        header = content if comma < 0 else content[:comma]
        if len(header) == 5 and header[:1] != b"P":
            talker, stype = header[:2], header[2:]
        else:
            talker, stype = b"", header
        try:
            name = stype.decode("ascii")
            tk = talker.decode("ascii")
        except UnicodeDecodeError:
            self._drop("nmea_malformed", len(line))
            return
        if name not in ("GGA", "RMC"):
            stats.bytes_framed += len(line)
            stats.ignored += 1
            stats.count(name if name.isalnum() else "other")
            return
        try:
            # checksum already verified above: don't pay for pynmeagps' per-char loop twice
            msg = NMEAReader.parse(body, validate=VALNONE)
            if name == "GGA":
                gga = _Gga(
                    _seconds_of_day(msg.time),
                    _opt_float(msg.lat),
                    _opt_float(msg.lon),
                    _opt_int(msg.quality),
                    _opt_int(msg.numSV),
                    _opt_float(msg.HDOP),
                    _opt_float(msg.alt),
                )
                rmc = None
                utc_s = gga.utc_s
            else:
                status = msg.status if msg.status in ("A", "V") else None
                date = None
                if isinstance(msg.date, _dt.date):  # two-digit year: receivers post-date 2000
                    d = msg.date
                    date = (d.replace(year=d.year + 100) if d.year < 2000 else d).isoformat()
                speed = _opt_float(msg.spd)
                rmc = _Rmc(
                    _seconds_of_day(msg.time),
                    status,
                    _opt_float(msg.lat),
                    _opt_float(msg.lon),
                    None if speed is None else speed * KNOT_M_S,
                    _opt_float(msg.cog),
                    date,
                )
                gga = None
                utc_s = rmc.utc_s
        except Exception:  # pynmeagps raises assorted types on bad payloads; the codec is total
            self._drop("nmea_malformed", len(line))
            return
        stats.frames += 1
        stats.bytes_framed += len(line)
        stats.count(name)
        p = self._pending
        if p is not None and (
            utc_s is None
            or p.utc_s != utc_s
            or (gga is not None and p.gga is not None)
            or (rmc is not None and p.rmc is not None)
        ):
            self._emit_pending(out)
            p = None
        if p is None:
            p = self._pending = _Epoch(utc_s, tk)
        if gga is not None:
            p.gga = gga
        else:
            p.rmc = rmc
        p.raw.append(line)
        p.order.append(name)
        if (p.gga is not None and p.rmc is not None) or utc_s is None:
            self._emit_pending(out)

    def _emit_pending(self, out: list[NmeaMessage]) -> None:
        if self._pending is not None:
            out.append(self._pending.to_fix())
            self._pending = None

    def _novatel(self, body: bytes, line: bytes, out: list[NmeaMessage], final: bool) -> None:
        stats = self.stream_stats
        n = len(body)
        if n < 10 or body[n - 9] != 0x2A:
            self._drop("truncated" if final else "novatel_malformed", len(line))
            return
        crc_hex = body[n - 8 :]
        content = body[1 : n - 9]
        if not all(c in _HEXCHARS for c in crc_hex):
            self._drop("novatel_malformed", len(line))
            return
        if novatel_crc32(content) != int(crc_hex, 16):
            self._drop("truncated" if final else "novatel_crc", len(line))
            return
        header, sep, data = content.partition(b";")
        hdr = header.split(b",")
        try:
            name = hdr[0].decode("ascii")
        except UnicodeDecodeError:
            name = ""
        if not sep or not name.isalnum():
            self._drop("novatel_malformed", len(line))
            return
        if name != "BESTPOSA":
            stats.bytes_framed += len(line)
            stats.ignored += 1
            stats.count(name)
            return
        try:
            f = data.decode("ascii").split(",")
            if len(hdr) < 7 or len(f) < 15:
                raise ValueError("too few fields")
            bp = BestPos(
                port=hdr[1].decode("ascii"),
                gps_week=int(hdr[5]),
                gps_seconds=float(hdr[6]),
                time_status=hdr[4].decode("ascii"),
                solution_status=f[0],
                position_type=f[1],
                lat=float(f[2]),
                lon=float(f[3]),
                height=float(f[4]),
                undulation=float(f[5]),
                datum=f[6],
                lat_std_m=float(f[7]),
                lon_std_m=float(f[8]),
                height_std_m=float(f[9]),
                diff_age_s=float(f[11]),
                solution_age_s=float(f[12]),
                sats_tracked=int(f[13]),
                sats_used=int(f[14]),
                raw=line,
            )
        except (ValueError, UnicodeDecodeError):
            self._drop("bestpos_malformed", len(line))
            return
        stats.frames += 1
        stats.bytes_framed += len(line)
        stats.count(name)
        out.append(bp)


# -- encoders (the simulator emulates the receiver with these) ----------------------------------


def nmea_sentence(content: str) -> bytes:
    """``$content*hh\\r\\n`` with the XOR checksum."""
    raw = content.encode("ascii")
    return b"$" + raw + b"*" + f"{nmea_checksum(raw):02X}".encode() + b"\r\n"


def _hhmmss(utc_s: float | None) -> str:
    if utc_s is None:
        return ""
    cs = round(utc_s * 100) % 8_640_000
    sec, c = divmod(cs, 100)
    return f"{sec // 3600:02d}{sec // 60 % 60:02d}{sec % 60:02d}.{c:02d}"


def _ddmm(value: float | None, deg_digits: int, hemis: str) -> tuple[str, str]:
    if value is None:
        return "", ""
    hemi = hemis[0] if value >= 0 else hemis[1]
    a = abs(value)
    deg = int(a)
    minutes = round((a - deg) * 60.0, 7)
    if minutes >= 60.0:
        deg, minutes = deg + 1, 0.0
    return f"{deg:0{deg_digits}d}{minutes:010.7f}", hemi


def _fmt(value: float | int | None, spec: str) -> str:
    return "" if value is None else format(value, spec)


def encode_gga(
    *,
    utc_s: float | None,
    lat: float | None,
    lon: float | None,
    alt: float | None,
    quality: int,
    sats: int | None,
    hdop: float | None,
    undulation: float = 0.0,
    talker: str = "GP",
) -> bytes:
    la, ns = _ddmm(lat, 2, "NS")
    lo, ew = _ddmm(lon, 3, "EW")
    alt_unit = "" if alt is None else "M"
    body = (
        f"{talker}GGA,{_hhmmss(utc_s)},{la},{ns},{lo},{ew},{quality:d},{_fmt(sats, '02d')},"
        f"{_fmt(hdop, '.2f')},{_fmt(alt, '.3f')},{alt_unit},{undulation:.2f},M,,"
    )
    return nmea_sentence(body)


def encode_rmc(
    *,
    utc_s: float | None,
    valid: bool,
    lat: float | None,
    lon: float | None,
    speed_m_s: float | None,
    course_deg: float | None,
    date: str | None,
    talker: str = "GP",
) -> bytes:
    la, ns = _ddmm(lat, 2, "NS")
    lo, ew = _ddmm(lon, 3, "EW")
    knots = None if speed_m_s is None else speed_m_s / KNOT_M_S
    ddmmyy = ""
    if date is not None:
        d = _dt.date.fromisoformat(date)
        ddmmyy = f"{d.day:02d}{d.month:02d}{d.year % 100:02d}"
    body = (
        f"{talker}RMC,{_hhmmss(utc_s)},{'A' if valid else 'V'},{la},{ns},{lo},{ew},"
        f"{_fmt(knots, '.4f')},{_fmt(course_deg, '.2f')},{ddmmyy},,,{'A' if valid else 'N'}"
    )
    return nmea_sentence(body)


def encode_fix(fix: Fix, undulation: float = 0.0) -> bytes:
    """GGA then RMC for one epoch, as the receiver sends them."""
    gga = encode_gga(
        utc_s=fix.utc_s,
        lat=fix.lat,
        lon=fix.lon,
        alt=fix.alt,
        quality=fix.quality if fix.quality is not None else (1 if fix.has_position else 0),
        sats=fix.sats,
        hdop=fix.hdop,
        undulation=undulation,
        talker=fix.talker,
    )
    rmc = encode_rmc(
        utc_s=fix.utc_s,
        valid=fix.rmc_status == "A" if fix.rmc_status is not None else fix.has_position,
        lat=fix.lat,
        lon=fix.lon,
        speed_m_s=fix.speed_m_s,
        course_deg=fix.course_deg,
        date=fix.date,
        talker=fix.talker,
    )
    return gga + rmc


def novatel_log(content: str) -> bytes:
    """``#content*crc32\\r\\n`` with NovAtel's CRC."""
    raw = content.encode("ascii")
    return b"#" + raw + b"*" + f"{novatel_crc32(raw):08x}".encode() + b"\r\n"


def encode_bestposa(bp: BestPos) -> bytes:
    header = (
        f"BESTPOSA,{bp.port},0,0.0,{bp.time_status},{bp.gps_week:d},{bp.gps_seconds:.3f},"
        "00000000,0000,0"
    )
    data = (
        f"{bp.solution_status},{bp.position_type},{bp.lat:.11f},{bp.lon:.11f},{bp.height:.4f},"
        f"{bp.undulation:.4f},{bp.datum},{bp.lat_std_m:.4f},{bp.lon_std_m:.4f},"
        f"{bp.height_std_m:.4f},\"\",{bp.diff_age_s:.3f},{bp.solution_age_s:.3f},"
        f"{bp.sats_tracked:d},{bp.sats_used:d},0,0,0,00,00,00"
    )
    return novatel_log(f"{header};{data}")
