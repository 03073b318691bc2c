"""`fieldnav export ros2`: rosbags reads every exported message back, with the types defined in
the bag alone, and the right stamps and values."""

from __future__ import annotations

import base64
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fieldnav.log import read_trial_log
from fieldnav.log.ros2 import G, occupancy

from .conftest import run_cli

EXPECTED_TYPES = {
    "/gnss/fix": "sensor_msgs/msg/NavSatFix",
    "/lidar/scan": "sensor_msgs/msg/LaserScan",
    "/imu": "sensor_msgs/msg/Imu",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/robot/pose": "geometry_msgs/msg/PoseStamped",
    "/costmap/current": "nav_msgs/msg/OccupancyGrid",
    "/costmap/obstacle": "nav_msgs/msg/OccupancyGrid",
    "/drive/command": "geometry_msgs/msg/Twist",
    "/log": "rcl_interfaces/msg/Log",
    "/motors/status": "fieldnav/msg/MotorStatus",
    "/raw/lidar": "fieldnav/msg/RawBytes",
    "/trial/segment_cost": "fieldnav/msg/SegmentCost",
    "/trial/wave": "fieldnav/msg/Wave",
    "/trial/eprop": "fieldnav/msg/EProp",
    "/trial/weights": "fieldnav/msg/Weights",
    "/trial/start": "fieldnav/msg/TrialStart",
    "/trial/end": "fieldnav/msg/TrialEnd",
    "/trial/path": "fieldnav/msg/GeoJson",
}


def stamp_ns(t: Any) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def json_ns(t: dict[str, int]) -> int:
    return int(t["sec"]) * 1_000_000_000 + int(t["nsec"])


def cell(c: Any) -> list[int]:
    return [int(c.row), int(c.col)]


def check(topic: str, schema: str, j: dict[str, Any], r: Any) -> None:
    """One exported ROS message against the logged JSON it came from."""
    if schema == "foxglove.LocationFix":
        assert stamp_ns(r.header.stamp) == json_ns(j["timestamp"])
        assert (r.latitude, r.longitude, r.altitude) == (j["latitude"], j["longitude"], j["altitude"])
        assert r.position_covariance.tolist() == j["position_covariance"]
        assert r.status.status == (0 if j["position_covariance_type"] > 0 else -1)
    elif schema == "sensor_msgs/msg/LaserScan":
        assert stamp_ns(r.header.stamp) == json_ns(j["header"]["stamp"])
        assert r.header.frame_id == j["header"]["frame_id"]
        assert (r.angle_min, r.angle_max) == (np.float32(j["angle_min"]), np.float32(j["angle_max"]))
        logged = np.asarray([math.nan if v is None else v for v in j["ranges"]], dtype=np.float32)
        assert np.array_equal(np.isposinf(r.ranges), logged == 0.0)  # REP 117: no echo is +inf
        echo = logged != 0.0
        np.testing.assert_array_equal(r.ranges[echo], logged[echo])
        assert r.range_min == np.float32(j["range_min"])
    elif schema == "fieldnav.ImuSample":
        a, w = j["linear_acceleration_g"], j["angular_velocity_rad_s"]
        assert stamp_ns(r.header.stamp) == json_ns(j["timestamp"])
        assert r.linear_acceleration.z == a["z"] * G and r.angular_velocity.x == w["x"]
        assert r.orientation_covariance[0] == (-1.0 if "orientation" not in j else 0.0)
    elif schema == "foxglove.FrameTransform":
        (tf,) = r.transforms
        assert (tf.header.frame_id, tf.child_frame_id) == (j["parent_frame_id"], j["child_frame_id"])
        assert tf.transform.translation.x == j["translation"]["x"]
        assert tf.transform.rotation.w == j["rotation"]["w"]
    elif schema == "foxglove.PoseInFrame":
        assert r.pose.position.y == j["pose"]["position"]["y"]
    elif schema == "foxglove.Grid":
        values = np.frombuffer(base64.b64decode(j["data"]), dtype="<f4")
        assert r.info.width == j["column_count"] and r.info.width * r.info.height == values.size
        assert r.info.resolution == np.float32(j["cell_size"]["x"])
        np.testing.assert_array_equal(r.data, occupancy(values))
        assert r.data.min() >= -1 and r.data.max() <= 100
    elif schema == "fieldnav.DriveCommand":
        assert (r.linear.x, r.angular.z) == (j["linear_m_s"], j["angular_rad_s"])
    elif schema == "foxglove.Log":
        assert r.msg == j["message"] and r.level == 10 * j["level"]
        assert stamp_ns(r.stamp) == json_ns(j["timestamp"])
    elif schema == "fieldnav.MotorStatus":
        assert (r.left_current_a, r.right_current_a) == (j["left_current_a"], j["right_current_a"])
    elif schema == "fieldnav.GnssTime":
        assert r.date == (j["date"] or "") and r.date_trusted == j["date_trusted"]
        assert r.utc_ns == (-1 if j["utc_ns"] is None else j["utc_ns"])
    elif schema == "fieldnav.RawBytes":
        assert r.data.tobytes() == base64.b64decode(j["data"]) and r.device == j["device"]
    elif schema == "fieldnav.SegmentCost":
        assert dict(zip(r.cost_maps, r.costs.tolist(), strict=True)) == j["costs"]
        assert dict(zip(r.missing_maps, r.missing_reasons, strict=True)) == j["missing"]
        assert cell(r.cell) == j["cell"] and r.end_time_ns == j["end_time_ns"]
    elif schema == "fieldnav.Wave":
        assert r.spike_times.tolist() == [-1 if v is None else v for v in j["spike_times"]]
        assert r.eligibility.tolist() == j["eligibility"]
        assert [cell(c) for c in r.path] == j["path"]
    elif schema == "fieldnav.EProp":
        assert [(c.source, c.target, c.before, c.after) for c in r.changes] == [
            (c["source"], c["target"], c["before"], c["after"]) for c in j["changes"]]
    elif schema == "fieldnav.Weights":
        assert [[int(a), int(b)] for a, b in zip(r.edge_source, r.edge_target, strict=True)] == j["edges"]
        assert [(m.name, m.values.tolist()) for m in r.maps] == [
            (m["name"], m["values"]) for m in j["maps"]]
    elif schema == "fieldnav.TrialStart":
        assert json.loads(r.parameters_json) == j["parameters"]
        assert json.loads(r.rng_state_json) == j["rng_state"]
        assert cell(r.goal) == j["goal"] and r.seed == j["seed"]
    elif schema == "fieldnav.TrialEnd":
        assert r.status == j["status"] and [cell(c) for c in r.reached] == j["reached"]
    elif schema == "foxglove.GeoJSON":
        assert r.geojson == j["geojson"]
    else:
        raise AssertionError(f"unexpected schema {schema} on {topic}")


def test_every_exported_message_reads_back_with_types_from_the_bag_alone(
    sim_session: Path, tmp_path: Path
) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    out = tmp_path / "bags"
    r = run_cli("export", "ros2", str(sim_session), "--out", str(out), "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert [Path(b["bag"]).name for b in summary["bags"]] == ["trial-0001", "trial-0002",
                                                             "trial-0003"]
    assert all(not b["skipped"] for b in summary["bags"])
    bag = out / "trial-0002"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    log = list(read_trial_log(sim_session / "trial-0002.mcap"))
    with Reader(bag) as reader:
        # a reader that knows no types but the bag's own definitions (plus ROS's builtins)
        store = get_typestore(Stores.EMPTY)
        types: dict[str, Any] = {}
        for conn in reader.connections:
            assert conn.msgdef.format.name == "MSG" and conn.ext.serialization_format == "cdr"
            types.update(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        store.register(types)
        got = {c.topic: c.msgtype for c in reader.connections}
        for topic, msgtype in EXPECTED_TYPES.items():
            assert got.get(topic) == msgtype, topic
        back = [(c.topic, t, store.deserialize_cdr(data, c.msgtype))
                for c, t, data in reader.messages()]
    assert len(back) == len(log) == meta["message_count"]
    by_topic: dict[str, list[tuple[int, Any]]] = {}
    for topic, t, msg in back:
        by_topic.setdefault(topic, []).append((t, msg))
    seen: set[str] = set()
    for topic in {m.topic for m in log}:
        logged = [m for m in log if m.topic == topic]
        exported = by_topic[topic]
        assert len(exported) == len(logged), topic
        for m, (t, msg) in zip(logged, exported, strict=True):
            assert t == m.log_time_ns  # the bag's time is the log time
            check(topic, m.schema_name, m.message, msg)
            seen.add(m.schema_name)
    assert len(seen) == 18  # every schema a trial log holds


def test_export_refuses_to_overwrite_and_names_bad_sources(sim_session: Path, tmp_path: Path) -> None:
    out = tmp_path / "bags"
    (out / "trial-0003").mkdir(parents=True)
    r = run_cli("export", "ros2", str(sim_session), "--out", str(out))
    assert r.returncode != 0 and "trial-0003: already exists; bags are never overwritten" in r.stderr
    assert not (out / "trial-0001").exists()  # nothing written before refusing
    assert "Traceback" not in r.stderr
    r = run_cli("export", "ros2", str(tmp_path / "nope"), "--out", str(out))
    assert r.returncode != 0 and "nope: no such file or directory" in r.stderr



def test_an_interrupted_export_leaves_no_half_bag(sim_session: Path, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C mid-bag left a 43-byte .mcap without metadata.yaml, and the next export refused
    it as an existing bag."""
    from rosbags.rosbag2 import Writer

    from fieldnav.log.ros2 import export_log

    real, calls = Writer.write, [0]

    def interrupted(self: Any, *args: Any) -> None:
        calls[0] += 1
        if calls[0] == 50:
            raise KeyboardInterrupt
        real(self, *args)

    monkeypatch.setattr(Writer, "write", interrupted)
    bag = tmp_path / "bags" / "trial-0001"
    bag.parent.mkdir()
    with pytest.raises(KeyboardInterrupt):
        export_log(sim_session / "trial-0001.mcap", bag)
    assert not bag.exists() and list(bag.parent.iterdir()) == []
    monkeypatch.undo()
    assert export_log(sim_session / "trial-0001.mcap", bag).messages  # the re-run goes through


def test_export_refuses_an_empty_log_and_two_logs_of_one_bag_name(sim_session: Path,
                                                                   tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    r = run_cli("export", "ros2", str(empty), "--out", str(tmp_path / "b1"), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    (bag,) = json.loads(r.stdout)["bags"]
    assert bag["bag"] is None and "holds no messages to export" in bag["error"]
    assert not (tmp_path / "b1").exists()  # no bag made: the --out it made is not left empty
    (tmp_path / "mine").mkdir()
    r = run_cli("export", "ros2", str(empty), "--out", str(tmp_path / "mine"))
    assert r.returncode == 1 and (tmp_path / "mine").is_dir()  # the user's own is kept
    other = tmp_path / "other"
    shutil.copytree(sim_session, other)
    log = sim_session / "trial-0001.mcap"
    for sources in ([log, log], [log, other / "trial-0001.mcap"]):
        out = tmp_path / f"b{len(str(sources))}"
        r = run_cli("export", "ros2", *map(str, sources), "--out", str(out))
        assert r.returncode != 0 and "Traceback" not in r.stderr
        assert "would both be exported as" in " ".join(r.stderr.split()), r.stderr
        assert not out.exists()  # refused before anything is written


def test_one_unreadable_log_does_not_stop_the_others(sim_session: Path, tmp_path: Path) -> None:
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    (copy / "trial-0002.mcap").write_bytes(b"not a log at all" * 64)
    out = tmp_path / "bags"
    r = run_cli("export", "ros2", str(copy), "--out", str(out), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    bags = json.loads(r.stdout)["bags"]
    assert [b["bag"] is None for b in bags] == [False, True, False]
    assert "trial-0002.mcap: is not an MCAP file" in bags[1]["error"]
    assert sorted(p.name for p in out.iterdir()) == ["trial-0001", "trial-0003"]
    assert "1 of 3 trial logs made no bag (the others were exported)" in r.stderr
    # one log alone: its failure once, not again with "the others were exported"
    one = copy / "trial-0002.mcap"
    r = run_cli("export", "ros2", str(one), "--out", str(tmp_path / "one"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.count("is not an MCAP file") == 1 and "others" not in r.stderr, r.stderr
    # every log failing: no "others" that were exported
    for name in ("trial-0001.mcap", "trial-0003.mcap"):
        (copy / name).write_bytes(b"not a log at all" * 64)
    r = run_cli("export", "ros2", str(copy), "--out", str(tmp_path / "none"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "3 of 3 trial logs made no bag; first: " in r.stderr and "others" not in r.stderr


def test_occupancy_scale() -> None:
    assert occupancy([1.0, 3.0, 2.0, math.nan]).tolist() == [0, 100, 50, -1]
    assert occupancy([1.0, 1.0]).tolist() == [0, 0]
    with pytest.raises(AssertionError):
        np.testing.assert_array_equal(occupancy([1.0, 5.0]), [0, 99])


def test_a_damaged_log_is_exported_as_far_as_it_reads_and_said_to_be_damaged(
        sim_session: Path, tmp_path: Path) -> None:
    """A log with one flipped byte inside a chunk was said to be "truncated" (the file was
    whole); the note now says what the reader found."""
    log = tmp_path / "trial-0001.mcap"
    raw = bytearray((sim_session / "trial-0001.mcap").read_bytes())
    raw[len(raw) // 5] ^= 0xFF
    log.write_bytes(bytes(raw))
    r = run_cli("export", "ros2", str(log), "--out", str(tmp_path / "bags"), "--json",
                timeout=600)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    note = json.loads(r.stdout)["bags"][0]["note"]
    assert note.startswith("trial-0001.mcap: not whole, exported the ") and "damaged" in note, note
    assert "truncated" not in note
