"""The device kinds fieldnav knows, in the order the robot starts them (it closes them in the
reverse order, the drive last, so the motors are commanded to zero after everything else)."""

from __future__ import annotations

from fieldnav.core.errors import FieldnavError
from fieldnav.devices.gnss import kind as gnss
from fieldnav.devices.imu import kind as imu
from fieldnav.devices.kind import DeviceKind
from fieldnav.devices.lidar import kind as lidar
from fieldnav.devices.motors import kind as motors

KINDS: tuple[DeviceKind, ...] = (gnss.KIND, imu.KIND, lidar.KIND, motors.KIND)
BY_NAME: dict[str, DeviceKind] = {k.name: k for k in KINDS}
NAMES: tuple[str, ...] = tuple(BY_NAME)


def kind(name: str) -> DeviceKind:
    try:
        return BY_NAME[name]
    except KeyError:
        raise FieldnavError(f"unknown device {name!r} (known: {', '.join(NAMES)})") from None
