"""retrain cache benchmark: retrain from the logs against retrain from the session's cache of
what learning needs (issue 16, item 3), checking bit-identity in the same run.

    python benchmarks/retrain_cache.py --session runs/aldrich-park/SESSION [--first 25]
    python benchmarks/retrain_cache.py --trials 25        # makes a session first (explore --sim)

Works on a copy of the session (its first ``--first`` trials, or all), so the session itself is
not touched.  Phases, each timed as wall and CPU time (this process and its worker processes):
``logs`` (retrain without the cache: every log read), ``build`` (the first cached retrain: every
log read and cached), ``warm`` (the same parameters again), ``learning`` (learning.* changed: the
E-Prop loop over cached observations), ``cost_current`` (costs.current.scale changed: costs from
the cached samples, the scans' obstacle flags kept) and ``cost_obstacle`` (an obstacle parameter
changed: every scan in a segment flagged again).  Each cached result is compared array for array
with the uncached retrain of the same parameters.  ``cli_learning`` is the whole `fieldnav
retrain` command for a learning change (interpreter start and imports included).  The load
average is printed at the start and the end: on a shared machine, wall times are inflated by it,
CPU times much less.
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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def timed(fn: Callable[[], Any]) -> tuple[Any, dict[str, float]]:
    w0, c0 = time.perf_counter(), cpu()
    out = fn()
    return out, {"wall_s": time.perf_counter() - w0, "cpu_s": cpu() - c0}


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def make_session(trials: int, runs: Path) -> Path:
    r = subprocess.run([sys.executable, "-m", "fieldnav", "explore",
                        str(ROOT / "sites/aldrich-park.yaml"), "--sim", "--trials", str(trials),
                        "--seed", "1", "--runs", str(runs), "--json"],
                       check=True, capture_output=True, text=True, cwd=ROOT)
    return Path(json.loads(r.stdout)["session"])


def copy_session(src: Path, dst: Path, first: int | None) -> int:
    dst.mkdir(parents=True)
    shutil.copy2(src / "session.yaml", dst)
    n = 0
    while (src / f"trial-{n + 1:04d}.weights.npz").exists() and (first is None or n < first):
        n += 1
        for name in (f"trial-{n:04d}.mcap", f"trial-{n:04d}.weights.npz"):
            shutil.copy2(src / name, dst / name)
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--session", type=Path, help="an existing session (copied, not touched)")
    ap.add_argument("--first", type=int, default=None, help="use its first N trials only")
    ap.add_argument("--trials", type=int, default=25, help="without --session: make one")
    args = ap.parse_args()

    from fieldnav.trial.learncache import CACHE_DIR
    from fieldnav.trial.replay import retrain

    report: dict[str, Any] = {"load_start": load()}
    with tempfile.TemporaryDirectory() as tmp:
        src = args.session
        if src is None:
            src = make_session(args.trials, Path(tmp) / "runs")
        s = Path(tmp) / "session"
        trials = copy_session(src, s, args.first)
        logs_mb = sum(p.stat().st_size for p in s.glob("trial-*.mcap")) / 1e6
        report.update({"session": str(src), "trials": trials, "logs_mb": round(logs_mb, 1)})

        changes = {"warm": {}, "learning": {"learning.tau": 10, "learning.rate": 0.3},
                   "cost_current": {"costs.current.scale": 9},
                   "cost_obstacle": {"costs.obstacle.min_consecutive": 10}}
        uncached = {}
        res, report["logs"] = timed(lambda: retrain(s, {}, cache=False))
        uncached["warm"] = res
        res, report["build"] = timed(lambda: retrain(s, {}))
        identical = {"build": bool(np.array_equal(res.weights.values, uncached["warm"].weights.values))}
        cache_mb = sum(p.stat().st_size for p in (s / CACHE_DIR).rglob("*") if p.is_file()) / 1e6
        report["cache_mb"] = round(cache_mb, 1)
        for name, ov in changes.items():
            res, report[name] = timed(lambda ov=ov: retrain(s, ov))  # type: ignore[misc]
            report[name]["cache"] = res.cache
            if name not in uncached:
                uncached[name] = retrain(s, ov, cache=False)
            want = uncached[name].weights
            identical[name] = bool(res.weights.maps == want.maps
                                   and res.weights.values.tobytes() == want.values.tobytes())
        out = Path(tmp) / "w.npz"
        cmd = [sys.executable, "-m", "fieldnav", "retrain", str(s), "--set", "learning.tau=50",
               "--out", str(out)]
        _, report["cli_learning"] = timed(lambda: subprocess.run(cmd, check=True, cwd=ROOT,
                                                                 capture_output=True))
        report["identical"] = identical
        per = {k: {"wall_ms": round(1000 * report[k]["wall_s"] / trials, 2),
                   "cpu_ms": round(1000 * report[k]["cpu_s"] / trials, 2)}
               for k in ("logs", "build", *changes)}
        report["per_trial"] = per
        report["speedup_learning_cpu"] = round(report["logs"]["cpu_s"] / report["learning"]["cpu_s"], 1)
        report["speedup_cost_current_cpu"] = round(
            report["logs"]["cpu_s"] / report["cost_current"]["cpu_s"], 1)
    report["load_end"] = load()
    print(json.dumps(report, indent=1))
    if not all(identical.values()):
        raise SystemExit("the cached retrain differs from the uncached one")


if __name__ == "__main__":
    main()
