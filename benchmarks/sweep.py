"""sweep benchmark: campaigns per hour on the Dask engine with 1 and 2 local workers, against
running the same campaigns with `fieldnav explore --sim` one after the other.

    python benchmarks/sweep.py [--points 4] [--trials 3] [--site sites/aldrich-park.yaml]

Prints one JSON object.  Baseline: the same campaigns (same site, seeds and trials) as
`fieldnav explore --sim` subprocesses run in sequence, which is what a researcher does by hand;
it runs before and after the sweeps, and their mean is the baseline.
`overhead_1_worker` is the 1-worker sweep's wall time against that baseline (cluster start-up,
task shipping, the per-point analysis and learning curve, cluster shutdown; but also one
interpreter and its imports per campaign for the baseline, none for a worker's later tasks).
Because the load of a shared machine changes between the three phases, the overhead is also
split within the 1-worker run itself: `engine_fixed_s_1_worker` (wall time minus the points'
own time) and `in_point_overhead_1_worker` (a point's time beyond its explore session).
`scaling_2_workers` is the 1-worker wall time over the 2-worker one.  Small campaigns make the
fixed costs (about 5 s to start a cluster) look large: they are paid once per sweep, not per
campaign.  The machine is shared, so run it when it is quiet, and compare numbers from the same
run only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def direct(site: Path, seeds: list[int], trials: int, runs: Path) -> float:
    """The campaigns one after the other, each `fieldnav explore --sim` in its own process."""
    t0 = time.monotonic()
    for seed in seeds:
        subprocess.run([sys.executable, "-m", "fieldnav", "explore", str(site), "--sim", "--trials",
                        str(trials), "--seed", str(seed), "--runs", str(runs), "--json"],
                       check=True, capture_output=True, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return time.monotonic() - t0


def swept(site: Path, seeds: list[int], trials: int, out: Path, workers: int) -> dict[str, Any]:
    from fieldnav.sweep.engine import run_sweep
    from fieldnav.sweep.spec import build_spec

    spec = build_spec([site], ",".join(map(str, seeds)), trials, [])
    t0 = time.monotonic()
    outcome = run_sweep(spec, out, workers=workers, dashboard_address="127.0.0.1:0")
    wall = time.monotonic() - t0
    if outcome.failed:
        raise SystemExit(f"sweep failed: {outcome.failures}")
    results = [json.loads(p.read_text()) for p in out.glob("points/*/*/*/result.json")]
    return {"wall_s": wall,
            "point_s": sum(r["seconds"] for r in results) / len(results),
            "explore_s": sum(r["explore_seconds"] for r in results) / len(results),
            "cpus": sorted({r["cpu"] for r in results if r["cpu"] is not None})}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4, help="campaigns (seeds 1..N)")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--site", type=Path, default=ROOT / "sites" / "aldrich-park.yaml")
    args = ap.parse_args()
    seeds = list(range(1, args.points + 1))
    tmp = Path(tempfile.mkdtemp(prefix="fieldnav-bench-sweep-"))
    try:
        before = direct(args.site, seeds, args.trials, tmp / "direct-before")
        one = swept(args.site, seeds, args.trials, tmp / "w1", 1)
        two = swept(args.site, seeds, args.trials, tmp / "w2", 2)
        after = direct(args.site, seeds, args.trials, tmp / "direct-after")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    t_direct = (before + after) / 2  # the baseline runs before and after: load drifts
    per_hour = lambda wall: 3600.0 * args.points / wall  # noqa: E731
    print(json.dumps({
        "campaigns": args.points, "trials": args.trials, "site": args.site.name,
        "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "baseline_explore_direct": {"wall_s": round(t_direct, 1), "before_s": round(before, 1),
                                    "after_s": round(after, 1),
                                    "campaigns_per_hour": round(per_hour(t_direct), 1)},
        "sweep_1_worker": {**{k: round(v, 2) if isinstance(v, float) else v for k, v in one.items()},
                           "campaigns_per_hour": round(per_hour(one["wall_s"]), 1)},
        "sweep_2_workers": {**{k: round(v, 2) if isinstance(v, float) else v for k, v in two.items()},
                            "campaigns_per_hour": round(per_hour(two["wall_s"]), 1)},
        "overhead_1_worker": round(one["wall_s"] / t_direct - 1.0, 3),
        # the same overhead from within the one run, immune to the load changing between runs:
        # the engine's fixed cost (cluster up and down, shipping) and, inside each point, what
        # is not the explore session (analysis, learning curve, imports)
        "engine_fixed_s_1_worker": round(one["wall_s"] - args.points * one["point_s"], 2),
        "in_point_overhead_1_worker": round(one["point_s"] / one["explore_s"] - 1.0, 4),
        "scaling_2_workers": round(one["wall_s"] / two["wall_s"], 2),
    }, indent=1))


if __name__ == "__main__":  # the local cluster's worker processes import this module again
    main()
