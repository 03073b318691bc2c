"""Same seed, same bytes on a busy machine: one simulated session run quietly and again while a
CPU hog spins on every core (in bursts, at a higher priority where allowed), then every
checkpoint and every MCAP message compared (the session's own name aside, see
fieldnav.sim.load). The baseline is the quiet run; the figure is the number of differing files
(must be 0) and the wall time of both runs.

With ``--transports`` the second run is not under load but over the other simulator transport
(``--sim-transport os``, pseudo-terminals and loopback TCP, against the default in-process lines):
the same seed must give the same session over either.

    python benchmarks/determinism.py [--trials 20] [--seed 1] [--site aldrich-park] [--transports]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fieldnav.sim.load import cpu_hog, differences, session_fingerprint

ROOT = Path(__file__).resolve().parent.parent


def explore(site: Path, runs: Path, trials: int, seed: int,
            transport: str = "in-process") -> tuple[Path, float]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "fieldnav", "explore", str(site), "--sim",
                        "--trials", str(trials), "--seed", str(seed), "--runs", str(runs),
                        "--sim-transport", transport, "--json"],
                       cwd=ROOT, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"explore failed: {r.stderr.strip()}")
    return Path(json.loads(r.stdout)["session"]), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", default="aldrich-park")
    ap.add_argument("--transports", action="store_true",
                    help="compare the in-process lines with the OS transports (no load)")
    args = ap.parse_args()
    site = ROOT / "sites" / f"{args.site}.yaml"
    if args.transports:
        with tempfile.TemporaryDirectory() as tmp:
            inproc, t_in = explore(site, Path(tmp) / "in", args.trials, args.seed)
            over_os, t_os = explore(site, Path(tmp) / "os", args.trials, args.seed, "os")
            a, b = session_fingerprint(inproc), session_fingerprint(over_os)
            diff = differences(a, b)
        print(json.dumps({
            "benchmark": "same_session_over_both_transports", "site": args.site,
            "trials": args.trials, "seed": args.seed, "files_compared": len(a),
            "files_differing": len(diff), "differing": diff,
            "wall_s_in_process": round(t_in, 1), "wall_s_os_transports": round(t_os, 1)}))
        return
    with tempfile.TemporaryDirectory() as tmp:
        quiet, t_quiet = explore(site, Path(tmp) / "quiet", args.trials, args.seed)
        with cpu_hog() as hogs:
            busy, t_busy = explore(site, Path(tmp) / "busy", args.trials, args.seed)
        a, b = session_fingerprint(quiet), session_fingerprint(busy)
        diff = differences(a, b)
    print(json.dumps({
        "benchmark": "determinism_under_load", "site": args.site, "trials": args.trials,
        "seed": args.seed, "files_compared": len(a), "files_differing": len(diff),
        "differing": diff, "hog_processes": hogs, "wall_s_quiet": round(t_quiet, 1),
        "wall_s_busy": round(t_busy, 1),
    }))


if __name__ == "__main__":
    main()
