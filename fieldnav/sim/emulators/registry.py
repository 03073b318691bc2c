"""The emulators the simulator knows, one per device kind (:mod:`fieldnav.devices.registry`),
in the order their bytes go out in each tick: the serial lines first (their drivers decode while
the LiDAR ray-casts), then the rest."""

from __future__ import annotations

from fieldnav.sim.emulators import gnss, imu, lidar, motors
from fieldnav.sim.emulators.kind import EmulatorKind

EMULATORS: tuple[EmulatorKind, ...] = (imu.KIND, gnss.KIND, motors.KIND, lidar.KIND)
