"""The spiking wavefront planner (SPEC 3, 4): an event-driven engine and a time-stepped oracle.

Both engines implement the same semantics: the start neuron fires at t = 0, every neuron fires
once, at the first step a spike reaches it, a hop on edge j -> i takes ``delay(j -> i)`` steps,
and each neuron records its causal predecessor with the SPEC tie rule (smallest Euclidean path
length in integer micrometres, then lowest node index).  First-spike times are therefore
shortest-path distances; the event engine is a bucket queue over time steps (Dial's algorithm),
which is exactly how spikes in flight behave, and the oracle steps eqs 1-4 one tick at a time.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

NOT_FIRED = -1


MAX_DELAY = 2**30  # delays are int32 inside the engine; no real cost map comes near this


def delays_from_weights(weights: FloatArray) -> NDArray[np.int32]:
    """Integer spike delays: ``max(1, floor(D + 0.5))`` (round half up, not banker's rounding)."""
    d = np.floor(np.asarray(weights, dtype=np.float64) + 0.5)
    if d.size and not d.max() < MAX_DELAY:
        raise FieldnavError(f"a weight of {float(d.max()):g} is too large to be a spike delay")
    return np.maximum(d, 1.0).astype(np.int32)


@dataclass(frozen=True, eq=False)
class Wave:
    """One wave: spike times (-1 = did not fire), causal predecessors, and the goal it reached."""

    start: int
    goal: int  # -1 for a full wave (analysis)
    times: IntArray
    pred: IntArray  # predecessor node, -1 for the start and for neurons that did not fire
    path_um: IntArray  # Euclidean length of each neuron's traced path, integer micrometres

    @property
    def goal_time(self) -> int:
        return int(self.times[self.goal])

    def path_to(self, node: int) -> list[int]:
        """Nodes from the start to ``node`` along causal predecessors (both ends included)."""
        if self.times[node] == NOT_FIRED:
            raise FieldnavError(f"node {node} was not reached by the wave")
        path = [int(node)]
        while path[-1] != self.start:
            path.append(int(self.pred[path[-1]]))
        path.reverse()
        return path

    def eligibility(self, tau: float) -> FloatArray:
        """SPEC 4: e_i = (1 - 1/tau) ** (t_goal - t_i) for neurons fired by goal time, else 0."""
        return eligibility_at(self.times, self.goal_time, tau)


def eligibility_at(times: IntArray, t_read: int, tau: float) -> FloatArray:
    """The eligibility trace of every neuron read at step ``t_read`` (one formula for everyone)."""
    fired = (times != NOT_FIRED) & (times <= t_read)
    lag = np.where(fired, t_read - times, 0).astype(np.float64)
    return np.where(fired, np.power(1.0 - 1.0 / tau, lag), 0.0)


# ------------------------------------------------------------------------- event-driven engine
@numba.njit(cache=True, nogil=True)
def _scatter8(slot8: IntArray, values: NDArray[Any], n: int) -> NDArray[Any]:
    """Per-edge values -> the eight-per-node layout (zero where a node has no such edge)."""
    out = np.zeros(n * 8, dtype=values.dtype)
    for e in range(slot8.size):
        out[slot8[e]] = values[e]
    return out


@numba.njit(cache=True, parallel=True)
def _scatter_delays(slot8: NDArray[np.int32], missing8: NDArray[np.int32],
                    delays: NDArray[np.int32], n: int) -> NDArray[np.int32]:
    """Edge delays -> the eight-per-node layout (0 in the slots without an edge), on every core."""
    out = np.empty(n * 8, dtype=np.int32)
    for i in numba.prange(missing8.size):
        out[missing8[i]] = 0
    for e in numba.prange(slot8.size):
        out[slot8[e]] = delays[e]
    return out


SPIKES_PER_CHUNK = 32


@numba.njit(cache=True, nogil=True)
def _event_wave(
    offsets8: IntArray,
    delay8: NDArray[np.int32],
    length8: NDArray[np.int32],
    dir_length: NDArray[np.int32],
    regular: bool,
    maxd: int,
    start: int,
    goal: int,
    times: IntArray,
    pred: IntArray,
    path_um: IntArray,
    order: IntArray,
) -> int:
    """The wave as spikes in flight; fills times/pred/path_um/order in place.

    A neuron that fires sends one spike along each out-edge, except where an earlier spike is
    already on its way to the target (it could not be the first); the spike is filed under its
    arrival step in one of ``> maxd`` circular buckets (chunks of
    32 spikes, recycled).  At each step the spikes due are delivered: a neuron fires on its first
    delivery, and among deliveries on the same step keeps the predecessor with the shortest
    path (integer micrometres), then the lowest index.  There is no decrease-key at all.
    Edges are read in an eight-slot-per-node layout (``delay8[8 * u + k]``, 0 for no edge); a
    spike stores only its target and direction.  Returns the number of neurons that fired;
    ``order[:fired]`` lists them in firing order.
    """
    n = times.size
    times[:] = -1
    tent = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)  # earliest spike on its way
    nb = 1
    while nb <= maxd:  # a power of two, so the bucket of step t is t & mask
        nb *= 2
    mask = nb - 1
    ch = SPIKES_PER_CHUNK
    nchunks = delay8.size // ch + 2 * nb + 16
    data = np.empty(nchunks * ch, dtype=np.int32)  # (target << 3) | direction
    nextc = np.empty(nchunks, dtype=np.int32)
    fill = np.zeros(nchunks, dtype=np.int32)
    recycled = np.empty(nchunks, dtype=np.int32)
    n_recycled = 0
    fresh = 0
    head = np.full(nb, -1, dtype=np.int32)  # newest chunk of each bucket
    pending = 0
    times[start] = 0
    pred[start] = -1
    path_um[start] = 0
    order[0] = start
    fired = 1
    first = 0
    now = 0
    if goal == start:
        return fired
    while True:
        for q in range(first, fired):  # the neurons that fired now send their spikes
            u = order[q]
            base = u * 8
            for k in range(8):
                d = delay8[base + k]
                if d == 0:
                    continue  # no edge in this direction
                v = u + offsets8[k]
                t_new = now + d
                if t_new > tent[v]:
                    continue  # an earlier spike is on its way (or it fired): this one is moot
                tent[v] = t_new  # equal arrivals are all kept: they compete in the tie rule
                slot = t_new & mask
                c = head[slot]
                if c == -1 or fill[c] == ch:
                    if n_recycled > 0:
                        n_recycled -= 1
                        new_c = recycled[n_recycled]
                    else:
                        new_c = fresh
                        fresh += 1
                    nextc[new_c] = c
                    fill[new_c] = 0
                    head[slot] = new_c
                    c = new_c
                data[c * ch + fill[c]] = (v << 3) | k
                fill[c] += 1
                pending += 1
        if pending == 0:
            break
        now += 1
        b = now & mask
        c = head[b]
        head[b] = -1
        first = fired
        while c != -1:  # deliver the spikes due now
            off = c * ch
            for j in range(fill[c]):
                x = data[off + j]
                v = x >> 3
                tv = times[v]
                if tv == -1 or tv == now:
                    k = x & 7
                    u = v - offsets8[k]
                    length = dir_length[k] if regular else length8[u * 8 + k]
                    l_new = path_um[u] + length
                    if tv == -1:
                        times[v] = now
                        pred[v] = u
                        path_um[v] = l_new
                        order[fired] = v
                        fired += 1
                    elif l_new < path_um[v] or (l_new == path_um[v] and u < pred[v]):
                        pred[v] = u
                        path_um[v] = l_new
            pending -= fill[c]
            recycled[n_recycled] = c
            n_recycled += 1
            c = nextc[c]
        if goal >= 0 and times[goal] != -1:
            break
    for v in range(n):  # neurons that had not fired when the wave stopped
        if times[v] == -1:
            pred[v] = -1
            path_um[v] = 0
    return fired


def kernel_delays(grid: Grid, delays: NDArray[np.integer[Any]]) -> tuple[NDArray[np.int32], int]:
    """Checked edge delays in the kernel's eight-slot layout, and the largest one."""
    d = np.asarray(delays)
    if d.shape != (grid.n_edges,):
        raise FieldnavError(f"expected {grid.n_edges} edge delays, got an array of shape {d.shape}")
    lo, hi = (int(d.min()), int(d.max())) if d.size else (1, 1)
    if lo < 1 or hi >= MAX_DELAY:
        raise FieldnavError("spike delays must be whole numbers from 1 to 2**30")
    d32 = np.ascontiguousarray(d, dtype=np.int32)
    if d.size > 200_000:  # threads pay off only on large grids
        delay8 = _scatter_delays(grid.slot8_32, grid.missing8, d32, grid.n)
    else:
        delay8 = _scatter8(grid.slot8, d32, grid.n)
    return delay8, hi


def _check_nodes(grid: Grid, start: int, goal: int) -> None:
    for name, node in (("start", start), ("goal", goal)):
        if node < 0 and name == "goal":
            continue
        if not (0 <= node < grid.n) or not grid.active[node]:
            r, c = divmod(int(node), grid.cols)
            raise FieldnavError(f"the {name} cell ({r}, {c}) is not an active cell of the grid")


def event_wave(grid: Grid, delays: NDArray[np.integer[Any]], start: int, goal: int = -1) -> Wave:
    """The default engine. ``goal = -1`` runs the full wave (every reachable neuron fires)."""
    _check_nodes(grid, start, goal)
    times = np.empty(grid.n, dtype=np.int64)
    pred = np.empty(grid.n, dtype=np.int64)
    path_um = np.empty(grid.n, dtype=np.int64)
    order = np.empty(grid.n, dtype=np.int64)
    delay8, maxd = kernel_delays(grid, delays)
    dir_length, regular = grid.direction_lengths
    _event_wave(grid.offsets8, delay8, grid.length8, dir_length, regular, maxd, int(start),
                int(goal), times, pred, path_um, order)
    if goal >= 0 and times[goal] == NOT_FIRED:
        raise FieldnavError(
            f"the goal {grid.cell(goal)} cannot be reached from {grid.cell(start)}"
        )
    return Wave(int(start), int(goal), times, pred, path_um)


# --------------------------------------------------------------------- time-stepped oracle
def stepped_wave(
    grid: Grid, delays: NDArray[np.integer[Any]], start: int, goal: int = -1, max_steps: int | None = None
) -> Wave:
    """Simulate eqs 1-4 one time step at a time with fire-once neurons (the test oracle).

    Every edge carries a delay counter that is loaded when its source fires and counts down one
    per step; when it reaches zero the spike is delivered.  Neurons fire on the first delivery.
    """
    _check_nodes(grid, start, goal)
    n = grid.n
    src, dst = grid.edge_src, grid.edge_dst
    delays = np.asarray(delays, dtype=np.int64)
    length = grid.edge_length_um
    times = np.full(n, NOT_FIRED, dtype=np.int64)
    pred = np.full(n, -1, dtype=np.int64)
    path_um = np.zeros(n, dtype=np.int64)
    counter = np.zeros(src.size, dtype=np.int64)  # 0 = no spike in flight
    times[start] = 0
    counter[src == start] = delays[src == start]
    limit = max_steps if max_steps is not None else int(delays.sum()) + 1
    t = 0
    while t < limit:
        if goal >= 0 and times[goal] != NOT_FIRED:
            break
        in_flight = counter > 0
        if not in_flight.any():
            break
        t += 1
        counter[in_flight] -= 1
        arrived = np.nonzero(in_flight & (counter == 0))[0]
        arrived = arrived[times[dst[arrived]] == NOT_FIRED]
        if arrived.size == 0:
            continue
        # choose, per receiving neuron, the delivery with the smallest (path length, source)
        cand_len = path_um[src[arrived]] + length[arrived]
        order = np.lexsort((src[arrived], cand_len, dst[arrived]))
        arrived, cand_len = arrived[order], cand_len[order]
        first = np.concatenate([[True], dst[arrived][1:] != dst[arrived][:-1]])
        winners, win_len = arrived[first], cand_len[first]
        newly = dst[winners]
        times[newly] = t
        pred[newly] = src[winners]
        path_um[newly] = win_len
        sending = np.isin(src, newly)
        counter[sending] = delays[sending]
    if goal >= 0 and times[goal] == NOT_FIRED:
        raise FieldnavError(
            f"the goal {grid.cell(goal)} cannot be reached from {grid.cell(start)}"
        )
    return Wave(int(start), int(goal), times, pred, path_um)


def spike_raster(wave: Wave, tau: float, t_end: int | None = None) -> FloatArray:
    """Eligibility of every neuron at every step 0..t_end (rows = steps), for plots and logs."""
    stop = wave.goal_time if t_end is None else t_end
    steps = np.arange(stop + 1)[:, None]
    fired = (wave.times != NOT_FIRED)[None, :] & (wave.times[None, :] <= steps)
    lag = np.where(fired, steps - wave.times[None, :], 0)
    return np.where(fired, np.power(1.0 - 1.0 / tau, lag.astype(np.float64)), 0.0)


# ------------------------------------------------------------------------------- planning
@dataclass(frozen=True)
class Plan:
    """A planned route: its path, the wave that produced it and its cost under the plan's map."""

    wave: Wave
    path: list[int]
    cost: float

    @property
    def goal_time(self) -> int:
        return self.wave.goal_time

    @property
    def length(self) -> int:
        return len(self.path)


def path_cost(grid: Grid, weights: FloatArray, path: list[int]) -> float:
    """SPEC 9: sum of D[p(s-1) -> p(s)] along the path, added left to right in path order."""
    total = 0.0
    for a, b in pairwise(path):
        total += float(weights[grid.edge_id(a, b)])
    return total


def plan(grid: Grid, weights: FloatArray, start: int, goal: int, engine: str = "event") -> Plan:
    """Plan from start to goal on one cost map's float weights."""
    if start == goal:
        raise FieldnavError(f"start and goal are the same cell {grid.cell(start)}")
    delays = delays_from_weights(weights)
    wave = (event_wave if engine == "event" else stepped_wave)(grid, delays, start, goal)
    path = wave.path_to(goal)
    return Plan(wave, path, path_cost(grid, weights, path))
