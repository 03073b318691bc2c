"""CPU cost of the trial-log writer at the robot's real device rates, as a fraction of one core.

Simulates `--seconds` of a trial: LiDAR 50 Hz (foxglove.LaserScan, 541 ranges, plus the ~2.2 KB raw
CoLa telegram), IMU 100 Hz, GNSS 10 Hz, motor status 50 Hz, drive commands 10 Hz, each with its raw
device bytes, and times (process CPU) only the logging calls, with the message data made up
beforehand. Baselines in the same run: `json_only` (just encoding the same messages with the
standard library), `orjson_only` (with the writer's own encoder, orjson), `mcap_plain` (the
bare mcap writer with the standard library's JSON, no compression, no flush/fsync) and
`library_mcap_writer` (the same trial-log writer with the mcap library's own `Writer` in place
of `fieldnav.log.mcap_chunks`: the two files must be byte for byte the same, and are checked);
per message and for one LaserScan (`laser_scan_encode_us`; `orjson_array`: its ranges as the
float64 array the writer hands orjson, against `orjson_from_array_tolist`, the same array made a
list first as before; the same bytes, checked). The library's Writer
compresses at the trial log's zstd level here (`fieldnav.log.mcap_chunks.ZSTD_LEVEL`), so that
the files can be compared. `add_message_us`
times the MCAP message path alone, both writers on the same messages. `zstd_levels`: the
uncompressed chunks of a real simulated trial's log (`fieldnav explore --sim`, one trial)
compressed at zstd levels 1 and 3, least CPU of five, in ms per simulated second of the trial,
and the bytes each gives. The writers run `--repeats` times in turns (least CPU kept: this
host's speed drifts). Prints JSON.

    python benchmarks/log_writer.py [--seconds 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from fieldnav.log import Topic, TrialLogWriter, quaternion_from_yaw, read_trial_log
from fieldnav.log.mcap_chunks import ZSTD_LEVEL, ChunkedMcapWriter
from fieldnav.log.writer import encode_json

RATES_HZ = {"lidar": 50, "imu": 100, "gnss": 10, "motors": 50, "drive": 10}
TARGET_CORE_FRACTION = 0.15
NS = 1_000_000_000


class SimClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def schedule(seconds: float, seed: int = 1) -> list[tuple[int, str, Any]]:
    """Every device event of the simulated trial, in time order, with its payload made up."""
    rng = np.random.default_rng(seed)
    events: list[tuple[int, str, Any]] = []
    for device, hz in RATES_HZ.items():
        for k in range(int(seconds * hz)):
            t = k * NS // hz + {"lidar": 1, "imu": 2, "gnss": 3, "motors": 4, "drive": 5}[device]
            if device == "lidar":
                ranges = np.round(rng.uniform(0.05, 20.0, 541), 3)
                payload: Any = (ranges, rng.bytes(2200))
            elif device == "imu":
                payload = (rng.normal(size=9).round(6).tolist(), rng.bytes(64))
            elif device == "gnss":
                payload = (
                    33.64 + rng.normal() * 1e-5,
                    -117.84 + rng.normal() * 1e-5,
                    rng.bytes(76),
                )
            elif device == "motors":
                payload = (rng.uniform(0, 3, 4).round(3).tolist(), rng.bytes(2), rng.bytes(2))
            else:
                payload = (0.5, rng.uniform(-0.75, 0.75))
            events.append((t, device, payload))
    events.sort(key=lambda e: e[0])
    return events


def stamp(t: int) -> dict[str, int]:
    return {"sec": t // NS, "nsec": t % NS}


def messages_for(t: int, device: str, p: Any) -> list[tuple[str, str, dict[str, Any]]]:
    """The (topic, schema, message) list one event produces, as the robot layer will build it."""
    if device == "lidar":
        ranges, raw = p
        scan = {
            "timestamp": stamp(t),
            "frame_id": "lidar",
            "pose": {
                "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
            "start_angle": -0.7853981633974483,
            "end_angle": 3.9269908169872414,
            "ranges": ranges.tolist(),
            "intensities": [],
        }
        return [
            (Topic.LIDAR_SCAN, "foxglove.LaserScan", scan),
            (Topic.raw("lidar"), "fieldnav.RawBytes", _raw("lidar", raw)),
        ]
    if device == "imu":
        v, raw = p
        imu = {
            "timestamp": stamp(t),
            "frame_id": "imu",
            "linear_acceleration_g": {"x": v[0], "y": v[1], "z": v[2]},
            "angular_velocity_rad_s": {"x": v[3], "y": v[4], "z": v[5]},
            "euler_rad": {"roll": v[6], "pitch": v[7], "yaw": v[8]},
            "euler_source": "filter",
            "filter_valid": True,
        }
        return [
            (Topic.IMU, "fieldnav.ImuSample", imu),
            (Topic.raw("imu"), "fieldnav.RawBytes", _raw("imu", raw)),
        ]
    if device == "gnss":
        lat, lon, raw = p
        fix = {
            "timestamp": stamp(t),
            "frame_id": "gnss",
            "latitude": lat,
            "longitude": lon,
            "altitude": 15.0,
            "position_covariance": [1.44, 0.0, 0.0, 0.0, 1.44, 0.0, 0.0, 0.0, 4.0],
            "position_covariance_type": 2,
        }
        return [
            (Topic.GNSS_FIX, "foxglove.LocationFix", fix),
            (Topic.raw("gnss"), "fieldnav.RawBytes", _raw("gnss", raw)),
        ]
    if device == "motors":
        v, left, right = p
        status = {
            "timestamp": stamp(t),
            "left_current_a": v[0],
            "right_current_a": v[1],
            "left_speed_rpm": v[2],
            "right_speed_rpm": v[3],
        }
        return [
            (Topic.MOTOR_STATUS, "fieldnav.MotorStatus", status),
            (Topic.raw("motors"), "fieldnav.RawBytes", _raw("motors", left, 0x02021481)),
            (Topic.raw("motors"), "fieldnav.RawBytes", _raw("motors", right, 0x02021482)),
        ]
    lin, ang = p
    cmd = {"timestamp": stamp(t), "linear_m_s": lin, "angular_rad_s": ang, "source": "navigator"}
    return [(Topic.DRIVE_COMMAND, "fieldnav.DriveCommand", cmd)]


def _raw(device: str, data: bytes, can_id: int | None = None) -> dict[str, Any]:
    msg: dict[str, Any] = {
        "device": device,
        "direction": "rx",
        "data": base64.b64encode(data).decode("ascii"),
    }
    if can_id is not None:
        msg["can_id"] = can_id
        msg["can_extended"] = True
    return msg


def run_fieldnav(events: list[tuple[int, str, Any]], out: Path) -> dict[str, Any]:
    clock = SimClock()
    cpu = 0.0
    wall = 0.0
    n = 0
    w = TrialLogWriter(out, clock)
    for t, device, p in events:
        clock.t = t / NS
        c0, w0 = time.process_time(), time.perf_counter()
        if device == "lidar":  # the typed helpers, as the robot layer would call them
            ranges, raw = p
            w.laser_scan(ranges, -0.7853981633974483, 3.9269908169872414, log_time_ns=t)
            w.raw_bytes("lidar", raw, log_time_ns=t)
            n += 2
        elif device == "gnss":
            lat, lon, raw = p
            w.location_fix(
                lat,
                lon,
                15.0,
                position_covariance=[1.44, 0, 0, 0, 1.44, 0, 0, 0, 4.0],
                position_covariance_type=2,
                log_time_ns=t,
            )
            w.raw_bytes("gnss", raw, log_time_ns=t)
            n += 2
        else:
            for topic, schema, msg in messages_for(t, device, p):
                w.write(topic, schema, msg, t)
                n += 1
        cpu += time.process_time() - c0
        wall += time.perf_counter() - w0
    c0, w0 = time.process_time(), time.perf_counter()
    w.pose_in_frame("site", (0.0, 0.0, 0.0), quaternion_from_yaw(0.0), log_time_ns=events[-1][0])
    w.close()
    cpu += time.process_time() - c0
    wall += time.perf_counter() - w0
    return {"cpu_s": cpu, "wall_s": wall, "messages": n + 1, "bytes": out.stat().st_size}


def stdlib_json(msg: dict[str, Any]) -> bytes:
    return json.dumps(msg, separators=(",", ":")).encode()


def run_json_only(events: list[tuple[int, str, Any]],
                  encode: Callable[[dict[str, Any]], bytes] = stdlib_json) -> dict[str, Any]:
    cpu, n, size = 0.0, 0, 0
    for t, device, p in events:
        c0 = time.process_time()
        for _topic, _schema, msg in messages_for(t, device, p):
            size += len(encode(msg))
            n += 1
        cpu += time.process_time() - c0
    return {"cpu_s": cpu, "messages": n, "bytes": size}


def laser_scan_us(events: list[tuple[int, str, Any]],
                  encode: Callable[[dict[str, Any]], bytes], ranges: str = "list") -> float:
    """Least CPU microseconds to encode one LaserScan (541 ranges) of the schedule. ``ranges``:
    "list", the message as built; "array", the ranges as the float64 array the trial log's
    writer hands to orjson; "tolist", that array made a list first, as the writer did before
    issue 17's fifth round (the same bytes as "array", checked)."""
    t, _, p = next(e for e in events if e[1] == "lidar")
    scan = messages_for(t, "lidar", p)[0][2]
    arr = np.asarray(scan["ranges"], dtype=np.float64)
    make: Callable[[], dict[str, Any]] = {
        "list": lambda: scan,
        "array": lambda: {**scan, "ranges": arr},
        "tolist": lambda: {**scan, "ranges": arr.tolist()},
    }[ranges]
    if ranges != "list":
        assert encode({**scan, "ranges": arr}) == encode({**scan, "ranges": arr.tolist()})
    best = float("inf")
    for _ in range(5):
        c0 = time.process_time()
        for _ in range(200):
            encode(make())
        best = min(best, (time.process_time() - c0) / 200)
    return round(best * 1e6, 1)


def run_mcap_plain(events: list[tuple[int, str, Any]], out: Path) -> dict[str, Any]:
    cpu, n = 0.0, 0
    with out.open("wb") as f:
        c0 = time.process_time()
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        channels: dict[str, int] = {}
        cpu += time.process_time() - c0
        for t, device, p in events:
            c0 = time.process_time()
            for topic, schema, msg in messages_for(t, device, p):
                cid = channels.get(topic)
                if cid is None:
                    sid = w.register_schema(schema, "jsonschema", b"{}")
                    cid = channels[topic] = w.register_channel(topic, "json", sid)
                w.add_message(cid, t, json.dumps(msg, separators=(",", ":")).encode(), t)
                n += 1
            cpu += time.process_time() - c0
        c0 = time.process_time()
        w.finish()
        cpu += time.process_time() - c0
    return {"cpu_s": cpu, "messages": n, "bytes": out.stat().st_size}


def library_writer(stream: Any, chunk_size: int) -> Writer:
    """The mcap library's Writer with the options the trial log's writer reproduces."""
    return Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)


_zstd_compress = zstandard.compress


def run_fieldnav_library(events: list[tuple[int, str, Any]], out: Path) -> dict[str, Any]:
    """The trial-log writer as before issue 17's third round: mcap's Writer underneath (at the
    trial log's zstd level: the library's own default is 3)."""
    with mock.patch("fieldnav.log.writer.ChunkedMcapWriter", library_writer), \
            mock.patch("mcap.writer.zstandard.compress",
                       lambda data: _zstd_compress(data, ZSTD_LEVEL)):
        return run_fieldnav(events, out)


def zstd_levels(repeats: int = 5) -> dict[str, Any]:
    """Chunk compression at levels 1 and 3 on the chunks of a real simulated trial's log."""
    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([sys.executable, "-m", "fieldnav", "explore",
                        str(root / "sites" / "aldrich-park.yaml"), "--sim", "--trials", "1",
                        "--seed", "1", "--runs", d], check=True, capture_output=True)
        log = next(Path(d).rglob("trial-0001.mcap"))
        with log.open("rb") as f:
            chunks = [zstandard.decompress(r.data, max_output_size=r.uncompressed_size)
                      for r in StreamReader(f, emit_chunks=True).records
                      if isinstance(r, Chunk)]
        times = [m.log_time_ns for m in read_trial_log(log)]
        trial_s = (max(times) - min(times)) / NS
    out: dict[str, Any] = {"trial_s": round(trial_s, 1), "chunks": len(chunks),
                           "uncompressed_bytes": sum(map(len, chunks))}
    for level in (1, 3):
        best = float("inf")
        for _ in range(repeats):
            c0 = time.process_time()
            packed = [_zstd_compress(c, level) for c in chunks]
            best = min(best, time.process_time() - c0)
        out[f"level_{level}"] = {"cpu_ms_per_sim_s": round(1e3 * best / trial_s, 3),
                                 "bytes": sum(map(len, packed))}
    out["trial_log_level"] = ZSTD_LEVEL
    return out


def add_message_us(n: int = 20000, repeats: int = 5) -> dict[str, float]:
    """Least CPU microseconds of one add_message (200-byte data, 1 MiB chunks), each writer."""
    out: dict[str, float] = {}
    data = bytes(200)
    for name, make in (("library", library_writer), ("fieldnav", ChunkedMcapWriter)):
        best = float("inf")
        for _ in range(repeats):
            w: Any = make(io.BytesIO(), 1 << 20)
            w.start()
            cid = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
            c0 = time.process_time()
            for i in range(n):
                w.add_message(cid, i, data, i, sequence=i)
            best = min(best, (time.process_time() - c0) / n)
        out[name] = round(best * 1e6, 2)
    return out


def run_reader(path: Path) -> dict[str, Any]:
    """Not part of the target: how long replay spends scanning and decoding the same log."""
    c0 = time.process_time()
    log = read_trial_log(path)
    scan = time.process_time() - c0
    n = sum(1 for _ in log)
    total = time.process_time() - c0
    assert n == log.messages_recovered and log.complete
    return {"messages": n, "scan_cpu_s": round(scan, 4), "scan_and_iterate_cpu_s": round(total, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated trial length")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each writer, in turns")
    args = ap.parse_args()
    events = schedule(args.seconds)
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as d:
        results["json_only"] = run_json_only(events)
        results["orjson_only"] = run_json_only(events, encode_json)  # the writer's encoder
        results["mcap_plain"] = run_mcap_plain(events, Path(d) / "plain.mcap")
        for k in range(args.repeats):  # in turns, the least CPU of each kept
            for name, run in (("library_mcap_writer", run_fieldnav_library),
                              ("fieldnav_writer", run_fieldnav)):
                path = Path(d) / f"{name}-{k}" / "trial-0001.mcap"
                path.parent.mkdir()
                r = run(events, path)
                if name not in results or r["cpu_s"] < results[name]["cpu_s"]:
                    results[name] = r
        ours_bytes = (Path(d) / "fieldnav_writer-0" / "trial-0001.mcap").read_bytes()
        same_file = ours_bytes == (Path(d) / "library_mcap_writer-0" / "trial-0001.mcap"
                                   ).read_bytes()
        reading = run_reader(Path(d) / "fieldnav_writer-0" / "trial-0001.mcap")
    for r in results.values():
        r["core_fraction"] = round(r["cpu_s"] / args.seconds, 4)
        r["cpu_ms_per_sim_s"] = round(1000 * r["cpu_s"] / args.seconds, 2)
        r["cpu_us_per_message"] = round(1e6 * r["cpu_s"] / r["messages"], 2)
        r["cpu_s"] = round(r["cpu_s"], 4)
        if "wall_s" in r:
            r["wall_ms_per_sim_s"] = round(1000 * r["wall_s"] / args.seconds, 2)
            r["wall_s"] = round(r["wall_s"], 4)
    ours = results["fieldnav_writer"]
    print(
        json.dumps(
            {
                "benchmark": "log_writer",
                "simulated_s": args.seconds,
                "rates_hz": RATES_HZ,
                "lidar": {"ranges": 541, "raw_bytes": 2200},
                "results": results,
                "same_file_as_library_writer": same_file,
                "add_message_us": add_message_us(),
                "bytes_per_sim_s": round(ours["bytes"] / args.seconds),
                "compression_vs_plain": round(results["mcap_plain"]["bytes"] / ours["bytes"], 2),
                "laser_scan_encode_us": {
                    "json": laser_scan_us(events, stdlib_json),
                    "orjson": laser_scan_us(events, encode_json),
                    "orjson_from_array_tolist": laser_scan_us(events, encode_json, "tolist"),
                    "orjson_array": laser_scan_us(events, encode_json, "array")},
                "reader": reading,
                "zstd_levels": zstd_levels(),
                "target_core_fraction": TARGET_CORE_FRACTION,
                "meets_target": ours["core_fraction"] < TARGET_CORE_FRACTION,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
