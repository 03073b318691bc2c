"""A device kind: everything fieldnav knows of one kind of device, behind one object.

Each package under ``fieldnav/devices/<kind>/`` exposes one :class:`DeviceKind`; the registry
(:mod:`fieldnav.devices.registry`) lists them, and the robot facade, doctor, the trial log,
replay and the simulator loop over it. A new device is a new package and one line in the
registry; nothing above ``devices/`` branches on a device's name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from fieldnav.clock import Clock
from fieldnav.core.config import Section
from fieldnav.devices.base import DeviceHealth
from fieldnav.devices.samples import (
    HeadingSample,
    ImuSample,
    MotorSample,
    PositionSample,
    RobotState,
    ScanSample,
)
from fieldnav.devices.transport import NO_OBSERVER, OnMessage, TransportObserver
from fieldnav.log import TrialLogWriter

Sample = PositionSample | HeadingSample | ImuSample | MotorSample | ScanSample


class Driver(Protocol):
    """One lifecycle for every driver: ``start()`` (raises FieldnavError naming the setting to
    fix), ``close()`` (leaves the device safe: motors commanded to zero), ``health``."""

    def start(self) -> None: ...

    def close(self) -> None: ...

    @property
    def health(self) -> DeviceHealth: ...


class Drive(Driver, Protocol):
    """A driver that moves the robot (body twist, REP-103)."""

    def command(self, v_m_s: float, omega_rad_s: float) -> None: ...

    def stop(self) -> None: ...


@dataclass(frozen=True, slots=True)
class SiteFrame:
    """What a device needs of the site to turn its messages into samples."""

    datum: tuple[float, float]  # lat, lon of cell (0, 0)
    heading_offset_deg: float  # added to the IMU's yaw to get a compass heading


@dataclass(frozen=True)
class DriverContext:
    """What a driver is built with besides its config."""

    on_message: OnMessage
    clock: Clock
    observer: TransportObserver = NO_OBSERVER  # who stands in for the device (the simulator)
    unix_time: Callable[[], float] | None = None
    """The session's Unix time in seconds (its time base), for a device that asks the host for
    the time (a stock Jackal's MCU); None: the clock's own seconds."""


Converter = Callable[[float, Any], tuple[Sample, ...]]
"""``converter(t, message)``: the samples one decoded message gives (stateful per device)."""

RawSamples = Callable[[float, bytes], tuple[Sample, ...]]
"""``raw_samples(t, raw)``: one logged raw-bytes record decoded again into samples (replay)."""


@dataclass(frozen=True)
class DeviceKind:
    """One kind of device (see the module docstring). ``C`` is its config dataclass."""

    name: str  # the site's devices.<name> section, the log's /raw/<name>, the driver's name
    title: str  # for people: "GNSS receiver (NMEA)"
    parse: Callable[[Section], Any]
    driver: Callable[[Any, DriverContext], Driver]
    converter: Callable[[Any, SiteFrame], Converter]
    raw_samples: Callable[[Any, SiteFrame], RawSamples]
    is_epoch: Callable[[Any], bool]  # this message is one of the device's epochs (its rate)
    expected_hz: Callable[[Any], float]
    check: Callable[[dict[str, Any], RobotState], tuple[bool, list[str]]]
    """doctor: ``check(last message of each kind, robot state) -> (ok, details)``."""
    log: Callable[[TrialLogWriter, int, Any, tuple[Sample, ...]], None]
    """Write the device's own view of one message (its raw bytes are logged for every kind)."""
    costs_from: bool = True  # segment costs are computed from this device's samples
    drives: bool = False  # the driver is a :class:`Drive`
    relayed_by: Callable[[Any], str | None] = lambda config: None
    """The device whose link carries this one's data (e.g. a stock Jackal's GNSS comes through
    its MCU, the ``motors`` device), or None: its own transport."""
    carry: Callable[[Any, str], Any] | None = None
    """``carry(config, device)``: this device's config, now also delivering ``device``'s
    messages (under that device's name); raises FieldnavError if it cannot."""


class RelayedDriver:
    """The driver of a device whose messages another device's driver delivers: nothing to open;
    its health is what arrived under its name (the robot counts that)."""

    def __init__(self, name: str, relay: str) -> None:
        self.name = name
        self.relay = relay
        self._health = DeviceHealth(name=name, connected=True)

    def start(self) -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def health(self) -> DeviceHealth:
        return self._health
