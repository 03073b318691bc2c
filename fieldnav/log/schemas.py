"""Schema names, topic names and the vendored JSON schemas that every trial log uses.

The schemas ship as package data (`fieldnav/schemas/*.json`) so that a log written anywhere embeds
the exact schema text, and Foxglove opens the `foxglove.*` channels with no setup.
"""

from __future__ import annotations

import importlib
import json
from functools import cache
from pathlib import Path
from typing import Any, Final

from fieldnav.core.errors import FieldnavError

FOXGLOVE_SCHEMAS: Final = (
    "foxglove.LocationFix",
    "foxglove.LaserScan",
    "foxglove.Log",
    "foxglove.GeoJSON",
    "foxglove.Grid",
    "foxglove.FrameTransform",
    "foxglove.PoseInFrame",
)
FIELDNAV_SCHEMAS: Final = (
    "fieldnav.ImuSample",
    "fieldnav.MotorStatus",
    "fieldnav.DriveCommand",
    "fieldnav.SegmentCost",
    "fieldnav.Wave",
    "fieldnav.EProp",
    "fieldnav.TrialStart",
    "fieldnav.TrialEnd",
    "fieldnav.RawBytes",
    "fieldnav.Weights",
    "fieldnav.GnssTime",
    "fieldnav.SessionTrials",
)
# ROS-named JSON schemas (written for fieldnav, fields as in ROS 2 common_interfaces): viewers
# honour a ROS LaserScan's range limits, Foxglove's own LaserScan has none (see LASER_SCAN).
ROS_SCHEMAS: Final = ("sensor_msgs/msg/LaserScan",)
SCHEMA_NAMES: Final = FOXGLOVE_SCHEMAS + FIELDNAV_SCHEMAS + ROS_SCHEMAS

# `/lidar/scan`: the LMS111 reports "no echo" as a range of 0.0 (42.8% of the logged beams).
# foxglove.LaserScan has no range limits, so Foxglove draws each such beam as a point at the
# sensor, and JSON cannot carry the +inf of REP 117. A ROS LaserScan has range_min/range_max,
# which Foxglove's and Lichtblick's 3D panels apply (a beam outside them gets point size 0), so
# the scan is logged in that shape with the sensor's values unchanged and range_min above 0.0.
LASER_SCAN: Final = "sensor_msgs/msg/LaserScan"
# One count of the LMS111's millimetre ranges: the smallest echo it can report.
SCAN_RANGE_MIN_M: Final = 0.001
# Above anything an LMS111 reports (20 m specified; 16-bit mm counts top out at 65.5 m).
SCAN_RANGE_MAX_M: Final = 100.0

# Next to the package's modules, installed as package data (`schemas/*.json` in pyproject); a path
# relative to this file works for editable and wheel installs alike, even where `fieldnav` resolves
# as a namespace package (importlib.resources.files() then fails on Python 3.11).
SCHEMA_DIR: Final = Path(__file__).resolve().parent.parent / "schemas"

MESSAGE_ENCODING: Final = "json"
SCHEMA_ENCODING: Final = "jsonschema"


class Topic:
    """The topics a trial log uses, with the schema each carries (see `TOPIC_SCHEMAS`)."""

    GNSS_FIX: Final = "/gnss/fix"
    GNSS_TIME: Final = "/gnss/time"
    LIDAR_SCAN: Final = "/lidar/scan"
    IMU: Final = "/imu"
    MOTOR_STATUS: Final = "/motors/status"
    DRIVE_COMMAND: Final = "/drive/command"
    LOG: Final = "/log"
    PATH: Final = "/trial/path"
    WAYPOINTS: Final = "/trial/waypoints"
    TF: Final = "/tf"
    POSE: Final = "/robot/pose"
    SEGMENT_COST: Final = "/trial/segment_cost"
    WAVE: Final = "/trial/wave"
    EPROP: Final = "/trial/eprop"
    TRIAL_START: Final = "/trial/start"
    TRIAL_END: Final = "/trial/end"
    WEIGHTS: Final = "/trial/weights"
    # Session-level channels of the live view (not in trial logs).
    SESSION_TRIALS: Final = "/session/trials"

    @staticmethod
    def session_weights(name: str) -> str:
        """The live view's grid of one map's weights after the latest trial."""
        return f"/session/weights/{name}"

    @staticmethod
    def costmap(name: str) -> str:
        """One `foxglove.Grid` topic per cost map."""
        return f"/costmap/{name}"

    @staticmethod
    def raw(device: str) -> str:
        """One `fieldnav.RawBytes` topic per device."""
        return f"/raw/{device}"


TOPIC_SCHEMAS: Final[dict[str, str]] = {
    Topic.GNSS_FIX: "foxglove.LocationFix",
    Topic.GNSS_TIME: "fieldnav.GnssTime",
    Topic.LIDAR_SCAN: LASER_SCAN,
    Topic.IMU: "fieldnav.ImuSample",
    Topic.MOTOR_STATUS: "fieldnav.MotorStatus",
    Topic.DRIVE_COMMAND: "fieldnav.DriveCommand",
    Topic.LOG: "foxglove.Log",
    Topic.PATH: "foxglove.GeoJSON",
    Topic.WAYPOINTS: "foxglove.GeoJSON",
    Topic.TF: "foxglove.FrameTransform",
    Topic.POSE: "foxglove.PoseInFrame",
    Topic.SEGMENT_COST: "fieldnav.SegmentCost",
    Topic.WAVE: "fieldnav.Wave",
    Topic.EPROP: "fieldnav.EProp",
    Topic.TRIAL_START: "fieldnav.TrialStart",
    Topic.TRIAL_END: "fieldnav.TrialEnd",
    Topic.WEIGHTS: "fieldnav.Weights",
}


def require_schema_name(schema_name: str) -> None:
    """Fail early, naming the valid schemas, rather than writing a channel nobody can decode."""
    if schema_name not in SCHEMA_NAMES:
        raise FieldnavError(
            f"Unknown log schema {schema_name!r}: use one of {', '.join(SCHEMA_NAMES)}."
        )


@cache
def schema_bytes(schema_name: str) -> bytes:
    """The schema file's exact bytes, as embedded in the MCAP Schema record."""
    require_schema_name(schema_name)
    # ROS names have slashes; their files use dots (flat package data).
    file_name = schema_name.replace("/", ".") + ".json"
    path = SCHEMA_DIR / file_name
    try:
        return path.read_bytes()
    except OSError as exc:
        raise FieldnavError(
            f"Schema file fieldnav/schemas/{file_name} is missing from the installed "
            f"package ({exc.strerror}); reinstall fieldnav."
        ) from exc


@cache
def load_schema(schema_name: str) -> dict[str, Any]:
    """The parsed schema (cached; treat as read-only)."""
    parsed: dict[str, Any] = json.loads(schema_bytes(schema_name))
    return parsed


@cache
def _validator(schema_name: str) -> Any:
    # jsonschema is a test extra, not a runtime dependency: import it only when validating.
    jsonschema: Any = importlib.import_module("jsonschema")
    schema = load_schema(schema_name)
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def validate_message(schema_name: str, message: Any) -> None:
    """Check `message` against the vendored schema; FieldnavError names the first violation."""
    require_schema_name(schema_name)
    validator = _validator(schema_name)
    errors = sorted(validator.iter_errors(message), key=lambda e: list(e.absolute_path))
    if errors:
        err = errors[0]
        where = "/".join(str(p) for p in err.absolute_path) or "(root)"
        raise FieldnavError(f"Message does not match {schema_name} at {where}: {err.message}.")
