"""The spiking wavefront planner (SPEC 3, 4): an event-driven engine and a time-stepped oracle.

Both engines implement the same semantics: the start neuron fires at t = 0, every neuron fires
once, at the first step a spike reaches it, a hop on edge j -> i takes ``delay(j -> i)`` steps,
and each neuron records its causal predecessor with the SPEC tie rule (smallest Euclidean path
length in whole centimetres, then lowest node index).  First-spike times are therefore
shortest-path distances; the event engine is a bucket queue over time steps (Dial's algorithm),
which is exactly how spikes in flight behave, and the oracle steps eqs 1-4 one tick at a time.

Other numba code (the exhaustive analysis) runs waves through the public kernel API:
``wave_kernel`` (or ``wave_into`` with buffers from ``wave_buffers`` and a record array sized by
``record_bits``, to reuse them across waves) on a grid's eight-slot arrays (``Grid.offsets8``,
``Grid.length8``, ``Grid.direction_lengths``) with delays from ``kernel_delays`` and per-slot
values from ``scatter8``.
"""

from __future__ import annotations

import threading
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


@dataclass(eq=False, slots=True)
class Wave:
    """One wave: spike times (-1 = did not fire), causal predecessors, and the goal it reached.

    A plain slotted dataclass (treat it as read-only): building a frozen one costs more than
    the whole wave on a site's grid.
    """

    start: int
    goal: int  # -1 for a full wave (analysis)
    times: IntArray
    pred: IntArray  # predecessor node, -1 for the start and for neurons that did not fire
    path_cm: IntArray  # Euclidean length of each neuron's traced path, whole centimetres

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
def scatter8(slot8: IntArray, values: NDArray[Any], n: int) -> NDArray[Any]:
    """Per-edge values -> the eight-per-node layout (zero where a node has no such edge).

    ``slot8`` is ``Grid.slot8``; part of the kernel API, callable from Python and numba alike.
    """
    out = np.zeros(n * 8, dtype=values.dtype)
    for e in range(slot8.size):
        out[slot8[e]] = values[e]
    return out


@numba.njit(cache=True, nogil=True)
def _scatter_checked(slot8: NDArray[np.int32], delays: NDArray[Any], out: NDArray[Any]) -> tuple[int, int]:
    """Edge delays -> the eight-per-node layout (0 where no edge), and their (min, max), in one
    pass.  Values that do not fit ``out`` are wrapped; the caller checks ``max`` and redoes."""
    out[:] = 0
    lo: Any = np.iinfo(np.int64).max
    hi: Any = np.iinfo(np.int64).min
    for e in range(slot8.size):
        x = np.int64(delays[e])
        lo = min(lo, x)
        hi = max(hi, x)
        out[slot8[e]] = x
    return int(lo), int(hi)


SPIKES_PER_CHUNK = 32
# the lowest set bit of an 8-bit direction mask (a constant table: numba freezes it into the code)
_LOWEST_BIT = np.array([(m & -m).bit_length() - 1 for m in range(256)], dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def wave_kernel(
    offsets8: IntArray,
    delay8: NDArray[Any],
    length8: NDArray[np.int32],
    dir_length: NDArray[np.integer[Any]],
    regular: bool,
    maxd: int,
    start: int,
    goal: int,
    times: IntArray,
    pred: IntArray,
    path_cm: IntArray,
    order: IntArray,
) -> int:
    """The wave as spikes in flight; fills times/pred/path_cm/order in place (kernel API).

    ``delay8`` holds integer delays in the eight-slot layout (0 = no edge; ``kernel_delays``,
    uint8 or int32),
    ``maxd`` the largest.  Only the earliest spike on its way to a neuron can make it fire, so
    each neuron keeps just that one: when a neuron fires, each spike it sends either arrives
    later than the one already on its way (dropped), earlier (it replaces it, and the neuron is
    filed under the new arrival step), or at the same step, where the SPEC tie rule (shorter
    path in whole centimetres, then lower source index) picks which of the two it keeps.  All
    spikes arriving at step t come from neurons that fired before t (delays are >= 1), so when
    step t is delivered every competitor has been seen: a neuron fires at its kept spike's
    step with the kept predecessor — the same result as delivering every spike (the stepped
    oracle), without storing the spikes that lose.  Steps are circular buckets (> maxd of
    them) of recycled 32-entry chunks; no priority queue, no decrease-key.  Returns the number
    of neurons that fired; ``order[:fired]`` lists them in firing order.  With ``goal >= 0``
    the wave stops at the end of the step in which the goal fires.
    """
    n = times.size
    if record_bits(length8, dir_length, regular, maxd, n) == 32:
        rec32 = np.empty(4 * n, dtype=np.int32)
        return wave_into(offsets8, delay8, length8, dir_length, regular, maxd, start, goal,
                         times, pred, path_cm, order, rec32, *wave_buffers(delay8.size, maxd))
    rec64 = np.empty(4 * n, dtype=np.int64)
    return wave_into(offsets8, delay8, length8, dir_length, regular, maxd, start, goal,
                     times, pred, path_cm, order, rec64, *wave_buffers(delay8.size, maxd))


@numba.njit(cache=True, nogil=True)
def record_bits(length8: NDArray[np.int32], dir_length: NDArray[Any], regular: bool, maxd: int,
                n: int) -> int:
    """32 when every spike time and path length of a wave fits in an int32 record, else 64."""
    longest = 1
    for k in range(8):
        longest = max(longest, dir_length[k])
    if not regular:
        for x in range(length8.size):
            longest = max(longest, length8[x])
    return 32 if n * max(longest, maxd) < 2**31 - 1 else 64


@numba.njit(cache=True, nogil=True)
def wave_buffers(n_slots: int, maxd: int) -> tuple[NDArray[np.int32], NDArray[np.int32],
                                                   NDArray[np.int32], NDArray[np.int32],
                                                   NDArray[np.int32]]:
    """The spike buckets of ``wave_into`` (kernel API): allocate once, reuse for many waves of
    the same grid with delays up to ``maxd`` — a fresh 100 kB buffer per wave costs page faults.
    """
    nb = 1
    while nb <= maxd:
        nb *= 2
    nchunks = n_slots // SPIKES_PER_CHUNK + 2 * nb + 16
    return (np.empty(nchunks * SPIKES_PER_CHUNK, dtype=np.int32), np.empty(nchunks, np.int32),
            np.empty(nchunks, np.int32), np.empty(nchunks, np.int32), np.empty(nb, np.int32))


@numba.njit(cache=True, nogil=True)
def wave_into(
    offsets8: IntArray,
    delay8: NDArray[Any],
    length8: NDArray[np.int32],
    dir_length: NDArray[np.integer[Any]],
    regular: bool,
    maxd: int,
    start: int,
    goal: int,
    times: IntArray,
    pred: IntArray,
    path_cm: IntArray,
    order: NDArray[np.integer[Any]],
    rec: NDArray[Any],
    data: NDArray[np.int32],
    nextc: NDArray[np.int32],
    fill: NDArray[np.int32],
    recycled: NDArray[np.int32],
    head: NDArray[np.int32],
) -> int:
    """``wave_kernel`` in caller-owned buffers (kernel API): ``rec`` holds 4 numbers per neuron,
    int32 if ``record_bits`` says 32 else int64; the rest comes from ``wave_buffers``.

    One record per neuron, ``rec[4v:4v+3]`` = (arrival of the kept spike, its source, its path
    length), in one cache line; a neuron that fired holds ``-1 - t``.  32-bit records when
    they cannot overflow: on large grids the wave is bound by memory traffic, and this is a
    quarter of four separate int64 arrays' traffic.  On a W = 256 grid (mid-size: the records
    fit in the cache) it is bound by branches instead: three of four spikes a neuron sends
    arrive after one already on its way, unpredictably, so while the records fit in 2 MiB,
    away from the border rows, the eight arrival tests are made without a branch into a bit
    mask, and only its set bits
    (usually one or two) are visited; delivery, too, files a target without a branch on
    whether its spike is stale.
    """
    n = times.size
    big = 2**31 - 1 if rec.itemsize == 4 else np.iinfo(np.int64).max
    for v in range(n):
        rec[4 * v] = big
    nb = 1
    while nb <= maxd:  # a power of two, so the bucket of step t is t & mask
        nb *= 2
    mask = nb - 1
    ch = SPIKES_PER_CHUNK
    head[:nb] = -1  # newest chunk of each bucket
    # neurons at least `pad` away from both ends of the index range have all eight neighbour
    # indices inside the grid (a left/right wrap lands on a real neuron of the next row, and
    # its slot has delay 0): their spikes are tested without a branch per direction
    # Only while the records fit in a core's cache (2 MiB: W <= 362 with 32-bit records): on
    # larger grids the wave waits on memory, and the branches let the core run ahead into the
    # next neurons' records while it waits (measured: 3-8 % faster at W = 1024, even at 512)
    pad = 0
    for k in range(8):
        pad = max(pad, abs(offsets8[k]))
    hi_inner = n - pad if rec.size * rec.itemsize <= 2**21 else 0
    n_recycled = 0
    fresh = 0
    pending = 0
    rec[4 * start] = -1
    rec[4 * start + 1] = -1
    rec[4 * start + 2] = 0
    order[0] = start
    fired = 1
    first = 0
    now = 0
    while goal != start:
        for q in range(first, fired):  # the neurons that fired now send their spikes
            u = order[q]
            base = u * 8
            lu = rec[4 * u + 2]
            if pad <= u < hi_inner:  # one bit per direction whose spike can count, no branches
                todo = 0
                for k in range(8):
                    d = np.int64(delay8[base + k])
                    todo |= int((d != 0) & (now + d <= rec[4 * (u + offsets8[k])])) << k
                while todo != 0:  # usually one or two of the eight: the others arrive too late
                    k = _LOWEST_BIT[todo]
                    todo &= todo - 1
                    v = u + offsets8[k]
                    t_new = now + delay8[base + k]
                    r = 4 * v
                    tv = rec[r]
                    l_new = lu + (dir_length[k] if regular else length8[base + k])
                    if t_new == tv:  # the same arrival step: the tie rule keeps one of them
                        lv = rec[r + 2]
                        if l_new < lv or (l_new == lv and u < rec[r + 1]):
                            rec[r + 1] = u
                            rec[r + 2] = l_new
                        continue
                    rec[r] = t_new
                    rec[r + 1] = u
                    rec[r + 2] = l_new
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
                    data[c * ch + fill[c]] = v
                    fill[c] += 1
                    pending += 1
                continue
            for k in range(8):  # the same, one branch per direction
                d = delay8[base + k]
                if d == 0:
                    continue  # no edge in this direction
                v = u + offsets8[k]
                t_new = now + d
                r = 4 * v
                tv = rec[r]
                if t_new > tv:
                    continue  # a spike that arrives earlier is on its way (or v fired)
                l_new = lu + (dir_length[k] if regular else length8[base + k])
                if t_new == tv:  # the same arrival step: the tie rule keeps one of them
                    lv = rec[r + 2]
                    if l_new < lv or (l_new == lv and u < rec[r + 1]):
                        rec[r + 1] = u
                        rec[r + 2] = l_new
                    continue
                rec[r] = t_new
                rec[r + 1] = u
                rec[r + 2] = l_new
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
                data[c * ch + fill[c]] = v
                fill[c] += 1
                pending += 1
        if pending == 0:
            break
        now += 1
        b = now & mask
        c = head[b]
        head[b] = -1
        first = fired
        while c != -1:  # the neurons whose kept spike arrives now fire
            off = c * ch
            for j in range(fill[c]):  # without a branch on whether the spike is stale
                v = data[off + j]
                tv = rec[4 * v]
                hit = tv == now  # else: replaced by an earlier spike, or v fired
                rec[4 * v] = -1 - now if hit else tv
                if fired < n:  # (once all have fired, stale spikes must not write past order)
                    order[fired] = v
                fired += hit
            pending -= fill[c]
            recycled[n_recycled] = c
            n_recycled += 1
            c = nextc[c]
        if goal >= 0 and rec[4 * goal] < 0:
            break
    for v in range(n):  # the outputs; neurons that had not fired get -1 / -1 / 0
        t = rec[4 * v]
        if t < 0:
            times[v] = -1 - t
            pred[v] = rec[4 * v + 1]
            path_cm[v] = rec[4 * v + 2]
        else:
            times[v] = -1
            pred[v] = -1
            path_cm[v] = 0
    return fired


def kernel_delays(grid: Grid, delays: NDArray[np.integer[Any]]) -> tuple[NDArray[Any], int]:
    """Checked edge delays in the kernel's eight-slot layout, and the largest one.

    One byte per slot when every delay is below 256 (the usual case: weights are costs of a few
    units): on a large grid the wave reads each neuron's eight delays once, from memory, and a
    quarter of the bytes is a measurable part of its time.  One thread: measured on the shared
    2-core machine, a parallel scatter was 3-16x slower whenever the other core was busy.
    """
    d = np.asarray(delays)
    if d.shape != (grid.n_edges,):
        raise FieldnavError(f"expected {grid.n_edges} edge delays, got an array of shape {d.shape}")
    if d.dtype.kind not in "iu":
        d = d.astype(np.int64)
    d = np.ascontiguousarray(d)
    cache = _scratch(grid)
    with cache.lock:
        for k, (known_dtype, known, known8, known_hi) in enumerate(cache.delays):
            if known_dtype == d.dtype and _same_values(known, d):
                cache.delays.insert(0, cache.delays.pop(k))
                return known8, known_hi
    delay8 = np.zeros(grid.n * 8, dtype=np.uint8)  # zeros: a grid may have no edges at all
    lo, hi = _scatter_checked(grid.slot8_32, d, delay8) if d.size else (1, 1)
    if lo < 1 or hi >= MAX_DELAY:
        raise FieldnavError("spike delays must be whole numbers from 1 to 2**30")
    if hi >= 256:
        delay8 = np.empty(grid.n * 8, dtype=np.int32)
        _scatter_checked(grid.slot8_32, d, delay8)
    delay8.flags.writeable = False
    # the copy to compare with next time in bytes when they fit: the comparison reads the
    # caller's array and this copy, both evicted by the wave, so a quarter of the copy counts
    known = d.astype(np.uint8) if hi < 256 else d.copy()
    with cache.lock:
        cache.delays.insert(0, (d.dtype, known, delay8, int(hi)))
        del cache.delays[2:]
    return delay8, int(hi)


@numba.njit(cache=True, nogil=True)
def _same_values(known: NDArray[Any], d: NDArray[Any]) -> bool:
    """``d`` equal to ``known`` element for element, ``known`` in ``d``'s dtype or in bytes
    when its values fit (no early exit: the loop vectorizes)."""
    if known.size != d.size:
        return False
    diff = d.dtype.type(0)
    for i in range(d.size):
        diff |= d[i] ^ d.dtype.type(known[i])
    return bool(diff == 0)


class _Scratch:
    """Per grid: the last two delay arrays converted to the kernel layout, and the buffers of
    ``event_wave`` (its records and spike buckets), so that repeated waves on a grid neither
    convert the same delays again nor fault in fresh pages for their scratch."""

    __slots__ = ("buffers", "delays", "lock", "order", "rec")

    def __init__(self, grid: Grid) -> None:
        self.delays: list[tuple[np.dtype[Any], NDArray[Any], NDArray[Any], int]] = []
        self.rec: dict[int, NDArray[Any]] = {}
        self.order = np.empty(grid.n, dtype=np.int32)  # internal: half the bytes of int64
        self.buffers: tuple[NDArray[np.int32], ...] = ()
        self.lock = threading.Lock()


def _scratch(grid: Grid) -> _Scratch:
    found: _Scratch | None = grid.scratch.get("wave")
    return found if found is not None else grid.scratch.setdefault("wave", _Scratch(grid))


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
    path_cm = np.empty(grid.n, dtype=np.int64)
    delay8, maxd = kernel_delays(grid, delays)
    dir_length, regular = grid.direction_lengths
    bits = record_bits(grid.length8, dir_length, regular, maxd, grid.n)
    cache = _scratch(grid)
    with cache.lock:
        rec = cache.rec.get(bits)
        if rec is None:
            rec = cache.rec[bits] = np.empty(4 * grid.n, dtype=np.int32 if bits == 32 else np.int64)
        if not cache.buffers or cache.buffers[4].size <= maxd:
            cache.buffers = wave_buffers(delay8.size, max(maxd, 255))
        data, nextc, fill, recycled, head = cache.buffers
        wave_into(grid.offsets8, delay8, grid.length8, dir_length, regular, maxd, int(start),
                  int(goal), times, pred, path_cm, cache.order, rec, data, nextc, fill,
                  recycled, head)
    if goal >= 0 and times[goal] == NOT_FIRED:
        raise FieldnavError(
            f"the goal {grid.cell(goal)} cannot be reached from {grid.cell(start)}"
        )
    return Wave(int(start), int(goal), times, pred, path_cm)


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
    length = grid.edge_length_cm
    times = np.full(n, NOT_FIRED, dtype=np.int64)
    pred = np.full(n, -1, dtype=np.int64)
    path_cm = np.zeros(n, dtype=np.int64)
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
        cand_len = path_cm[src[arrived]] + length[arrived]
        order = np.lexsort((src[arrived], cand_len, dst[arrived]))
        arrived, cand_len = arrived[order], cand_len[order]
        first = np.concatenate([[True], dst[arrived][1:] != dst[arrived][:-1]])
        winners, win_len = arrived[first], cand_len[first]
        newly = dst[winners]
        times[newly] = t
        pred[newly] = src[winners]
        path_cm[newly] = win_len
        sending = np.isin(src, newly)
        counter[sending] = delays[sending]
    if goal >= 0 and times[goal] == NOT_FIRED:
        raise FieldnavError(
            f"the goal {grid.cell(goal)} cannot be reached from {grid.cell(start)}"
        )
    return Wave(int(start), int(goal), times, pred, path_cm)


def spike_raster(wave: Wave, tau: float, t_end: int | None = None) -> FloatArray:
    """Eligibility of every neuron at every step 0..t_end (rows = steps), for plots and logs."""
    stop = wave.goal_time if t_end is None else t_end
    steps = np.arange(stop + 1)[:, None]
    fired = (wave.times != NOT_FIRED)[None, :] & (wave.times[None, :] <= steps)
    lag = np.where(fired, steps - wave.times[None, :], 0)
    return np.where(fired, np.power(1.0 - 1.0 / tau, lag.astype(np.float64)), 0.0)


# ------------------------------------------------------------------------------- planning
@dataclass(slots=True)
class Plan:
    """A planned route: its path, the wave that produced it and its cost under the plan's map.

    Slotted and not frozen for the same reason as ``Wave``; treat it as read-only.
    """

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


@numba.njit(cache=True, nogil=True)
def _plan_kernel(
    geom: IntArray,
    edge8: NDArray[np.int32],
    length8: NDArray[np.int32],
    weights: FloatArray,
    cached_weights: FloatArray,
    cached_delay8: NDArray[np.int32],
    meta: IntArray,
    start: int,
    goal: int,
) -> tuple[int, float, int, IntArray]:
    """One whole plan in one call: delays, the wave, the trace-back and the path's cost.

    The same arithmetic as ``delays_from_weights`` + ``event_wave`` + ``Wave.path_to`` +
    ``path_cost`` (so the same path and the same float cost, bit for bit), without the per-call
    conversions and allocations between them.  ``geom`` = the grid's eight offsets, eight
    direction lengths and its regular flag.  The delays of the last weights planned on are kept
    (``cached_*``, ``meta`` = [valid, largest delay]) and reused only when the weights are the
    same bits, which is checked every call.  Returns (status, value, route length, block):
    status 1 = a weight too large to be a delay (value = the largest), 2 = goal not reached,
    0 = ok (value = the cost); ``block`` rows are times, pred, path_cm and the route.
    """
    n = edge8.size // 8
    offsets8 = geom[:8]
    dir_length = geom[8:16]
    regular = geom[16] != 0
    block = np.empty((4, n), dtype=np.int64)
    wb = weights.view(np.int64)
    same = meta[0] == 1 and wb.size == cached_weights.size
    if same:
        cb = cached_weights.view(np.int64)
        diff = 0
        for e in range(wb.size):  # no early exit: this loop vectorizes
            diff |= wb[e] ^ cb[e]
        same = diff == 0
    if not same:
        meta[0] = 0
        worst = -np.inf
        for slot in range(n * 8):
            e = edge8[slot]
            if e < 0:
                cached_delay8[slot] = 0
                continue
            f = np.floor(weights[e] + 0.5)
            if not f < MAX_DELAY:  # too large, or NaN
                return 1, f, 0, block
            if f > worst:
                worst = f
            cached_delay8[slot] = np.int32(f) if f >= 1.0 else np.int32(1)
        cached_weights[:] = weights
        meta[1] = max(int(worst), 1) if weights.size else 1
        meta[0] = 1
    times, pred, path_cm, route = block[0], block[1], block[2], block[3]
    wave_kernel(offsets8, cached_delay8, length8, dir_length, regular, meta[1], start, goal,
                times, pred, path_cm, route)
    if times[goal] == -1:
        return 2, 0.0, 0, block
    m = 0
    v = goal
    while True:
        route[m] = v
        m += 1
        if v == start:
            break
        v = pred[v]
    for a in range(m // 2):
        route[a], route[m - 1 - a] = route[m - 1 - a], route[a]
    cost = 0.0
    for a in range(m - 1):
        u = route[a]
        step = route[a + 1] - u
        for k in range(8):
            if offsets8[k] == step and edge8[u * 8 + k] >= 0:
                cost += weights[edge8[u * 8 + k]]
                break
    return 0, cost, m, block


class _PlanCache:
    """Per grid: the kernel's geometry array and the delays of the last weights planned on."""

    __slots__ = ("active", "delay8", "geom", "lock", "meta", "n_edges", "weights")

    def __init__(self, grid: Grid) -> None:
        dir_length, regular = grid.direction_lengths
        self.n_edges = grid.n_edges
        self.geom = np.concatenate([grid.offsets8, dir_length.astype(np.int64), [int(regular)]])
        self.active = grid.active_list
        self.weights = np.empty(grid.n_edges)
        self.delay8 = np.empty(grid.n * 8, dtype=np.int32)
        self.meta = np.zeros(2, dtype=np.int64)
        self.lock = threading.Lock()  # the kernel releases the GIL; the cache is shared


def plan(grid: Grid, weights: FloatArray, start: int, goal: int, engine: str = "event") -> Plan:
    """Plan from start to goal on one cost map's float weights.

    The event engine runs as one kernel call (``_plan_kernel``); ``engine="stepped"`` composes
    the time-stepped oracle with the same trace-back and costing, for tests.
    """
    if start == goal:
        raise FieldnavError(f"start and goal are the same cell {grid.cell(start)}")
    if engine != "event":
        delays = delays_from_weights(weights)
        wave = stepped_wave(grid, delays, start, goal)
        path = wave.path_to(goal)
        return Plan(wave, path, path_cost(grid, weights, path))
    cache: _PlanCache | None = grid.scratch.get("plan")
    if cache is None:
        cache = grid.scratch.setdefault("plan", _PlanCache(grid))
    start, goal = int(start), int(goal)
    active = cache.active
    n = len(active)
    if not (0 <= start < n and active[start] and 0 <= goal < n and active[goal]):
        _check_nodes(grid, start, goal)
    w = np.ascontiguousarray(weights, dtype=np.float64)  # no copy when it already is
    if w.shape != (cache.n_edges,):
        raise FieldnavError(f"expected {cache.n_edges} edge weights, got an array of shape {w.shape}")
    with cache.lock:
        status, value, m, block = _plan_kernel(cache.geom, grid.edge8, grid.length8, w,
                                               cache.weights, cache.delay8, cache.meta, start, goal)
    if status == 1:
        raise FieldnavError(f"a weight of {value:g} is too large to be a spike delay")
    if status == 2:
        raise FieldnavError(
            f"the goal {grid.cell(goal)} cannot be reached from {grid.cell(start)}"
        )
    return Plan(Wave(start, goal, block[0], block[1], block[2]), block[3, :m].tolist(), value)
