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

from fieldnav.errors import FieldnavError
from fieldnav.grid import Grid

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


def as_delays(delays: NDArray[np.integer[Any]]) -> NDArray[np.int32]:
    """Integer delays in the engine's dtype, checked to be >= 1."""
    d = np.asarray(delays)
    if d.size and (d.min() < 1 or d.max() >= MAX_DELAY):
        raise FieldnavError("spike delays must be whole numbers from 1 to 2**30")
    return np.ascontiguousarray(d, dtype=np.int32)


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


@numba.njit(cache=True, nogil=True)
def _scatter_delays(slot8: IntArray, delays: NDArray[np.int32], n: int) -> tuple[
        NDArray[np.int32], bool]:
    """Edge delays -> the eight-per-node layout, and whether every delay is in 1..MAX_DELAY - 1
    (checked in the same pass)."""
    out = np.zeros(n * 8, dtype=np.int32)
    ok = True
    for e in range(slot8.size):
        d = delays[e]
        if d < 1 or d >= MAX_DELAY:
            ok = False
        out[slot8[e]] = d
    return out, ok


@numba.njit(cache=True, nogil=True)
def _event_wave(
    offsets8: IntArray,
    delay8: NDArray[np.int32],
    length8: NDArray[np.int32],
    start: int,
    goal: int,
    times: IntArray,
    pred: IntArray,
    path_um: IntArray,
    order: IntArray,
) -> int:
    """Bucket-queue wavefront (Dial's algorithm); fills times/pred/path_um/order in place.

    Edges are read in an eight-slot-per-node layout (``delay8[8 * u + k]`` is the delay of the
    edge from u in direction k, 0 for none), which saves the per-edge indirection of a CSR.
    Spikes in flight live in ``> max delay`` circular buckets, one per future time step; a
    neuron sits in at most one bucket (intrusive doubly linked lists), so there are no stale
    entries.  ``times`` doubles as the tentative arrival time until a neuron fires.  Returns
    the number of neurons that fired; ``order[:fired]`` lists them in firing order.
    """
    n = times.size
    never = np.iinfo(np.int64).max
    times[:] = never
    maxd = 1
    for k in range(delay8.size):
        if delay8[k] > maxd:
            maxd = delay8[k]
    nb = 1
    while nb <= maxd:  # a power of two, so the bucket of time t is t & mask
        nb *= 2
    mask = nb - 1
    head = np.full(nb, -1, dtype=np.int32)
    nxt = np.empty(n, dtype=np.int32)
    prv = np.empty(n, dtype=np.int32)

    times[start] = 0
    pred[start] = -1
    path_um[start] = 0
    nxt[start] = -1
    prv[start] = -1
    head[0] = start
    queued = 1
    fired = 0
    now = 0
    while queued > 0:
        b = now & mask
        u = head[b]
        head[b] = -1
        first = fired
        while u != -1:  # every neuron in this bucket fires now
            order[fired] = u
            fired += 1
            queued -= 1
            u = nxt[u]
        if goal >= 0 and times[goal] <= now:
            break
        for q in range(first, fired):  # ... and sends its spikes
            u = order[q]
            pu = path_um[u]
            base = u * 8
            for k in range(8):
                d = delay8[base + k]
                if d == 0:
                    continue  # no edge in this direction
                v = u + offsets8[k]
                tv = times[v]
                if tv <= now:
                    continue  # already fired
                t_new = now + d
                l_new = pu + length8[base + k]
                if t_new < tv:
                    if tv != never:  # move v out of its old bucket
                        p, x = prv[v], nxt[v]
                        if p != -1:
                            nxt[p] = x
                        else:
                            head[tv & mask] = x
                        if x != -1:
                            prv[x] = p
                        queued -= 1
                    times[v] = t_new
                    pred[v] = u
                    path_um[v] = l_new
                    slot = t_new & mask
                    h = head[slot]
                    nxt[v] = h
                    prv[v] = -1
                    if h != -1:
                        prv[h] = v
                    head[slot] = v
                    queued += 1
                elif t_new == tv and (
                    l_new < path_um[v] or (l_new == path_um[v] and u < pred[v])
                ):
                    pred[v] = u
                    path_um[v] = l_new
        now += 1
    for v in range(n):  # neurons that had not fired when the wave stopped
        if times[v] > now:
            times[v] = -1
            pred[v] = -1
            path_um[v] = 0
    return fired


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
    d = np.asarray(delays)
    if d.shape != (grid.n_edges,):
        raise FieldnavError(f"expected {grid.n_edges} edge delays, got an array of shape {d.shape}")
    delay8, ok = _scatter_delays(grid.slot8, np.ascontiguousarray(d, dtype=np.int32), grid.n)
    if not ok or (d.dtype != np.int32 and d.size and (d.min() < 1 or d.max() >= MAX_DELAY)):
        raise FieldnavError("spike delays must be whole numbers from 1 to 2**30")
    _event_wave(
        grid.offsets8, delay8, grid.length8, int(start), int(goal), times, pred, path_um, order,
    )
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
