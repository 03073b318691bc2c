"""The exhaustive naive-versus-learned analysis of SPEC 9 (the paper's Tables I and II).

For every ordered pair of active cells at Chebyshev distance >= ``min_separation``, the learned
path (planned on the learned weights) and the naive path (uniform weights: fewest hops, ties by
Euclidean length) are both costed with the learned float weights.  One full wave is run per start
and every goal is traced from it, so the work is one wave per start per planner.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.stats import ks_2samp, kstwo

from fieldnav.core.grid import Grid
from fieldnav.core.planner import (
    delays_from_weights,
    kernel_delays,
    record_bits,
    scatter8,
    wave_buffers,
    wave_into,
)
from fieldnav.core.weights import Weights

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@numba.njit(cache=True, nogil=True)
def _costs_from(
    offsets8: IntArray,
    delay8: NDArray[Any],
    length8: NDArray[np.int32],
    dir_length: NDArray[np.int32],
    regular: bool,
    maxd: int,
    cost8: FloatArray,
    start: int,
    cost: FloatArray,
    hops: IntArray,
    work: IntArray,
    rec: NDArray[Any],
    buffers: tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int32], NDArray[np.int32],
                   NDArray[np.int32]],
) -> None:
    """Full wave from ``start``; then each node's path cost (left-to-right sum) and hop count.

    ``work`` (4 x n) and ``rec``/``buffers`` are the wave's scratch, reused from start to start.
    """
    times, pred, path_cm, order = work[0], work[1], work[2], work[3]
    data, nextc, fill, recycled, head = buffers
    fired = wave_into(offsets8, delay8, length8, dir_length, regular, maxd, start, -1, times,
                      pred, path_cm, order, rec, data, nextc, fill, recycled, head)
    cost[:] = np.nan
    hops[:] = -1
    cost[start] = 0.0
    hops[start] = 0
    for q in range(1, fired):  # firing order: a predecessor always comes first
        v = order[q]
        u = pred[v]
        for k in range(8):
            if u + offsets8[k] == v and delay8[u * 8 + k] != 0:
                cost[v] = cost[u] + cost8[u * 8 + k]
                hops[v] = hops[u] + 1
                break


@numba.njit(cache=True, parallel=True)
def _exhaustive(
    offsets8: IntArray,
    length8: NDArray[np.int32],
    dir_length: NDArray[np.int32],
    regular: bool,
    learned_delay8: NDArray[Any],
    learned_maxd: int,
    naive_delay8: NDArray[Any],
    cost8: FloatArray,
    starts: IntArray,
    offsets: IntArray,
    goals: IntArray,
    learned_cost: FloatArray,
    naive_cost: FloatArray,
    learned_len: IntArray,
    naive_len: IntArray,
    rec: NDArray[Any],
) -> None:
    """Per start (in parallel): learned and naive full waves, written out for its goals.

    The goals of start s are ``goals[offsets[s]:offsets[s + 1]]``; unreached pairs get length 0.
    The starts are split into one contiguous share per thread, so that each thread allocates
    its scratch once (``rec`` is one ``4 n`` record array per thread, in rows).
    """
    n = length8.size // 8
    shares = rec.shape[0]
    for t in numba.prange(shares):
        lo = starts.size * t // shares
        hi = starts.size * (t + 1) // shares
        lc = np.empty(n, dtype=np.float64)
        lh = np.empty(n, dtype=np.int64)
        nc = np.empty(n, dtype=np.float64)
        nh = np.empty(n, dtype=np.int64)
        work = np.empty((4, n), dtype=np.int64)
        buffers = wave_buffers(length8.size, learned_maxd)
        for s in range(lo, hi):
            _costs_from(offsets8, learned_delay8, length8, dir_length, regular, learned_maxd,
                        cost8, starts[s], lc, lh, work, rec[t], buffers)
            _costs_from(offsets8, naive_delay8, length8, dir_length, regular, 1, cost8,
                        starts[s], nc, nh, work, rec[t], buffers)
            for k in range(offsets[s], offsets[s + 1]):
                g = goals[k]
                learned_cost[k] = lc[g]
                naive_cost[k] = nc[g]
                learned_len[k] = lh[g] + 1
                naive_len[k] = nh[g] + 1


@numba.njit(cache=True)
def _ks_statistic(a: FloatArray, b: FloatArray) -> float:
    """Two-sided two-sample KS statistic of two *sorted* samples, computed as scipy does."""
    n1, n2 = a.size, b.size
    i = j = 0
    d = 0.0
    while i < n1 and j < n2:
        x = a[i] if a[i] <= b[j] else b[j]
        while i < n1 and a[i] <= x:
            i += 1
        while j < n2 and b[j] <= x:
            j += 1
        diff = abs(i / n1 - j / n2)
        if diff > d:
            d = diff
    return min(d, 1.0)


_EXACT_FAILED = "ks_2samp: Exact calculation unsuccessful"  # scipy's warning when it falls back


def ks_2samp_test(a: NDArray[np.float64] | IntArray, b: NDArray[np.float64] | IntArray,
                  presorted: bool = False) -> tuple[float, str]:
    """(p, method) of ``scipy.stats.ks_2samp(a, b)`` (two-sided, method 'auto'), fast for large
    samples; ``method`` says which distribution gave p: ``exact`` or ``asymp``.

    scipy uses the exact distribution up to 10,000 samples and Smirnov's asymptotic formula
    beyond; for the large case this computes the same statistic with one merge of the sorted
    samples instead of two searchsorted passes over their concatenation, and the same formula.
    Where the exact computation fails (it does on real sessions' path lengths, many ties and p
    near 1) scipy falls back to the asymptotic p with a RuntimeWarning that would reach the
    user as a raw Python warning: it is taken here and said in ``method`` instead, so the
    analysis records which p-values are asymptotic. Any other warning passes on.
    ``presorted`` skips the check that both samples are already in ascending order.
    """
    if max(a.size, b.size) <= 10000:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            p = float(ks_2samp(a, b).pvalue)
        fell_back = False
        for w in caught:
            if issubclass(w.category, RuntimeWarning) and str(w.message).startswith(_EXACT_FAILED):
                fell_back = True
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return p, "asymp" if fell_back else "exact"
    a_sorted = np.asarray(a, dtype=np.float64)
    b_sorted = np.asarray(b, dtype=np.float64)
    if not presorted and np.any(a_sorted[1:] < a_sorted[:-1]):
        a_sorted = np.sort(a_sorted)
    if not presorted and np.any(b_sorted[1:] < b_sorted[:-1]):
        b_sorted = np.sort(b_sorted)
    d = _ks_statistic(a_sorted, b_sorted)
    m, n = sorted([float(a.size), float(b.size)], reverse=True)
    en = m * n / (m + n)
    return float(np.clip(kstwo.sf(d, np.round(en)), 0, 1)), "asymp"


def sorted_lengths(x: IntArray) -> FloatArray:
    """Path lengths (small whole numbers) sorted by counting, as float64: O(n), not a sort."""
    if x.size == 0:
        return np.zeros(0)
    counts = np.bincount(x)
    return np.repeat(np.arange(counts.size, dtype=np.float64), counts)


_QUARTILES = np.array([25.0, 50.0, 75.0]) / 100


def quartiles_of_sorted(x: FloatArray) -> list[float]:
    """``np.percentile(x, [25, 50, 75])`` for an already sorted sample, bit for bit.

    numpy's linear method step by step (virtual index, neighbours, its two-sided lerp) on the
    few elements it needs, instead of a copy and a partition of millions of costs.
    """
    n = x.size
    q = _QUARTILES
    virtual = (n - 1) * q
    prev = np.floor(virtual)
    nxt = prev + 1
    above = virtual >= n - 1
    prev[above] = -1
    nxt[above] = -1
    prev[virtual < 0] = 0
    nxt[virtual < 0] = 0
    pi, ni = prev.astype(np.intp), nxt.astype(np.intp)
    gamma = virtual - pi
    a, b = x[pi], x[ni]
    diff = b - a
    out = a + diff * gamma
    out = np.where(gamma >= 0.5, b - diff * (1 - gamma), out)
    return [float(v) for v in out]


def pair_goals(grid: Grid, min_separation: int) -> tuple[IntArray, IntArray, IntArray]:
    """(starts, offsets, goals): for each active start, its active goals at Chebyshev >= k."""
    starts = np.nonzero(grid.active)[0].astype(np.int64)
    rows, cols = np.divmod(np.arange(grid.n), grid.cols)
    goals_of = []
    for s in starts:
        far = (np.abs(rows - rows[s]) >= min_separation) | (np.abs(cols - cols[s]) >= min_separation)
        goals_of.append(np.nonzero(grid.active & far)[0])
    counts = np.array([g.size for g in goals_of], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    goals = np.concatenate(goals_of).astype(np.int64) if goals_of else np.zeros(0, np.int64)
    return starts, offsets, goals


@dataclass(frozen=True)
class MapAnalysis:
    name: str
    pairs: int
    learned_cost: FloatArray
    naive_cost: FloatArray
    learned_length: IntArray
    naive_length: IntArray
    pair_start: IntArray
    pair_goal: IntArray

    @cached_property
    def sorted_samples(self) -> dict[str, NDArray[np.float64]]:
        """Each sample sorted once (lengths by counting): the quartiles and the KS test read
        these."""
        return {
            "learned_cost": np.sort(self.learned_cost),
            "naive_cost": np.sort(self.naive_cost),
            "learned_length": sorted_lengths(self.learned_length),
            "naive_length": sorted_lengths(self.naive_length),
        }

    def quartiles(self, planner: str, measure: str) -> list[float]:
        """25th/50th/75th percentiles (numpy's default linear interpolation)."""
        x = self.sorted_samples[f"{planner}_{measure}"]
        if x.size == 0:
            return [float("nan")] * 3
        return quartiles_of_sorted(x)

    def ks_p(self, measure: str) -> float:
        """Two-sided two-sample KS p-value, learned against naive."""
        return self._ks_tests[measure][0]

    def ks_method(self, measure: str) -> str:
        """Which distribution gave ``ks_p``: ``exact`` or ``asymp`` (see ``ks_2samp_test``;
        ``none`` for a map with no pair, whose p is NaN)."""
        return self._ks_tests[measure][1]

    @cached_property
    def _ks_tests(self) -> dict[str, tuple[float, str]]:
        out: dict[str, tuple[float, str]] = {}
        for measure in ("cost", "length"):
            a = self.sorted_samples[f"learned_{measure}"]
            b = self.sorted_samples[f"naive_{measure}"]
            out[measure] = ((float("nan"), "none") if a.size == 0
                            else ks_2samp_test(a, b, presorted=True))
        return out

    def ks_statistic(self, measure: str) -> float:
        """The KS statistic D (largest gap between the two empirical CDFs) behind ``ks_p``."""
        a, b = self.sorted_samples[f"learned_{measure}"], self.sorted_samples[f"naive_{measure}"]
        if a.size == 0:
            return float("nan")
        return float(_ks_statistic(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)))

    def summary(self) -> dict[str, object]:
        return {
            "pairs": self.pairs,
            "learned": {
                "cost": self.quartiles("learned", "cost"),
                "length": self.quartiles("learned", "length"),
            },
            "naive": {
                "cost": self.quartiles("naive", "cost"),
                "length": self.quartiles("naive", "length"),
            },
            "ks_p": {"cost": self.ks_p("cost"), "length": self.ks_p("length")},
            "ks_method": {"cost": self.ks_method("cost"), "length": self.ks_method("length")},
        }


def analyze_map(weights: Weights, name: str, min_separation: int = 4) -> MapAnalysis:
    grid = weights.grid
    learned_w = np.ascontiguousarray(weights.of(name), dtype=np.float64)
    starts, offsets, goals = pair_goals(grid, min_separation)
    total = goals.size
    lc, nc = np.empty(total), np.empty(total)
    ll, nl = np.empty(total, dtype=np.int64), np.empty(total, dtype=np.int64)
    learned8, learned_maxd = kernel_delays(grid, delays_from_weights(learned_w))
    naive8, _ = kernel_delays(grid, np.ones(grid.n_edges, dtype=np.int32))
    dir_length, regular = grid.direction_lengths
    bits = record_bits(grid.length8, dir_length, regular, learned_maxd, grid.n)
    shares = max(1, min(numba.get_num_threads(), starts.size))
    rec = np.empty((shares, 4 * grid.n), dtype=np.int32 if bits == 32 else np.int64)
    _exhaustive(grid.offsets8, grid.length8, dir_length, regular, learned8, learned_maxd, naive8,
                scatter8(grid.slot8, learned_w, grid.n), starts, offsets, goals, lc, nc, ll, nl,
                rec)
    pair_start = np.repeat(starts, np.diff(offsets))
    reached = (ll > 0) & (nl > 0)
    if not reached.all():
        lc, nc, ll, nl = lc[reached], nc[reached], ll[reached], nl[reached]
        pair_start, goals = pair_start[reached], goals[reached]
    return MapAnalysis(name, int(lc.size), lc, nc, ll, nl, pair_start, goals)


def analyze(
    weights: Weights, maps: list[str] | None = None, min_separation: int = 4
) -> dict[str, MapAnalysis]:
    names = maps or list(weights.maps)
    for n in names:
        weights.map_index(n)  # unknown map -> clear error before any work
    return {n: analyze_map(weights, n, min_separation) for n in names}


def example_pair(weights: Weights, results: dict[str, MapAnalysis], candidates: int = 300) -> tuple[int, int]:
    """A (start, goal) pair for the example-routes figure: among the pairs where learning saves
    the most, one whose learned routes differ between the cost maps, if there is such a pair."""
    from fieldnav.core.planner import plan

    maps = list(results)
    first = results[maps[0]]
    if first.pairs == 0:
        raise ValueError("no pairs")
    saving = np.zeros(first.pairs)
    for r in results.values():
        saving += (r.naive_cost - r.learned_cost) / np.maximum(r.naive_cost, 1e-12)
    order = np.argsort(-saving, kind="stable")[:candidates]
    if len(maps) > 1:
        g = weights.grid
        for k in order:
            s, t = int(first.pair_start[k]), int(first.pair_goal[k])
            routes = {tuple(plan(g, weights.of(m), s, t).path) for m in maps}
            if len(routes) > 1:
                return s, t
    k = int(order[0])
    return int(first.pair_start[k]), int(first.pair_goal[k])


def routes_differ(weights: Weights, maps: list[str], min_separation: int = 4) -> tuple[int, int]:
    """(pairs whose learned routes differ between the maps, pairs compared)."""
    from fieldnav.core.planner import plan

    g = weights.grid
    starts, offsets, goals = pair_goals(g, min_separation)
    differ = total = 0
    for si, s in enumerate(starts):
        for t in goals[offsets[si]:offsets[si + 1]]:
            routes = {tuple(plan(g, weights.of(m), int(s), int(t)).path) for m in maps}
            total += 1
            differ += len(routes) > 1
    return differ, total
