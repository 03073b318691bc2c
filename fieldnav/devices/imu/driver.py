"""IMU driver: a MicroStrain 3DM-GX5 on a serial port, speaking MIP.

Start-up follows the vendor's order: set idle, set the IMU and filter message formats, enable
both streams, resume. Each command waits for its own ACK (clock-based timeout); a NACK or a
missing ACK is a :class:`FieldnavError` naming the command, so a misconfigured device is reported
at connect time and not as a silent lack of data later.
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass
from typing import Any

from fieldnav.clock import Clock
from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import DeviceHealth
from fieldnav.devices.framing import StreamStats
from fieldnav.devices.imu.mip import (
    ACK_CODES,
    SET_FILTER,
    SET_IMU,
    STREAM_FILTER,
    STREAM_IMU,
    MipData,
    MipDecoder,
    MipReply,
    cmd_enable_stream,
    cmd_filter_message_format,
    cmd_imu_message_format,
    cmd_resume,
    cmd_set_idle,
    command_name,
)
from fieldnav.devices.transport import (
    NO_OBSERVER,
    OnMessage,
    SerialReader,
    TransportObserver,
    serial_line,
)

IMU_FIELDS = (0x04, 0x05, 0x06, 0x0C, 0xD5)  # accel, gyro, mag, Euler, reference time
FILTER_FIELDS = (0x05, 0x10, 0xD5)  # Euler + valid, filter status, reference time
POLL_S = 0.002


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """``devices.imu`` in the site file. Decimations are base rate / ``rate_hz``."""

    port: str
    baud: int = 115200
    expected_hz: float = 100.0
    rate_hz: float = 100.0  # data rate asked of both streams
    imu_base_rate_hz: int = 1000  # 3DM-GX5 IMU base rate
    filter_base_rate_hz: int = 500  # 3DM-GX5 estimation filter base rate
    ack_timeout_s: float = 1.0

    @property
    def imu_decimation(self) -> int:
        return max(1, round(self.imu_base_rate_hz / self.rate_hz))

    @property
    def filter_decimation(self) -> int:
        return max(1, round(self.filter_base_rate_hz / self.rate_hz))

    @classmethod
    def from_section(cls, sec: Section) -> ImuConfig:
        cfg = cls(
            port=sec.string("port"),
            baud=sec.integer("baud", 115200, minimum=1),
            expected_hz=sec.number("expected_hz", 100.0, minimum=0.0, exclusive_minimum=True),
            rate_hz=sec.number("rate_hz", 100.0, minimum=0.0, exclusive_minimum=True),
            imu_base_rate_hz=sec.integer("imu_base_rate_hz", 1000, minimum=1),
            filter_base_rate_hz=sec.integer("filter_base_rate_hz", 500, minimum=1),
            ack_timeout_s=sec.number("ack_timeout_s", 1.0, minimum=0.0, exclusive_minimum=True),
        )
        for base in (cfg.imu_base_rate_hz, cfg.filter_base_rate_hz):
            dec = base / cfg.rate_hz
            if dec < 1 or abs(dec - round(dec)) > 1e-9 or round(dec) > 65535:
                raise sec.fail(
                    "rate_hz",
                    f"must divide the base rate {base} Hz into a whole decimation, "
                    f"got {cfg.rate_hz:g}",
                )
        sec.reject_unknown()  # a typo (``rate_hx``) must not silently fall back to a default
        return cfg


@dataclass(frozen=True, slots=True)
class Heading:
    """Yaw in radians (NED, before the site's heading offset) and where it came from."""

    t: float
    yaw_rad: float
    source: str  # "filter" or "ahrs"


def select_heading(
    filter_euler: list[float] | None, filter_valid: bool, ahrs_euler: list[float] | None
) -> tuple[float, str] | None:
    """The filter yaw when its valid flag is set, else the AHRS Euler yaw, else nothing."""
    if filter_euler is not None and filter_valid:
        return filter_euler[2], "filter"
    if ahrs_euler is not None:
        return ahrs_euler[2], "ahrs"
    return None


class ImuDriver:
    """``start()`` opens the port, runs the ACKed start-up, then streams to ``on_message``.

    After the port is lost and opened again (a cable pulled and pushed back: the IMU restarts
    with its saved settings), the start-up runs again on a thread of its own, because its ACKs
    come in through the reader thread. A failure there is counted in ``health`` like any error.
    """

    def __init__(
        self,
        config: ImuConfig,
        on_message: OnMessage,
        *,
        clock: Clock,
        name: str = "imu",
        logger: logging.Logger | None = None,
        observer: TransportObserver = NO_OBSERVER,
    ) -> None:
        self.config = config
        self.name = name
        self.clock = clock
        self.decoder = MipDecoder()
        self.port = serial_line(name, config.port, config.baud, observer)
        self._user_callback = on_message
        self._replies: queue.Queue[MipReply] = queue.Queue()
        self._filter: tuple[float, list[float], bool] | None = None
        self._ahrs: tuple[float, list[float]] | None = None
        self.reader = SerialReader(
            self.port,
            self.decoder,
            clock,
            self._on_message,
            rate_kind=lambda m: isinstance(m, MipData) and m.descriptor_set == SET_IMU,
            logger=logger,
            on_reconnect=self._start_up_again,
        )
        self._closing = clock.event()  # set by close(): ends an ACK wait at once
        self._setup_thread: threading.Thread | None = None

    def _on_message(self, name: str, t: float, msg: Any, raw: bytes) -> None:
        if isinstance(msg, MipReply):
            self._replies.put(msg)
        elif isinstance(msg, MipData):
            # a rejected (impossible) Euler field forgets its source's angles, as ImuConverter
            v, gone = msg.values, msg.rejected
            if msg.descriptor_set == SET_FILTER and "filter_euler_rad" in v:
                self._filter = (t, v["filter_euler_rad"], bool(v.get("filter_euler_valid")))
            elif msg.descriptor_set == SET_FILTER and "filter_euler_rad" in gone:
                self._filter = None
            elif msg.descriptor_set == SET_IMU and "euler_rad" in v:
                self._ahrs = (t, v["euler_rad"])
            elif msg.descriptor_set == SET_IMU and "euler_rad" in gone:
                self._ahrs = None
        self._user_callback(name, t, msg, raw)

    def startup_commands(self) -> list[tuple[str, bytes]]:
        c = self.config
        return [
            ("set_idle", cmd_set_idle()),
            ("imu_message_format",
             cmd_imu_message_format([(d, c.imu_decimation) for d in IMU_FIELDS])),
            ("filter_message_format",
             cmd_filter_message_format([(d, c.filter_decimation) for d in FILTER_FIELDS])),
            ("enable_stream", cmd_enable_stream(STREAM_IMU, True)),
            ("enable_stream", cmd_enable_stream(STREAM_FILTER, True)),
            ("resume", cmd_resume()),
        ]

    def start(self) -> None:
        """Open, start reading, run the start-up handshake; on failure leave nothing open."""
        self._closing.clear()
        self.port.open()
        self.reader.start()
        try:
            self._start_up()
        except BaseException:
            self.close()
            raise

    def _start_up(self) -> None:
        for _name, packet in self.startup_commands():
            self.command(packet)

    def _start_up_again(self) -> None:
        """Called by the reader when the port is open again (see the class docstring)."""
        if self._setup_thread is not None and self._setup_thread.is_alive():
            return
        self._setup_thread = threading.Thread(target=self._run_start_up_again,
                                              name=f"fieldnav-{self.name}-setup", daemon=True)
        self._setup_thread.start()

    def _run_start_up_again(self) -> None:
        try:
            self._start_up()
        except FieldnavError as exc:
            if not self._closing.is_set():
                self.reader.error(f"start-up after reconnecting failed: {exc}")

    def command(self, packet: bytes, timeout_s: float | None = None) -> MipReply:
        """Send one command packet and wait for the ACK to it (by the injected clock)."""
        dset, desc = packet[2], packet[5]
        name = command_name(dset, desc)
        while True:  # forget replies to earlier commands
            try:
                self._replies.get_nowait()
            except queue.Empty:
                break
        self.port.write(packet)
        timeout = self.config.ack_timeout_s if timeout_s is None else timeout_s
        deadline = self.clock.now() + timeout
        while True:
            try:
                reply = self._replies.get_nowait()
            except queue.Empty:
                if self._closing.is_set():
                    raise FieldnavError(f"{self.name}: closed while waiting for the {name} "
                                        f"reply") from None
                if self.clock.now() >= deadline:
                    raise FieldnavError(
                        f"{self.name}: no reply to the {name} command within {timeout:g} s on "
                        f"{self.config.port!r}; check devices.{self.name}.port and "
                        f"devices.{self.name}.baud"
                    ) from None
                self._closing.wait(POLL_S)
                continue
            if reply.descriptor_set != dset or reply.command != desc:
                continue
            if not reply.ok:
                meaning = ACK_CODES.get(reply.code, "unknown code")
                raise FieldnavError(
                    f"{self.name}: the device rejected the {name} command with code "
                    f"{reply.code} ({meaning}); check the devices.{self.name} settings"
                )
            return reply

    def close(self) -> None:
        self._closing.set()
        self.reader.stop()
        setup = self._setup_thread
        if setup is not None:
            setup.join(timeout=5.0)
            self._setup_thread = None
        self.port.close()

    def __enter__(self) -> ImuDriver:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def heading(self) -> Heading | None:
        """Filter yaw when valid, else AHRS yaw; ``t`` is when that sample arrived."""
        f, a = self._filter, self._ahrs
        chosen = select_heading(
            f[1] if f else None, f[2] if f else False, a[1] if a else None
        )
        if chosen is None:
            return None
        yaw, source = chosen
        t = f[0] if source == "filter" and f else a[0] if a else 0.0
        return Heading(t, yaw, source)

    @property
    def health(self) -> DeviceHealth:
        return self.reader.health()

    @property
    def stats(self) -> StreamStats:
        return self.decoder.stream_stats
