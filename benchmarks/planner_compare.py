"""Before/after: the same measurements against whichever fieldnav is on the path.

Run it for two checkouts back to back (PYTHONPATH=/path/to/checkout) to compare them under the
same load: one ``plan`` on ``wp_350.pkl`` (3000 random pairs), full waves at W = 256 and 1024, the
exhaustive 64 x 64 analysis; medians of wall and CPU time.  Works with the flat layout of the
first version (``fieldnav.planner``) and the layered one (``fieldnav.core.planner``).

    PYTHONPATH=. python benchmarks/planner_compare.py
"""

# ruff: noqa: E702, I001
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

try:
    from fieldnav.core.legacy import load_legacy
    from fieldnav.core.planner import plan, event_wave
    from fieldnav.core.analysis import analyze
    from fieldnav.core.grid import Grid
    from fieldnav.core.weights import Weights
    tag = "fieldnav.core (this version)"
except ImportError:
    from fieldnav.legacy import load_legacy  # type: ignore[no-redef]
    from fieldnav.planner import plan, event_wave  # type: ignore[no-redef]
    from fieldnav.analysis import analyze  # type: ignore[no-redef]
    from fieldnav.grid import Grid  # type: ignore[no-redef]
    from fieldnav.weights import Weights  # type: ignore[no-redef]
    tag = "flat layout (the first version)"
LEGACY = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
          / "legacy-jackal-melodic" / "wp_350.pkl")
ck = load_legacy(LEGACY)
g = ck.grid; w = np.ascontiguousarray(ck.weights.of("current"))
rng = np.random.default_rng(0)
act = np.nonzero(g.active)[0]
pairs = [(int(a), int(b)) for a, b in rng.choice(act, (3000, 2)) if a != b]
plan(g, w, *pairs[0])


def run_plans() -> None:
    for s, t in pairs:
        plan(g, w, s, t)


def med(f: Callable[[], object], k: int) -> tuple[float, float]:
    wall, cpu = [], []
    for _ in range(k):
        c0, t0 = time.process_time(), time.perf_counter()
        f()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


out: dict[str, object] = {"tag": tag, "load": os.getloadavg()[0]}
pw, pc = med(run_plans, 5)
out["plan_us"] = 1e6 * pw / len(pairs)
out["plan_cpu_us"] = 1e6 * pc / len(pairs)
for W in (256, 1024):
    gg = Grid.create(W, W, 1.0)
    d = np.random.default_rng(1).integers(1, 256, gg.n_edges).astype(np.int32)
    src = gg.index(W // 2, W // 2)
    event_wave(gg, d, src)
    wall_s, cpu_s = med(lambda: event_wave(gg, d, src), 5)  # noqa: B023
    out[f"wave{W}_ms"], out[f"wave{W}_cpu_ms"] = 1e3 * wall_s, 1e3 * cpu_s
ga = Grid.create(64, 64, 1.0)
wa = Weights.uniform(ga, ("current",))
wa.values[0] = 1 + np.random.default_rng(2).random(ga.n_edges) * 9
analyze(Weights.uniform(Grid.create(8, 8, 1.0), ("current",)))
out["analysis_s"], out["analysis_cpu_s"] = med(lambda: analyze(wa)["current"].summary(), 3)
out["load_at_end"] = os.getloadavg()[0]
print(json.dumps(out))
