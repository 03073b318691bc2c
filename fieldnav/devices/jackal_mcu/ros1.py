"""ROS 1 serialization of the messages a stock Jackal's MCU exchanges over rosserial.

ROS 1 wire rules: little-endian, no padding; ``string`` = uint32 length + bytes; ``time`` and
``duration`` = (sec, nsec) as uint32 / int32 pairs; fixed arrays carry no count, variable ones a
uint32 count; ``Header`` = uint32 seq, time stamp, string frame_id. Strings are decoded as
Latin-1 so every byte survives a round trip (NMEA and topic names are ASCII in practice).

The definitions are the *released* ones (jackal/jackal ``noetic-devel`` ``jackal_msgs/msg``,
the same in indigo/kinetic/melodic), which differ from the early drafts: ``DriveFeedback`` has
``duty_cycle`` and ``measured_velocity`` (not ``measured_speed``), ``Feedback``'s modes are
``int8``, ``Status`` has a ``hardware_id`` string after the header and ``Drive`` calls mode 0
``MODE_VELOCITY``. Each md5 below was computed from those .msg files with ``rosbags``
(``tests/test_rosserial.py`` recomputes them) and matches the md5 in the generated code
published for each type (``getMD5()`` in rosserial ros_lib headers, genpy/gennodejs output):
Feedback ``3bdabb0e...``, Drive ``601cf097...``, Status ``c851ebcf...``, Imu ``6a62c6da...``,
Sentence ``9f221efc...``, TopicInfo ``0ad51f88...``, Time ``cd7166c7...``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, TypeVar

from fieldnav.devices.base import CodecError

T = TypeVar("T")

_U8 = struct.Struct("<B")
_I8 = struct.Struct("<b")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_TIME = struct.Struct("<II")
_DURATION = struct.Struct("<ii")
# the fixed-size tails after the header (and strings), unpacked in one call
_FEEDBACK_TAIL = struct.Struct("<6fB6fBffbb")
_STATUS_TAIL = struct.Struct("<iiiiBBB8fd")
_IMU_TAIL = struct.Struct("<37d")


class _Reader:
    """Reads one message body; running out of bytes or leaving some is a CodecError."""

    def __init__(self, data: bytes, type_name: str) -> None:
        self.data = data
        self.pos = 0
        self.type_name = type_name

    def _take(self, s: struct.Struct) -> tuple[Any, ...]:
        if self.pos + s.size > len(self.data):
            raise CodecError(f"{self.type_name}: body of {len(self.data)} bytes is too short")
        out = s.unpack_from(self.data, self.pos)
        self.pos += s.size
        return out

    def u8(self) -> int:
        return int(self._take(_U8)[0])

    def i8(self) -> int:
        return int(self._take(_I8)[0])

    def u16(self) -> int:
        return int(self._take(_U16)[0])

    def u32(self) -> int:
        return int(self._take(_U32)[0])

    def i32(self) -> int:
        return int(self._take(_I32)[0])

    def f32(self) -> float:
        return float(self._take(_F32)[0])

    def f64(self) -> float:
        return float(self._take(_F64)[0])

    def boolean(self) -> bool:
        return self.u8() != 0  # as roscpp and genpy read it: any non-zero byte is true

    def string(self) -> str:
        n = self.u32()
        if self.pos + n > len(self.data):
            raise CodecError(f"{self.type_name}: string of {n} bytes runs past the body")
        s = self.data[self.pos : self.pos + n].decode("latin-1")
        self.pos += n
        return s

    def time(self) -> tuple[int, int]:
        sec, nsec = self._take(_TIME)
        return int(sec), int(nsec)

    def fixed(self, s: struct.Struct) -> tuple[Any, ...]:
        return self._take(s)

    def header(self) -> Header:
        seq = self.u32()
        sec, nsec = self.time()
        return Header(seq, sec, nsec, self.string())

    def done(self) -> None:
        if self.pos != len(self.data):
            raise CodecError(f"{self.type_name}: {len(self.data) - self.pos} byte(s) left after "
                             f"the last field")


class _Writer:
    def __init__(self, type_name: str) -> None:
        self.parts: list[bytes] = []
        self.type_name = type_name

    def _put(self, s: struct.Struct, *values: Any) -> None:
        try:
            self.parts.append(s.pack(*values))
        except (struct.error, OverflowError) as exc:
            raise CodecError(f"{self.type_name}: cannot encode {values!r} ({exc})") from None

    def u8(self, v: int) -> None:
        self._put(_U8, v)

    def i8(self, v: int) -> None:
        self._put(_I8, v)

    def u16(self, v: int) -> None:
        self._put(_U16, v)

    def u32(self, v: int) -> None:
        self._put(_U32, v)

    def i32(self, v: int) -> None:
        self._put(_I32, v)

    def f32(self, v: float) -> None:
        self._put(_F32, v)

    def f64(self, v: float) -> None:
        self._put(_F64, v)

    def boolean(self, v: bool) -> None:
        self.u8(1 if v else 0)

    def string(self, s: str) -> None:
        try:
            b = s.encode("latin-1")
        except UnicodeEncodeError:
            raise CodecError(f"{self.type_name}: string {s[:40]!r} is not Latin-1") from None
        self.u32(len(b))
        self.parts.append(b)

    def time(self, sec: int, nsec: int) -> None:
        self._put(_TIME, sec, nsec)

    def duration(self, sec: int, nsec: int) -> None:
        self._put(_DURATION, sec, nsec)

    def f64s(self, values: tuple[float, ...], n: int) -> None:
        if len(values) != n:
            raise CodecError(f"{self.type_name}: expected {n} values, got {len(values)}")
        for v in values:
            self.f64(v)

    def header(self, h: Header) -> None:
        self.u32(h.seq)
        self.time(h.stamp_sec, h.stamp_nsec)
        self.string(h.frame_id)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


class RosMessage(Protocol):
    """What every message type here offers: its ROS type name and md5, encode and decode."""

    TYPE: ClassVar[str]
    MD5: ClassVar[str]

    def encode(self) -> bytes: ...

    @property
    def kind(self) -> str: ...

    def to_json(self) -> dict[str, Any]: ...


@dataclass(frozen=True, slots=True)
class Header:
    seq: int = 0
    stamp_sec: int = 0
    stamp_nsec: int = 0
    frame_id: str = ""

    @property
    def stamp(self) -> float:
        return self.stamp_sec + self.stamp_nsec * 1e-9

    @staticmethod
    def at(seconds: float, seq: int = 0, frame_id: str = "") -> Header:
        """A header stamped ``seconds`` (>= 0), split into sec/nsec as ROS does."""
        sec, nsec = split_time(seconds)
        return Header(seq, sec, nsec, frame_id)

    def to_json(self) -> dict[str, Any]:
        return {"seq": self.seq, "stamp": self.stamp, "frame_id": self.frame_id}


def split_time(seconds: float) -> tuple[int, int]:
    """Seconds -> (sec, nsec) as ROS time (clamped into the uint32 range)."""
    if not math.isfinite(seconds) or seconds <= 0:
        return 0, 0
    sec = math.floor(seconds)  # split first: a float has no nanoseconds left at Unix epochs
    nsec = round((seconds - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    if sec > 0xFFFFFFFF:
        return 0xFFFFFFFF, 999_999_999
    return int(sec), int(nsec)


@dataclass(frozen=True, slots=True)
class Time:
    """std_msgs/Time: the client's time request (zero) and the server's answer."""

    TYPE: ClassVar[str] = "std_msgs/Time"
    MD5: ClassVar[str] = "cd7166c74c552c311fbcc2fe5a7bc289"
    sec: int = 0
    nsec: int = 0

    @property
    def kind(self) -> str:
        return "ros_time"

    @property
    def seconds(self) -> float:
        return self.sec + self.nsec * 1e-9

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.time(self.sec, self.nsec)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Time:
        r = _Reader(data, cls.TYPE)
        sec, nsec = r.time()
        r.done()
        return cls(sec, nsec)

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "sec": self.sec, "nsec": self.nsec}


@dataclass(frozen=True, slots=True)
class Bool:
    """std_msgs/Bool: ``wifi_connected``, which ``jackal_node`` sends to the MCU."""

    TYPE: ClassVar[str] = "std_msgs/Bool"
    MD5: ClassVar[str] = "8b94c1b53db61fb6aed406028ad6332a"
    data: bool = False

    @property
    def kind(self) -> str:
        return "ros_bool"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.boolean(self.data)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Bool:
        r = _Reader(data, cls.TYPE)
        v = r.boolean()
        r.done()
        return cls(v)

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "data": self.data}


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """rosserial_msgs/TopicInfo: one topic the client announces during negotiation."""

    TYPE: ClassVar[str] = "rosserial_msgs/TopicInfo"
    MD5: ClassVar[str] = "0ad51f88fc44892f8c10684077646005"
    topic_id: int
    topic_name: str
    message_type: str
    md5sum: str
    buffer_size: int = 512

    @property
    def kind(self) -> str:
        return "topic_info"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.u16(self.topic_id)
        w.string(self.topic_name)
        w.string(self.message_type)
        w.string(self.md5sum)
        w.i32(self.buffer_size)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> TopicInfo:
        r = _Reader(data, cls.TYPE)
        out = cls(r.u16(), r.string(), r.string(), r.string(), r.i32())
        r.done()
        return out

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "topic_id": self.topic_id, "topic_name": self.topic_name,
                "message_type": self.message_type, "md5sum": self.md5sum,
                "buffer_size": self.buffer_size}


@dataclass(frozen=True, slots=True)
class Log:
    """rosserial_msgs/Log: a log line from the client (topic 7)."""

    TYPE: ClassVar[str] = "rosserial_msgs/Log"
    MD5: ClassVar[str] = "11abd731c25933261cd6183bd12d6295"
    LEVELS: ClassVar[tuple[str, ...]] = ("debug", "info", "warn", "error", "fatal")
    level: int
    msg: str

    @property
    def kind(self) -> str:
        return "mcu_log"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.u8(self.level)
        w.string(self.msg)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Log:
        r = _Reader(data, cls.TYPE)
        out = cls(r.u8(), r.string())
        r.done()
        return out

    def to_json(self) -> dict[str, Any]:
        name = self.LEVELS[self.level] if self.level < len(self.LEVELS) else str(self.level)
        return {"kind": self.kind, "level": name, "msg": self.msg}


MODE_VELOCITY = 0  # wheel rad/s
MODE_PWM = 1  # fraction of full voltage, -1..1
MODE_EFFORT = 2  # torque, N m
MODE_NONE = -1


@dataclass(frozen=True, slots=True)
class Drive:
    """jackal_msgs/Drive (``cmd_drive``): mode and ``float32[2] drivers``, left then right,
    positive propels the chassis forward."""

    TYPE: ClassVar[str] = "jackal_msgs/Drive"
    MD5: ClassVar[str] = "601cf097cd47c174590c366c6ddd5fb3"
    mode: int
    left: float
    right: float

    @property
    def kind(self) -> str:
        return "jackal_drive"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.i8(self.mode)
        w.f32(self.left)
        w.f32(self.right)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Drive:
        r = _Reader(data, cls.TYPE)
        out = cls(r.i8(), r.f32(), r.f32())
        r.done()
        return out

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "mode": self.mode, "left": self.left, "right": self.right}


@dataclass(frozen=True, slots=True)
class DriveFeedback:
    """jackal_msgs/DriveFeedback: one side's driver and motor."""

    TYPE: ClassVar[str] = "jackal_msgs/DriveFeedback"
    MD5: ClassVar[str] = "8dd0b7a3cfa20cfc5c054ddd9763609b"
    current: float = 0.0  # A, battery into the MOSFET bridge
    duty_cycle: float = 0.0
    bridge_temperature: float = 0.0  # deg C
    motor_temperature: float = 0.0
    measured_velocity: float = 0.0  # wheel rad/s
    measured_travel: float = 0.0  # wheel rad
    driver_fault: bool = False

    def _write(self, w: _Writer) -> None:
        for v in (self.current, self.duty_cycle, self.bridge_temperature, self.motor_temperature,
                  self.measured_velocity, self.measured_travel):
            w.f32(v)
        w.boolean(self.driver_fault)

    def to_json(self) -> dict[str, Any]:
        return {"current": self.current, "duty_cycle": self.duty_cycle,
                "bridge_temperature": self.bridge_temperature,
                "motor_temperature": self.motor_temperature,
                "measured_velocity": self.measured_velocity,
                "measured_travel": self.measured_travel, "driver_fault": self.driver_fault}


@dataclass(frozen=True, slots=True)
class Feedback:
    """jackal_msgs/Feedback (``feedback``, 50 Hz): ``DriveFeedback[2] drivers`` left, right."""

    TYPE: ClassVar[str] = "jackal_msgs/Feedback"
    MD5: ClassVar[str] = "3bdabb0ef46338ee5672d1b82220ab49"
    header: Header
    left: DriveFeedback
    right: DriveFeedback
    pcb_temperature: float = 0.0
    mcu_temperature: float = 0.0
    commanded_mode: int = MODE_VELOCITY
    actual_mode: int = MODE_VELOCITY

    @property
    def kind(self) -> str:
        return "jackal_feedback"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.header(self.header)
        self.left._write(w)
        self.right._write(w)
        w.f32(self.pcb_temperature)
        w.f32(self.mcu_temperature)
        w.i8(self.commanded_mode)
        w.i8(self.actual_mode)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Feedback:
        r = _Reader(data, cls.TYPE)
        h = r.header()
        v = r.fixed(_FEEDBACK_TAIL)
        r.done()
        left = DriveFeedback(v[0], v[1], v[2], v[3], v[4], v[5], v[6] != 0)
        right = DriveFeedback(v[7], v[8], v[9], v[10], v[11], v[12], v[13] != 0)
        return cls(h, left, right, v[14], v[15], v[16], v[17])

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "header": self.header.to_json(), "left": self.left.to_json(),
                "right": self.right.to_json(), "pcb_temperature": self.pcb_temperature,
                "mcu_temperature": self.mcu_temperature, "commanded_mode": self.commanded_mode,
                "actual_mode": self.actual_mode}


@dataclass(frozen=True, slots=True)
class Status:
    """jackal_msgs/Status (``status``, about 1 Hz and on any run/stop change)."""

    TYPE: ClassVar[str] = "jackal_msgs/Status"
    MD5: ClassVar[str] = "c851ebcf9a6e20b196bc7894e285b4f6"
    header: Header
    hardware_id: str = ""
    mcu_uptime: tuple[int, int] = (0, 0)  # duration (sec, nsec)
    connection_uptime: tuple[int, int] = (0, 0)
    drivers_active: bool = False
    driver_external_stop_present: bool = False
    driver_external_stop_stopped: bool = False
    measured_battery: float = 0.0  # V
    measured_12v: float = 0.0
    measured_5v: float = 0.0
    drive_current: float = 0.0  # A
    user_current: float = 0.0
    computer_current: float = 0.0
    total_current: float = 0.0
    total_current_peak: float = 0.0
    total_power_consumed: float = 0.0  # W h, float64

    @property
    def kind(self) -> str:
        return "jackal_status"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.header(self.header)
        w.string(self.hardware_id)
        w.duration(*self.mcu_uptime)
        w.duration(*self.connection_uptime)
        w.boolean(self.drivers_active)
        w.boolean(self.driver_external_stop_present)
        w.boolean(self.driver_external_stop_stopped)
        for v in (self.measured_battery, self.measured_12v, self.measured_5v, self.drive_current,
                  self.user_current, self.computer_current, self.total_current,
                  self.total_current_peak):
            w.f32(v)
        w.f64(self.total_power_consumed)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Status:
        r = _Reader(data, cls.TYPE)
        h, hw = r.header(), r.string()
        v = r.fixed(_STATUS_TAIL)
        r.done()
        return cls(h, hw, (v[0], v[1]), (v[2], v[3]), v[4] != 0, v[5] != 0, v[6] != 0, *v[7:16])

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind, "header": self.header.to_json(), "hardware_id": self.hardware_id,
            "mcu_uptime_s": self.mcu_uptime[0] + self.mcu_uptime[1] * 1e-9,
            "connection_uptime_s": self.connection_uptime[0] + self.connection_uptime[1] * 1e-9,
            "drivers_active": self.drivers_active,
            "driver_external_stop_present": self.driver_external_stop_present,
            "driver_external_stop_stopped": self.driver_external_stop_stopped,
            "measured_battery": self.measured_battery, "measured_12v": self.measured_12v,
            "measured_5v": self.measured_5v, "drive_current": self.drive_current,
            "user_current": self.user_current, "computer_current": self.computer_current,
            "total_current": self.total_current, "total_current_peak": self.total_current_peak,
            "total_power_consumed": self.total_power_consumed,
        }


_ZERO9 = (0.0,) * 9


@dataclass(frozen=True, slots=True)
class Imu:
    """sensor_msgs/Imu (``imu/data_raw``): the MCU's gyro and accelerometer (no orientation:
    ``orientation_covariance[0] == -1`` says so, as sensor_msgs documents)."""

    TYPE: ClassVar[str] = "sensor_msgs/Imu"
    MD5: ClassVar[str] = "6a62c6daae103f4ff57a132d6f95cec2"
    header: Header
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w
    orientation_covariance: tuple[float, ...] = _ZERO9
    angular_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s
    angular_velocity_covariance: tuple[float, ...] = _ZERO9
    linear_acceleration: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s^2
    linear_acceleration_covariance: tuple[float, ...] = _ZERO9

    @property
    def kind(self) -> str:
        return "ros_imu"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.header(self.header)
        w.f64s(self.orientation, 4)
        w.f64s(self.orientation_covariance, 9)
        w.f64s(self.angular_velocity, 3)
        w.f64s(self.angular_velocity_covariance, 9)
        w.f64s(self.linear_acceleration, 3)
        w.f64s(self.linear_acceleration_covariance, 9)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Imu:
        r = _Reader(data, cls.TYPE)
        h = r.header()
        v = r.fixed(_IMU_TAIL)
        r.done()
        return cls(h, (v[0], v[1], v[2], v[3]), v[4:13], (v[13], v[14], v[15]), v[16:25],
                   (v[25], v[26], v[27]), v[28:37])

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "header": self.header.to_json(),
                "orientation": list(self.orientation),
                "orientation_covariance": list(self.orientation_covariance),
                "angular_velocity": list(self.angular_velocity),
                "angular_velocity_covariance": list(self.angular_velocity_covariance),
                "linear_acceleration": list(self.linear_acceleration),
                "linear_acceleration_covariance": list(self.linear_acceleration_covariance)}


@dataclass(frozen=True, slots=True)
class Sentence:
    """nmea_msgs/Sentence (``navsat/nmea_sentence``): one NMEA sentence the MCU relays from
    the GPS option, usually without its CR LF."""

    TYPE: ClassVar[str] = "nmea_msgs/Sentence"
    MD5: ClassVar[str] = "9f221efc5f4b3bac7ce4af102b32308b"
    header: Header
    sentence: str

    @property
    def kind(self) -> str:
        return "nmea_sentence"

    def encode(self) -> bytes:
        w = _Writer(self.TYPE)
        w.header(self.header)
        w.string(self.sentence)
        return w.bytes()

    @classmethod
    def decode(cls, data: bytes) -> Sentence:
        r = _Reader(data, cls.TYPE)
        out = cls(r.header(), r.string())
        r.done()
        return out

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "header": self.header.to_json(), "sentence": self.sentence}


MESSAGE_TYPES: dict[str, Any] = {
    cls.TYPE: cls for cls in (Time, Bool, TopicInfo, Log, Drive, Feedback, Status, Imu, Sentence)
}
"""Every type fieldnav decodes, by ROS type name (the md5 of each is ``cls.MD5``)."""

DEFINITIONS: dict[str, str] = {
    "jackal_msgs/Drive": (
        "int8 MODE_VELOCITY=0\nint8 MODE_PWM=1\nint8 MODE_EFFORT=2\nint8 MODE_NONE=-1\n"
        "int8 mode\nint8 LEFT=0\nint8 RIGHT=1\nfloat32[2] drivers\n"),
    "jackal_msgs/DriveFeedback": (
        "float32 current\nfloat32 duty_cycle\nfloat32 bridge_temperature\n"
        "float32 motor_temperature\nfloat32 measured_velocity\nfloat32 measured_travel\n"
        "bool driver_fault\n"),
    "jackal_msgs/Feedback": (
        "Header header\nDriveFeedback[2] drivers\nfloat32 pcb_temperature\n"
        "float32 mcu_temperature\nint8 commanded_mode\nint8 actual_mode\n"),
    "jackal_msgs/Status": (
        "Header header\nstring hardware_id\nduration mcu_uptime\nduration connection_uptime\n"
        "bool drivers_active\nbool driver_external_stop_present\n"
        "bool driver_external_stop_stopped\nfloat32 measured_battery\nfloat32 measured_12v\n"
        "float32 measured_5v\nfloat32 drive_current\nfloat32 user_current\n"
        "float32 computer_current\nfloat32 total_current\nfloat32 total_current_peak\n"
        "float64 total_power_consumed\n"),
    "nmea_msgs/Sentence": "Header header\nstring sentence\n",
    "rosserial_msgs/TopicInfo": (
        "uint16 ID_PUBLISHER=0\nuint16 ID_SUBSCRIBER=1\nuint16 ID_SERVICE_SERVER=2\n"
        "uint16 ID_SERVICE_CLIENT=4\nuint16 ID_PARAMETER_REQUEST=6\nuint16 ID_LOG=7\n"
        "uint16 ID_TIME=10\nuint16 ID_TX_STOP=11\nuint16 topic_id\nstring topic_name\n"
        "string message_type\nstring md5sum\nint32 buffer_size\n"),
    "rosserial_msgs/Log": (
        "uint8 ROSDEBUG=0\nuint8 INFO=1\nuint8 WARN=2\nuint8 ERROR=3\nuint8 FATAL=4\n"
        "uint8 level\nstring msg\n"),
}
"""The .msg texts of the non-standard types (comments dropped), for recomputing the md5s."""


def decode_as(cls: type[T], data: bytes) -> T:
    """``cls.decode(data)``, typed for callers that pick the class at run time."""
    out: T = cls.decode(data)  # type: ignore[attr-defined]
    return out
