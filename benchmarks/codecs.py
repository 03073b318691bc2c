"""All codec throughputs in one JSON object: runs the serial (NMEA, MIP) and LiDAR/CAN (CoLa A/B,
Puma) codec benchmarks, each pinned to one core when possible, and merges their output.

    python benchmarks/codecs.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str) -> object:
    cmd = [sys.executable, str(HERE / script)]
    if hasattr(os, "sched_setaffinity"):
        cmd = ["taskset", "-c", "0", *cmd] if _has_taskset() else cmd
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def _has_taskset() -> bool:
    from shutil import which

    return which("taskset") is not None


def main() -> None:
    result = {"benchmark": "codecs", "serial": run("codecs_serial.py"), "lidar_can": run("codecs_lidar.py")}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
