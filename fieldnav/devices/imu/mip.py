"""IMU codec: LORD MicroStrain MIP packets (3DM-GX5), decoding and encoding, no IO.

Packet: ``75 65 | descriptor set | payload length | fields | Fletcher-16 a b``; a field is
``length (incl. its 2 header bytes) | descriptor | data``; big-endian, IEEE-754.

Framing rules (what makes the decoder total and chunking-invariant):

* bytes before a ``75 65`` sync pair are skipped and counted (``bytes_skipped``);
* a packet whose checksum fails is dropped and counted, and only its two sync bytes are consumed:
  the search restarts right after them, because a corrupted length byte must not swallow the good
  packets that follow (the same re-sync the vendor's SDK does);
* a packet with a valid checksum whose fields do not tile the payload exactly is dropped
  ("bad_field_length");
* fields this codec does not know are kept as raw :class:`MipField` (not an error) and counted in
  ``stats.counts["unknown_field"]``;
* a known field whose values cannot be what the field means (see ``LIMITS``: NaN or infinite, or
  Euler angles outside their range) is left out of ``MipData.values`` (kept in ``rejected`` and
  ``fields``) and counted as a drop, reason ``impossible_<value name>``; the packet's other fields
  are still delivered, because a NaN Euler field must not lose the good accel beside it. It is
  counted with the frame drops, not only in ``counts``, because the drops are what a user is shown
  of the IMU: ``fieldnav decode mip``'s summary names them with their reasons, and the serial
  reader turns new drops into health errors, which the live display and doctor report.

Set ``< 0x80`` packets are command-set packets: with an ACK/NACK field (0xF1) they decode to a
:class:`MipReply`, otherwise (a command, as the simulator sees it) to a :class:`MipCommand`.
Sets ``>= 0x80`` decode to :class:`MipData` with named values (see ``FIELD_NAMES``).
"""

from __future__ import annotations

import math
import operator
import struct
import sys
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fieldnav.devices.base import CodecStats
from fieldnav.devices.framing import StreamStats

SYNC = b"\x75\x65"
SET_BASE = 0x01
SET_3DM = 0x0C
SET_IMU = 0x80
SET_FILTER = 0x82
ACK_FIELD = 0xF1
STREAM_IMU, STREAM_GNSS, STREAM_FILTER = 1, 2, 3

ACK_CODES = {
    0: "ok",
    1: "unknown command",
    2: "bad checksum",
    3: "invalid parameter",
    4: "failed",
    5: "timeout",
}

COMMAND_NAMES: dict[tuple[int, int], str] = {
    (SET_BASE, 0x01): "ping",
    (SET_BASE, 0x02): "set_idle",
    (SET_BASE, 0x03): "device_info",
    (SET_BASE, 0x06): "resume",
    (SET_BASE, 0x7E): "reset",
    (SET_3DM, 0x08): "imu_message_format",
    (SET_3DM, 0x0A): "filter_message_format",
    (SET_3DM, 0x0F): "message_format",
    (SET_3DM, 0x11): "enable_stream",
    (SET_3DM, 0x30): "save_startup",
}


def command_name(descriptor_set: int, descriptor: int) -> str:
    fallback = f"0x{descriptor_set:02X}/0x{descriptor:02X}"
    return COMMAND_NAMES.get((descriptor_set, descriptor), fallback)


def fletcher16(data: bytes) -> bytes:
    """MIP's Fletcher-16 ``a, b`` over ``data``: a = sum of bytes, b = sum of the running sums
    (both mod 256), i.e. b = sum of (n - i) * data[i].

    zlib's Adler-32 started at 0 computes exactly these two sums, mod 65521, in C; over at most
    22 bytes neither sum reaches 65521 (255 * 22 * 23 / 2 = 64,515), so each 22-byte piece gives
    its exact sums and the pieces combine as running sums do (b += len * a_before + b_piece).
    Faster than summing ``itertools.accumulate`` (tested against the byte loop, largest sums too).
    """
    a = b = 0
    for k in range(0, len(data), _FLETCHER_PIECE):
        piece = data[k : k + _FLETCHER_PIECE]
        sums = zlib.adler32(piece, 0)
        b += len(piece) * a + (sums >> 16)
        a += sums & 0xFFFF
    return bytes((a & 0xFF, b & 0xFF))


_FLETCHER_PIECE = 22  # the longest piece whose Adler-32 sums cannot wrap (see fletcher16)


# -- field table --------------------------------------------------------------------------------
# (descriptor set or None for the shared fields of any data set, descriptor) ->
#   (struct, ((value name, first index, last index + 1, conversion), ...))
# conversion: "vec" -> list of floats, "int", "float", "bool" (valid flag != 0)

_Names = tuple[tuple[str, int, int, str], ...]
_SHARED = -1


def _gps(prefix: str) -> tuple[struct.Struct, _Names]:
    return struct.Struct(">dHH"), (
        (f"{prefix}tow_s", 0, 1, "float"),
        (f"{prefix}week", 1, 2, "int"),
        (f"{prefix}flags", 2, 3, "int"),
    )


_VEC3 = struct.Struct(">3f")
FIELDS: dict[tuple[int, int], tuple[struct.Struct, _Names]] = {
    (SET_IMU, 0x04): (_VEC3, (("accel_g", 0, 3, "vec"),)),
    (SET_IMU, 0x05): (_VEC3, (("gyro_rad_s", 0, 3, "vec"),)),
    (SET_IMU, 0x06): (_VEC3, (("mag_gauss", 0, 3, "vec"),)),
    (SET_IMU, 0x0A): (struct.Struct(">4f"), (("quat", 0, 4, "vec"),)),
    (SET_IMU, 0x0C): (_VEC3, (("euler_rad", 0, 3, "vec"),)),
    (SET_IMU, 0x12): _gps("gps_"),
    (SET_FILTER, 0x03): (
        struct.Struct(">4fH"),
        (("filter_quat", 0, 4, "vec"), ("filter_quat_valid", 4, 5, "bool")),
    ),
    (SET_FILTER, 0x05): (
        struct.Struct(">3fH"),
        (("filter_euler_rad", 0, 3, "vec"), ("filter_euler_valid", 3, 4, "bool")),
    ),
    (SET_FILTER, 0x10): (
        struct.Struct(">HHH"),
        (
            ("filter_state", 0, 1, "int"),
            ("filter_dynamics_mode", 1, 2, "int"),
            ("filter_status_flags", 2, 3, "int"),
        ),
    ),
    (SET_FILTER, 0x11): _gps("filter_gps_"),
    (_SHARED, 0xD3): _gps("shared_gps_"),
    (_SHARED, 0xD5): (struct.Struct(">Q"), (("ref_time_ns", 0, 1, "int"),)),
    (_SHARED, 0xD6): (struct.Struct(">Q"), (("ref_time_delta_ns", 0, 1, "int"),)),
}
FIELD_NAMES: dict[str, tuple[int, int]] = {
    name: key for key, (_s, names) in FIELDS.items() for name, *_ in names
}


def field_spec(descriptor_set: int, descriptor: int) -> tuple[struct.Struct, _Names] | None:
    """A data set's field in FIELDS: the set's own, else the one all sets share; or None."""
    return FIELDS.get((descriptor_set, descriptor)) or FIELDS.get((_SHARED, descriptor))


# -- what a value can be ------------------------------------------------------------------------
# value name -> the largest magnitude each component can have; a field holding a value beyond it
# (NaN and infinities included) is rejected (module docstring).
#
# Euler angles: MicroStrain's DCP (0x80,0x0C CF Euler and 0x82,0x05 filter Euler) gives roll,
# pitch and yaw in radians in 3-2-1 (yaw-pitch-roll, aircraft) order, computed from the
# orientation matrix or quaternion: roll and yaw are atan2's [-pi, pi], pitch an asin's
# [-pi/2, pi/2]. ANGLE_TOLERANCE_RAD covers float32 rounding (pi as a float32 is 8.7e-8 above
# math.pi; the simulator wraps its yaw to (-pi, pi] and sends float32).
# Accel and gyro: only non-finite values are impossible. Their full scale depends on the model
# and its configured range, so a finite bound here could drop what a real device measured.
# Magnetometer and quaternions are not checked: no sample is made of them.
ANGLE_TOLERANCE_RAD = 1e-4
_ANGLE = math.pi + ANGLE_TOLERANCE_RAD
_PITCH = math.pi / 2 + ANGLE_TOLERANCE_RAD
_FINITE = sys.float_info.max
LIMITS: dict[str, tuple[float, float, float]] = {  # every value checked is a 3-vector
    "euler_rad": (_ANGLE, _PITCH, _ANGLE),
    "filter_euler_rad": (_ANGLE, _PITCH, _ANGLE),
    "accel_g": (_FINITE,) * 3,
    "gyro_rad_s": (_FINITE,) * 3,
}


@dataclass(frozen=True, slots=True)
class MipField:
    """One field as it was on the wire (kept for every field, decoded or not)."""

    descriptor: int
    data: bytes


@dataclass(frozen=True, slots=True)
class MipData:
    """A data packet (set >= 0x80): decoded values by name plus every raw field."""

    descriptor_set: int
    values: dict[str, Any]
    fields: tuple[MipField, ...]
    unknown: tuple[int, ...]  # descriptors of fields kept raw
    raw: bytes = field(default=b"", repr=False)
    rejected: dict[str, Any] = field(default_factory=dict)
    """Values of fields rejected as impossible (see ``LIMITS``), by name: not in ``values``, so
    no sample is made of them, but kept so ``fieldnav decode --json`` shows what came."""

    @property
    def kind(self) -> str:
        return "mip"

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": "mip", "set": self.descriptor_set}
        out.update(self.values)
        if self.unknown:
            out["raw_fields"] = [
                {"descriptor": f.descriptor, "hex": f.data.hex()}
                for f in self.fields
                if f.descriptor in self.unknown
            ]
        if self.rejected:
            out["rejected"] = dict(self.rejected)
        return out


@dataclass(frozen=True, slots=True)
class MipReply:
    """An ACK/NACK (field 0xF1) to ``command`` in ``descriptor_set``; ``code`` 0 means OK."""

    descriptor_set: int
    command: int
    code: int
    fields: tuple[MipField, ...]  # the ACK and any response data fields after it
    raw: bytes = field(default=b"", repr=False)

    @property
    def kind(self) -> str:
        return "reply"

    @property
    def ok(self) -> bool:
        return self.code == 0

    @property
    def command_name(self) -> str:
        return command_name(self.descriptor_set, self.command)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "reply",
            "command": self.command_name,
            "set": self.descriptor_set,
            "code": self.code,
            "ok": self.ok,
            "meaning": ACK_CODES.get(self.code, "unknown code"),
        }


@dataclass(frozen=True, slots=True)
class MipCommand:
    """A command-set packet with no ACK field: what the host sends (the simulator decodes it)."""

    descriptor_set: int
    fields: tuple[MipField, ...]
    raw: bytes = field(default=b"", repr=False)

    @property
    def kind(self) -> str:
        return "command"

    @property
    def descriptor(self) -> int:
        return self.fields[0].descriptor if self.fields else -1

    @property
    def name(self) -> str:
        return command_name(self.descriptor_set, self.descriptor)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": "command",
            "set": self.descriptor_set,
            "command": self.name,
            "fields": [{"descriptor": f.descriptor, "hex": f.data.hex()} for f in self.fields],
        }


MipMessage = MipData | MipReply | MipCommand


class MipDecoder:
    """Incremental MIP decoder: ``feed(bytes) -> list[MipData | MipReply | MipCommand]``."""

    def __init__(self) -> None:
        self.stream_stats = StreamStats()
        self.stats: CodecStats = self.stream_stats  # the shared Decoder contract's view
        self._buf = bytearray()
        # data packet layouts seen, by descriptor set and payload length (pkt[2:4])
        self._layouts: dict[bytes, list[DataLayout]] = {}

    def feed(self, data: bytes) -> list[MipMessage]:
        buf = self._buf
        buf += data
        out: list[MipMessage] = []
        stats = self.stream_stats
        n = len(buf)
        i = 0
        while True:
            j = buf.find(SYNC, i)
            if j < 0:
                # keep a trailing 0x75: it may be the first half of a sync pair
                keep = 1 if n > i and buf[n - 1] == 0x75 else 0
                stats.bytes_skipped += n - i - keep
                i = n - keep
                break
            stats.bytes_skipped += j - i
            i = j
            if n - i < 4:
                break
            total = buf[i + 3] + 6
            if n - i < total:
                break
            pkt = bytes(buf[i : i + total])
            if fletcher16(pkt[:-2]) != pkt[-2:]:
                stats.drop("checksum")
                stats.bytes_dropped += 2
                i += 2
                continue
            msg = self._packet(pkt)
            if msg is None:
                stats.drop("bad_field_length")
                stats.bytes_dropped += total
            else:
                stats.frames += 1
                stats.bytes_framed += total
                out.append(msg)
            i += total
        if i:
            del buf[:i]
        return out

    def flush(self) -> list[MipMessage]:
        """End of stream: a packet still waiting for bytes can never complete.

        Its sync pair is dropped as 'truncated' and the rest re-scanned, because a corrupted
        length byte may have made the decoder wait on bytes that hold complete packets.
        """
        out: list[MipMessage] = []
        buf = self._buf
        while buf:
            if buf.startswith(SYNC):
                self.stream_stats.drop("truncated")
                self.stream_stats.bytes_dropped += 2
                del buf[:2]
                out += self.feed(b"")
            else:
                self.stream_stats.bytes_skipped += len(buf)
                buf.clear()
        return out

    def _packet(self, pkt: bytes) -> MipMessage | None:
        dset = pkt[2]
        if dset >= 0x80:  # a layout seen before: its header bytes are where they were
            for layout in self._layouts.get(pkt[2:4], ()):
                if layout.header_of(pkt) == layout.header:
                    return layout.decode(pkt, self.stream_stats)
        end = len(pkt) - 2
        fields: list[MipField] = []
        k = 4
        while k < end:
            flen = pkt[k]
            if flen < 2 or k + flen > end:
                return None
            fields.append(MipField(pkt[k + 1], pkt[k + 2 : k + flen]))
            k += flen
        stats = self.stream_stats
        if dset < 0x80:
            for idx, f in enumerate(fields):
                if f.descriptor == ACK_FIELD and len(f.data) >= 2:
                    stats.count("reply")
                    return MipReply(dset, f.data[0], f.data[1], tuple(fields[idx:]), pkt)
            stats.count("command")
            return MipCommand(dset, tuple(fields), pkt)
        layout = DataLayout(dset, [(f.descriptor, len(f.data) + 2) for f in fields])
        kept = self._layouts.setdefault(pkt[2:4], [])
        if len(kept) < LAYOUTS_KEPT:  # a device streams a few layouts; noise could make many
            kept.append(layout)
        return layout.decode(pkt, stats)


LAYOUTS_KEPT = 4  # per descriptor set and payload length
_VEC, _BOOL, _SCALAR = 0, 1, 2
_CONVERSIONS = {"vec": _VEC, "bool": _BOOL, "int": _SCALAR, "float": _SCALAR}

_ValueNames = tuple[tuple[str, int, int, int], ...]  # (name, first, end, conversion) per value
_Values = tuple[Any, ...]  # a layout's values as its struct unpacks them
_Check = tuple[str, int, int, int, tuple[float, float, float], int]
"""(value name, the field's first value index and end, the value's index, its LIMITS, the
field's valid flag index or -1)"""


class DataLayout:
    """How to decode every data packet of one layout (its fields' descriptors and lengths),
    worked out once from the field table: a device streams the same few layouts all day.

    One struct reads every known field's values from the whole payload (field headers and
    unknown fields are pad bytes); the header bytes at the fields' offsets tell whether a
    packet has this layout. The same message as decoding each field on its own (tested).
    The values with ``LIMITS`` are checked by one function made for the layout (``_possible``);
    only a packet that fails it is looked at field by field.
    """

    __slots__ = ("body", "checks", "header", "header_of", "label", "names", "possible", "spans",
                 "unknown")

    def __init__(self, dset: int, layout: list[tuple[int, int]]) -> None:
        """``layout``: (descriptor, field length incl. its 2 header bytes) per field."""
        offsets: list[int] = []
        fmt = ">"
        names: list[tuple[str, int, int, int]] = []
        spans: list[tuple[int, int, int]] = []
        unknown: list[int] = []
        checks: list[_Check] = []
        k, n_values = 4, 0
        for desc, flen in layout:
            offsets += (k, k + 1)
            spans.append((desc, k + 2, k + flen))
            spec = field_spec(dset, desc)
            if spec is None or spec[0].size != flen - 2:
                unknown.append(desc)
                fmt += f"{flen}x"
            else:
                fmt += "2x" + spec[0].format.lstrip("<>!=@")
                names += [(name, n_values + a, n_values + b, _CONVERSIONS[conv])
                          for name, a, b, conv in spec[1]]
                size = len(spec[0].unpack(bytes(spec[0].size)))
                flag = next((n_values + a for _n, a, _b, conv in spec[1] if conv == "bool"), -1)
                checks += [(name, n_values, n_values + size, n_values + a, LIMITS[name], flag)
                           for name, a, _b, _c in spec[1] if name in LIMITS]
                n_values += size
            k += flen
        self.header = tuple(x for desc, flen in layout for x in (flen, desc))
        # the header bytes at the fields' offsets (an empty payload has none)
        self.header_of: Callable[[bytes], tuple[int, ...]] = (
            operator.itemgetter(*offsets) if offsets else lambda pkt: ())
        self.body = struct.Struct(fmt)
        self.names = tuple(names)
        self.spans = tuple(spans)
        self.unknown = tuple(unknown)
        self.label = f"set_0x{dset:02X}"
        self.checks = tuple(checks)
        self.possible = _possible([(c[3], c[4]) for c in checks])

    def decode(self, pkt: bytes, stats: StreamStats) -> MipData:
        stats.count(self.label)
        for _ in self.unknown:
            stats.count("unknown_field")
        vals = self.body.unpack_from(pkt, 4)
        names = self.names
        rejected: dict[str, Any] = {}
        if self.possible is not None and not self.possible(vals):
            names, bad = self._impossible(vals, stats)
            rejected = _values(vals, bad)
        fields = tuple([MipField(desc, pkt[a:b]) for desc, a, b in self.spans])
        return MipData(pkt[2], _values(vals, names), fields, self.unknown, pkt, rejected)

    def _impossible(self, vals: _Values, stats: StreamStats) -> tuple[_ValueNames, _ValueNames]:
        """The names of this packet's fields split into kept and rejected; each field with a
        value beyond its ``LIMITS`` is counted as a drop. A field whose valid flag is 0 is not
        checked: the device itself says those values are not to be used, so whatever they hold
        is not an impossible claim (a 3DM-GX5's filter status even has a NaN-in-solution bit),
        and no sample is made of them."""
        spans: list[tuple[int, int]] = []
        for name, first, end, at, limits, flag in self.checks:
            if flag >= 0 and vals[flag] == 0:
                continue
            if not _within(at, limits)(vals):
                stats.drop(f"impossible_{name}")
                spans.append((first, end))
        kept = tuple(n for n in self.names if not any(a <= n[1] < b for a, b in spans))
        return kept, tuple(n for n in self.names if n not in kept)


def _possible(
        checks: list[tuple[int, tuple[float, float, float]]]) -> Callable[[_Values], bool] | None:
    """``vals -> whether every checked value is within its LIMITS`` for (first index, limits)
    per field, or None when nothing is checked. Made once per layout and cheap for a good
    packet (a few hundred ns): the fields that need only be finite are checked together, by
    their sum (float32 values: it cannot overflow, so it is finite exactly when they all are),
    the others by chained comparisons, which NaN and infinities fail as well."""
    finite = [at + k for at, limits in checks if limits == (_FINITE,) * 3 for k in range(3)]
    parts = [_within(at, limits) for at, limits in checks if limits != (_FINITE,) * 3]
    if finite:
        some = operator.itemgetter(*finite)  # three or more: a tuple
        parts.insert(0, lambda vals: math.isfinite(sum(some(vals))))
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    if len(parts) == 2:
        first, second = parts
        return lambda vals: first(vals) and second(vals)
    return lambda vals: all(part(vals) for part in parts)


def _within(at: int, limits: tuple[float, float, float]) -> Callable[[_Values], bool]:
    """``vals -> whether vals[at:at + 3] are each within their limit`` (False for NaN)."""
    a, b, c = limits
    i, j, k = at, at + 1, at + 2
    return lambda vals: -a <= vals[i] <= a and -b <= vals[j] <= b and -c <= vals[k] <= c


def _values(vals: _Values, names: _ValueNames) -> dict[str, Any]:
    """The unpacked ``vals`` by name, converted as the field table says."""
    values: dict[str, Any] = {}
    for name, a, b, conv in names:
        if conv == _VEC:
            values[name] = list(vals[a:b])
        elif conv == _BOOL:
            values[name] = vals[a] != 0
        else:
            values[name] = vals[a]
    return values


# -- encoders -----------------------------------------------------------------------------------


def encode_packet(descriptor_set: int, fields: Iterable[tuple[int, bytes]]) -> bytes:
    """Frame fields ``(descriptor, data)`` into one MIP packet with its checksum."""
    items = list(fields)
    for desc, data in items:
        if len(data) > 253:
            raise ValueError(f"MIP field 0x{desc:02X} has {len(data)} bytes, more than 253")
    payload = b"".join(bytes((len(data) + 2, desc)) + data for desc, data in items)
    if len(payload) > 255:
        raise ValueError(f"MIP payload of {len(payload)} bytes exceeds 255")
    body = SYNC + bytes((descriptor_set, len(payload))) + payload
    return body + fletcher16(body)


def _cmd(dset: int, desc: int, data: bytes = b"") -> bytes:
    return encode_packet(dset, [(desc, data)])


def cmd_ping() -> bytes:
    return _cmd(SET_BASE, 0x01)


def cmd_set_idle() -> bytes:
    return _cmd(SET_BASE, 0x02)


def cmd_device_info() -> bytes:
    return _cmd(SET_BASE, 0x03)


def cmd_resume() -> bytes:
    return _cmd(SET_BASE, 0x06)


def cmd_reset() -> bytes:
    return _cmd(SET_BASE, 0x7E)


def _format_entries(entries: Sequence[tuple[int, int]]) -> bytes:
    return bytes((len(entries),)) + b"".join(struct.pack(">BH", d, dec) for d, dec in entries)


def cmd_imu_message_format(entries: Sequence[tuple[int, int]], function: int = 1) -> bytes:
    """IMU (0x80) message format: ``entries`` = ``(descriptor, decimation)``; function 1 = write."""
    return _cmd(SET_3DM, 0x08, bytes((function,)) + _format_entries(entries))


def cmd_filter_message_format(entries: Sequence[tuple[int, int]], function: int = 1) -> bytes:
    return _cmd(SET_3DM, 0x0A, bytes((function,)) + _format_entries(entries))


def cmd_message_format(
    descriptor_set: int, entries: Sequence[tuple[int, int]], function: int = 1
) -> bytes:
    """Generic message format (0x0F) for any data set: ``function | set | count | entries``."""
    return _cmd(SET_3DM, 0x0F, bytes((function, descriptor_set)) + _format_entries(entries))


def cmd_enable_stream(stream: int, enable: bool, function: int = 1) -> bytes:
    """Stream control: ``function | stream (1 IMU, 2 GNSS, 3 filter) | enable``."""
    return _cmd(SET_3DM, 0x11, bytes((function, stream, 1 if enable else 0)))


def cmd_save_startup() -> bytes:
    """Save the current settings as start-up settings (device settings, function 3 = save)."""
    return _cmd(SET_3DM, 0x30, b"\x03")


def encode_ack(descriptor_set: int, command: int, code: int = 0,
               extra: Sequence[tuple[int, bytes]] = ()) -> bytes:
    """An ACK/NACK reply as the device sends it (the simulator answers commands with this)."""
    return encode_packet(descriptor_set, [(ACK_FIELD, bytes((command, code))), *extra])


def encode_fields(descriptor_set: int, values: Mapping[str, Any]) -> list[tuple[int, bytes]]:
    """Fields for every complete group of named ``values`` (names as in ``MipData.values``)."""
    out: list[tuple[int, bytes]] = []
    used: set[str] = set()
    for (dset, desc), (st, names) in FIELDS.items():
        if dset not in (descriptor_set, _SHARED) or not all(n in values for n, *_ in names):
            continue
        args: list[Any] = []
        for name, a, b, conv in names:
            v = values[name]
            if conv == "vec":
                if len(v) != b - a:
                    raise ValueError(f"{name} needs {b - a} values")
                args.extend(float(x) for x in v)
            elif conv == "bool":
                args.append(1 if v else 0)
            elif conv == "float":
                args.append(float(v))
            else:
                args.append(int(v))
            used.add(name)
        out.append((desc, st.pack(*args)))
    missing = set(values) - used
    if missing:
        raise ValueError(f"cannot encode {sorted(missing)} in set 0x{descriptor_set:02X}")
    return out


def encode_data(descriptor_set: int, values: Mapping[str, Any]) -> bytes:
    """A data packet, e.g. ``encode_data(0x80, {"accel_g": [0, 0, -1], "ref_time_ns": 5})``."""
    return encode_packet(descriptor_set, encode_fields(descriptor_set, values))
