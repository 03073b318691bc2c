"""explore benchmark: wall time of a simulated session, and what the live display and the logging
cost at real device rates.

    python benchmarks/explore.py [--trials 10] [--site sites/aldrich-park.yaml]

Prints one JSON object.  The session runs through the same code as `fieldnav explore --sim`.
Logging cost: CPU time of the calls that write the trial logs (sensor messages, raw bytes, poses,
commands, plan, costs), per simulated second -- at real time that is the fraction of one core
logging takes on the robot.  Display cost: CPU time of one render of the live display, times its
refresh rate (4 Hz).  Baseline for the wall time: the simulated time itself (x real time).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from fieldnav.app.display import render
from fieldnav.core.site import load_site
from fieldnav.core.weights import load_weights
from fieldnav.log import TrialLogWriter
from fieldnav.sim.harness import SimRig
from fieldnav.trial import explore as explore_mod
from fieldnav.trial import record as triallog
from fieldnav.trial.explore import LiveStatus, explore

ROOT = Path(__file__).resolve().parent.parent


class CpuMeter:
    """Accumulates the thread CPU time spent inside wrapped functions."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.depth = 0

    def wrap(self, fn: Any) -> Any:
        def wrapped(*a: Any, **k: Any) -> Any:
            if self.depth:
                return fn(*a, **k)
            self.depth += 1
            t0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                self.seconds += time.thread_time() - t0
                self.depth -= 1
        return wrapped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", type=Path, default=ROOT / "sites" / "aldrich-park.yaml")
    args = ap.parse_args()
    site = load_site(args.site)
    meter = CpuMeter()
    for name in ("write_record", "write_pose", "write_plan", "write_weights", "write_eprop"):
        wrapped = meter.wrap(getattr(triallog, name))
        setattr(explore_mod, name, wrapped)
    for name in ("write", "flush", "log", "close"):
        setattr(TrialLogWriter, name, meter.wrap(getattr(TrialLogWriter, name)))
    status = LiveStatus()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        c0 = time.process_time()
        result = explore(site, lambda s: SimRig(site, s), args.trials, args.seed, Path(tmp),
                         status=status, sim=True)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        last = load_weights(result.session / f"trial-{args.trials:04d}.weights.npz")
        sim_seconds = float(last.provenance["sim"]["t"])
        log_bytes = sum(p.stat().st_size for p in result.session.glob("*.mcap"))
    renders = 200
    r0 = time.thread_time()
    for _ in range(renders):
        from rich.console import Console

        Console(file=open("/dev/null", "w"), width=100).print(render(status))  # noqa: SIM115
    render_s = (time.thread_time() - r0) / renders
    out = {
        "benchmark": "explore",
        "site": site.name,
        "trials": args.trials,
        "completed": result.completed,
        "ended_early": result.ended_early,
        "wall_s": wall,
        "process_cpu_s": cpu,
        "simulated_s": sim_seconds,
        "x_real_time": sim_seconds / wall,
        "wall_s_per_trial": wall / args.trials,
        "extrapolated_100_trials_min": wall / args.trials * 100 / 60,
        "logging_cpu_s": meter.seconds,
        "logging_fraction_of_one_core_at_real_time": meter.seconds / sim_seconds,
        "display_render_ms": render_s * 1e3,
        "display_fraction_of_one_core_at_4_hz": render_s * 4,
        "log_mb_per_trial": log_bytes / args.trials / 1e6,
        "targets": {"100_trials_min": 10, "display_plus_logging_fraction": 0.15},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
