"""What the IMU kind says about a robot state (doctor's report line)."""

from __future__ import annotations

import math

import pytest

from fieldnav.devices.imu.kind import _check
from fieldnav.devices.samples import HeadingSample, RobotState


@pytest.mark.parametrize(("degrees", "shown"), [
    (359.96, "heading 0.0 deg"), (359.94, "heading 359.9 deg"), (-0.02, "heading 0.0 deg"),
    (-90.0, "heading 270.0 deg"), (180.04, "heading 180.0 deg")])
def test_doctor_shows_a_heading_in_0_to_360(degrees: float, shown: str) -> None:
    """A heading a hair below north read "heading 360.0 deg" in doctor's report."""
    state = RobotState(0.0, None, HeadingSample(0.0, math.radians(degrees)), None, None)
    assert _check({}, state) == (True, [shown])
