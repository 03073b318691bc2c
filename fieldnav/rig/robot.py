"""One facade over the four devices: latest timestamped state plus a stream of every message.

The robot starts the GNSS, IMU, LiDAR and motor drivers from a site's ``devices:`` section,
turns their messages into device-independent samples (``fieldnav.rig.state``), keeps the latest of
each for the navigator, hands every decoded message with its raw bytes to a listener (the trial
log), reports per-device health and commands zero velocity when stopped or closed.  It does not
know whether the devices are real or simulated.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fieldnav.clock import Clock
from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.core.geo import to_local
from fieldnav.devices.base import DeviceHealth
from fieldnav.devices.gnss.driver import GnssConfig, GnssDriver
from fieldnav.devices.imu.driver import ImuConfig, ImuDriver, select_heading
from fieldnav.devices.lidar.driver import LidarConfig, LidarDriver
from fieldnav.devices.motors.driver import MotorsConfig, MotorsDriver
from fieldnav.devices.transport import NO_OBSERVER, TransportObserver
from fieldnav.rig.state import (
    HeadingSample,
    ImuSample,
    MotorSample,
    PositionSample,
    RobotState,
    ScanSample,
)

log = logging.getLogger("fieldnav.rig.robot")
DEVICE_NAMES = ("gnss", "imu", "lidar", "motors")
Sample = PositionSample | HeadingSample | ImuSample | MotorSample | ScanSample


@dataclass(frozen=True)
class DevicesConfig:
    gnss: GnssConfig
    imu: ImuConfig
    lidar: LidarConfig
    motors: MotorsConfig


def parse_devices(devices: dict[str, Any], source: str) -> DevicesConfig:
    """Validate a site's ``devices:`` mapping; every bad field is named with its file."""
    root = Section({"devices": devices}, source)
    sec = root.section("devices", required=True)
    cfg = DevicesConfig(
        GnssConfig.from_section(sec.section("gnss", required=True)),
        ImuConfig.from_section(sec.section("imu", required=True)),
        LidarConfig.from_section(sec.section("lidar", required=True)),
        MotorsConfig.from_section(sec.section("motors", required=True)),
    )
    sec.reject_unknown()
    return cfg


@dataclass(frozen=True, slots=True)
class Record:
    """One decoded message as the log wants it: device, clock time, message, raw bytes and the
    device-independent samples it produced (for the navigator and the cost meters)."""

    device: str
    t: float
    message: Any
    raw: bytes
    samples: tuple[Sample, ...]


class _Driver(Protocol):
    health: DeviceHealth

    def close(self) -> None: ...


Listener = Callable[[Record], None]
ObserverFor = Callable[[str], TransportObserver | None]
"""The transport observer for a device's driver, or None (see fieldnav.devices.transport)."""


class SampleConverter:
    """Turns decoded device messages into device-independent samples (``fieldnav.rig.state``).

    Stateful only for the IMU (the heading comes from the latest filter or AHRS angles), so the
    robot and replay convert the same message sequence into the same samples.
    """

    def __init__(
        self, datum: tuple[float, float], heading_offset_deg: float, lidar: LidarConfig
    ) -> None:
        self.datum = datum
        self.heading_offset = math.radians(heading_offset_deg)
        self.lidar = lidar
        self._filter: tuple[list[float], bool] | None = None
        self._ahrs: list[float] | None = None

    def samples(self, device: str, t: float, msg: Any) -> tuple[Sample, ...]:
        kind = getattr(msg, "kind", "")
        if device == "gnss" and kind == "fix":
            if msg.has_position and msg.lat is not None and msg.lon is not None:
                e, n = (float(v) for v in to_local(msg.lat, msg.lon, self.datum))
                hdop = float(msg.hdop) if msg.hdop is not None else float("nan")
                return (PositionSample(t, e, n, True, hdop),)
            return (PositionSample(t, float("nan"), float("nan"), False),)
        if device == "imu" and kind == "mip":
            return self._imu_samples(t, msg.descriptor_set, msg.values)
        if device == "lidar" and kind == "scan":
            return (self.scan_sample(t, msg.ranges_m, msg.start_angle_deg, msg.step_deg),)
        if device == "motors" and kind == "motor_status":
            return (MotorSample(t, msg.left_current_a, msg.right_current_a,
                                msg.left_speed_m_s, msg.right_speed_m_s),)
        return ()

    def scan_sample(
        self, t: float, ranges_m: Any, start_angle_deg: float, step_deg: float
    ) -> ScanSample:
        """Beam angles in the robot frame (0 ahead, CCW positive), from the sensor's start/step."""
        ranges = np.asarray(ranges_m, dtype=np.float64)
        start = float(self.lidar.robot_angles_deg([start_angle_deg])[0])
        angles = np.deg2rad(start + step_deg * np.arange(ranges.size))
        return ScanSample(t, ranges, angles)

    def _imu_samples(self, t: float, dset: int, v: dict[str, Any]) -> tuple[Sample, ...]:
        out: list[Sample] = []
        if dset == 0x82 and "filter_euler_rad" in v:
            self._filter = (list(v["filter_euler_rad"]), bool(v.get("filter_euler_valid", False)))
        if dset == 0x80 and "euler_rad" in v:
            self._ahrs = list(v["euler_rad"])
        if ("filter_euler_rad" in v) or ("euler_rad" in v):
            f_euler, f_valid = self._filter if self._filter else (None, False)
            chosen = select_heading(f_euler, f_valid, self._ahrs)
            if chosen is not None:
                euler = f_euler if chosen[1] == "filter" and f_euler else self._ahrs or [0, 0, 0]
                heading = (chosen[0] + self.heading_offset) % (2 * math.pi)
                out.append(HeadingSample(t, heading, float(euler[0]), float(euler[1])))
        if dset == 0x80 and "accel_g" in v and "gyro_rad_s" in v:
            ax, ay, az = (float(x) for x in v["accel_g"])
            gx, gy, gz = (float(x) for x in v["gyro_rad_s"])
            # MicroStrain's frame is x forward, y right, z down; ours is x forward, y left, z up
            out.append(ImuSample(t, (ax, -ay, -az), (gx, -gy, -gz)))
        return tuple(out)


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
    ) -> None:
        self.config = devices
        # who watches each device's transport (the simulator's barrier); nobody on the robot
        self.observers: ObserverFor = observers or (lambda device: None)
        self.datum = datum
        self.converter = SampleConverter(datum, heading_offset_deg, devices.lidar)
        self.clock = clock
        self.listener = listener
        self._lock = threading.Lock()
        self._position: PositionSample | None = None
        self._heading: HeadingSample | None = None
        self._motors: MotorSample | None = None
        self._scan: ScanSample | None = None
        self._drivers: dict[str, _Driver] = {}
        self._motor_driver: MotorsDriver | None = None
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
        cb = self._on_message
        c = self.config
        obs = self.observers(name) or NO_OBSERVER
        driver: Any
        if name == "gnss":
            driver = GnssDriver(c.gnss, cb, clock=self.clock, name="gnss", observer=obs)
        elif name == "imu":
            driver = ImuDriver(c.imu, cb, clock=self.clock, name="imu", observer=obs)
        elif name == "lidar":
            driver = LidarDriver(c.lidar, cb, clock=self.clock, name="lidar", observer=obs)
        elif name == "motors":
            driver = MotorsDriver(c.motors, cb, clock=self.clock, name="motors")
        else:
            raise FieldnavError(f"unknown device {name!r} (known: {', '.join(DEVICE_NAMES)})")
        self._drivers[name] = driver
        if name in ("gnss", "imu"):
            driver.connect()
        else:
            driver.start()
        if name == "motors":
            self._motor_driver = driver

    def close(self) -> None:
        """Command zero velocity, then close every driver (motors last)."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        for name in ("lidar", "gnss", "imu", "motors"):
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
        if self._motor_driver is None:
            raise FieldnavError("the motors are not started; cannot drive")
        self._motor_driver.command(v, omega)

    def stop(self) -> None:
        if self._motor_driver is not None:
            try:
                self._motor_driver.stop()
            except Exception as exc:
                log.warning("stopping the motors failed: %s", exc)

    # ------------------------------------------------------------------ state
    def state(self) -> RobotState:
        with self._lock:
            return RobotState(self.clock.now(), self._position, self._heading, self._motors,
                              self._scan)

    def health(self) -> dict[str, DeviceHealth]:
        return {name: d.health for name, d in self._drivers.items()}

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
        raise FieldnavError(f"{source}: has no devices: section (gnss, imu, lidar, motors)")
    return parse_devices(site_devices_raw, str(source))
