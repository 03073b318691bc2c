"""Device-independent samples and robot state shared by the robot facade, navigator and meters.

Conventions (one place, used everywhere):
- Time: seconds on the injected clock (monotonic wall clock on the robot, simulated time in sim).
- Position: local east/north metres about the site datum (cell (0, 0)).
- Heading: compass convention, radians, 0 = north, clockwise positive, wrapped to [0, 2 pi).
- Drive commands: REP-103, ``v`` forward m/s, ``omega`` counter-clockwise positive rad/s, so a
  positive omega *decreases* the compass heading.
- LiDAR beams: angle relative to the robot's forward axis, radians, counter-clockwise positive
  (left), e.g. -2.356 .. +2.356 for the LMS111's 270 degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


def wrap_pi(angle: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@dataclass(frozen=True, slots=True)
class PositionSample:
    t: float
    east: float
    north: float
    valid: bool  # False: no fix (quality 0 / RMC 'V'): the navigator treats it as stale
    hdop: float = float("nan")


@dataclass(frozen=True, slots=True)
class HeadingSample:
    t: float
    heading: float  # compass radians, site heading offset already applied
    roll: float = 0.0
    pitch: float = 0.0


@dataclass(frozen=True, slots=True)
class ImuSample:
    t: float
    accel_g: tuple[float, float, float]  # x forward, y left, z up (about +1 g at rest)
    gyro_rad_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class MotorSample:
    t: float
    current_left: float  # A
    current_right: float  # A
    speed_left: float = 0.0  # wheel surface speed, m/s
    speed_right: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class ScanSample:
    t: float
    ranges_m: NDArray[np.float64]  # 0 = no return
    angles_rad: NDArray[np.float64]  # robot frame, 0 ahead, CCW positive


@dataclass(frozen=True, slots=True)
class DriveCommand:
    t: float
    v: float  # m/s
    omega: float  # rad/s, counter-clockwise positive


@dataclass(frozen=True, slots=True, eq=False)
class RobotState:
    """The latest of everything, as the navigator sees it at one control tick."""

    t: float
    position: PositionSample | None
    heading: HeadingSample | None
    wheels: MotorSample | None  # the drive's latest wheel currents and speeds
    scan: ScanSample | None

    def stale(self, now: float, stale_after: float, need_scan: bool = False) -> list[str]:
        """Names of the inputs that are missing, invalid or older than ``stale_after``
        (the LiDAR scan counts only when ``need_scan``)."""
        out = []
        if self.position is None or not self.position.valid or now - self.position.t > stale_after:
            out.append("position")
        if self.heading is None or now - self.heading.t > stale_after:
            out.append("heading")
        if self.wheels is None or now - self.wheels.t > stale_after:
            out.append("wheels")
        if need_scan and (self.scan is None or now - self.scan.t > stale_after):
            out.append("scan")
        return out
