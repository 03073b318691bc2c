"""Throughput of the rosserial codec on a stock Jackal MCU's traffic, one core, printed as JSON.

    python benchmarks/codecs_rosserial.py [--seconds N] [--repeat N]

The stream is what the MCU sends in ``--seconds`` of a trial (negotiation, then feedback and
imu/data_raw at 50 Hz, status at 1 Hz, GGA + RMC relayed at 10 Hz, a time request every 2.5 s),
encoded with fieldnav's encoders. Measured: the frame codec alone (``RosserialDecoder``) and the
full decode to typed messages (``McuStreamDecoder``), against a baseline in the same run: a
byte-at-a-time state machine as ``rosserial_client``'s ``spinOnce()`` parses (both checksums, no
message decoding). Best of N runs, since the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable

from fieldnav.devices.jackal_mcu import ros1
from fieldnav.devices.jackal_mcu.rosserial import RosserialDecoder, encode_frame
from fieldnav.devices.jackal_mcu.topics import McuStreamDecoder

PUBS = {"feedback": (125, ros1.Feedback), "status": (126, ros1.Status),
        "imu/data_raw": (127, ros1.Imu), "navsat/nmea_sentence": (128, ros1.Sentence)}


def mcu_stream(seconds: float) -> tuple[bytes, int]:
    """(bytes, frames) of ``seconds`` of MCU traffic."""
    out = bytearray()
    frames = 0
    for name, (tid, cls) in PUBS.items():
        out += encode_frame(0, ros1.TopicInfo(tid, name, cls.TYPE, cls.MD5).encode())
        frames += 1
    gga = "$GPGGA,160000.00,3338.75400,N,11750.56200,W,1,12,0.9,20.000,M,0.0,M,,*5B"
    rmc = "$GPRMC,160000.00,A,3338.75400,N,11750.56200,W,0.500,90.0,010626,,,A*6E"
    for k in range(round(seconds * 50)):
        t = k / 50
        h = ros1.Header.at(1_780_000_000 + t, k)
        side = ros1.DriveFeedback(1.2, 0.1, 30.0, 31.0, 5.1, t * 5.1, False)
        out += encode_frame(125, ros1.Feedback(h, side, side, 35.0, 40.0, 0, 0).encode())
        out += encode_frame(127, ros1.Imu(h, angular_velocity=(0.0, 0.0, 0.1),
                                          linear_acceleration=(0.0, 0.0, 9.81)).encode())
        frames += 2
        if k % 5 == 0:
            for s in (gga, rmc):
                out += encode_frame(128, ros1.Sentence(h, s).encode())
                frames += 1
        if k % 50 == 0:
            out += encode_frame(126, ros1.Status(h, "bench", (k // 50, 0)).encode())
            frames += 1
        if k % 125 == 0:
            out += encode_frame(10, ros1.Time().encode())
            frames += 1
    return bytes(out), frames


def spin_once_baseline(data: bytes) -> int:
    """node_handle.h's byte-at-a-time parse (sync, version, both checksums); frames found."""
    mode = n = 0
    need = chk = 0
    for b in data:
        if mode == 0:
            mode = 1 if b == 0xFF else 0
        elif mode == 1:
            mode = 2 if b == 0xFE else 0
        elif mode == 2:
            need, chk, mode = b, b, 3
        elif mode == 3:
            need += b << 8
            chk += b
            mode = 4
        elif mode == 4:
            mode = 5 if (chk + b) % 256 == 255 else 0
        elif mode == 5:
            chk, mode = b, 6
        elif mode == 6:
            chk += b
            mode = 7 if need else 8
        elif mode == 7:
            chk += b
            need -= 1
            if need == 0:
                mode = 8
        else:
            n += (chk + b) % 256 == 255
            mode = 0
    return n


def best_rate(fn: Callable[[], int], repeat: int) -> float:
    best = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        k = fn()
        best = max(best, k / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="trial seconds of traffic")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    data, frames = mcu_stream(args.seconds)

    def frames_only() -> int:
        dec = RosserialDecoder()
        got = len(dec.feed(data)) + len(dec.flush())
        assert got == frames and dec.stream_stats.accounted() == len(data)
        return got

    def full() -> int:
        dec = McuStreamDecoder()
        got = len(dec.feed(data)) + len(dec.flush())
        assert got == frames and dec.stream_stats.dropped == 0
        return got

    def baseline() -> int:
        got = spin_once_baseline(data)
        assert got == frames
        return got

    rates = {"rosserial_frames_per_s": best_rate(frames_only, args.repeat),
             "mcu_messages_per_s": best_rate(full, args.repeat),
             "baseline_spinonce_frames_per_s": best_rate(baseline, args.repeat)}
    real = frames / args.seconds
    print(json.dumps({
        "benchmark": "codecs_rosserial", "python": platform.python_version(),
        "stream_bytes": len(data), "stream_frames": frames,
        "real_frames_per_s": round(real, 1),
        **{k: round(v) for k, v in rates.items()},
        "full_decode_vs_baseline": round(rates["mcu_messages_per_s"]
                                         / rates["baseline_spinonce_frames_per_s"], 2),
        "full_decode_vs_real_rate": round(rates["mcu_messages_per_s"] / real),
    }, indent=2))


if __name__ == "__main__":
    main()
