"""GNSS driver: a NovAtel receiver on a serial port, speaking NMEA (and NovAtel ASCII logs).

Owns only the transport: opens the port, sends the receiver's set-up lines, and hands every
decoded :class:`~fieldnav.devices.gnss.nmea.Fix` / ``BestPos`` to ``on_message`` with its raw bytes and
a clock timestamp. The decoding rules (when a fix is emitted, what "no position" means) live in
:mod:`fieldnav.devices.gnss.nmea`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from fieldnav.clock import Clock
from fieldnav.core.config import Section, quote
from fieldnav.devices.base import DeviceHealth
from fieldnav.devices.framing import StreamStats
from fieldnav.devices.gnss.nmea import Fix, NmeaDecoder
from fieldnav.devices.transport import (
    NO_OBSERVER,
    OnMessage,
    SerialReader,
    TransportObserver,
    serial_line,
)

SOURCES = ("port", "jackal-mcu")  # its own serial port, or relayed by the Jackal's MCU
DEFAULT_SETUP = ("unlogall thisport_all", "log gpgga ontime 0.1", "log gprmc ontime 0.1")


@dataclass(frozen=True, slots=True)
class GnssConfig:
    """``devices.gnss`` in the site file."""

    port: str
    baud: int = 115200
    setup: tuple[str, ...] = DEFAULT_SETUP
    expected_hz: float = 10.0
    source: str = "port"  # or "jackal-mcu": the NMEA arrives through a stock Jackal's MCU

    @classmethod
    def from_section(cls, sec: Section) -> GnssConfig:
        source = sec.string("source", "port", choices=SOURCES)
        setup = sec.sequence("setup", list(DEFAULT_SETUP))
        for line in setup:
            if not isinstance(line, str) or not line.isascii() or "\r" in line or "\n" in line:
                raise sec.fail("setup", f"must be a list of one-line ASCII strings, got {quote(line)}")
        cfg = cls(
            port=sec.string("port") if source == "port" else sec.string("port", ""),
            baud=sec.integer("baud", 115200, minimum=1),
            setup=tuple(setup),
            expected_hz=sec.number("expected_hz", 10.0, minimum=0.0, exclusive_minimum=True),
            source=source,
        )
        sec.reject_unknown()  # a typo (``buad``) must not silently fall back to a default
        return cfg


class GnssDriver:
    """``start()`` opens the port and starts streaming; ``close()`` stops cleanly."""

    def __init__(
        self,
        config: GnssConfig,
        on_message: OnMessage,
        *,
        clock: Clock,
        name: str = "gnss",
        logger: logging.Logger | None = None,
        observer: TransportObserver = NO_OBSERVER,
    ) -> None:
        self.config = config
        self.name = name
        self.decoder = NmeaDecoder()
        self.port = serial_line(name, config.port, config.baud, observer)
        self._latest: Fix | None = None
        self._user_callback = on_message
        self.reader = SerialReader(
            self.port,
            self.decoder,
            clock,
            self._on_message,
            rate_kind=lambda m: isinstance(m, Fix),
            logger=logger,
            on_reconnect=self._send_setup,  # a receiver that lost power forgets its logs
        )

    def _on_message(self, name: str, t: float, msg: Any, raw: bytes) -> None:
        if isinstance(msg, Fix):
            self._latest = msg
        self._user_callback(name, t, msg, raw)

    def start(self) -> None:
        """Open the port, send the set-up lines (CRLF), start the reader thread."""
        self.port.open()
        try:
            self._send_setup()
        except BaseException:
            self.port.close()
            raise
        self.reader.start()

    def _send_setup(self) -> None:
        for line in self.config.setup:
            self.port.write(line.encode("ascii") + b"\r\n")

    def close(self) -> None:
        self.reader.stop()
        self.port.close()

    def __enter__(self) -> GnssDriver:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def health(self) -> DeviceHealth:
        return self.reader.health()

    @property
    def stats(self) -> StreamStats:
        return self.decoder.stream_stats

    @property
    def latest_fix(self) -> Fix | None:
        """The last fix (check ``has_position``: a fix without position is stale)."""
        return self._latest
