"""Planner benchmark: fieldnav's event engine against scipy's Dijkstra and the stepped oracle.

Prints one JSON object.  Baselines run in the same process on the same graphs:
8-connected W x W grids with random integer delays 1..255.  Each timing is the best of a few
repeats (the machine is shared; the minimum is the least noisy estimate).

    python benchmarks/planner.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fieldnav.core.analysis import analyze
from fieldnav.core.grid import Grid
from fieldnav.core.planner import event_wave, plan, stepped_wave
from fieldnav.core.weights import Weights


def best_of(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def wave_vs_scipy(width: int, repeats: int, rng: np.random.Generator) -> dict[str, Any]:
    g = Grid.create(width, width, 1.0)
    delays = rng.integers(1, 256, g.n_edges).astype(np.int32)  # the engine's native dtype
    graph = csr_matrix((delays.astype(np.float64), (g.edge_src, g.edge_dst)), shape=(g.n, g.n))
    source = int(g.index(width // 2, width // 2))
    event_wave(g, delays, source)  # compile and build the grid's CSR once, outside the timing
    t_event, wave = best_of(lambda: event_wave(g, delays, source), repeats)
    t_scipy, (dist, _pred) = best_of(
        lambda: dijkstra(graph, directed=True, indices=source, return_predecessors=True), repeats
    )
    assert np.array_equal(wave.times, dist.astype(np.int64)), "first-spike times differ"
    out = {"W": width, "nodes": g.n, "edges": g.n_edges, "event_s": t_event, "scipy_s": t_scipy,
           "speedup_vs_scipy": t_scipy / t_event, "identical_times": True}
    if width <= 64:
        t_oracle, oracle = best_of(lambda: stepped_wave(g, delays, source), 1)
        assert np.array_equal(oracle.times, wave.times), "oracle times differ"
        assert np.array_equal(oracle.pred, wave.pred), "oracle predecessors differ"
        out.update(oracle_s=t_oracle, speedup_vs_oracle=t_oracle / t_event,
                   identical_to_oracle=True)
    return out


def exhaustive_analysis(width: int, repeats: int, rng: np.random.Generator) -> dict[str, Any]:
    g = Grid.create(width, width, 1.0)
    w = Weights.uniform(g, ("current",))
    w.values[0] = 1.0 + rng.random(g.n_edges) * 9.0
    analyze(Weights.uniform(Grid.create(8, 8, 1.0), ("current",)))  # compile

    def run() -> dict[str, Any]:
        result = analyze(w)["current"]
        return result.summary()

    t, summary = best_of(run, repeats)
    return {"W": width, "pairs": summary["pairs"], "waves": 2 * int(g.active.sum()),
            "seconds_incl_percentiles_and_ks": t}


def site_plan(repeats: int) -> dict[str, Any]:
    g = Grid.create(7, 7, 4.7)
    w = 1.0 + np.random.default_rng(0).random(g.n_edges) * 20
    pairs = [(g.index(0, 0), g.index(6, 6)), (g.index(0, 6), g.index(6, 0)),
             (g.index(3, 0), g.index(3, 6))]
    plan(g, w, *pairs[0])
    n = 2000

    def run() -> None:
        for _ in range(n // len(pairs)):
            for s, t in pairs:
                plan(g, w, s, t)

    t, _ = best_of(run, repeats)
    return {"grid": "7x7", "us_per_plan": 1e6 * t / (n // len(pairs) * len(pairs))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="W = 64 and 256 only, one repeat")
    args = ap.parse_args()
    rng = np.random.default_rng(2024)
    repeats = 1 if args.quick else 3
    widths = (64, 256) if args.quick else (64, 256, 1024)
    waves = [wave_vs_scipy(w, repeats, rng) for w in widths]
    result = {
        "benchmark": "planner",
        "machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
        "single_source_full_wave": waves,
        "exhaustive_analysis": exhaustive_analysis(64, 1 if args.quick else 2, rng),
        "site_plan": site_plan(repeats),
        "targets": {"speedup_vs_scipy_at_256_and_1024": 3.0, "exhaustive_64x64_s": 5.0,
                    "us_per_plan_7x7": 50.0},
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
