"""Before/after in one process: another revision's planner and analysis against this checkout's.

On a shared machine two runs back to back (``planner_compare.py``) see different loads; here the
two versions run interleaved repeat by repeat (and scipy's Dijkstra beside them for full waves),
so both see the same load.  The other revision's ``fieldnav/core/planner.py`` and
``analysis.py`` come from git (``git show REV:path``) and are loaded under other module names,
with numba's on-disk cache off for them (they compile in each run, outside the timings); the
rest of fieldnav (grid, weights, legacy import) is this checkout's.  Results are checked equal
before timing.  Prints one JSON object: medians and minima of wall and CPU time per version.

    python benchmarks/planner_ab.py REV [--repeats N] [--only w256,w1024,plan,analysis]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fieldnav.core import analysis as after_analysis
from fieldnav.core import planner as after_planner
from fieldnav.core.grid import Grid
from fieldnav.core.legacy import load_legacy
from fieldnav.core.weights import Weights

ROOT = Path(__file__).resolve().parents[1]
LEGACY = ROOT / ".." / "shared" / "data" / "legacy-jackal-melodic" / "wp_350.pkl"


def load_revision(rev: str, tmp: Path) -> tuple[ModuleType, ModuleType]:
    """The planner and analysis modules of ``rev``, importable side by side with this one's."""
    mods = []
    for name, path, subst in (
        ("before_planner", "fieldnav/core/planner.py", []),
        ("before_analysis", "fieldnav/core/analysis.py",
         [("from fieldnav.core.planner import", "from before_planner import")]),
    ):
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True,
                             capture_output=True, text=True).stdout
        for a, b in [("cache=True", "cache=False"), *subst]:
            src = src.replace(a, b)
        file = tmp / f"{name}.py"
        file.write_text(src)
        spec = importlib.util.spec_from_file_location(name, file)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        mods.append(mod)
    return mods[0], mods[1]


def interleaved(fns: dict[str, Callable[[], Any]], repeats: int, scale: float) -> dict[str, Any]:
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    load = os.getloadavg()[0]
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    out: dict[str, Any] = {"repeats": repeats, "load_average_1min": [load, os.getloadavg()[0]]}
    for k in fns:
        out[k] = {"wall_median": scale * statistics.median(wall[k]),
                  "cpu_median": scale * statistics.median(cpu[k]),
                  "wall_min": scale * min(wall[k]), "cpu_min": scale * min(cpu[k])}
    return out


def waves(before: ModuleType, width: int, repeats: int) -> dict[str, Any]:
    g_before, g_after = Grid.create(width, width, 1.0), Grid.create(width, width, 1.0)
    d = np.random.default_rng(2024).integers(1, 256, g_after.n_edges).astype(np.int32)
    graph = csr_matrix((d.astype(np.float64), (g_after.edge_src, g_after.edge_dst)),
                       shape=(g_after.n, g_after.n))
    src = int(g_after.index(width // 2, width // 2))
    a, b = before.event_wave(g_before, d, src), after_planner.event_wave(g_after, d, src)
    for x, y in ((a.times, b.times), (a.pred, b.pred), (a.path_cm, b.path_cm)):
        assert np.array_equal(x, y), "the two versions' waves differ"
    out = interleaved({"before": lambda: before.event_wave(g_before, d, src),
                       "after": lambda: after_planner.event_wave(g_after, d, src),
                       "scipy": lambda: dijkstra(graph, directed=True, indices=src,
                                                 return_predecessors=True)}, repeats, 1e3)
    out["unit"] = "ms"
    for k in ("before", "after"):
        out[k]["x_scipy_wall"] = out["scipy"]["wall_median"] / out[k]["wall_median"]
        out[k]["x_scipy_cpu"] = out["scipy"]["cpu_median"] / out[k]["cpu_median"]
    return out


def plans(before: ModuleType, repeats: int) -> dict[str, Any]:
    ck_before, ck_after = load_legacy(LEGACY), load_legacy(LEGACY)
    w_before = np.ascontiguousarray(ck_before.weights.of("current"))
    w_after = np.ascontiguousarray(ck_after.weights.of("current"))
    act = np.nonzero(ck_after.grid.active)[0]
    pairs = [(int(a), int(b)) for a, b in np.random.default_rng(0).choice(act, (3000, 2))
             if a != b]
    for s, t in pairs:
        pb = before.plan(ck_before.grid, w_before, s, t)
        pa = after_planner.plan(ck_after.grid, w_after, s, t)
        assert pa.path == pb.path and pa.cost == pb.cost, (s, t)

    def run(mod: ModuleType, grid: Grid, w: np.ndarray) -> Callable[[], None]:
        def go() -> None:
            for s, t in pairs:
                mod.plan(grid, w, s, t)
        return go

    out = interleaved({"before": run(before, ck_before.grid, w_before),
                       "after": run(after_planner, ck_after.grid, w_after)},
                      repeats, 1e6 / len(pairs))
    out["unit"] = "us per plan"
    return out


def analyses(before_an: ModuleType, repeats: int) -> dict[str, Any]:
    def weights() -> Weights:
        w = Weights.uniform(Grid.create(64, 64, 1.0), ("current",))
        w.values[0] = 1 + np.random.default_rng(2).random(w.grid.n_edges) * 9
        return w

    w_before, w_after = weights(), weights()
    sb = before_an.analyze(w_before)["current"].summary()
    sa = after_analysis.analyze(w_after)["current"].summary()
    assert repr(sa) == repr(sb), "the two versions' analyses differ"
    out = interleaved({"before": lambda: before_an.analyze(w_before)["current"].summary(),
                       "after": lambda: after_analysis.analyze(w_after)["current"].summary()},
                      repeats, 1.0)
    out["unit"] = "s"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the git revision to compare against, e.g. main or a commit")
    ap.add_argument("--only", default="w256,w1024,plan,analysis")
    ap.add_argument("--repeats", type=int, default=0, help="0: 41 / 9 / 7 / 3 per measurement")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        before, before_an = load_revision(args.rev, Path(tmp))
        result: dict[str, Any] = {"benchmark": "planner_ab", "before": args.rev}
        for what in args.only.split(","):
            if what == "w256":
                result[what] = waves(before, 256, args.repeats or 41)
            elif what == "w1024":
                result[what] = waves(before, 1024, args.repeats or 9)
            elif what == "plan":
                result[what] = plans(before, args.repeats or 7)
            elif what == "analysis":
                result[what] = analyses(before_an, args.repeats or 3)
            else:
                raise SystemExit(f"unknown measurement {what!r} (w256, w1024, plan, analysis)")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
