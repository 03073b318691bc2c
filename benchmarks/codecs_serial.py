"""Throughput of the serial codecs on the real captures, one core, printed as JSON.

    python benchmarks/codecs_serial.py [--repeat N] [--before REV]

Compares each codec with the device's real rate (GNSS 10-20 Hz, IMU 100 Hz per stream) and with
a named baseline measured in the same run: pynmeagps' own stream reader (NMEAReader over the same
bytes, which parses every sentence and skips the NovAtel logs), and a MIP scan that only verifies
checksums with the textbook Fletcher-16 byte loop and decodes nothing (an upper bound on framing
alone, not a decoder). The NMEA decoder is also timed against its own earlier version (the line
framer, read from git at ``--before``) on two streams: the NovAtel capture (clean lines: the hot
path) and the u-blox ZED-F9P capture (UBX binary and NMEA on one port), where it also reports how
many GGA/RMC each version found. Single-threaded; best of N runs, since the machine is shared.
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pynmeagps import NMEAReader

from fieldnav.devices.gnss.nmea import NmeaDecoder
from fieldnav.devices.imu.mip import MipDecoder

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
# the last commit with the line-per-frame NMEA framer (before the framing of issue 13)
LINE_FRAMER_REV = "7d19693b06039c77c74e20252991511348eedb74"


def load_before(rev: str) -> tuple[type[Any] | None, str]:
    """``NmeaDecoder`` of ``fieldnav/devices/gnss/nmea.py`` at git ``rev``, or None and why not."""
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:fieldnav/devices/gnss/nmea.py"],
                             check=True, capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        return None, f"git show {rev} failed: {e}"
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("_nmea_before", f.name)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["_nmea_before"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module.NmeaDecoder, rev


def best_rate(fn: Callable[[], int], repeat: int) -> float:
    """Best of ``repeat`` runs, in items per second (best = least disturbed by other load)."""
    best = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = fn()
        dt = time.perf_counter() - t0
        best = max(best, n / dt)
    return best


def best_rates(fns: list[Callable[[], int]], repeat: int) -> list[float]:
    """``best_rate`` of each, run in turn within every repeat: a load change on the shared
    machine then hits all of them alike, which keeps a before/after ratio honest."""
    best = [0.0] * len(fns)
    for _ in range(repeat):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            n = fn()
            best[k] = max(best[k], n / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--copies", type=int, default=20, help="NMEA capture copies per run")
    ap.add_argument("--before", default=LINE_FRAMER_REV,
                    help="git revision of the NMEA decoder to compare with")
    args = ap.parse_args()

    nmea = (FIXTURES / "novatel-nmea-and-ascii.txt").read_bytes() * args.copies
    ublox = (FIXTURES / "gpsd-ublox-zed-f9p-hpg1.11-head.log").read_bytes() * max(1, args.copies // 4)
    mip = (FIXTURES / "microstrain-mip-stream.bin").read_bytes()
    n_lines = nmea.count(b"\n")
    before, before_rev = load_before(args.before)

    def frames(decoder: type[Any], data: bytes) -> tuple[int, int]:
        dec = decoder()
        dec.feed(data)
        dec.flush()
        s = dec.stream_stats
        return s.frames + s.ignored, s.counts.get("GGA", 0) + s.counts.get("RMC", 0)

    def run_nmea() -> int:
        dec = NmeaDecoder()
        dec.feed(nmea)
        dec.flush()
        s = dec.stream_stats
        assert s.dropped == 0
        return s.frames + s.ignored  # every sentence and log, used or skipped

    def run_pynmeagps(data: bytes) -> Callable[[], int]:
        def run() -> int:
            n = 0
            for raw, _msg in NMEAReader(io.BytesIO(data), quitonerror=0):
                n += raw is not None
            return n
        return run

    def ublox_result() -> dict[str, Any]:
        def new() -> int:
            frames(NmeaDecoder, ublox)
            return len(ublox)

        def old() -> int:
            assert before is not None
            frames(before, ublox)
            return len(ublox)

        pyn = run_pynmeagps(ublox)

        def baseline() -> int:
            pyn()
            return len(ublox)

        rates = best_rates([new, baseline] + ([old] if before is not None else []), args.repeat)
        out: dict[str, Any] = {
            "capture": "gpsd-ublox-zed-f9p-hpg1.11-head.log (UBX + NMEA)",
            "bytes_per_run": len(ublox),
            "gga_rmc_found": frames(NmeaDecoder, ublox)[1],
            "mbytes_per_s": round(rates[0] / 1e6, 2),
            "device_rate_mbytes_per_s": 0.0115,  # 115200 baud, every byte used
            "baseline_pynmeagps_NMEAReader_mbytes_per_s": round(rates[1] / 1e6, 2),
        }
        if before is not None:
            out["before_gga_rmc_found"] = frames(before, ublox)[1]
            out["before_mbytes_per_s"] = round(rates[2] / 1e6, 2)
        return out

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

    if before is not None:
        nmea_rate, before_rate = best_rates(
            [run_nmea, lambda: frames(before, nmea)[0]], args.repeat)
    else:
        nmea_rate, before_rate = best_rate(run_nmea, args.repeat), 0.0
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
            "baseline_pynmeagps_NMEAReader_per_s": round(
                best_rate(run_pynmeagps(nmea), args.repeat)),
            "before": before_rev,
            "before_sentences_per_s": round(before_rate) if before is not None else None,
        },
        "nmea_mixed_ublox": ublox_result(),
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
