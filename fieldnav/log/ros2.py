"""Export trial logs to rosbag2 (MCAP storage, CDR) with `rosbags`, for ROS 2 tools and labs.

fieldnav's logs are JSON with JSON schemas (Foxglove's where one fits); rosbag2 wants CDR with
ROS message types. Each topic is converted to the standard type a ROS user expects, and
fieldnav's own messages to custom `fieldnav/msg/*` types (`FIELDNAV_MSGS`) whose definitions
`rosbags` writes into the bag, so any reader of the bag can decode them without fieldnav:

    /gnss/fix            sensor_msgs/msg/NavSatFix      status FIX if a covariance is known
    /lidar/scan          sensor_msgs/msg/LaserScan      no echo (0.0) -> +inf (REP 117)
    /imu                 sensor_msgs/msg/Imu            g -> m/s^2; orientation unknown (cov[0] = -1)
    /tf                  tf2_msgs/msg/TFMessage
    /robot/pose          geometry_msgs/msg/PoseStamped
    /costmap/<map>       nav_msgs/msg/OccupancyGrid     0 = weight 1 .. 100 = the grid's largest
    /drive/command       geometry_msgs/msg/Twist
    /log                 rcl_interfaces/msg/Log
    everything fieldnav  fieldnav/msg/<Schema>          (TrialStart, Wave, EProp, ...)

One bag per trial log (the simulator restarts its clock every trial, so trials would overlap
in one bag); the bag's message times are the log times.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import shutil
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from fieldnav.core.errors import FieldnavError
from fieldnav.log.reader import read_trial_log, scan_fields
from fieldnav.log.writer import PARTIAL_SUFFIX

G: Final = 9.80665  # m/s^2 per g (the IMU reports g)

# Custom message types, ROS 2 .msg syntax. Conventions: a cell is Cell (row, col); "none" is
# -1 for integers, "" for strings, NaN for floats; a free-form mapping is JSON text (`*_json`).
FIELDNAV_MSGS: Final[dict[str, str]] = {
    "fieldnav/msg/Cell": "int32 row\nint32 col\n",
    "fieldnav/msg/MotorStatus": (
        "builtin_interfaces/Time stamp\n"
        "float64 left_current_a\nfloat64 right_current_a\n"
        "float64 left_speed_rpm\nfloat64 right_speed_rpm\n"
        "float64 left_voltage_v\nfloat64 right_voltage_v\n"
        "float64 left_temperature_c\nfloat64 right_temperature_c\n"
        "string[] faults\n"
    ),
    "fieldnav/msg/DriveCommand": (
        "builtin_interfaces/Time stamp\n"
        "float64 linear_m_s\nfloat64 angular_rad_s\n"
        "float64 left_wheel_rad_s\nfloat64 right_wheel_rad_s\n"
        "string source\n"
    ),
    "fieldnav/msg/GnssTime": (
        "builtin_interfaces/Time stamp\n"
        "float64 utc_of_day_s\nstring date\nbool date_trusted\nint64 utc_ns\n"
    ),
    "fieldnav/msg/RawBytes": (
        "string device\nstring direction\nuint8[] data\nint64 can_id\nbool can_extended\n"
    ),
    "fieldnav/msg/SegmentCost": (
        "int32 trial\nint32 index\nfieldnav/Cell from_cell\nfieldnav/Cell cell\n"
        "int64 start_time_ns\nint64 end_time_ns\n"
        "string[] cost_maps\nfloat64[] costs\n"
        "string[] missing_maps\nstring[] missing_reasons\n"
        "int32 motor_samples\nint32 scans\nfloat64 mean_current_a\nfloat64 obstacle_fraction\n"
    ),
    "fieldnav/msg/Wave": (
        "int32 trial\nstring cost_map\nint32 rows\nint32 cols\n"
        "fieldnav/Cell start\nfieldnav/Cell goal\nint64 goal_time\nfloat64 tau\n"
        "int64[] spike_times\nfloat64[] eligibility\nfieldnav/Cell[] path\n"
    ),
    "fieldnav/msg/EdgeChange": (
        "int32 source\nint32 target\nfloat64 before\nfloat64 after\nfloat64 eligibility\n"
        "float64 cost\n"
    ),
    "fieldnav/msg/EProp": (
        "int32 trial\nstring cost_map\nfloat64 delta\nstring eligibility_mode\n"
        "fieldnav/EdgeChange[] changes\n"
    ),
    "fieldnav/msg/WeightMap": "string name\nfloat64[] values\n",
    "fieldnav/msg/Weights": (
        "int32 trial\nstring hash\nint32 rows\nint32 cols\n"
        "int32[] edge_source\nint32[] edge_target\nfieldnav/WeightMap[] maps\n"
    ),
    "fieldnav/msg/TrialStart": (
        "int32 trial\nstring session\nstring parameters_json\nstring weights_hash\n"
        "string previous_checkpoint\nfieldnav/Cell start\nfieldnav/Cell goal\nstring cost_map\n"
        "string rng_state_json\nint64 seed\nstring software_version\n"
    ),
    "fieldnav/msg/TrialEnd": (
        "int32 trial\nstring status\nstring reason\nfieldnav/Cell[] reached\n"
        "fieldnav/Cell end_cell\n"
    ),
    "fieldnav/msg/GeoJson": "string geojson\n",
}

# foxglove.Log levels (1 DEBUG .. 5 FATAL) to rcl_interfaces/msg/Log's (10 .. 50).
_LOG_LEVEL: Final = {0: 0, 1: 10, 2: 20, 3: 30, 4: 40, 5: 50}


def typestore() -> Any:
    """ROS 2 Humble's standard types plus fieldnav's."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in FIELDNAV_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@dataclass
class BagResult:
    """One exported bag: where, how many messages per ROS type, what was left out and why."""

    log: Path
    bag: Path
    messages: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)
    note: str = ""
    error: str = ""  # why this log made no bag (the others are still exported)


class _Convert:
    """Log message (JSON) -> ROS message object, one method per schema."""

    def __init__(self, store: Any) -> None:
        self.store = store
        self.T = store.types

    def _time(self, ts: Mapping[str, Any]) -> Any:
        return self.T["builtin_interfaces/msg/Time"](sec=int(ts["sec"]), nanosec=int(ts["nsec"]))

    def _header(self, ts: Mapping[str, Any], frame_id: str) -> Any:
        return self.T["std_msgs/msg/Header"](stamp=self._time(ts), frame_id=frame_id)

    def _vec(self, v: Mapping[str, Any]) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=_f(v["x"]), y=_f(v["y"]), z=_f(v["z"]))

    def _quat(self, q: Mapping[str, Any]) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=_f(q["x"]), y=_f(q["y"]), z=_f(q["z"]),
                                                      w=_f(q["w"]))

    def _pose(self, p: Mapping[str, Any]) -> Any:
        pos = p["position"]
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=_f(pos["x"]), y=_f(pos["y"]),
                                                       z=_f(pos["z"])),
            orientation=self._quat(p["orientation"]))

    def _cell(self, rc: Any) -> Any:
        r, c = (-1, -1) if not rc else (int(rc[0]), int(rc[1]))
        return self.T["fieldnav/msg/Cell"](row=r, col=c)

    # -- standard types --------------------------------------------------------------------------

    def location_fix(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        T = self.T
        ctype = int(m.get("position_covariance_type", 0))
        status = T["sensor_msgs/msg/NavSatStatus"](
            status=0 if ctype > 0 else -1, service=1)  # STATUS_FIX / STATUS_NO_FIX, SERVICE_GPS
        return "sensor_msgs/msg/NavSatFix", T["sensor_msgs/msg/NavSatFix"](
            header=self._header(m["timestamp"], m.get("frame_id", "")), status=status,
            latitude=_f(m["latitude"]), longitude=_f(m["longitude"]), altitude=_f(m["altitude"]),
            position_covariance=np.asarray(m["position_covariance"], dtype=np.float64),
            position_covariance_type=ctype)

    def laser_scan(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        stamp_ns, ranges, a0, a1 = scan_fields(m)
        r = np.asarray([math.nan if v is None else v for v in ranges], dtype=np.float32)
        r[r == 0.0] = np.inf  # REP 117: no return within the sensor's range is +inf
        n = r.size
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        frame_id = m["header"]["frame_id"] if "header" in m else m.get("frame_id", "")
        return "sensor_msgs/msg/LaserScan", self.T["sensor_msgs/msg/LaserScan"](
            header=self._header({"sec": sec, "nsec": nsec}, frame_id),
            angle_min=a0, angle_max=a1, angle_increment=(a1 - a0) / (n - 1) if n > 1 else 0.0,
            time_increment=_f(m.get("time_increment", 0.0)), scan_time=_f(m.get("scan_time", 0.0)),
            range_min=_f(m.get("range_min", 0.0)), range_max=_f(m.get("range_max", math.inf)),
            ranges=r, intensities=np.asarray(m.get("intensities", []), dtype=np.float32))

    def imu(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        T = self.T
        a, w = m["linear_acceleration_g"], m["angular_velocity_rad_s"]
        q = m.get("orientation")
        ocov = np.zeros(9)
        if q is None:
            ocov[0] = -1.0  # REP 145: orientation not estimated
            q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        return "sensor_msgs/msg/Imu", T["sensor_msgs/msg/Imu"](
            header=self._header(m["timestamp"], m.get("frame_id", "")),
            orientation=self._quat(q), orientation_covariance=ocov,
            angular_velocity=self._vec(w), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=T["geometry_msgs/msg/Vector3"](
                x=_f(a["x"]) * G, y=_f(a["y"]) * G, z=_f(a["z"]) * G),
            linear_acceleration_covariance=np.zeros(9))

    def frame_transform(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        T = self.T
        tf = T["geometry_msgs/msg/TransformStamped"](
            header=self._header(m["timestamp"], m["parent_frame_id"]),
            child_frame_id=m["child_frame_id"],
            transform=T["geometry_msgs/msg/Transform"](translation=self._vec(m["translation"]),
                                                       rotation=self._quat(m["rotation"])))
        return "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[tf])

    def pose_in_frame(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "geometry_msgs/msg/PoseStamped", self.T["geometry_msgs/msg/PoseStamped"](
            header=self._header(m["timestamp"], m["frame_id"]), pose=self._pose(m["pose"]))

    def grid(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        T = self.T
        cols = int(m["column_count"])
        fields = m["fields"]
        if int(m["cell_stride"]) != 4 or len(fields) != 1 or int(fields[0]["type"]) != 7:
            raise ValueError("only single-field float32 grids (as fieldnav writes) convert")
        values = np.frombuffer(base64.b64decode(m["data"]), dtype="<f4").astype(np.float64)
        rows = values.size // cols if cols else 0
        return "nav_msgs/msg/OccupancyGrid", T["nav_msgs/msg/OccupancyGrid"](
            header=self._header(m["timestamp"], m["frame_id"]),
            info=T["nav_msgs/msg/MapMetaData"](
                map_load_time=self._time(m["timestamp"]), resolution=_f(m["cell_size"]["x"]),
                width=cols, height=rows, origin=self._pose(m["pose"])),
            data=occupancy(values))

    def drive_command(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        T = self.T
        return "geometry_msgs/msg/Twist", T["geometry_msgs/msg/Twist"](
            linear=T["geometry_msgs/msg/Vector3"](x=_f(m["linear_m_s"]), y=0.0, z=0.0),
            angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=_f(m["angular_rad_s"])))

    def log(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "rcl_interfaces/msg/Log", self.T["rcl_interfaces/msg/Log"](
            stamp=self._time(m["timestamp"]), level=_LOG_LEVEL.get(int(m["level"]), 0),
            name=m.get("name", ""), msg=m["message"], file=m.get("file", ""), function="",
            line=int(m.get("line", 0)))

    # -- fieldnav types --------------------------------------------------------------------------

    def motor_status(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        keys = ("left_current_a", "right_current_a", "left_speed_rpm", "right_speed_rpm",
                "left_voltage_v", "right_voltage_v", "left_temperature_c", "right_temperature_c")
        return "fieldnav/msg/MotorStatus", self.T["fieldnav/msg/MotorStatus"](
            stamp=self._time(m["timestamp"]), **{k: _f(m.get(k, math.nan)) for k in keys},
            faults=[str(f) for f in m.get("faults", [])])

    def gnss_time(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        utc = m.get("utc_ns")
        return "fieldnav/msg/GnssTime", self.T["fieldnav/msg/GnssTime"](
            stamp=self._time(m["timestamp"]), utc_of_day_s=_f(
                m["utc_of_day_s"] if m.get("utc_of_day_s") is not None else math.nan),
            date=m.get("date") or "", date_trusted=bool(m.get("date_trusted")),
            utc_ns=-1 if utc is None else int(utc))

    def raw_bytes(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "fieldnav/msg/RawBytes", self.T["fieldnav/msg/RawBytes"](
            device=m["device"], direction=m["direction"],
            data=np.frombuffer(base64.b64decode(m["data"]), dtype=np.uint8),
            can_id=int(m.get("can_id", -1)), can_extended=bool(m.get("can_extended", False)))

    def segment_cost(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        costs, missing = dict(m["costs"]), dict(m["missing"])
        return "fieldnav/msg/SegmentCost", self.T["fieldnav/msg/SegmentCost"](
            trial=int(m["trial"]), index=int(m["index"]), from_cell=self._cell(m["from_cell"]),
            cell=self._cell(m["cell"]), start_time_ns=int(m["start_time_ns"]),
            end_time_ns=int(m["end_time_ns"]), cost_maps=list(costs),
            costs=np.asarray([_f(v) for v in costs.values()], dtype=np.float64),
            missing_maps=list(missing), missing_reasons=[str(v) for v in missing.values()],
            motor_samples=int(m.get("motor_samples", -1)), scans=int(m.get("scans", -1)),
            mean_current_a=_f(m.get("mean_current_a", math.nan)),
            obstacle_fraction=_f(m.get("obstacle_fraction", math.nan)))

    def wave(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "fieldnav/msg/Wave", self.T["fieldnav/msg/Wave"](
            trial=int(m["trial"]), cost_map=m["cost_map"], rows=int(m["rows"]),
            cols=int(m["cols"]), start=self._cell(m["start"]), goal=self._cell(m["goal"]),
            goal_time=int(m["goal_time"]), tau=_f(m["tau"]),
            spike_times=np.asarray([-1 if v is None else int(v) for v in m["spike_times"]],
                                   dtype=np.int64),
            eligibility=np.asarray(m["eligibility"], dtype=np.float64),
            path=[self._cell(c) for c in m["path"]])

    def eprop(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        E = self.T["fieldnav/msg/EdgeChange"]
        return "fieldnav/msg/EProp", self.T["fieldnav/msg/EProp"](
            trial=int(m["trial"]), cost_map=m["cost_map"], delta=_f(m["delta"]),
            eligibility_mode=m["eligibility_mode"],
            changes=[E(source=int(c["source"]), target=int(c["target"]), before=_f(c["before"]),
                       after=_f(c["after"]), eligibility=_f(c["eligibility"]), cost=_f(c["cost"]))
                     for c in m["changes"]])

    def weights(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        W = self.T["fieldnav/msg/WeightMap"]
        edges = np.asarray(m["edges"], dtype=np.int32).reshape(-1, 2)
        return "fieldnav/msg/Weights", self.T["fieldnav/msg/Weights"](
            trial=int(m["trial"]), hash=m["hash"], rows=int(m["rows"]), cols=int(m["cols"]),
            edge_source=edges[:, 0].copy(), edge_target=edges[:, 1].copy(),
            maps=[W(name=x["name"], values=np.asarray(x["values"], dtype=np.float64))
                  for x in m["maps"]])

    def trial_start(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "fieldnav/msg/TrialStart", self.T["fieldnav/msg/TrialStart"](
            trial=int(m["trial"]), session=m["session"],
            parameters_json=_json(m["parameters"]), weights_hash=m["weights_hash"],
            previous_checkpoint=m.get("previous_checkpoint") or "", start=self._cell(m["start"]),
            goal=self._cell(m["goal"]), cost_map=m["cost_map"],
            rng_state_json=_json(m["rng_state"]), seed=int(m["seed"]),
            software_version=m["software_version"])

    def trial_end(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "fieldnav/msg/TrialEnd", self.T["fieldnav/msg/TrialEnd"](
            trial=int(m["trial"]), status=m["status"], reason=m["reason"],
            reached=[self._cell(c) for c in m.get("reached", [])],
            end_cell=self._cell(m.get("end_cell")))

    def geojson(self, m: Mapping[str, Any]) -> tuple[str, Any]:
        return "fieldnav/msg/GeoJson", self.T["fieldnav/msg/GeoJson"](geojson=m["geojson"])

    def by_schema(self) -> dict[str, Callable[[Mapping[str, Any]], tuple[str, Any]]]:
        return {
            "foxglove.LocationFix": self.location_fix,
            "sensor_msgs/msg/LaserScan": self.laser_scan,
            "foxglove.LaserScan": self.laser_scan,
            "fieldnav.ImuSample": self.imu,
            "foxglove.FrameTransform": self.frame_transform,
            "foxglove.PoseInFrame": self.pose_in_frame,
            "foxglove.Grid": self.grid,
            "fieldnav.DriveCommand": self.drive_command,
            "foxglove.Log": self.log,
            "foxglove.GeoJSON": self.geojson,
            "fieldnav.MotorStatus": self.motor_status,
            "fieldnav.GnssTime": self.gnss_time,
            "fieldnav.RawBytes": self.raw_bytes,
            "fieldnav.SegmentCost": self.segment_cost,
            "fieldnav.Wave": self.wave,
            "fieldnav.EProp": self.eprop,
            "fieldnav.Weights": self.weights,
            "fieldnav.TrialStart": self.trial_start,
            "fieldnav.TrialEnd": self.trial_end,
        }


def occupancy(values: Any) -> Any:
    """Mean weights -> OccupancyGrid cells: 0 at weight 1 (nothing learned), 100 at the grid's
    largest weight, -1 where there is none (excluded cells). For display; the exact float weights
    are in the bag's /trial/weights (fieldnav/msg/Weights)."""
    v = np.asarray(values, dtype=np.float64)
    out = np.full(v.shape, -1, dtype=np.int8)
    ok = np.isfinite(v)
    if ok.any():
        top = float(v[ok].max())
        span = top - 1.0 if top > 1.0 else 1.0
        out[ok] = np.clip(np.floor(100.0 * (v[ok] - 1.0) / span + 0.5), 0, 100).astype(np.int8)
    return out


def _f(v: Any) -> float:
    return math.nan if v is None else float(v)


def _json(v: Any) -> str:
    return json.dumps(v, separators=(",", ":"), sort_keys=True)


def log_paths(sources: Iterable[Path]) -> list[Path]:
    """The trial logs to export: a session directory's `trial-*.mcap` (and unfinished
    `.mcap.partial`), or the files given; one clear error for anything else."""
    out: list[Path] = []
    for src in sources:
        if src.is_dir():
            found = sorted([*src.glob("trial-*.mcap"), *src.glob("trial-*.mcap" + PARTIAL_SUFFIX)])
            if not found:
                raise FieldnavError(f"{src}: holds no trial logs (trial-*.mcap); give a session "
                                    "directory or its trial-NNNN.mcap logs")
            out.extend(found)
        elif src.is_file():
            out.append(src)
        else:
            raise FieldnavError(f"{src}: no such file or directory (give a session directory or "
                               "its trial-NNNN.mcap logs)")
    return out


def bag_name(log: Path) -> str:
    name = log.name
    for suffix in (PARTIAL_SUFFIX, ".mcap"):
        name = name.removesuffix(suffix)
    return name


def export_log(log: Path, bag: Path, store: Any | None = None) -> BagResult:
    """Write one trial log as a rosbag2 directory `bag` (MCAP storage, CDR, version 8)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError

    store = store or typestore()
    convert = _Convert(store).by_schema()
    trial = read_trial_log(log)
    result = BagResult(log, bag)
    if trial.messages_recovered == 0:  # an empty bag would pass for an exported trial
        raise FieldnavError(f"{log}: holds no messages to export ({trial.reason})")
    if not trial.complete:
        # cut short or damaged inside (the reason says which): "truncated" had been said of both
        result.note = (f"{log.name}: not whole, exported the {trial.messages_recovered} messages "
                       f"that could be read ({trial.reason})")
    if bag.exists():
        raise FieldnavError(f"{bag}: already exists; bags are never overwritten, choose another --out")
    writer = Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP)
    connections: dict[str, Any] = {}
    try:
        writer.open()
        for m in trial:
            fn = convert.get(m.schema_name)
            if fn is None:
                result.skipped[f"{m.topic} ({m.schema_name}: no ROS 2 mapping)"] += 1
                continue
            try:
                msgtype, msg = fn(m.message)
            except (KeyError, TypeError, ValueError) as exc:
                result.skipped[f"{m.topic} ({m.schema_name}: {exc})"] += 1
                continue
            conn = connections.get(m.topic)
            if conn is None:
                conn = writer.add_connection(m.topic, msgtype, typestore=store)
                connections[m.topic] = conn
            writer.write(conn, m.log_time_ns, store.serialize_cdr(msg, msgtype))
            result.messages[msgtype] += 1
    except BaseException as exc:  # a full disk, a bad write, Ctrl-C: never leave half a bag
        with contextlib.suppress(Exception):
            if writer.storage is not None:
                writer.close()
        shutil.rmtree(bag, ignore_errors=True)  # no half bag in the way of the next export
        if not isinstance(exc, WriterError | OSError):
            raise
        if isinstance(exc, OSError):
            raise FieldnavError(f"{bag}: the bag cannot be written ({exc.strerror or exc}); "
                                "check the disk") from exc
        raise FieldnavError(f"{bag}: the bag cannot be written ({exc})") from exc
    if writer.storage is not None:
        writer.close()
    return result


def export_ros2(sources: Iterable[Path], out: Path) -> list[BagResult]:
    """One bag per trial log under `out` (`out/trial-0001/`, ...)."""
    logs = log_paths(sources)
    if out.exists() and not out.is_dir():
        raise FieldnavError(f"--out {out}: is a file; give a directory for the bags")
    bags: dict[Path, Path] = {}  # bag -> log
    for log in logs:  # two logs, one bag name (the same log twice, or two sessions' trial-0001)
        bag = out / bag_name(log)
        if bag in bags:
            raise FieldnavError(f"{bags[bag]} and {log} would both be exported as {bag}; "
                                "export them into separate --out directories (or give a log once)")
        bags[bag] = log
    taken = [bag for bag in bags if bag.exists()]
    if taken:  # before writing anything, so a refused export leaves nothing half done
        raise FieldnavError(f"{taken[0]}: already exists; bags are never overwritten, choose "
                            "another --out")
    made = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    store = typestore()
    results = []
    try:
        for bag, log in bags.items():  # one unreadable log does not stop the others (as replay)
            try:
                results.append(export_log(log, bag, store))
            except FieldnavError as exc:
                results.append(BagResult(log, bag, error=str(exc)))
    finally:
        if made:  # an export that made no bag leaves no --out directory it made behind
            with contextlib.suppress(OSError):
                out.rmdir()  # only if empty
    return results
