"""One facade over the site's devices: latest timestamped state plus a stream of every message.

The robot starts every device kind of the registry (:mod:`fieldnav.devices.registry`) from a
site's ``devices:`` section, turns their messages into device-independent samples
(``fieldnav.devices.samples``) with each kind's converter, keeps the latest of each for the
navigator, hands every decoded message with its raw bytes to a listener (the trial log), reports
per-device health and commands zero velocity when stopped or closed. It does not know whether
the devices are real or simulated, nor which devices there are.
"""

from __future__ import annotations

import copy
import logging
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from fieldnav.clock import Clock
from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import CodecStats, DeviceHealth
from fieldnav.devices.kind import Converter, Drive, Driver, DriverContext, Sample, SiteFrame
from fieldnav.devices.registry import KINDS, NAMES, kind
from fieldnav.devices.samples import (
    HeadingSample,
    MotorSample,
    PositionSample,
    RobotState,
    ScanSample,
)
from fieldnav.devices.transport import NO_OBSERVER, TransportObserver
from fieldnav.log.timebase import TimeBase

log = logging.getLogger("fieldnav.rig.robot")
DEVICE_NAMES = NAMES


@dataclass(frozen=True)
class DevicesConfig:
    """Every device's parsed config, and the ``devices:`` mapping they came from (recorded in
    the session, so replay decodes with the protocols the session used)."""

    configs: Mapping[str, Any]
    settings: Mapping[str, Any]

    def of(self, name: str) -> Any:
        return self.configs[name]


def parse_devices(devices: Mapping[str, Any], source: str) -> DevicesConfig:
    """Validate a site's ``devices:`` mapping; every bad field is named with its file."""
    root = Section({"devices": dict(devices)}, source)
    sec = root.section("devices", required=True)
    configs = {k.name: k.parse(sec.section(k.name, required=True)) for k in KINDS}
    sec.reject_unknown()
    for k in KINDS:  # a device whose data another device's link carries (see DeviceKind)
        relay = k.relayed_by(configs[k.name])
        if relay is not None:
            carrier = kind(relay)
            if carrier.carry is None:
                raise FieldnavError(f"{source}: devices.{k.name} cannot come through "
                                    f"devices.{relay}")
            try:
                configs[relay] = carrier.carry(configs[relay], k.name)
            except FieldnavError as exc:
                raise FieldnavError(f"{source}: {exc}") from None
    return DevicesConfig(configs, copy.deepcopy(dict(devices)))


@dataclass(frozen=True, slots=True)
class Record:
    """One decoded message as the log wants it: device, clock time, message, raw bytes and the
    device-independent samples it produced (for the navigator and the cost meters)."""

    device: str
    t: float
    message: Any
    raw: bytes
    samples: tuple[Sample, ...]


Listener = Callable[[Record], None]
ObserverFor = Callable[[str], TransportObserver | None]
"""The transport observer for a device's driver, or None (see fieldnav.devices.transport)."""


class SampleConverter:
    """Every device's converter (decoded message -> samples), as the robot and replay use them."""

    def __init__(self, devices: DevicesConfig, frame: SiteFrame) -> None:
        self._by_device: dict[str, Converter] = {
            k.name: k.converter(devices.of(k.name), frame) for k in KINDS}

    def samples(self, device: str, t: float, msg: Any) -> tuple[Sample, ...]:
        convert = self._by_device.get(device)
        return convert(t, msg) if convert is not None else ()


class Robot:
    """Start with :meth:`start`, read :meth:`state`, drive with :meth:`command`."""

    def __init__(
        self,
        devices: DevicesConfig,
        datum: tuple[float, float],
        heading_offset_deg: float,
        clock: Clock,
        listener: Listener | None = None,
        observers: ObserverFor | None = None,
        timebase: TimeBase | None = None,
    ) -> None:
        self.config = devices
        # who watches each device's transport (the simulator's barrier); nobody on the robot
        self.observers: ObserverFor = observers or (lambda device: None)
        self.datum = datum
        self.timebase = timebase  # the session's Unix time, for devices that ask for it
        self.converter = SampleConverter(devices, SiteFrame(datum, heading_offset_deg))
        self.clock = clock
        self.listener = listener
        self._lock = threading.Lock()
        self._position: PositionSample | None = None
        self._heading: HeadingSample | None = None
        self._motors: MotorSample | None = None
        self._scan: ScanSample | None = None
        self._drivers: dict[str, Driver] = {}
        self._drive: Drive | None = None
        self._closed = False

    # ------------------------------------------------------------------ life cycle
    def start(self, only: tuple[str, ...] = DEVICE_NAMES) -> None:
        """Open the devices (all by default); if one fails, close the others and re-raise."""
        try:
            for name in only:
                self.start_device(name)
        except BaseException:
            self.close()
            raise

    def start_device(self, name: str) -> None:
        """Open one device; a transport failure becomes one sentence naming the device."""
        try:
            self._start_device(name)
        except FieldnavError:
            raise
        except (OSError, TimeoutError) as exc:  # ConnectionError is an OSError
            raise FieldnavError(
                f"{name}: did not start ({exc}); check devices.{name} in the site file"
            ) from None

    def _start_device(self, name: str) -> None:
        k = kind(name)
        tb = self.timebase
        driver = k.driver(self.config.of(name), DriverContext(
            self._on_message, self.clock, self.observers(name) or NO_OBSERVER,
            None if tb is None else lambda: tb.ns(self.clock.now()) / 1e9))
        self._drivers[name] = driver
        driver.start()
        if k.drives:
            self._drive = cast(Drive, driver)

    def close(self) -> None:
        """Command zero velocity, then close every driver (motors last)."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        last = [k.name for k in KINDS if k.drives]  # the drive last: zero after everything
        for name in [n for n in reversed(NAMES) if n not in last] + last:
            driver = self._drivers.pop(name, None)
            if driver is None:
                continue
            try:
                driver.close()
            except Exception as exc:  # closing must reach every device
                log.warning("closing %s failed: %s", name, exc)

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ driving
    def command(self, v: float, omega: float) -> None:
        if self._drive is None:
            raise FieldnavError("the motors are not started; cannot drive")
        self._drive.command(v, omega)

    def stop(self) -> None:
        if self._drive is not None:
            try:
                self._drive.stop()
            except Exception as exc:
                log.warning("stopping the motors failed: %s", exc)

    # ------------------------------------------------------------------ state
    def state(self) -> RobotState:
        with self._lock:
            return RobotState(self.clock.now(), self._position, self._heading, self._motors,
                              self._scan)

    def health(self) -> dict[str, DeviceHealth]:
        return {name: d.health for name, d in self._drivers.items()}

    def stream_stats(self) -> dict[str, CodecStats]:
        """A copy of what each byte-stream driver's decoder counted (frames, drops and why,
        bytes skipped): how doctor tells a line of garbage from a silent one. The CAN motors
        have no byte stream."""
        out: dict[str, CodecStats] = {}
        for name, d in self._drivers.items():
            stats = getattr(getattr(d, "decoder", None), "stats", None)
            if isinstance(stats, CodecStats):
                out[name] = CodecStats(stats.frames, stats.dropped, stats.bytes_skipped,
                                       dict(stats.reasons))
        return out

    # ------------------------------------------------------------------ message intake
    def _on_message(self, device: str, t: float, msg: Any, raw: bytes) -> None:
        with self._lock:
            samples = self.converter.samples(device, t, msg)
            for s in samples:
                if isinstance(s, PositionSample):
                    self._position = s
                elif isinstance(s, HeadingSample):
                    self._heading = s
                elif isinstance(s, MotorSample):
                    self._motors = s
                elif isinstance(s, ScanSample):
                    self._scan = s
        if self.listener is not None:
            self.listener(Record(device, t, msg, raw, samples))

def site_devices(site_devices_raw: dict[str, Any], source: str | Path) -> DevicesConfig:
    """The devices of a site file, with a clear error when the section is missing."""
    if not site_devices_raw:
        raise FieldnavError(f"{source}: has no devices: section ({', '.join(NAMES)})")
    return parse_devices(site_devices_raw, str(source))
