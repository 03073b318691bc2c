"""Device emulators that speak the real bytes over the real transports (pty, TCP, virtual CAN)."""

from fieldnav.sim.emulators.base import Link, PtyPort, WorldSnapshot
from fieldnav.sim.emulators.gnss import GnssEmulator
from fieldnav.sim.emulators.imu import ImuEmulator
from fieldnav.sim.emulators.lidar import LidarEmulator
from fieldnav.sim.emulators.motors import MotorsEmulator

__all__ = [
    "GnssEmulator", "ImuEmulator", "LidarEmulator", "Link", "MotorsEmulator", "PtyPort",
    "WorldSnapshot",
]
