"""GNSS codec: NMEA 0183 (GGA + RMC merged into one fix per epoch) and NovAtel ASCII logs.

Bytes in, messages out, no IO. Real receivers do not send clean lines: a u-blox port interleaves
UBX (``B5 62 ...``) and RTCM3 (``D3 ...``) binary packets with its sentences, often without a line
break between them, and binary data holds ``$``, ``#`` and ``\\n`` bytes like any other. So the
framer does not cut lines; it looks for frames wherever they start:

* ``$<address>,...*hh``  an NMEA sentence: the address (2-15 capitals/digits) and printable ASCII up
  to ``*`` and two hex digits, then an optional CR/LF. The XOR checksum is verified here first (a
  cheap pre-filter that also lets us count bad sentences ourselves); GGA and RMC of any talker
  (GP, GN, GL, ...) are then parsed by ``pynmeagps`` (told not to verify the checksum a second
  time: its per-character loop cost 5-10% of the throughput). Other sentence types are valid but
  ignored, and counted. A checksum only says the bytes arrived as they were sent, so a GGA/RMC
  holding a value NMEA 0183 does not define is dropped too, as ``nmea_bad_<field>``: latitude
  past 90 or longitude past 180 degrees, minutes over 60, a signed angle or one without its
  hemisphere, GGA quality outside 0-8, a satellite count below 0 or over
  :data:`MAX_SATS_IN_USE`, an HDOP that is negative or not finite, an altitude, speed or course
  that is not finite (speed below 0, course outside 0-360), an impossible time or date. Empty
  fields are "not known", not errors.
* ``#<NAME>A,...;...*crc32``  a NovAtel ASCII log; its CRC-32 is verified, BESTPOSA is parsed
  (position with standard deviations), any other log (TIMEA, ...) is ignored and counted.
* a frame's content never contains ``$``, ``#`` or ``*`` (NMEA reserves them; NovAtel logs do not
  use them), so a frame cut short by the start of the next one -- a truncated sentence directly
  followed by a complete one -- is dropped as ``truncated`` and the next one is still used; and a
  ``$``/``#`` inside binary data, which is not followed by an address and printable text, costs one
  skipped byte, never the sentence after it.
* everything between frames is skipped and counted (``bytes_skipped``), and named in
  :class:`NmeaStats`: whole UBX packets and RTCM3 messages whose checksums verify, ``#`` comment
  lines (gpsd's test logs start with ``# Name: ...``; a ``#`` at the start of a line that is not a
  NovAtel log is one, up to the line end, a ``$`` or a ``#NAMEA,`` that starts a log: so a stray
  ``#`` costs only itself), and noise. Every byte fed ends up framed, dropped or skipped.

**When a fix is emitted.** GGA and RMC of the same UTC time are one epoch and become one
:class:`Fix`. The fix is emitted as soon as the epoch has both sentences; an epoch that is still
incomplete is emitted (with the fields of the sentence it has) when a GGA/RMC of another time, or a
second sentence of a type it already holds, arrives, and at :meth:`NmeaDecoder.flush`. So every
valid GGA/RMC ends up in exactly one fix, and no fix is emitted twice. NovAtel's RMC carries
lat/lon with 7 decimals of minutes against 4 in GGA (0.2 m), so a fix takes lat/lon from a valid
RMC when it has one, else from GGA. ``has_position`` is false for GGA quality 0 (or empty) or RMC
status ``V``: the navigator must treat such a fix as stale.

**The RMC date.** Its year has two digits: 80-99 are 1980-1999, 00-79 are 2000-2079. A receiver
that has no date yet reports its cold-boot default (1980-01-05/06: the GPS epoch, as MediaTek,
SiRF and u-blox chips do) and a receiver hit by the 1024-week rollover reports 1999; no real fix
of this software is older than 2000, so ``date_trusted`` is false for any date before 2000 (and
for no date at all): such a fix must not be used as wall time.
"""

from __future__ import annotations

import datetime as _dt
import math
import operator
import re
import zlib
from dataclasses import dataclass, field
from typing import Any

from pynmeagps import VALNONE, NMEAReader

from fieldnav.devices.base import CodecStats
from fieldnav.devices.framing import StreamStats

KNOT_M_S = 1852.0 / 3600.0
MAX_LINE = 4096  # longer frames are dropped whole (NMEA allows 82 bytes; NovAtel logs < 2 kB)
TRUSTED_FROM_YEAR = 2000  # RMC dates before it are receiver defaults or rollover victims
GGA_QUALITIES = range(0, 9)  # NMEA 0183 2.3+: 0 invalid ... 8 simulator; nothing else is defined
# GGA's satellites in use: NMEA 0183 writes 00-12, but multi-constellation receivers count all
# they use (the field has two digits). Of the ~160 navigation satellites in orbit (GPS, GLONASS,
# Galileo, BeiDou, QZSS, NavIC, SBAS) about 85 at most are above one horizon at once (under half
# of each global constellation, plus every regional one): more is not a count, it is garbage
MAX_SATS_IN_USE = 90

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
    date_trusted: bool = False  # a real date (not a cold-boot default), usable as wall time

    @property
    def kind(self) -> str:
        return "fix"

    @property
    def utc_datetime(self) -> _dt.datetime | None:
        """Date and time of the fix in UTC, only when the date is trusted (see the module doc)."""
        if not self.date_trusted or self.date is None or self.utc_s is None:
            return None
        day = _dt.datetime.fromisoformat(self.date).replace(tzinfo=_dt.UTC)
        return day + _dt.timedelta(microseconds=round(self.utc_s * 1e6))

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
            "date_trusted": self.date_trusted,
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
    date_trusted: bool


# What NMEA 0183 lets GGA and RMC hold, checked on the fields as sent (pynmeagps reads what it
# cannot parse as "" and takes any sign from the hemisphere, so its values alone cannot tell).
_TIME = re.compile(rb"(?:[01][0-9]|2[0-3])[0-5][0-9](?:[0-5][0-9]|60)(?:\.[0-9]*)?")  # 60: leap s
_DATE = re.compile(rb"(?:0[1-9]|[12][0-9]|3[01])(?:0[1-9]|1[0-2])[0-9]{2}")  # ddmmyy
_DEGREES_MINUTES = re.compile(rb"([0-9]+)([0-9]{2}(?:\.[0-9]*)?)")  # (d)ddmm.mmm: no sign


def _bad_angle(value: bytes, hemisphere: bytes, hemispheres: tuple[bytes, bytes],
               limit: int) -> bool:
    """Whether a latitude/longitude field holds no angle NMEA 0183 can write.

    Minutes must be below 60, or exactly 60: a receiver's rounding not carried into the degrees
    (MediaTek's cold-boot position 8960.000000 is 90 degrees), which still reads right. An empty
    field is no position (``has_position`` false), not an error.
    """
    if not value:
        return False
    m = _DEGREES_MINUTES.fullmatch(value)
    if m is None or hemisphere not in hemispheres:  # a sign, an exponent, no hemisphere...
        return True
    minutes = float(m.group(2))
    return minutes > 60.0 or int(m.group(1)) + minutes / 60.0 > limit


def _bad_position_fields(f: list[bytes], lat: int) -> str | None:
    """The drop reason for the time and lat/lon fields at ``f[1]`` and ``f[lat:lat + 4]``."""
    if f[1] and _TIME.fullmatch(f[1]) is None:
        return "nmea_bad_time"
    if _bad_angle(f[lat], f[lat + 1], (b"N", b"S"), 90):
        return "nmea_bad_latitude"
    if _bad_angle(f[lat + 2], f[lat + 3], (b"E", b"W"), 180):
        return "nmea_bad_longitude"
    return None


def _bad_gga(f: list[bytes], g: _Gga) -> str | None:
    """Why a GGA whose checksum verified still holds no measurement (the drop reason), or None."""
    reason = _bad_position_fields(f, 2)
    if reason is not None:
        return reason
    if g.quality is not None and g.quality not in GGA_QUALITIES:
        return "nmea_bad_quality"
    if g.sats is not None and not 0 <= g.sats <= MAX_SATS_IN_USE:
        return "nmea_bad_satellites"
    if g.hdop is not None and not 0.0 <= g.hdop < math.inf:  # NaN fails every comparison
        return "nmea_bad_hdop"
    if g.alt is not None and not math.isfinite(g.alt):
        return "nmea_bad_altitude"
    return None


def _bad_rmc(f: list[bytes], r: _Rmc) -> str | None:
    """Why an RMC whose checksum verified still holds no measurement (the drop reason), or None."""
    reason = _bad_position_fields(f, 3)
    if reason is not None:
        return reason
    if r.speed_m_s is not None and not 0.0 <= r.speed_m_s < math.inf:
        return "nmea_bad_speed"
    if r.course_deg is not None and not 0.0 <= r.course_deg <= 360.0:  # 359.96 may print as 360
        return "nmea_bad_course"
    if f[9] and (r.date is None or _DATE.fullmatch(f[9]) is None):  # e.g. 320194, 290221
        return "nmea_bad_date"
    return None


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
            date_trusted=r.date_trusted if r else False,
        )


# -- framing ------------------------------------------------------------------------------------

# A frame candidate: "$" or "#" and the run of bytes that may follow it inside a sentence or log
# (printable ASCII except the three framing characters). The run ends at the first other byte: "*"
# (the checksum follows), CR/LF, binary data, or the next "$"/"#" -- so a frame never swallows the
# start of the next one, and a "$" or "#" inside binary data costs one skipped byte.
_RUN = re.compile(rb"[$#][^\x00-\x1f\x7f-\xff$#*]*")
_CONTENT = re.compile(rb"[^\x00-\x1f\x7f-\xff$#*]*")
# the common case of the rules below in one match: address, comma, content, checksum, CRLF
_SENTENCE = re.compile(rb"\$[A-Z0-9]{2,15},[^\x00-\x1f\x7f-\xff$#*]*\*([0-9A-Fa-f]{2})\r\n")
# what makes a candidate a frame (so that its failure is a drop, not noise): an NMEA address of
# 2-15 capitals/digits followed by "," (or "*" for a bare address); a NovAtel ASCII log name (a
# capital, capitals/digits, "A" for ASCII) and ",". Binary data rarely looks like that: the whole
# 1.2 MB ZED-F9P capture of issue 13 has one "#tA," inside a UBX packet, and nothing that passes.
_HEADER = re.compile(rb"[A-Z0-9]{2,15}(,?)")
_NOVATEL_NAME = rb"[A-Z][A-Z0-9]{0,30}A,"
_NOVATEL_HEADER = re.compile(_NOVATEL_NAME)
_ADDRESS_SO_FAR = re.compile(rb"[A-Z0-9]{0,32}")
# the rest of a comment line ("# Name: ..." in gpsd's logs): anything but control bytes, up to a
# "$" or a "#" that starts a NovAtel log -- so a stray "#" at the start of a line (or a fragment
# such as "#B") costs only its own bytes, never the sentence or log right after it
_COMMENT = re.compile(rb"(?:[^\x00-\x08\x0a-\x1f$#]+|#(?!" + _NOVATEL_NAME + rb"))*")
_BINARY = re.compile(rb"\xb5(?:b|\Z)|\xd3")  # a lone B5 at the end may be a header cut in two
UBX_MAX_PAYLOAD = 8192  # larger claimed lengths are not taken as UBX packets (RXM-RAWX: < 2 kB)

_CRC24Q_TABLE: list[int] = []
for _i in range(256):
    _c = _i << 16
    for _ in range(8):
        _c <<= 1
        if _c & 0x1000000:
            _c ^= 0x1864CFB
    _CRC24Q_TABLE.append(_c & 0xFFFFFF)


def crc24q(data: bytes | bytearray | memoryview) -> int:
    """RTCM3's CRC-24Q (polynomial 0x1864CFB, init 0), over the header and the message."""
    crc = 0
    table = _CRC24Q_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFFFF) ^ table[(crc >> 16) ^ b]
    return crc


def ubx_checksum(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """UBX's 8-bit Fletcher (CK_A, CK_B) over class, id, length and payload.

    ``CK_B`` is the sum of the running ``CK_A``: byte ``k`` of ``n`` is counted ``n - k`` times,
    which ``sum(map(mul, ...))`` computes in C rather than a per-byte Python loop.
    """
    n = len(data)
    return sum(data) & 0xFF, sum(map(operator.mul, data, range(n, 0, -1))) & 0xFF


@dataclass
class NmeaStats(StreamStats):
    """:class:`StreamStats` plus what the skipped bytes were (they sum to ``bytes_skipped``).

    ``skipped_bytes``/``skipped_counts`` per kind: ``ubx`` and ``rtcm3`` (whole packets whose
    checksum verified: a u-blox port's binary output), ``comment`` (``#`` lines that are not
    NovAtel logs), ``noise`` (anything else, e.g. line breaks between frames, partial packets).
    """

    skipped_bytes: dict[str, int] = field(default_factory=dict)
    skipped_counts: dict[str, int] = field(default_factory=dict)

    def skip(self, kind: str, nbytes: int, count: int = 1) -> None:
        self.skipped_bytes[kind] = self.skipped_bytes.get(kind, 0) + nbytes
        if count:
            self.skipped_counts[kind] = self.skipped_counts.get(kind, 0) + count

    def as_dict(self) -> dict[str, Any]:
        out = super().as_dict()
        out.update(skipped_bytes=dict(self.skipped_bytes),
                   skipped_counts=dict(self.skipped_counts))
        return out


class _BinaryTally:
    """Names the bytes the framer skipped: UBX packets, RTCM3 messages, or noise.

    Only for the accounting: it sees the skipped bytes after the framer has decided, so a binary
    packet can never hide a sentence, and a bogus length field can never delay one. Skipped bytes
    on either side of a frame are never joined (``boundary``): packets do not span frames.
    """

    def __init__(self, stats: NmeaStats) -> None:
        self._stats = stats
        self.buf = bytearray()  # skipped bytes not yet named (a packet may still be arriving)

    def feed(self, data: bytes | bytearray) -> None:
        self.buf += data
        self._scan(final=False)

    def boundary(self) -> None:
        if self.buf:
            self._scan(final=True)

    def _size(self, j: int, final: bool) -> tuple[str, int] | None:
        """Kind and length of a verified packet at ``j``, ("", 0) if none, None: need more bytes."""
        buf = self.buf
        n = len(buf)
        if buf[j] == 0xB5:
            if j + 6 > n:
                return ("", 0) if final else None
            length = buf[j + 4] | buf[j + 5] << 8
            if length > UBX_MAX_PAYLOAD:
                return "", 0
            end = j + 6 + length
            if end + 2 > n:
                return ("", 0) if final else None
            if ubx_checksum(memoryview(buf)[j + 2 : end]) == (buf[end], buf[end + 1]):
                return "ubx", length + 8
            return "", 0
        if j + 3 > n:
            return ("", 0) if final else None
        if buf[j + 1] & 0xFC:
            return "", 0
        end = j + 3 + ((buf[j + 1] & 0x03) << 8 | buf[j + 2])
        if end + 3 > n:
            return ("", 0) if final else None
        if crc24q(memoryview(buf)[j:end]) == int.from_bytes(buf[end : end + 3], "big"):
            return "rtcm3", end + 3 - j
        return "", 0

    def _scan(self, final: bool) -> None:
        buf = self.buf
        n = len(buf)
        i = noise = 0
        while i < n:
            m = _BINARY.search(buf, i)
            if m is None:
                noise += n - i
                i = n
                break
            j = m.start()
            noise += j - i
            i = j
            got = self._size(j, final)
            if got is None:
                break
            kind, size = got
            if size:
                self._stats.skip(kind, size)
                i = j + size
            else:
                noise += 1
                i = j + 1
        if noise:
            self._stats.skip("noise", noise, count=0)
        del buf[:i]


class NmeaDecoder:
    """Incremental decoder for a GNSS receiver's port: ``feed(bytes) -> list[Fix | BestPos]``."""

    def __init__(self) -> None:
        self.stream_stats = NmeaStats()
        self.stats: CodecStats = self.stream_stats  # the shared Decoder contract's view
        self._buf = bytearray()
        self._overlong = False  # inside an overlong frame: the rest of its run is dropped too
        self._line_start = True  # the last byte consumed ended a line: a "#" may start a comment
        self._pending: _Epoch | None = None
        self._binary = _BinaryTally(self.stream_stats)

    # -- public interface -------------------------------------------------------------------
    def feed(self, data: bytes) -> list[NmeaMessage]:
        out: list[NmeaMessage] = []
        self._buf += data
        self._scan(out, final=False)
        return out

    def flush(self) -> list[NmeaMessage]:
        """End of stream: what is left is framed as far as it goes, then the pending epoch."""
        out: list[NmeaMessage] = []
        self._scan(out, final=True)
        self._overlong = False
        self._line_start = True
        self._binary.boundary()
        self._emit_pending(out)
        return out

    # -- framing ----------------------------------------------------------------------------
    def _noise(self, buf: bytearray, a: int, b: int) -> None:
        self.stream_stats.bytes_skipped += b - a
        self._binary.feed(buf[a:b])
        self._line_start = buf[b - 1] in (0x0A, 0x0D)

    def _drop(self, reason: str, nbytes: int) -> None:
        self._binary.boundary()
        self.stream_stats.drop(reason)
        self.stream_stats.bytes_dropped += nbytes
        self._line_start = False

    @staticmethod
    def _terminator(buf: bytearray, i: int, final: bool) -> int | None:
        """End of an optional CRLF / LF / CR at ``i``; None if the next byte is still to come."""
        n = len(buf)
        if i >= n:
            return i if final else None
        c = buf[i]
        if c == 0x0A:
            return i + 1
        if c != 0x0D:
            return i
        if i + 1 >= n:
            return i + 1 if final else None
        return i + 2 if buf[i + 1] == 0x0A else i + 1

    def _comment_end(
        self, buf: bytearray, s: int, ce: int, cap: int, final: bool
    ) -> int | None:
        """End of the comment line at ``s`` (its text ends at ``ce``), ``s`` if it is not one.

        A comment is ``#`` at the start of a line, then UTF-8 text up to a line end (or a ``$``
        or a NovAtel log's ``#NAMEA,``: the sentence or log after it is still framed). Binary
        data rarely passes that, and when it does the bytes are still only skipped.
        """
        if ce == cap or (ce < len(buf) and buf[ce] not in (0x0A, 0x0D, 0x24, 0x23)):
            return s
        try:
            bytes(buf[s + 1 : ce]).decode("utf-8")
        except UnicodeDecodeError:
            return s
        return self._terminator(buf, ce, final)

    def _scan(self, out: list[NmeaMessage], final: bool) -> None:
        buf = self._buf
        n = len(buf)
        stats = self.stream_stats
        pos = 0
        if self._overlong:
            cont = _CONTENT.match(buf)
            pos = cont.end() if cont else 0
            stats.bytes_dropped += pos
            if pos < n or final:
                self._overlong = False
        search = _RUN.search
        fast = _SENTENCE.match
        tally = self._binary
        while pos < n:
            if buf[pos] == 0x24:  # the usual case, a whole sentence in one match: same result
                f = fast(buf, pos)
                if f is not None and f.end() - 5 - pos <= MAX_LINE:
                    if tally.buf:
                        tally.boundary()
                    te = f.end()
                    self._nmea(bytes(buf[pos:te]), te - 2 - pos, _HEX2[f.group(1)], out)
                    self._line_start = True
                    pos = te
                    continue
            m = search(buf, pos)
            if m is None:
                self._noise(buf, pos, n)
                pos = n
                break
            s, e = m.span()
            if s > pos:
                self._noise(buf, pos, s)
                pos = s
            more = e == n and not final  # the run may go on in the next chunk
            if more and _ADDRESS_SO_FAR.fullmatch(buf, s + 1, e):
                break  # too early to tell whether an address follows
            marker = buf[s]
            t = buf[e] if e < n else -1
            if marker == 0x24:
                h = _HEADER.match(buf, s + 1, e)
                frame = h is not None and bool(h.group(1) or (h.end() == e and t == 0x2A))
            else:
                frame = _NOVATEL_HEADER.match(buf, s + 1, e) is not None
            if frame:
                if more:
                    if e - s > MAX_LINE:
                        self._drop("overlong", e - s)
                        self._overlong = True
                        pos = e
                    break
            else:
                if marker == 0x23 and self._line_start:
                    cap = s + 1 + MAX_LINE
                    cm = _COMMENT.match(buf, s + 1, cap)
                    ce = cm.end() if cm else s + 1
                    if ce == n and not final and ce < cap:
                        break
                    fe = self._comment_end(buf, s, ce, cap, final)
                    if fe is None:
                        break
                    if fe > s:
                        self._binary.boundary()
                        stats.bytes_skipped += fe - s
                        stats.skip("comment", fe - s)
                        self._line_start = fe > ce
                        pos = fe
                        continue
                self._noise(buf, s, s + 1)  # a "$" or "#" that starts nothing: one byte of noise
                pos = s + 1
                continue
            if e - s > MAX_LINE:
                self._drop("overlong", e - s)
                pos = e
                continue
            if t != 0x2A:  # cut short: by the next frame, binary data, a line end or the end
                self._drop("truncated", e - s)
                pos = e
                continue
            ce = e + (3 if marker == 0x24 else 9)
            if ce > n:
                if not final:
                    break
                self._drop("truncated", n - s)
                pos = n
                break
            check = bytes(buf[e + 1 : ce])
            want = 0
            if marker == 0x24:
                got_want = _HEX2.get(check)
                if got_want is None:
                    self._drop("nmea_malformed", e + 1 - s)
                    pos = e + 1
                    continue
                want = got_want
            elif not all(c in _HEXCHARS for c in check):
                self._drop("novatel_malformed", e + 1 - s)
                pos = e + 1
                continue
            if ce + 1 < n and buf[ce] == 0x0D and buf[ce + 1] == 0x0A:
                te = ce + 2  # the usual CRLF, without a call
            else:
                got_te = self._terminator(buf, ce, final)
                if got_te is None:
                    break
                te = got_te
            if tally.buf:
                tally.boundary()
            line = bytes(buf[s:te])
            if marker == 0x24:
                self._nmea(line, ce - s, want, out)
            else:
                self._novatel(line[: ce - s], line, out)
            self._line_start = te > ce
            pos = te
        if pos:
            del buf[:pos]

    # -- frames -----------------------------------------------------------------------------
    def _nmea(self, line: bytes, n: int, want: int, out: list[NmeaMessage]) -> None:
        """``line[:n]`` is ``$...*hh`` (``hh`` = ``want``), the rest of ``line`` its CR/LF."""
        stats = self.stream_stats
        content = line[1 : n - 3]
        if nmea_checksum(content) != want:
            self._drop("nmea_checksum", len(line))
            return
        comma = content.find(b",")
        header = content if comma < 0 else content[:comma]
        if len(header) == 5 and header[:1] != b"P":
            talker, stype = header[:2], header[2:]
        else:
            talker, stype = b"", header
        name = stype.decode("ascii")  # the framer let only capitals and digits through
        tk = talker.decode("ascii")
        if name not in ("GGA", "RMC"):
            stats.bytes_framed += len(line)
            stats.ignored += 1
            stats.count(name if name.isalnum() else "other")
            return
        fields = content.split(b",")  # as sent, for what NMEA 0183 allows in them
        try:
            # checksum already verified above: don't pay for pynmeagps' per-char loop twice
            msg = NMEAReader.parse(line[:n] if len(line) > n else line, validate=VALNONE)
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
                bad = _bad_gga(fields, gga)
            else:
                status = msg.status if msg.status in ("A", "V") else None
                date = None
                trusted = False
                if isinstance(msg.date, _dt.date):  # two-digit year: 80-99 -> 19xx, else 20xx
                    yy = msg.date.year % 100
                    d = msg.date.replace(year=(1900 if yy >= 80 else 2000) + yy)
                    date = d.isoformat()
                    trusted = d.year >= TRUSTED_FROM_YEAR
                speed = _opt_float(msg.spd)
                rmc = _Rmc(
                    _seconds_of_day(msg.time),
                    status,
                    _opt_float(msg.lat),
                    _opt_float(msg.lon),
                    None if speed is None else speed * KNOT_M_S,
                    _opt_float(msg.cog),
                    date,
                    trusted,
                )
                gga = None
                utc_s = rmc.utc_s
                bad = _bad_rmc(fields, rmc)
        except Exception:  # pynmeagps raises assorted types on bad payloads; the codec is total
            self._drop("nmea_malformed", len(line))
            return
        if bad is not None:  # the checksum says only that the bytes arrived as they were sent
            self._drop(bad, len(line))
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

    def _novatel(self, body: bytes, line: bytes, out: list[NmeaMessage]) -> None:
        stats = self.stream_stats
        n = len(body)
        content = body[1 : n - 9]
        if novatel_crc32(content) != int(body[n - 8 :], 16):
            self._drop("novatel_crc", len(line))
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
