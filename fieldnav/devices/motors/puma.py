"""Clearpath Puma (TI Jaguar-style) CAN protocol: pure frames <-> messages, and a byte form of
CAN frames so the CAN traffic can be logged raw and decoded like any other byte stream.

IDs are 29-bit extended: ``type << 24 | manufacturer << 16 | api << 6 | device``. A zero-length
frame on a status ID asks for that value; the driver answers on the same ID with the data.

Serialised frame (the raw bytes logged for CAN devices, see :func:`pack_frame`)::

    can_id u32 big-endian | dlc u8 (0..8) | dlc data bytes

``can_id`` holds the 29/11-bit identifier in its low bits and SocketCAN's flag bits
(0x80000000 extended, 0x40000000 remote); a raw log of N frames is their concatenation.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Literal

from fieldnav.devices.base import CodecError, CodecStats

EFF_FLAG = 0x80000000
RTR_FLAG = 0x40000000
ERR_FLAG = 0x20000000
EFF_MASK = 0x1FFFFFFF
DEVICE_MASK = 0x3F

STATUS_VOLTAGE_OUT = 0x02021400
STATUS_CURRENT = 0x02021480
STATUS_POSITION = 0x02021500
STATUS_SPEED = 0x02021540
CMD_DUTY = 0x02020080
CMD_SPEED = 0x02020480

StatusItem = Literal["voltage", "current", "position", "speed"]
CommandItem = Literal["duty", "speed"]

# item -> (base id, data length, struct format, fixed-point divisor)
STATUS: dict[str, tuple[int, int, str, float]] = {
    "voltage": (STATUS_VOLTAGE_OUT, 2, "<h", 256.0),  # volts, 8.8
    "current": (STATUS_CURRENT, 2, "<h", 256.0),  # amperes, 8.8
    "position": (STATUS_POSITION, 4, "<i", 65536.0),  # revolutions, 16.16
    "speed": (STATUS_SPEED, 4, "<i", 65536.0),  # rpm, 16.16
}
COMMANDS: dict[str, tuple[int, int, str, float]] = {
    "duty": (CMD_DUTY, 2, "<h", 256.0),  # duty x 256 (DEVICES.md)
    "speed": (CMD_SPEED, 4, "<i", 65536.0),  # rpm, 16.16
}
_BY_BASE: dict[int, tuple[str, str, int, str, float]] = {
    **{v[0]: ("status", k, *v[1:]) for k, v in STATUS.items()},
    **{v[0]: ("command", k, *v[1:]) for k, v in COMMANDS.items()},
}


def make_id(type_: int, manufacturer: int, api: int, device: int) -> int:
    return (type_ << 24) | (manufacturer << 16) | (api << 6) | (device & DEVICE_MASK)


@dataclass(frozen=True, slots=True)
class CanFrame:
    """One CAN frame as it is on the bus (independent of python-can)."""

    arbitration_id: int
    data: bytes = b""
    is_extended: bool = True
    is_remote: bool = False


def pack_frame(frame: CanFrame) -> bytes:
    """Serialise one frame: ``can_id u32 BE (flags in the top bits) | dlc | data``."""
    if len(frame.data) > 8:
        raise CodecError("a classic CAN frame carries at most 8 data bytes")
    can_id = frame.arbitration_id & (EFF_MASK if frame.is_extended else 0x7FF)
    if frame.is_extended:
        can_id |= EFF_FLAG
    if frame.is_remote:
        can_id |= RTR_FLAG
    return struct.pack(">IB", can_id, len(frame.data)) + bytes(frame.data)


def pack_frames(frames: list[CanFrame]) -> bytes:
    return b"".join(pack_frame(f) for f in frames)


class FrameStream:
    """Incremental splitter of serialised frames back into :class:`CanFrame`."""

    def __init__(self, stats: CodecStats) -> None:
        self.stats = stats
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[CanFrame]:
        buf = self._buf
        buf += data
        out: list[CanFrame] = []
        pos = 0
        n = len(buf)
        while n - pos >= 5:
            can_id, dlc = struct.unpack_from(">IB", buf, pos)
            if dlc > 8 or can_id & ERR_FLAG or (
                not can_id & EFF_FLAG and can_id & EFF_MASK > 0x7FF
            ):
                self.stats.bytes_skipped += 1  # not a frame header: re-synchronise
                pos += 1
                continue
            if n - pos < 5 + dlc:
                break
            out.append(CanFrame(
                can_id & EFF_MASK, bytes(buf[pos + 5:pos + 5 + dlc]), bool(can_id & EFF_FLAG),
                bool(can_id & RTR_FLAG),
            ))
            pos += 5 + dlc
        del buf[:pos]
        return out

    def flush(self) -> None:
        if self._buf:
            self.stats.drop("truncated")
        self._buf.clear()


@dataclass(frozen=True, slots=True)
class PumaRequest:
    """A zero-length frame on a status ID: 'send me this value'."""

    item: str
    device: int

    @property
    def kind(self) -> str:
        return "puma_request"

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "item": self.item, "device": self.device}


@dataclass(frozen=True, slots=True)
class PumaStatus:
    """A status answer: current A, voltage V, position rev or speed rpm."""

    item: str
    device: int
    value: float
    raw: int

    @property
    def kind(self) -> str:
        return "puma_status"

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "item": self.item, "device": self.device,
                "value": self.value, "raw": self.raw}


@dataclass(frozen=True, slots=True)
class PumaCommand:
    """A set-point sent to a driver: duty (-1..1 x 256 fixed point) or speed rpm."""

    item: str
    device: int
    value: float
    raw: int

    @property
    def kind(self) -> str:
        return "puma_command"

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "item": self.item, "device": self.device,
                "value": self.value, "raw": self.raw}


PumaMessage = PumaRequest | PumaStatus | PumaCommand


def _fixed(value: float, fmt: str, scale: float) -> int:
    bits = 16 if fmt == "<h" else 32
    raw = round(value * scale)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if not lo <= raw <= hi:
        raise CodecError(f"value {value} does not fit the Puma fixed-point field")
    return raw


def request_frame(item: str, device: int) -> CanFrame:
    base = STATUS[item][0]
    return CanFrame(base | (device & DEVICE_MASK), b"")


def status_frame(item: str, device: int, value: float) -> CanFrame:
    base, _, fmt, scale = STATUS[item]
    return CanFrame(base | (device & DEVICE_MASK), struct.pack(fmt, _fixed(value, fmt, scale)))


def command_frame(item: str, device: int, value: float) -> CanFrame:
    base, _, fmt, scale = COMMANDS[item]
    return CanFrame(base | (device & DEVICE_MASK), struct.pack(fmt, _fixed(value, fmt, scale)))


def encode(msg: PumaMessage) -> CanFrame:
    if isinstance(msg, PumaRequest):
        return request_frame(msg.item, msg.device)
    if isinstance(msg, PumaStatus):
        return status_frame(msg.item, msg.device, msg.value)
    return command_frame(msg.item, msg.device, msg.value)


class PumaDecoder:
    """Total decoder: frames (or serialised frames via feed) -> Puma messages.

    Wrong-length frames and IDs that are not Puma items are dropped and counted.
    """

    def __init__(self) -> None:
        self.stats = CodecStats()
        self._stream = FrameStream(self.stats)

    def decode_frame(self, frame: CanFrame) -> PumaMessage | None:
        st = self.stats
        if not frame.is_extended or frame.is_remote:
            st.drop("not a Puma frame")
            return None
        device = frame.arbitration_id & DEVICE_MASK
        entry = _BY_BASE.get(frame.arbitration_id & ~DEVICE_MASK & EFF_MASK)
        if entry is None:
            st.drop("unknown id")
            return None
        what, item, length, fmt, scale = entry
        n = len(frame.data)
        if what == "status" and n == 0:
            st.frames += 1
            return PumaRequest(item, device)
        if n != length:
            st.drop("bad length")
            return None
        raw = int(struct.unpack(fmt, frame.data)[0])
        st.frames += 1
        if what == "status":
            return PumaStatus(item, device, raw / scale, raw)
        return PumaCommand(item, device, raw / scale, raw)

    def feed(self, data: bytes) -> list[PumaMessage]:
        out: list[PumaMessage] = []
        for frame in self._stream.feed(data):
            msg = self.decode_frame(frame)
            if msg is not None:
                out.append(msg)
        return out

    def flush(self) -> list[PumaMessage]:
        self._stream.flush()
        return []
