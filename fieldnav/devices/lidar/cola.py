"""SICK CoLa A / CoLa B codec: pure bytes <-> telegrams, for the LMS111 and its emulator.

Both framings share one telegram model: a command (``sMN SetAccessMode``) plus typed parameters.
A parameter schema is written once and read or written through a framing-specific reader/writer,
so CoLa A and CoLa B give identical messages for the same data (round trips are tested).

Framing (see docs/DEVICES.md, checked against a real LMS111 capture):

- CoLa A: ``STX | ASCII text | ETX``; tokens separated by one space, numbers hex without leading
  zeros (two's complement for signed), ``+``/``-`` prefix = decimal; floats as the hex of their
  IEEE-754 bits; strings are a length token then the text (which may contain spaces).
- CoLa B: ``02 02 02 02 | length u32 BE | payload | XOR of the payload``; the payload is the
  command words in ASCII, a space, then big-endian binary parameters.

Emulating the sensor: decode requests with ``ColaDecoder``, answer with
``encode(Reply("sAN", "SetAccessMode", {"success": 1}), framing)`` (parameter names per
``SCHEMAS``; ``sRA LMPscancfg`` takes ``scan_frequency`` + ``sectors``) and stream
``encode(Scan.from_ranges(ranges_m, scan_counter=n), framing)``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import repeat
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fieldnav.devices.base import CodecError, CodecStats

Framing = Literal["a", "b"]
FramingMode = Literal["auto", "a", "b"]

STX = 0x02
ETX = 0x03
MAGIC = b"\x02\x02\x02\x02"
MAX_TELEGRAM = 65536  # largest payload accepted; an LMS111 scan is ~1.2 kB (CoLa B)
SCAN_NAME = "LMDscandata"
SCAN_METHODS = ("sSN", "sRA")
REQUEST_METHODS = ("sRN", "sWN", "sMN", "sEN")
LOGIN_PASSWORD_AUTHORIZED_CLIENT = 0xF4724744  # the documented hash of "client"

# ----------------------------------------------------------------------------------------------
# Messages


@dataclass(frozen=True, slots=True, eq=False)
class Channel:
    """One output channel of a scan (DIST1, RSSI1...), values as sent (mm for DIST)."""

    name: str
    scale: float
    offset: float
    start_angle: int  # 1/10000 deg
    step: int  # 1/10000 deg
    values: npt.NDArray[np.uint16] | npt.NDArray[np.uint8]

    @property
    def count(self) -> int:
        return int(self.values.shape[0])

    @property
    def start_angle_deg(self) -> float:
        return self.start_angle / 10000.0

    @property
    def step_deg(self) -> float:
        return self.step / 10000.0

    def scaled(self) -> npt.NDArray[np.float64]:
        """Values times scale plus offset (mm for DIST channels); raw 0 (no return) stays 0."""
        out = self.values.astype(np.float64) * self.scale + self.offset
        if self.offset != 0.0:
            out[self.values == 0] = 0.0
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Channel):
            return NotImplemented
        return (
            self.name == other.name
            and _f32_same(self.scale, other.scale)
            and _f32_same(self.offset, other.offset)
            and self.start_angle == other.start_angle
            and self.step == other.step
            and self.values.dtype == other.values.dtype
            and bool(np.array_equal(self.values, other.values))
        )

    __hash__ = None  # type: ignore[assignment]

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "scale": self.scale,
            "offset": self.offset,
            "start_angle_deg": self.start_angle_deg,
            "step_deg": self.step_deg,
            "count": self.count,
            "values": self.values.tolist(),
        }


def _f32_same(a: float, b: float) -> bool:
    return a == b or (a != a and b != b)  # NaN-safe


@dataclass(frozen=True, slots=True)
class Encoder:
    position: int  # ticks
    speed: int  # ticks/mm


@dataclass(frozen=True, slots=True)
class Position:
    x: float
    y: float
    z: float
    rot_x: float
    rot_y: float
    rot_z: float
    rotation_type: int


@dataclass(frozen=True, slots=True)
class ScanTime:
    """The sensor's own real-time clock at the scan (1970-01-01 if never set, as in the capture)."""

    year: int
    month: int
    day: int
    hour: int
    minute: int
    second: int
    microsecond: int


@dataclass(frozen=True, slots=True)
class ScanEvent:
    type: str  # 4 chars, e.g. FDIN
    encoder_position: int
    time_us: int
    angle: int  # 1/10000 deg


@dataclass(frozen=True, slots=True)
class Scan:
    """One ``sSN``/``sRA LMDscandata`` telegram, every block decoded."""

    method: str
    version: int
    device_number: int
    serial_number: int
    device_status: tuple[int, int]
    telegram_counter: int
    scan_counter: int
    time_since_power_up_us: int
    time_of_transmission_us: int
    inputs: tuple[int, int]
    outputs: tuple[int, int]
    reserved: int
    scan_frequency: int  # 1/100 Hz
    measurement_frequency: int  # 100 Hz
    encoders: tuple[Encoder, ...] = ()
    channels16: tuple[Channel, ...] = ()
    channels8: tuple[Channel, ...] = ()
    position: Position | None = None
    device_name: str | None = None
    comment: str | None = None
    time: ScanTime | None = None
    event: ScanEvent | None = None

    @property
    def kind(self) -> str:
        return "scan"

    @property
    def command(self) -> str:
        return SCAN_NAME

    def channel(self, name: str) -> Channel | None:
        for ch in (*self.channels16, *self.channels8):
            if ch.name == name:
                return ch
        return None

    @property
    def distance(self) -> Channel | None:
        """The first DIST channel (DIST1 on an LMS111)."""
        for ch in self.channels16:
            if ch.name.startswith("DIST"):
                return ch
        return None

    @property
    def frequency_hz(self) -> float:
        return self.scan_frequency / 100.0

    @property
    def start_angle_deg(self) -> float:
        ch = self.distance
        return ch.start_angle_deg if ch is not None else 0.0

    @property
    def step_deg(self) -> float:
        ch = self.distance
        return ch.step_deg if ch is not None else 0.0

    @property
    def count(self) -> int:
        ch = self.distance
        return ch.count if ch is not None else 0

    @property
    def ranges_m(self) -> npt.NDArray[np.float64]:
        """Ranges in metres (0 = no return), sensor frame, in angle order."""
        ch = self.distance
        if ch is None:
            return np.zeros(0)
        return ch.scaled() / 1000.0

    @property
    def angles_deg(self) -> npt.NDArray[np.float64]:
        """Beam angles in the sensor frame (0 = sensor's right, 90 = its front)."""
        ch = self.distance
        if ch is None:
            return np.zeros(0)
        return (ch.start_angle + ch.step * np.arange(ch.count, dtype=np.float64)) / 10000.0

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "scan",
            "command": f"{self.method} {SCAN_NAME}",
            "scan_counter": self.scan_counter,
            "telegram_counter": self.telegram_counter,
            "frequency_hz": self.frequency_hz,
            "start_angle_deg": self.start_angle_deg,
            "step_deg": self.step_deg,
            "count": self.count,
            "ranges_m": self.ranges_m.tolist(),
            "version": self.version,
            "device_number": self.device_number,
            "serial_number": self.serial_number,
            "device_status": list(self.device_status),
            "time_since_power_up_us": self.time_since_power_up_us,
            "time_of_transmission_us": self.time_of_transmission_us,
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "measurement_frequency_hz": self.measurement_frequency * 100.0,
            "encoders": [{"position": e.position, "speed": e.speed} for e in self.encoders],
            "channels16": [c.to_json() for c in self.channels16],
            "channels8": [c.to_json() for c in self.channels8],
            "position": None if self.position is None else _dc_dict(self.position),
            "device_name": self.device_name,
            "comment": self.comment,
            "time": None if self.time is None else _dc_dict(self.time),
            "event": None if self.event is None else _dc_dict(self.event),
        }

    @staticmethod
    def from_ranges(
        ranges_m: Sequence[float] | npt.NDArray[np.floating[Any]],
        *,
        start_angle_deg: float = -45.0,
        step_deg: float = 0.5,
        frequency_hz: float = 50.0,
        scan_counter: int = 0,
        telegram_counter: int = 0,
        time_us: int = 0,
        serial_number: int = 0,
        rssi: Sequence[int] | None = None,
        method: str = "sSN",
    ) -> Scan:
        """Build an LMS111-like scan (DIST1 in mm, optional RSSI1) for the emulator and tests."""
        start = round(start_angle_deg * 10000)
        step = round(step_deg * 10000)
        chans = [Channel("DIST1", 1.0, 0.0, start, step,
                         _millimetres(ranges_m).astype(np.uint16))]
        if rssi is not None:
            chans.append(Channel("RSSI1", 1.0, 0.0, start, step, np.asarray(rssi, np.uint16)))
        head = _lms111_header(serial_number, telegram_counter, scan_counter, time_us,
                              frequency_hz)
        return _scan_of(method, head, (), tuple(chans), ())


def _lms111_header(serial_number: int, telegram_counter: int, scan_counter: int, time_us: int,
                   frequency_hz: float) -> tuple[int, ...]:
    """The fixed header (``_HDR`` order) of the scans ``Scan.from_ranges`` and
    ``encode_scan_b`` make: an LMS111 with no inputs or outputs set, whose telegram leaves
    100 us after the scan, counters and clocks wrapped as on the wire."""
    return (1, 1, serial_number, 0, 0, telegram_counter & 0xFFFF, scan_counter & 0xFFFF,
            time_us & 0xFFFFFFFF, (time_us + 100) & 0xFFFFFFFF, 0, 0, 0, 0, 0,
            round(frequency_hz * 100), 360)


def _millimetres(ranges_m: Any) -> npt.NDArray[np.float64]:
    """Ranges in metres as the DIST1 channel's whole millimetres (0 .. 65535)."""
    return np.clip(np.rint(np.asarray(ranges_m, dtype=np.float64) * 1000.0), 0, 65535)


def _dc_dict(obj: Any) -> dict[str, Any]:
    return {name: getattr(obj, name) for name in obj.__slots__}


@dataclass(frozen=True, slots=True)
class Reply:
    """Any telegram other than a scan (requests too: ``method`` tells the direction)."""

    method: str  # sRN sRA sWN sWA sMN sAN sEN sEA sSN sFA ...
    name: str  # SetAccessMode, LMPscancfg ... ('' for sFA)
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return "reply"

    @property
    def command(self) -> str:
        return self.name

    @property
    def is_request(self) -> bool:
        return self.method in REQUEST_METHODS

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": "reply", "command": self.name, "method": self.method}
        for k, v in self.params.items():
            out[k] = list(v) if isinstance(v, tuple) else v
        return out


Message = Scan | Reply

# ----------------------------------------------------------------------------------------------
# Readers / writers: one per framing, same calls.
# Codes: B u8, H u16, I u32, b i8, h i16, i i32, f f32, Z u8 written with 2 digits in CoLa A.

_BITS = {"B": 8, "H": 16, "I": 32, "b": 8, "h": 16, "i": 32, "Z": 8, "f": 32}
_SIGNED = frozenset("bhi")
_STRUCTS: dict[str, struct.Struct] = {}


def _struct(codes: str) -> struct.Struct:
    s = _STRUCTS.get(codes)
    if s is None:
        s = _STRUCTS[codes] = struct.Struct(">" + codes.replace("Z", "B"))
    return s


class _BinReader:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def fields(self, codes: str) -> tuple[Any, ...]:
        s = _struct(codes)
        if self.pos + s.size > len(self.data):
            raise CodecError("telegram too short")
        out = s.unpack_from(self.data, self.pos)
        self.pos += s.size
        return out

    def one(self, code: str) -> Any:
        return self.fields(code)[0]

    def name5(self) -> str:
        end = self.pos + 5
        if end > len(self.data):
            raise CodecError("telegram too short")
        raw = self.data[self.pos:end]
        self.pos = end
        return raw.decode("ascii")

    def lstr(self) -> str:
        n = self.one("H")
        end = self.pos + n
        if end > len(self.data):
            raise CodecError("string runs past the telegram")
        raw = self.data[self.pos:end]
        self.pos = end
        return raw.decode("latin-1")

    def array(self, code: str, n: int) -> npt.NDArray[Any]:
        size = 2 if code == "H" else 1
        end = self.pos + n * size
        if end > len(self.data):
            raise CodecError("channel runs past the telegram")
        arr = np.frombuffer(self.data, ">u2" if size == 2 else "u1", n, self.pos)
        self.pos = end
        return arr.astype(np.uint16) if size == 2 else arr.copy()

    def at_end(self) -> bool:
        return self.pos >= len(self.data)

    def rest(self) -> str:
        out = self.data[self.pos:].hex()
        self.pos = len(self.data)
        return out


def _parse_int(tok: str, code: str) -> int:
    if not tok:
        raise CodecError("empty token")
    c = tok[0]
    v = int(tok, 10) if c in "+-" else int(tok, 16)
    bits = _BITS[code]
    if c not in "+-" and code in _SIGNED and v >= 1 << (bits - 1):
        v -= 1 << bits  # two's complement, hex only
    if code in _SIGNED:
        lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    else:
        lo, hi = 0, (1 << bits) - 1
    if not lo <= v <= hi:
        raise CodecError(f"number {tok!r} out of range")
    return v


def _parse_float(tok: str) -> float:
    if tok[:1] in ("+", "-"):
        return float(np.float32(float(tok)))
    bits = int(tok, 16)
    if not 0 <= bits <= 0xFFFFFFFF:
        raise CodecError(f"float {tok!r} out of range")
    return float(struct.unpack(">f", bits.to_bytes(4, "big"))[0])


_UMAX = {"B": 0xFF, "H": 0xFFFF, "I": 0xFFFFFFFF, "Z": 0xFF}
_HEX_LUT = np.full(256, 255, np.uint8)
for _i, _c in enumerate("0123456789ABCDEF"):
    _HEX_LUT[ord(_c)] = _i
    _HEX_LUT[ord(_c.lower())] = _i


def _hex_fixed(toks: list[str], width: int) -> npt.NDArray[Any] | None:
    """Tokens of at most ``width`` hex digits, each zero-padded to ``width`` and parsed by
    ``bytes.fromhex`` in one go (the common case, three times faster than :func:`_hex_tokens`);
    None when any token is empty, longer, or not plain hex."""
    n = len(toks)
    if not all(toks):
        return None
    padded = "".join(map(str.zfill, toks, repeat(width, n)))
    if len(padded) != width * n:
        return None
    try:
        raw = bytes.fromhex(padded)
    except ValueError:  # '+' decimal, '-' or junk
        return None
    if len(raw) * 2 != width * n:  # fromhex skips whitespace: a token held some
        return None
    return np.frombuffer(raw, f">u{width // 2}")


def _hex_tokens(toks: list[str], maximum: int) -> npt.NDArray[np.int64] | None:
    """Vectorised hex parse of many tokens; None when any token needs the careful path."""
    n = len(toks)
    raw = (" ".join(toks) + " ").encode("ascii")
    b = np.frombuffer(raw, np.uint8)
    sep = b == 32
    ends = np.flatnonzero(sep)
    if ends.shape[0] != n:
        return None
    starts = np.empty(n, np.intp)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    lengths = ends - starts
    if lengths.min() < 1 or lengths.max() > 12:
        return None
    nib = _HEX_LUT[b]
    nib[sep] = 0
    if int(nib.max()) > 15:
        return None  # '+' decimal, '-' or junk: let the token parser decide
    token = np.cumsum(sep) - sep
    power = ends[token] - np.arange(b.shape[0]) - 1
    vals = nib.astype(np.int64) << (4 * np.maximum(power, 0))
    out = np.add.reduceat(vals, starts)
    if int(out.max()) > maximum:
        return None
    return out


class _TextReader:
    __slots__ = ("pos", "toks")

    def __init__(self, text: str) -> None:
        self.toks = text.split(" ") if text else []
        self.pos = 0

    def _take(self, n: int) -> list[str]:
        end = self.pos + n
        if end > len(self.toks):
            raise CodecError("telegram too short")
        out = self.toks[self.pos:end]
        self.pos = end
        return out

    def fields(self, codes: str) -> tuple[Any, ...]:
        toks = self._take(len(codes))
        out: list[Any] = []
        for c, t in zip(codes, toks, strict=True):
            limit = _UMAX.get(c)
            if limit is not None and t and t[0] not in "+-":
                v = int(t, 16)  # the common case: unsigned hex
                if v > limit or v < 0:
                    raise CodecError(f"number {t!r} out of range")
                out.append(v)
            elif c == "f":
                out.append(_parse_float(t))
            else:
                out.append(_parse_int(t, c))
        return tuple(out)

    def one(self, code: str) -> Any:
        return self.fields(code)[0]

    def name5(self) -> str:
        return self._take(1)[0]

    def lstr(self) -> str:
        n = self.one("H")
        if n == 0:
            return ""
        s = self._take(1)[0]
        while len(s) < n:
            s += " " + self._take(1)[0]
        if len(s) != n:
            raise CodecError("string length does not match its text")
        return s

    def array(self, code: str, n: int) -> npt.NDArray[Any]:
        toks = self._take(n)
        dtype = np.uint16 if code == "H" else np.uint8
        if n >= 16:
            fast = _hex_fixed(toks, 4 if code == "H" else 2)
            if fast is None:
                fast = _hex_tokens(toks, 0xFFFF if code == "H" else 0xFF)
            if fast is not None:
                return fast.astype(dtype)
        return np.array([_parse_int(t, code) for t in toks], dtype=dtype)

    def at_end(self) -> bool:
        # A trailing space (empty last token) is tolerated, as the LMS111 sends one in CoLa B.
        return not any(self.toks[self.pos:])

    def rest(self) -> str:
        out = " ".join(self.toks[self.pos:])
        self.pos = len(self.toks)
        return out


class _BinWriter:
    __slots__ = ("parts",)

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def fields(self, codes: str, values: Sequence[Any]) -> None:
        self.parts.append(_struct(codes).pack(*values))

    def name5(self, s: str) -> None:
        raw = s.encode("ascii")
        if len(raw) != 5:
            raise CodecError(f"channel name {s!r} must be 5 characters")
        self.parts.append(raw)

    def lstr(self, s: str) -> None:
        raw = s.encode("latin-1")
        self.parts.append(struct.pack(">H", len(raw)) + raw)

    def array(self, code: str, values: npt.NDArray[Any]) -> None:
        self.parts.append(np.asarray(values).astype(">u2" if code == "H" else "u1").tobytes())

    def rest(self, extra: str) -> None:
        self.parts.append(bytes.fromhex(extra))

    def body(self) -> bytes:
        return b"".join(self.parts)


def _fmt_int(v: int, code: str) -> str:
    v = int(v)
    bits = _BITS[code]
    if v < 0:
        v &= (1 << bits) - 1
    return f"{v:02X}" if code == "Z" else f"{v:X}"


class _TextWriter:
    __slots__ = ("toks",)

    def __init__(self) -> None:
        self.toks: list[str] = []

    def fields(self, codes: str, values: Sequence[Any]) -> None:
        for c, v in zip(codes, values, strict=True):
            if c == "f":
                self.toks.append(f"{struct.unpack('>I', struct.pack('>f', v))[0]:X}")
            else:
                self.toks.append(_fmt_int(v, c))

    def name5(self, s: str) -> None:
        if len(s) != 5 or " " in s:
            raise CodecError(f"channel name {s!r} must be 5 characters")
        self.toks.append(s)

    def lstr(self, s: str) -> None:
        self.toks.append(f"{len(s):X}")
        if s:
            self.toks.append(s)

    def array(self, code: str, values: npt.NDArray[Any]) -> None:
        ints = np.asarray(values).tolist()
        if ints:  # "1A 0 FF": hex() and one upper() in C, three times faster than "{:X}".format
            self.toks.append(" ".join(map(hex, ints)).upper().replace("0X", ""))

    def rest(self, extra: str) -> None:
        if extra:
            self.toks.append(extra)

    def body(self) -> str:
        return " ".join(self.toks)


Reader = _BinReader | _TextReader
Writer = _BinWriter | _TextWriter

# ----------------------------------------------------------------------------------------------
# Parameter schemas. Values not covered by a schema are kept verbatim in params["extra"]
# (hex for CoLa B, text for CoLa A) so every telegram survives a decode/encode round trip.

Schema = tuple[tuple[str, str], ...]
_OUTPUT_RANGE: Schema = (
    ("sectors", "H"), ("resolution", "I"), ("start_angle", "i"), ("stop_angle", "i"),
)
_SCANDATACFG: Schema = (
    ("output_channel", "H"), ("remission", "B"), ("resolution", "B"), ("unit", "B"),
    ("encoder", "H"), ("position", "B"), ("device_name", "B"), ("comment", "B"), ("time", "B"),
    ("output_rate", "H"),
)
SCHEMAS: dict[tuple[str, str], Schema] = {
    ("sMN", "SetAccessMode"): (("user_level", "Z"), ("password_hash", "I")),
    ("sAN", "SetAccessMode"): (("success", "B"),),
    ("sAN", "LMCstartmeas"): (("error_code", "B"),),
    ("sAN", "LMCstopmeas"): (("error_code", "B"),),
    ("sAN", "Run"): (("success", "B"),),
    ("sEN", "LMDscandata"): (("enable", "B"),),
    ("sEA", "LMDscandata"): (("enable", "B"),),
    ("sRA", "STlms"): (("status", "H"),),
    ("sRA", "FirmwareVersion"): (("version", "s"),),
    ("sRA", "DeviceIdent"): (("name", "s"), ("version", "s")),
    ("sRA", "LocationName"): (("name", "s"),),
    ("sRA", "SCdevicestate"): (("state", "B"),),
    ("sRA", "ODoprh"): (("operating_hours_tenths", "I"),),
    ("sRA", "ODpwrc"): (("power_on_count", "I"),),
    ("sWN", "EIHstCola"): (("cola_b", "B"),),
    ("sRA", "LMPoutputRange"): _OUTPUT_RANGE,
    ("sWN", "LMPoutputRange"): _OUTPUT_RANGE,
    ("sRA", "LMDscandatacfg"): _SCANDATACFG,
    ("sWN", "LMDscandatacfg"): _SCANDATACFG,
    ("sEN", "LFErec"): (("enable", "B"),),
    ("sEA", "LFErec"): (("enable", "B"),),
    ("sEN", "LIDoutputstate"): (("enable", "B"),),
    ("sEA", "LIDoutputstate"): (("enable", "B"),),
    ("sEN", "LIDinputstate"): (("enable", "B"),),
    ("sEA", "LIDinputstate"): (("enable", "B"),),
}
STLMS_READY = 7


def _read_scancfg(r: Reader) -> dict[str, Any]:
    freq, n = r.fields("IH")
    sectors = [dict(zip(("resolution", "start_angle", "stop_angle"), r.fields("Iii"), strict=True))
               for _ in range(n)]
    out: dict[str, Any] = {"scan_frequency": freq, "sectors": sectors,
                           "frequency_hz": freq / 100.0}
    if sectors:
        out["resolution_deg"] = sectors[0]["resolution"] / 10000.0
        out["start_angle_deg"] = sectors[0]["start_angle"] / 10000.0
        out["stop_angle_deg"] = sectors[0]["stop_angle"] / 10000.0
    return out


def _write_scancfg(w: Writer, p: Mapping[str, Any]) -> None:
    sectors = p["sectors"]
    w.fields("IH", (p["scan_frequency"], len(sectors)))
    for s in sectors:
        w.fields("Iii", (s["resolution"], s["start_angle"], s["stop_angle"]))


_CUSTOM: dict[tuple[str, str], tuple[Callable[[Reader], dict[str, Any]],
                                     Callable[[Writer, Mapping[str, Any]], None]]] = {
    ("sRA", "LMPscancfg"): (_read_scancfg, _write_scancfg),
}


def _read_params(method: str, name: str, r: Reader) -> dict[str, Any]:
    custom = _CUSTOM.get((method, name))
    if custom is not None:
        params = custom[0](r)
    else:
        params = {}
        for key, code in SCHEMAS.get((method, name), ()):
            params[key] = r.lstr() if code == "s" else r.one(code)
    if not r.at_end():
        params["extra"] = r.rest()
    return params


def _write_params(method: str, name: str, params: Mapping[str, Any], w: Writer) -> None:
    custom = _CUSTOM.get((method, name))
    if custom is not None:
        custom[1](w, params)
    else:
        for key, code in SCHEMAS.get((method, name), ()):
            if key not in params:
                raise CodecError(f"{method} {name}: missing parameter {key!r}")
            if code == "s":
                w.lstr(str(params[key]))
            else:
                w.fields(code, (params[key],))
    extra = params.get("extra")
    if extra:
        w.rest(str(extra))


# ----------------------------------------------------------------------------------------------
# Scan body

_HDR = "HHIBBHHIIBBBBHII"
_CHAN = "ffiHH"


def _read_channels(r: Reader, code: str) -> tuple[Channel, ...]:
    n = r.one("H")
    out = []
    for _ in range(n):
        name = r.name5()
        scale, offset, start, step, count = r.fields(_CHAN)
        out.append(Channel(name, scale, offset, start, step, r.array(code, count)))
    return tuple(out)


def _flag(r: Reader) -> bool:
    f = r.one("H")
    if f > 1:
        raise CodecError(f"block flag {f} is neither 0 nor 1")
    return bool(f)


def _scan_of(method: str, h: tuple[Any, ...], encoders: tuple[Encoder, ...],
             ch16: tuple[Channel, ...], ch8: tuple[Channel, ...], position: Position | None = None,
             device_name: str | None = None, comment: str | None = None,
             time: ScanTime | None = None, event: ScanEvent | None = None) -> Scan:
    """A Scan from the fixed header's values ``h`` (``_HDR``, in telegram order) and blocks."""
    return Scan(
        method, h[0], h[1], h[2], (h[3], h[4]), h[5], h[6], h[7], h[8], (h[9], h[10]),
        (h[11], h[12]), h[13], h[14], h[15], encoders, ch16, ch8, position, device_name, comment,
        time, event,
    )


def _header(s: Scan) -> tuple[Any, ...]:
    """The fixed header's values in telegram order (``_HDR``): the inverse of ``_scan_of``."""
    return (s.version, s.device_number, s.serial_number, *s.device_status, s.telegram_counter,
            s.scan_counter, s.time_since_power_up_us, s.time_of_transmission_us, *s.inputs,
            *s.outputs, s.reserved, s.scan_frequency, s.measurement_frequency)


def _read_scan(method: str, r: Reader) -> Scan:
    h = r.fields(_HDR)
    n_enc = r.one("H")
    encoders = tuple(Encoder(*r.fields("IH")) for _ in range(n_enc))
    ch16 = _read_channels(r, "H")
    ch8 = _read_channels(r, "B")
    position = Position(*r.fields("ffffffB")) if _flag(r) else None
    device_name = r.lstr() if _flag(r) else None
    comment = r.lstr() if _flag(r) else None
    time = ScanTime(*r.fields("HBBBBBI")) if _flag(r) else None
    event = None
    if _flag(r):
        if isinstance(r, _BinReader):
            etype = r.data[r.pos:r.pos + 4].decode("ascii")
            if len(etype) != 4:
                raise CodecError("telegram too short")
            r.pos += 4
        else:
            etype = r.name5()
        event = ScanEvent(etype, *r.fields("IIi"))
    if not r.at_end():
        raise CodecError("trailing data after the scan")
    return _scan_of(method, h, encoders, ch16, ch8, position, device_name, comment, time, event)


# The common CoLa B scan (no encoders, no optional block but the time: what an LMS111 streams),
# read and written with one struct call per part instead of one per field. Each returns None
# for any other layout, or for anything unexpected, and the general code above or below then
# does the work (and raises its errors): the result is always what the general code gives.
_SCAN_HEAD = _struct(_HDR + "H")  # the header and the encoder count
_CHAN_HEAD = _struct("5s" + _CHAN)
_U16 = _struct("H")
_NO_BLOCKS = bytes(10)  # the five optional blocks' flags, all 0: position .. event
# ... or only the time block (flags 0, 0, 0, 1, the time, flag 0), as a sensor with its clock set
_TIME_ONLY = _struct("HHHHHBBBBBIH")


def _read_scan_bin(method: str, data: bytes) -> Scan | None:
    end = len(data)
    if end < _SCAN_HEAD.size + 2:
        return None
    h = _SCAN_HEAD.unpack_from(data)
    if h[16]:
        return None
    pos = _SCAN_HEAD.size
    groups: list[tuple[Channel, ...]] = []
    for dtype, size, conv in ((">u2", 2, np.uint16), ("u1", 1, None)):
        if pos + 2 > end:
            return None
        (n,) = _U16.unpack_from(data, pos)
        pos += 2
        chans = []
        for _ in range(n):
            if pos + _CHAN_HEAD.size > end:
                return None
            raw_name, scale, offset, start, step, count = _CHAN_HEAD.unpack_from(data, pos)
            pos += _CHAN_HEAD.size
            stop = pos + count * size
            if stop > end or not raw_name.isascii():
                return None
            values = np.frombuffer(data, dtype, count, pos)
            pos = stop
            chans.append(Channel(raw_name.decode("ascii"), scale, offset, start, step,
                                 values.astype(conv) if conv is not None else values.copy()))
        groups.append(tuple(chans))
    time: ScanTime | None = None
    if end - pos == _TIME_ONLY.size:
        t = _TIME_ONLY.unpack_from(data, pos)
        if t[:4] != (0, 0, 0, 1) or t[11]:
            return None
        time = ScanTime(*t[4:11])
    elif end - pos != len(_NO_BLOCKS) or data[pos:] != _NO_BLOCKS:
        return None
    return _scan_of(method, h, (), groups[0], groups[1], time=time)


def _write_scan_bin(s: Scan) -> bytes | None:
    if s.encoders or s.position is not None or s.device_name is not None \
            or s.comment is not None or s.event is not None:
        return None
    parts = [_SCAN_HEAD.pack(*_header(s), 0)]
    for chans, dtype in ((s.channels16, ">u2"), (s.channels8, "u1")):
        parts.append(_U16.pack(len(chans)))
        for ch in chans:
            name = ch.name.encode("ascii")
            if len(name) != 5:
                return None
            parts.append(_CHAN_HEAD.pack(name, ch.scale, ch.offset, ch.start_angle, ch.step,
                                         ch.count))
            parts.append(np.asarray(ch.values).astype(dtype).tobytes())
    t = s.time
    parts.append(_NO_BLOCKS if t is None else _TIME_ONLY.pack(
        0, 0, 0, 1, t.year, t.month, t.day, t.hour, t.minute, t.second, t.microsecond, 0))
    return b"".join(parts)


def encode_scan_b(
    ranges_m: npt.NDArray[np.floating[Any]],
    *,
    start_angle_deg: float,
    step_deg: float,
    frequency_hz: float,
    scan_counter: int,
    telegram_counter: int,
    time_us: int,
    serial_number: int,
    method: str = "sSN",
) -> bytes:
    """``encode(Scan.from_ranges(ranges_m, ...), "b")``, byte for byte (tested), without the
    Scan: the emulator streams 50 of these a simulated second, and building the Scan and
    writing it back out took two thirds of their cost."""
    mm = _millimetres(ranges_m)
    head = _SCAN_HEAD.pack(*_lms111_header(serial_number, telegram_counter, scan_counter,
                                           time_us, frequency_hz), 0)  # and no encoders
    dist = _CHAN_HEAD.pack(b"DIST1", 1.0, 0.0, round(start_angle_deg * 10000),
                           round(step_deg * 10000), len(mm))
    payload = b"".join((method.encode("ascii"), b" ", SCAN_NAME.encode("ascii"), b" ", head,
                        _ONE_CHANNEL, dist, mm.astype(">u2").tobytes(), _NO_CHANNELS,
                        _NO_BLOCKS))
    return frame(payload, "b")


_ONE_CHANNEL = _U16.pack(1)
_NO_CHANNELS = _U16.pack(0)


def _write_channels(w: Writer, chans: tuple[Channel, ...], code: str) -> None:
    w.fields("H", (len(chans),))
    for ch in chans:
        w.name5(ch.name)
        w.fields(_CHAN, (ch.scale, ch.offset, ch.start_angle, ch.step, ch.count))
        w.array(code, ch.values)


def _write_scan(s: Scan, w: Writer) -> None:
    w.fields(_HDR, _header(s))
    w.fields("H", (len(s.encoders),))
    for e in s.encoders:
        w.fields("IH", (e.position, e.speed))
    _write_channels(w, s.channels16, "H")
    _write_channels(w, s.channels8, "B")
    p = s.position
    w.fields("H", (0 if p is None else 1,))
    if p is not None:
        w.fields("ffffffB", (p.x, p.y, p.z, p.rot_x, p.rot_y, p.rot_z, p.rotation_type))
    for text in (s.device_name, s.comment):
        w.fields("H", (0 if text is None else 1,))
        if text is not None:
            w.lstr(text)
    t = s.time
    w.fields("H", (0 if t is None else 1,))
    if t is not None:
        w.fields("HBBBBBI", (t.year, t.month, t.day, t.hour, t.minute, t.second, t.microsecond))
    w.fields("H", (0 if s.event is None else 1,))
    if s.event is not None:
        ev = s.event
        if isinstance(w, _BinWriter):
            raw = ev.type.encode("ascii")
            if len(raw) != 4:
                raise CodecError("event type must be 4 characters")
            w.parts.append(raw)
        else:
            w.toks.append(ev.type)
        w.fields("IIi", (ev.encoder_position, ev.time_us, ev.angle))


# ----------------------------------------------------------------------------------------------
# Telegram payloads

_PARSE_ERRORS = (struct.error, ValueError, IndexError, OverflowError, UnicodeError, KeyError)


def _split_command(words: str) -> tuple[str, str, int]:
    """(method, name, index of the first parameter character)."""
    if len(words) < 3 or words[0] != "s" or not words[1:3].isalpha() or not words[1:3].isupper():
        raise CodecError("not a CoLa command")
    method = words[:3]
    if len(words) == 3:
        return method, "", 3
    if method == "sFA":  # error reply: no command name, just an error code
        return method, "", 4 if words[3] == " " else 3
    if words[3] != " ":
        raise CodecError("command word not followed by a space")
    end = words.find(" ", 4)
    if end < 0:
        end = len(words)
    name = words[4:end]
    if not name or not name.isascii() or not name.isprintable():
        raise CodecError("bad command name")
    return method, name, min(end + 1, len(words))


def parse_payload(payload: bytes, framing: Framing) -> Message:
    """Decode one telegram's payload (framing removed). Raises only CodecError."""
    try:
        if framing == "b":
            head = payload[:64].decode("latin-1")
            cut = head.find(" ", 4)
            words = head if cut < 0 else head[:cut + 1]
            method, name, at = _split_command(words)
            r: Reader = _BinReader(payload[at:])
        else:
            text = payload.decode("ascii")
            if not text.isprintable():
                raise CodecError("CoLa A text with control characters")
            cut = text.find(" ", 4)
            words = text if cut < 0 else text[:cut + 1]
            method, name, at = _split_command(words)
            r = _TextReader(text[at:])
        if name == SCAN_NAME and method in SCAN_METHODS:
            if isinstance(r, _BinReader):
                fast = _read_scan_bin(method, r.data)
                if fast is not None:
                    return fast
            return _read_scan(method, r)
        return Reply(method, name, _read_params(method, name, r))
    except CodecError:
        raise
    except _PARSE_ERRORS as exc:
        raise CodecError(f"malformed telegram: {exc}") from None


def encode_payload(msg: Message, framing: Framing) -> bytes:
    """The payload of one telegram (no framing). Raises CodecError for unencodable values."""
    try:
        w: Writer = _BinWriter() if framing == "b" else _TextWriter()
        if isinstance(msg, Scan):
            method, name = msg.method, SCAN_NAME
            if isinstance(w, _BinWriter) and (fast := _write_scan_bin(msg)) is not None:
                w.parts.append(fast)
            else:
                _write_scan(msg, w)
        else:
            method, name = msg.method, msg.name
            _write_params(method, name, msg.params, w)
        words = f"{method} {name}" if name else method
        if isinstance(w, _BinWriter):
            body = w.body()
            # The LMS111 ends a parameterless sWA with a space (seen in the capture).
            if body or method in ("sWA", "sFA"):
                return words.encode("ascii") + b" " + body
            return words.encode("ascii")
        text = w.body()
        return (words + " " + text if text else words).encode("ascii")
    except CodecError:
        raise
    except (*_PARSE_ERRORS, TypeError) as exc:
        raise CodecError(f"cannot encode telegram: {exc}") from None


def xor_checksum(payload: bytes) -> int:
    if len(payload) < 64:
        x = 0
        for b in payload:
            x ^= b
        return x
    return int(np.bitwise_xor.reduce(np.frombuffer(payload, np.uint8)))


def frame(payload: bytes, framing: Framing) -> bytes:
    """Wrap a payload: STX..ETX for CoLa A, magic + length + payload + XOR for CoLa B."""
    if framing == "a":
        return b"\x02" + payload + b"\x03"
    return MAGIC + len(payload).to_bytes(4, "big") + payload + bytes((xor_checksum(payload),))


def encode(msg: Message, framing: Framing = "b") -> bytes:
    """One complete telegram on the wire."""
    return frame(encode_payload(msg, framing), framing)


def telegram(method: str, name: str, framing: Framing = "b", **params: Any) -> bytes:
    """Shorthand: ``telegram("sMN", "SetAccessMode", user_level=3, password_hash=...)``."""
    return encode(Reply(method, name, params), framing)


# ----------------------------------------------------------------------------------------------
# Incremental decoder


def _looks_like_text(buf: bytearray, start: int, end: int) -> bool:
    """A CoLa A telegram begins with a command word such as 'sRA'; anything else is noise."""
    head = bytes(buf[start:min(end, start + 4)])
    return len(head) > 0 and head[0] == 0x73 and all(0x20 <= b < 0x7F for b in head)


class ColaDecoder:
    """Incremental, total CoLa A/B decoder; ``framing="auto"`` detects it per telegram."""

    def __init__(self, framing: FramingMode = "auto", max_telegram: int = MAX_TELEGRAM) -> None:
        if framing not in ("auto", "a", "b"):
            raise ValueError(f"framing must be auto, a or b, got {framing!r}")
        self.framing: FramingMode = framing
        self.max_telegram = max_telegram
        self.stats = CodecStats()
        self.last_framing: Framing | None = None
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Message]:
        return [m for m, _ in self.feed_raw(data)]

    def feed_raw(self, data: bytes) -> list[tuple[Message, bytes]]:
        """Like feed(), with each message's complete telegram bytes (for the raw log)."""
        buf = self._buf
        buf += data
        out: list[tuple[Message, bytes]] = []
        pos = self._scan(buf, out)
        if pos:
            del buf[:pos]
        return out

    def flush(self) -> list[Message]:
        return [m for m, _ in self.flush_raw()]

    def flush_raw(self) -> list[tuple[Message, bytes]]:
        """End of stream: a telegram still waiting for bytes can never complete.

        Its first byte is skipped (the telegram counted 'truncated') and the rest scanned
        again, as MIP's flush does: a corrupted CoLa B length makes the decoder wait on bytes
        that may hold whole telegrams, and those are decoded, not thrown away with it.
        """
        out: list[tuple[Message, bytes]] = []
        buf = self._buf
        while buf:
            head = bytes(buf[:4])
            if len(buf) > 1 and (MAGIC.startswith(head) or _looks_like_text(buf, 1, len(buf))):
                self.stats.drop("truncated")  # a CoLa B or CoLa A telegram's start
            self.stats.bytes_skipped += 1
            del buf[:1]
            pos = self._scan(buf, out)
            if pos:
                del buf[:pos]
        return out

    def _scan(self, buf: bytearray, out: list[tuple[Message, bytes]]) -> int:
        st = self.stats
        mode = self.framing
        n = len(buf)
        pos = 0
        while pos < n:
            stx = buf.find(b"\x02", pos)
            if stx < 0:
                st.bytes_skipped += n - pos
                return n
            st.bytes_skipped += stx - pos
            pos = stx
            avail = n - pos
            is_b = False
            if mode != "a":
                if avail < 4:
                    if buf[pos:n] == MAGIC[:avail]:
                        return pos  # could still become the CoLa B magic
                elif buf[pos:pos + 4] == MAGIC:
                    is_b = True
            if is_b:
                if avail < 8:
                    return pos
                length = int.from_bytes(buf[pos + 4:pos + 8], "big")
                if length < 3 or length > self.max_telegram:
                    st.drop("bad length")
                    st.bytes_skipped += 1
                    pos += 1
                    continue
                end = pos + 8 + length
                if end >= n:
                    return pos
                payload = bytes(buf[pos + 8:end])
                if xor_checksum(payload) != buf[end]:
                    st.drop("bad checksum")
                    st.bytes_skipped += 1
                    pos += 1
                    continue
                if self._emit(payload, "b", bytes(buf[pos:end + 1]), out):
                    pos = end + 1
                else:
                    # Checksum fine but not a telegram: likely a corrupt length whose XOR
                    # matched by chance (XOR is weak), so re-synchronise inside it.
                    st.bytes_skipped += 1
                    pos += 1
                continue
            if mode == "b":
                st.bytes_skipped += 1
                pos += 1
                continue
            # CoLa A: STX text ETX
            limit = min(n, pos + 2 + self.max_telegram)
            etx = buf.find(b"\x03", pos + 1, limit)
            nxt = buf.find(b"\x02", pos + 1, etx if etx >= 0 else limit)
            if nxt >= 0:
                if _looks_like_text(buf, pos + 1, nxt):
                    st.drop("truncated")
                else:
                    st.bytes_skipped += nxt - pos  # e.g. the rest of a corrupt CoLa B frame
                pos = nxt
                continue
            if etx < 0:
                if limit < n or n - pos >= self.max_telegram + 2:
                    st.drop("too long")
                    st.bytes_skipped += 1
                    pos += 1
                    continue
                return pos
            if not _looks_like_text(buf, pos + 1, etx):
                st.bytes_skipped += etx + 1 - pos
            else:
                self._emit(bytes(buf[pos + 1:etx]), "a", bytes(buf[pos:etx + 1]), out)
            pos = etx + 1
        return pos

    def _emit(self, payload: bytes, framing: Framing, raw: bytes,
              out: list[tuple[Message, bytes]]) -> bool:
        try:
            msg = parse_payload(payload, framing)
        except CodecError:
            self.stats.drop("bad telegram")
            return False
        self.stats.frames += 1
        self.last_framing = framing
        out.append((msg, raw))
        return True
