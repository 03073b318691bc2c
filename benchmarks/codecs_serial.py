"""Throughput of the serial codecs on the real captures, one core, printed as JSON.

    python benchmarks/codecs_serial.py [--repeat N]

Compares each codec with the device's real rate (GNSS 10-20 Hz, IMU 100 Hz per stream) and with
a named baseline measured in the same run: pynmeagps' own stream reader (NMEAReader over the same
bytes, which parses every sentence and skips the NovAtel logs), and a MIP scan that only verifies
checksums with the textbook Fletcher-16 byte loop and decodes nothing (an upper bound on framing
alone, not a decoder). Single-threaded; best of N runs, since the machine is shared.
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

from pynmeagps import NMEAReader

from fieldnav.devices.gnss.nmea import NmeaDecoder
from fieldnav.devices.imu.mip import MipDecoder

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"


def best_rate(fn: Callable[[], int], repeat: int) -> float:
    """Best of ``repeat`` runs, in items per second (best = least disturbed by other load)."""
    best = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = fn()
        dt = time.perf_counter() - t0
        best = max(best, n / dt)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--copies", type=int, default=20, help="NMEA capture copies per run")
    args = ap.parse_args()

    nmea = (FIXTURES / "novatel-nmea-and-ascii.txt").read_bytes() * args.copies
    mip = (FIXTURES / "microstrain-mip-stream.bin").read_bytes()
    n_lines = nmea.count(b"\n")

    def run_nmea() -> int:
        dec = NmeaDecoder()
        dec.feed(nmea)
        dec.flush()
        s = dec.stream_stats
        assert s.dropped == 0
        return s.frames + s.ignored  # every sentence and log, used or skipped

    def run_pynmeagps() -> int:
        n = 0
        for raw, _msg in NMEAReader(io.BytesIO(nmea), quitonerror=0):
            n += raw is not None
        return n

    def run_mip() -> int:
        dec = MipDecoder()
        dec.feed(mip)
        dec.flush()
        assert dec.stream_stats.dropped == 0
        return dec.stream_stats.frames

    def run_mip_byteloop() -> int:
        i = n = 0
        data = mip
        while i + 4 <= len(data):
            end = i + data[i + 3] + 4
            a = b = 0
            for x in data[i:end]:
                a = (a + x) & 0xFF
                b = (b + a) & 0xFF
            if bytes((a, b)) == data[end : end + 2]:
                n += 1
            i = end + 2
        return n

    nmea_rate = best_rate(run_nmea, args.repeat)
    mip_rate = best_rate(run_mip, args.repeat)
    out = {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or "?",
                    "cores_used": 1},
        "nmea": {
            "capture": "novatel-nmea-and-ascii.txt",
            "sentences_per_run": n_lines,
            "sentences_per_s": round(nmea_rate),
            "target_per_s": 20_000,
            "meets_target": nmea_rate >= 20_000,
            "device_rate_per_s": "30-60 (GGA+RMC+BESTPOSA at 10-20 Hz)",
            "headroom_vs_60_per_s": round(nmea_rate / 60),
            "baseline_pynmeagps_NMEAReader_per_s": round(best_rate(run_pynmeagps, args.repeat)),
        },
        "mip": {
            "capture": "microstrain-mip-stream.bin",
            "packets_per_run": run_mip(),
            "packets_per_s": round(mip_rate),
            "target_per_s": 50_000,
            "meets_target": mip_rate >= 50_000,
            "device_rate_per_s": "200 (IMU + filter streams at 100 Hz)",
            "headroom_vs_200_per_s": round(mip_rate / 200),
            "baseline_checksum_only_byteloop_per_s": round(
                best_rate(run_mip_byteloop, args.repeat)
            ),
        },
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
