"""Per-trial MCAP logs: writer (durable `.partial`, renamed on close), salvaging reader, schemas."""

from fieldnav.log.reader import LogMessage, TrialLog, read_trial_log
from fieldnav.log.schemas import (
    FIELDNAV_SCHEMAS,
    FOXGLOVE_SCHEMAS,
    SCHEMA_NAMES,
    TOPIC_SCHEMAS,
    Topic,
    load_schema,
    schema_bytes,
    validate_message,
)
from fieldnav.log.writer import (
    TrialLogWriter,
    line_string_geojson,
    partial_path,
    points_geojson,
    quaternion_from_yaw,
    to_time,
)

__all__ = [
    "FIELDNAV_SCHEMAS",
    "FOXGLOVE_SCHEMAS",
    "SCHEMA_NAMES",
    "TOPIC_SCHEMAS",
    "LogMessage",
    "Topic",
    "TrialLog",
    "TrialLogWriter",
    "line_string_geojson",
    "load_schema",
    "partial_path",
    "points_geojson",
    "quaternion_from_yaw",
    "read_trial_log",
    "schema_bytes",
    "to_time",
    "validate_message",
]
