"""Throughput of the LiDAR (CoLa A/B) and Puma codecs on one core, next to the real device rates.

Run: ``python benchmarks/codecs_lidar.py [--seconds 1.0]``; prints one JSON object.
CoLa B uses the real LMS111 capture's 175 scans (541 beams); CoLa A re-encodes the same scans;
``cola_b_encode`` is encoding them again (the simulator's LiDAR emulator, 50 times a second).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

from fieldnav.devices.lidar.cola import ColaDecoder, Scan, encode
from fieldnav.devices.motors.puma import PumaDecoder, pack_frames, request_frame, status_frame

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "sick-lms111-colab.hex"
LIDAR_HZ = 50.0
MOTOR_FRAMES_HZ = 50.0 * 8  # 4 requests + 4 answers per poll at 50 Hz


def _rate(fn: Callable[[], int], seconds: float) -> float:
    fn()  # warm-up
    n = 0
    t0 = time.perf_counter()
    while True:
        n += fn()
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=1.0)
    args = ap.parse_args()

    sensor = b"".join(bytes.fromhex(line.split()[1]) for line in FIXTURE.read_text().splitlines()
                      if line.startswith("<"))
    scans = [m for m in ColaDecoder("b").feed(sensor) if isinstance(m, Scan)]
    blob_b = b"".join(encode(s, "b") for s in scans)
    blob_a = b"".join(encode(s, "a") for s in scans)
    beams = scans[0].count

    def run_b() -> int:
        return len(ColaDecoder("b").feed(blob_b))

    def run_a() -> int:
        return len(ColaDecoder("a").feed(blob_a))

    def run_encode_b() -> int:  # what the simulator's LiDAR emulator does at 50 Hz
        for s in scans:
            encode(s, "b")
        return len(scans)

    def run_auto() -> int:
        return len(ColaDecoder("auto").feed(blob_b))

    frames = []
    for dev in (1, 2):
        for item, value in (("current", 1.5), ("speed", 120.0)):
            frames += [request_frame(item, dev), status_frame(item, dev, value)]
    puma_blob = pack_frames(frames * 500)

    def run_puma() -> int:
        return len(PumaDecoder().feed(puma_blob))

    b = _rate(run_b, args.seconds)
    a = _rate(run_a, args.seconds)
    auto = _rate(run_auto, args.seconds)
    enc_b = _rate(run_encode_b, args.seconds)
    puma = _rate(run_puma, args.seconds)
    out = {
        "beams_per_scan": beams,
        "scans_in_capture": len(scans),
        "cola_b_scans_per_s": round(b),
        "cola_b_auto_scans_per_s": round(auto),
        "cola_b_encode_scans_per_s": round(enc_b),
        "cola_a_scans_per_s": round(a),
        "puma_frames_per_s": round(puma),
        "device_rates": {"lidar_scans_per_s": LIDAR_HZ, "puma_frames_per_s": MOTOR_FRAMES_HZ},
        "headroom_x": {"cola_b": round(b / LIDAR_HZ), "cola_a": round(a / LIDAR_HZ),
                       "puma": round(puma / MOTOR_FRAMES_HZ)},
        "targets": {"cola_b_scans_per_s": 20000, "cola_a_scans_per_s": 5000},
        "targets_met": {"cola_b": b >= 20000, "cola_a": a >= 5000},
        "bytes_per_scan": {"cola_b": len(blob_b) // len(scans),
                           "cola_a": len(blob_a) // len(scans)},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
