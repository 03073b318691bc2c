"""The emulators the simulator knows, one per device kind (:mod:`fieldnav.devices.registry`),
in the order their bytes go out in each tick: the serial lines first (their drivers decode while
the LiDAR ray-casts), then the rest."""

from __future__ import annotations

from fieldnav.core.errors import FieldnavError
from fieldnav.sim.emulators import gnss, imu, lidar, motors
from fieldnav.sim.emulators.kind import EmulatorKind

EMULATORS: tuple[EmulatorKind, ...] = (imu.KIND, gnss.KIND, motors.KIND, lidar.KIND)
BY_NAME: dict[str, EmulatorKind] = {k.name: k for k in EMULATORS}


def emulator_kind(name: str) -> EmulatorKind:
    try:
        return BY_NAME[name]
    except KeyError:
        raise FieldnavError(f"the simulator has no emulator for device {name!r}") from None
