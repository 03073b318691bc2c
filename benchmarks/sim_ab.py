"""Before/after for the simulator: another revision against this checkout, interleaved.

On a shared machine two runs back to back see different loads (this host's speed drifts up to 2x
within minutes); here the two versions run in turns, pair by pair, so both see the same drift.
``REV`` is exported with ``git archive`` into a temporary directory and every run is a fresh
process whose working directory is one checkout or the other, so it imports that checkout's
fieldnav (the working directory comes first on ``sys.path``). Each version is warmed up once
first (numba compiles into the copy's cache), outside the figures.

- drives: ``benchmarks/sim.py``'s scripted drive over the in-process lines, ``--seconds`` long
  (``REV`` needs ``drive(..., in_process=...)``, e4bba7c or later); CPU milliseconds per simulated
  second, and whether every drive of both versions sent the same bytes;
- sessions: ``python -m fieldnav explore SITE --sim --trials N --seed 1``; wall seconds, and
  whether the two versions' sessions are the same: their checkpoints
  (``fieldnav.sim.load.session_fingerprint``: weights and provenance) and every log message as
  decoded, topic and time included (two versions may write the same values in other bytes, e.g.
  ``1e-05`` and ``0.00001``; the session's own name aside).

Prints one JSON object with medians and minima per version.

    python benchmarks/sim_ab.py REV [--pairs 6] [--seconds 60] [--sessions 3] [--trials 20]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fieldnav.log import read_trial_log
from fieldnav.sim.load import differences, session_fingerprint

ROOT = Path(__file__).resolve().parent.parent
SITE = "sites/aldrich-park.yaml"

DRIVE = """
import json, sys
sys.path.insert(0, "benchmarks")
import numpy as np
np.seterr(all="ignore")
from sim import ROOT, drive
from fieldnav.core.site import load_site
from fieldnav.sim.runtime import world_of
site = load_site(ROOT / "{site}")
world = world_of(site)
world.raster
r = drive(site, world, 1, {seconds}, one_cpu=True, in_process=True)
print(json.dumps({{"cpu_ms": r["cpu_ms_per_sim_s"], "sim_per_wall": r["sim_per_wall"],
                  "wire": r["wire_sha256"]}}))
"""


def export(rev: str, into: Path) -> Path:
    """``rev``'s tracked files in ``into`` (no .git, no untracked files)."""
    into.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def drive(checkout: Path, seconds: float) -> dict[str, Any]:
    r = subprocess.run([sys.executable, "-c", DRIVE.format(site=SITE, seconds=seconds)],
                       cwd=checkout, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"the drive in {checkout} failed: {r.stderr.strip()[-400:]}")
    out: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def session(checkout: Path, runs: Path, trials: int) -> tuple[Path, float]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "fieldnav", "explore", SITE, "--sim", "--trials",
                        str(trials), "--seed", "1", "--runs", str(runs), "--json"],
                       cwd=checkout, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"explore in {checkout} failed: {r.stderr.strip()[-400:]}")
    return Path(json.loads(r.stdout)["session"]), time.perf_counter() - t0


def decoded(session: Path) -> dict[str, str]:
    """sha256 per checkpoint (weights, provenance) and per trial log, its messages as decoded."""
    out = {k: v for k, v in session_fingerprint(session).items() if k.endswith(".npz")}
    for log in sorted(session.glob("trial-*.mcap")):
        h = hashlib.sha256()
        for m in read_trial_log(log):
            text = json.dumps([m.topic, m.log_time_ns, m.message], sort_keys=True)
            h.update(text.replace(session.name, "<session>").encode())
        out[log.name] = h.hexdigest()
    return out


def summary(values: list[float]) -> dict[str, float]:
    return {"median": round(statistics.median(values), 2), "min": round(min(values), 2),
            "all": [round(v, 2) for v in values]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the revision to compare with (e.g. 8e02fce)")
    ap.add_argument("--pairs", type=int, default=6, help="drives of each version")
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per drive")
    ap.add_argument("--sessions", type=int, default=3, help="sessions of each version")
    ap.add_argument("--trials", type=int, default=20, help="trials per session")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        versions = {"before": export(args.rev, Path(tmp) / "before"), "after": ROOT}
        for checkout in versions.values():
            drive(checkout, 1.0)  # warm-up: numba's cache, the page cache
        cpu: dict[str, list[float]] = {v: [] for v in versions}
        wires: set[str] = set()
        for _ in range(args.pairs):
            for name, checkout in versions.items():
                got = drive(checkout, args.seconds)
                cpu[name].append(got["cpu_ms"])
                wires.add(got["wire"])
        wall: dict[str, list[float]] = {v: [] for v in versions}
        same_sessions = True
        for i in range(args.sessions):
            made = {}
            for name, checkout in versions.items():
                made[name], seconds = session(checkout, Path(tmp) / f"runs-{name}-{i}",
                                              args.trials)
                wall[name].append(seconds)
            same_sessions &= not differences(decoded(made["before"]), decoded(made["after"]))
    print(json.dumps({
        "benchmark": "sim_ab", "before": args.rev, "site": SITE,
        "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "drives": {"pairs": args.pairs, "simulated_s": args.seconds,
                   "same_bytes_every_drive": len(wires) == 1,
                   "cpu_ms_per_sim_s": {v: summary(cpu[v]) for v in versions}},
        "sessions": {"pairs": args.sessions, "trials": args.trials,
                     "same_sessions": same_sessions,
                     "wall_s": {v: summary(wall[v]) for v in versions}},
    }, indent=2))


if __name__ == "__main__":
    main()
