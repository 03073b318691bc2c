"""Before/after for the simulator: another revision against this checkout, interleaved.

On a shared machine two runs back to back see different loads (this host's speed drifts up to 2x
within minutes); here the two versions run in turns, pair by pair, so both see the same drift.
``REV`` is exported with ``git archive`` into a temporary directory and every run is a fresh
process whose working directory is one checkout or the other, so it imports that checkout's
fieldnav (the working directory comes first on ``sys.path``). Each version is warmed up once
first (numba compiles into a cache inside the copy), outside the figures: one drive and,
with sessions, a one-trial session.

- drives: ``benchmarks/sim.py``'s scripted drive over the in-process lines, ``--seconds`` long
  (a ``REV`` from before them, e.g. a9c5369 where issue 17 was measured, drives over its own
  OS transports); CPU milliseconds per simulated second, simulated seconds per wall second, and
  whether every drive of both versions sent the same bytes (a ``REV`` that does not record them
  counts as different);
- sessions: ``python -m fieldnav explore SITE --sim --trials N --seed 1``; wall seconds, CPU
  seconds (user + system: what the session cost, less moved by other jobs' waits), and
  whether the two versions' sessions are the same: their checkpoints
  (``fieldnav.sim.load.session_fingerprint``: weights and provenance) and every log message as
  decoded, topic and time included (two versions may write the same values in other bytes, e.g.
  ``1e-05`` and ``0.00001``; the session's own name aside), and the robot time each drove (the
  message time spans of its trial logs).

Prints one JSON object with medians and minima per version, and ``speedup``, each as how
many times faster "after" is: ``drive`` (median simulated seconds per wall second, after over
before), ``drive_cpu`` (median CPU per simulated second, before over after), ``session``
(median session time, before over after) and ``session_cpu`` (the same in CPU seconds).
Against the revision an issue was measured on, that ratio is the issue's target in its own
terms on today's machine.

    python benchmarks/sim_ab.py REV [--pairs 6] [--seconds 60] [--sessions 3] [--trials 20]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from fieldnav.core.errors import FieldnavError
from fieldnav.log import read_trial_log
from fieldnav.sim.load import differences, session_fingerprint

ROOT = Path(__file__).resolve().parent.parent
SITE = "sites/aldrich-park.yaml"

DRIVE = """
import json, sys
sys.path.insert(0, "benchmarks")
import numpy as np
np.seterr(all="ignore")
import inspect
from sim import ROOT, drive
try:
    from fieldnav.core.site import load_site
except ImportError:  # before the layers became folders (c6c5a2d)
    from fieldnav.site import load_site
from fieldnav.sim.runtime import world_of
site = load_site(ROOT / "{site}")
world = world_of(site)
world.raster
lines = {{"in_process": True}} if "in_process" in inspect.signature(drive).parameters else {{}}
r = drive(site, world, 1, {seconds}, one_cpu=True, **lines)
print(json.dumps({{"cpu_ms": round(1e3 * r["cpu_s"] / r["simulated_s"], 2),
                  "sim_per_wall": r["sim_per_wall"], "wire": r.get("wire_sha256"),
                  "in_process": bool(lines)}}))
"""


def export(rev: str, into: Path) -> Path:
    """``rev``'s tracked files in ``into`` (no .git, no untracked files)."""
    into.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def environment(checkout: Path) -> dict[str, str]:
    """A copy's numba cache inside the copy (it goes with the temporary directory: in the
    user's cache every copy left its kernels, keyed by its path, for good)."""
    if checkout == ROOT:
        return dict(os.environ)
    return {**os.environ, "NUMBA_CACHE_DIR": str(checkout / ".numba-cache")}


def drive(checkout: Path, seconds: float, python: str = sys.executable) -> dict[str, Any]:
    r = subprocess.run([python, "-c", DRIVE.format(site=SITE, seconds=seconds)],
                       cwd=checkout, capture_output=True, text=True, check=False,
                       env=environment(checkout))
    if r.returncode != 0:
        raise SystemExit(f"the drive in {checkout} failed: {r.stderr.strip()[-400:]}")
    out: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def session(checkout: Path, runs: Path, trials: int,
            python: str = sys.executable) -> tuple[Path, float, float]:
    """(session directory, wall seconds, CPU seconds: user + system of the explore process)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([python, "-m", "fieldnav", "explore", SITE, "--sim", "--trials",
                        str(trials), "--seed", "1", "--runs", str(runs), "--json"],
                       cwd=checkout, capture_output=True, text=True, check=False,
                       env=environment(checkout))
    if r.returncode != 0:
        raise SystemExit(f"explore in {checkout} failed: {r.stderr.strip()[-400:]}")
    took = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Path(json.loads(r.stdout)["session"]), took, cpu


def robot_seconds(session: Path) -> float:
    """Simulated time the session's trials drove: the message time span of each trial log."""
    total = 0
    for log in sorted(session.glob("trial-*.mcap")):
        with log.open("rb") as f:
            info = make_reader(f).get_summary()
        stats = info.statistics if info is not None else None
        if stats is not None:
            total += stats.message_end_time - stats.message_start_time
    return round(total / 1e9, 1)


def decoded(session: Path, versions: bool = True) -> dict[str, str]:
    """sha256 per checkpoint (weights, provenance: with or without the Python and numpy
    versions it records) and per trial log, its messages as decoded."""
    out = {k: v for k, v in session_fingerprint(session, versions=versions).items()
           if k.endswith(".npz")}
    for log in sorted(session.glob("trial-*.mcap")):
        h = hashlib.sha256()
        for m in read_trial_log(log):
            text = json.dumps([m.topic, m.log_time_ns, m.message], sort_keys=True)
            h.update(text.replace(session.name, "<session>").encode())
        out[log.name] = h.hexdigest()
    return out


def summary(values: list[float]) -> dict[str, Any]:
    return {"median": round(statistics.median(values), 2), "min": round(min(values), 2),
            "all": [round(v, 2) for v in values]}


def compare(versions: dict[str, Path], pairs: int, seconds: float, sessions: int,
            trials: int, pythons: dict[str, str] | None = None) -> dict[str, Any]:
    """Drives and sessions of ``versions["before"]`` and ``versions["after"]`` in turns: the
    figures, the same-bytes and same-sessions checks, and the speedups. ``pythons`` runs a
    version under another interpreter than this one (``benchmarks/interpreters.py``); the
    sessions are then the same if all but the versions each checkpoint records are."""
    py = {v: (pythons or {}).get(v, sys.executable) for v in versions}
    for name, checkout in versions.items():
        drive(checkout, 1.0, py[name])  # warm-up: numba's cache, the page cache
    cpu: dict[str, list[float]] = {v: [] for v in versions}
    speed: dict[str, list[float]] = {v: [] for v in versions}
    lines: dict[str, str] = {}
    wires: set[str | None] = set()
    for _ in range(pairs):
        for name, checkout in versions.items():
            got = drive(checkout, seconds, py[name])
            cpu[name].append(got["cpu_ms"])
            speed[name].append(got["sim_per_wall"])
            lines[name] = "in-process" if got["in_process"] else "OS transports"
            wires.add(got["wire"])
    wall: dict[str, list[float]] = {v: [] for v in versions}
    session_cpu: dict[str, list[float]] = {v: [] for v in versions}
    robot: dict[str, set[float]] = {v: set() for v in versions}
    same_sessions = True
    runs = Path(tempfile.mkdtemp(prefix="fieldnav-ab-"))
    try:
        if sessions:  # warm-up: the kernels only a session compiles (the planner's, the log's)
            for name, checkout in versions.items():
                session(checkout, runs / f"warm-{name}", 1, py[name])
        for i in range(sessions):
            made = {}
            for name, checkout in versions.items():
                made[name], took, used = session(checkout, runs / f"runs-{name}-{i}", trials,
                                                 py[name])
                wall[name].append(took)
                session_cpu[name].append(used)
                robot[name].add(robot_seconds(made[name]))
            try:
                same_sessions &= not differences(decoded(made["before"], not pythons),
                                                 decoded(made["after"], not pythons))
            except FieldnavError:  # a log this version's reader does not read as its own
                same_sessions = False
    finally:
        shutil.rmtree(runs, ignore_errors=True)
    out: dict[str, Any] = {
        "drives": {"pairs": pairs, "simulated_s": seconds, "lines": lines,
                   "same_bytes_every_drive": len(wires) == 1 and None not in wires,
                   "cpu_ms_per_sim_s": {v: summary(cpu[v]) for v in versions},
                   "sim_per_wall": {v: summary(speed[v]) for v in versions}},
        "speedup": {"drive": round(statistics.median(speed["after"])
                                   / statistics.median(speed["before"]), 2),
                    "drive_cpu": round(statistics.median(cpu["before"])
                                       / statistics.median(cpu["after"]), 2)}}
    if sessions:
        out["sessions"] = {"pairs": sessions, "trials": trials, "same_sessions": same_sessions,
                           "robot_s": {v: sorted(robot[v]) for v in versions},
                           "wall_s": {v: summary(wall[v]) for v in versions},
                           "cpu_s": {v: summary(session_cpu[v]) for v in versions}}
        out["speedup"]["session"] = round(statistics.median(wall["before"])
                                          / statistics.median(wall["after"]), 2)
        out["speedup"]["session_cpu"] = round(statistics.median(session_cpu["before"])
                                              / statistics.median(session_cpu["after"]), 2)
    return out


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
        figures = compare(versions, args.pairs, args.seconds, args.sessions, args.trials)
    print(json.dumps({
        "benchmark": "sim_ab", "before": args.rev, "site": SITE,
        "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)], **figures,
    }, indent=2))


if __name__ == "__main__":
    main()
