"""Planner benchmark: fieldnav's event engine against its baselines, in one run.

Prints one JSON object.  Every timing is the median of several repeats, baseline and engine
interleaved in the same process (the machine is shared; medians of interleaved runs are what
the README reports):

- full waves on 8-connected W x W grids with random integer delays 1..255 against scipy's
  Dijkstra (single source, full tree with predecessors), W = 64 / 256 / 1024; "event" reuses
  the grid's converted delays (as scipy reuses its csr_matrix), "event_cold" converts them
  every call;
- one ``plan`` on the real 243-cell grid of the original campaign (``wp_350.pkl``, imported
  with ``fieldnav.core.legacy``) for random pairs, against a re-implementation of the original
  lab's planner (its algorithm, not its code: a time-stepped loop over every cell and every
  delay buffer per step, then a trace-back through the spike table), with the paths checked
  identical to the composed engine (``event_wave`` + ``Wave.path_to`` + ``path_cost``);
- the exhaustive naive-versus-learned analysis of a 64 x 64 grid.

    python benchmarks/planner.py [--quick] [--legacy PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fieldnav.core.analysis import analyze
from fieldnav.core.grid import Grid
from fieldnav.core.legacy import load_legacy
from fieldnav.core.planner import delays_from_weights, event_wave, path_cost, plan, stepped_wave
from fieldnav.core.weights import Weights

LEGACY = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
          / "legacy-jackal-melodic" / "wp_350.pkl")


def medians(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, float]:
    """Median wall time of each function, the functions interleaved repeat by repeat; also
    ``<name>_cpu``, the median CPU time of the process (all threads), which other jobs on a
    shared machine inflate much less than the wall time."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    out = {k: statistics.median(v) for k, v in times.items()}
    out.update({f"{k}_cpu": statistics.median(v) for k, v in cpu.items()})
    return out


def wave_vs_scipy(width: int, repeats: int, rng: np.random.Generator) -> dict[str, Any]:
    g = Grid.create(width, width, 1.0)
    delays = rng.integers(1, 256, g.n_edges).astype(np.int32)
    graph = csr_matrix((delays.astype(np.float64), (g.edge_src, g.edge_dst)), shape=(g.n, g.n))
    source = int(g.index(width // 2, width // 2))
    wave = event_wave(g, delays, source)  # compile and build the grid's layout outside the timing
    dist, _pred = dijkstra(graph, directed=True, indices=source, return_predecessors=True)
    assert np.array_equal(wave.times, dist.astype(np.int64)), "first-spike times differ"
    # cold: three delay arrays in turn, so the layout conversion kernel_delays keeps for the
    # last two is redone on every call (scipy's csr_matrix is built outside its timing)
    others = [rng.integers(1, 256, g.n_edges).astype(np.int32) for _ in range(2)]
    turn = [delays, *others]
    calls = [0]

    def cold() -> None:
        calls[0] += 1
        event_wave(g, turn[calls[0] % 3], source)

    t = medians({"event": lambda: event_wave(g, delays, source), "event_cold": cold,
                 "scipy": lambda: dijkstra(graph, directed=True, indices=source,
                                           return_predecessors=True)}, repeats)
    out: dict[str, Any] = {"W": width, "nodes": g.n, "edges": g.n_edges, "repeats": repeats,
                           "event_s": t["event"], "scipy_s": t["scipy"],
                           "speedup_vs_scipy": t["scipy"] / t["event"],
                           "event_cpu_s": t["event_cpu"], "scipy_cpu_s": t["scipy_cpu"],
                           "speedup_vs_scipy_cpu": t["scipy_cpu"] / t["event_cpu"],
                           "event_cold_s": t["event_cold"],
                           "speedup_cold_vs_scipy": t["scipy"] / t["event_cold"],
                           "speedup_cold_vs_scipy_cpu": t["scipy_cpu"] / t["event_cold_cpu"],
                           "identical_times": True}
    if width <= 64:
        t0 = time.perf_counter()
        oracle = stepped_wave(g, delays, source)
        t_oracle = time.perf_counter() - t0
        assert np.array_equal(oracle.times, wave.times), "oracle times differ"
        assert np.array_equal(oracle.pred, wave.pred), "oracle predecessors differ"
        out.update(oracle_s=t_oracle, speedup_vs_oracle=t_oracle / t["event"],
                   identical_to_oracle=True)
    return out


def exhaustive_analysis(width: int, repeats: int, rng: np.random.Generator) -> dict[str, Any]:
    g = Grid.create(width, width, 1.0)
    w = Weights.uniform(g, ("current",))
    w.values[0] = 1.0 + rng.random(g.n_edges) * 9.0
    analyze(Weights.uniform(Grid.create(8, 8, 1.0), ("current",)))  # compile
    summary: dict[str, Any] = {}

    def run() -> None:
        summary.update(analyze(w)["current"].summary())

    t = medians({"analysis": run}, repeats)
    return {"W": width, "pairs": summary["pairs"], "waves": 2 * int(g.active.sum()),
            "repeats": repeats, "seconds_incl_percentiles_and_ks": t["analysis"],
            "cpu_seconds_both_threads": t["analysis_cpu"]}


def original_lab_plan(g: Grid, weights: np.ndarray, start: int, goal: int) -> list[int]:
    """The original lab's planner, re-implemented from its description (``placecell.py``,
    ``spikeWave`` / ``getPath`` of bainro/jackal_melodic): every step visits every cell and
    every delay buffer in Python, the spikes go into a table, and the path is traced back from
    the goal through the spike table (earliest-spiking neighbour, nearest first)."""
    n = g.n
    nbrs: list[dict[int, int]] = [{} for _ in range(n)]
    for e in range(g.n_edges):
        nbrs[int(g.edge_src[e])][int(g.edge_dst[e])] = int(np.floor(weights[e] + 0.5)) or 1
    active = [bool(a) for a in g.active]
    v = [0] * n
    refractory = [0] * n
    buffers: list[dict[int, int]] = [dict.fromkeys(nbrs[i], 0) for i in range(n)]
    v[start] = 1
    spikes: list[tuple[int, int]] = []
    fired_at = [-1] * n
    t = 0
    found = False
    while not found and t < 100_000:
        t += 1
        fired = [i for i in range(n) if active[i] and v[i] >= 1]
        for i in fired:
            spikes.append((t, i))
            fired_at[i] = t
            refractory[i] = -(10**9)
            for j in buffers[i]:
                buffers[i][j] = nbrs[i][j]
            found = found or i == goal
        if found:
            break
        current = [refractory[i] for i in range(n)]
        for i in range(n):
            for j, left in buffers[i].items():
                if left == 1:
                    current[j] += 1
                buffers[i][j] = max(0, left - 1)
        v = current
    into: list[list[int]] = [[] for _ in range(n)]
    for i in range(n):
        for j in nbrs[i]:
            into[j].append(i)
    xy = g.xy.tolist()
    path = [goal]
    while path[-1] != start:
        here = path[-1]
        cand = [j for j in into[here] if 0 <= fired_at[j] < fired_at[here]]
        first = min(fired_at[j] for j in cand)
        best = [j for j in cand if fired_at[j] == first]
        hx, hy = xy[here]
        path.append(min(best, key=lambda j: ((xy[j][0] - hx) ** 2 + (xy[j][1] - hy) ** 2, j)))
    return path[::-1]


def legacy_plan(path: Path, repeats: int, rng: np.random.Generator) -> dict[str, Any]:
    ckpt = load_legacy(path)
    g = ckpt.grid
    cur = np.ascontiguousarray(ckpt.weights.of("current"))
    obs = np.ascontiguousarray(ckpt.weights.of("obstacle"))
    active = np.nonzero(g.active)[0]
    pairs = [(int(a), int(b)) for a, b in rng.choice(active, (4000, 2)) if a != b]
    for k, (s, t) in enumerate(pairs):  # bit-identical to the composed engine
        w = cur if k % 2 else obs
        p = plan(g, w, s, t)
        wave = event_wave(g, delays_from_weights(w), s, t)
        assert p.path == wave.path_to(t) and p.cost == path_cost(g, w, p.path), (s, t)
        assert np.array_equal(p.wave.times, wave.times) and np.array_equal(p.wave.pred, wave.pred)

    def same_map() -> None:  # the analysis and the CLI: many plans on one map
        for s, t in pairs:
            plan(g, cur, s, t)

    def alternating() -> None:  # maps changing between plans (a campaign): no reuse at all
        for k, (s, t) in enumerate(pairs):
            plan(g, cur if k % 2 else obs, s, t)

    lab_pairs = pairs[:8]

    def lab() -> None:
        for s, t in lab_pairs:
            original_lab_plan(g, cur, s, t)

    t = medians({"same_map": same_map, "alternating": alternating}, repeats)
    t_lab = medians({"lab": lab}, max(1, repeats // 2))
    per = {k: 1e6 * v / len(pairs) for k, v in t.items()}
    lab_us = 1e6 * t_lab["lab"] / len(lab_pairs)
    return {"grid": f"{g.rows}x{g.cols}, {int(g.active.sum())} active cells, {g.n_edges} edges",
            "pairs": len(pairs), "repeats": repeats, "us_per_plan": per["same_map"],
            "us_per_plan_cpu": per["same_map_cpu"],
            "us_per_plan_maps_alternating": per["alternating"],
            "us_per_plan_maps_alternating_cpu": per["alternating_cpu"],
            "original_lab_us_per_plan": lab_us,
            "original_lab_us_per_plan_cpu": 1e6 * t_lab["lab_cpu"] / len(lab_pairs),
            "speedup_vs_original_lab": lab_us / per["same_map"], "identical_paths": True}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="W = 64 and 256 only, fewer repeats")
    ap.add_argument("--legacy", type=Path, default=LEGACY, help="the wp_350.pkl checkpoint")
    args = ap.parse_args()
    rng = np.random.default_rng(2024)
    repeats = 3 if args.quick else 7
    widths = (64, 256) if args.quick else (64, 256, 1024)
    result: dict[str, Any] = {
        "benchmark": "planner",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "load_average_1min_at_start": os.getloadavg()[0]},
        # a W <= 256 wave takes milliseconds: 21 repeats make its median steadier on a loaded
        # machine, at a cost of under a second
        "single_source_full_wave": [wave_vs_scipy(w, repeats if args.quick else
                                                  (21 if w < 1024 else 7), rng)
                                    for w in widths],
        "exhaustive_analysis": exhaustive_analysis(64, 3 if args.quick else 5, rng),
    }
    if args.legacy.exists():
        result["legacy_plan"] = legacy_plan(args.legacy, repeats, rng)
    else:
        result["legacy_plan"] = f"skipped: {args.legacy} not found"
    result["targets"] = {"speedup_vs_scipy_at_256_and_1024": 5.0, "exhaustive_64x64_s": 2.0,
                         "us_per_plan_legacy": 10.0}
    result["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
