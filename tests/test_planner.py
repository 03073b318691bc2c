import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid
from fieldnav.core.planner import (
    NOT_FIRED,
    delays_from_weights,
    eligibility_at,
    event_wave,
    kernel_delays,
    path_cost,
    plan,
    spike_raster,
    stepped_wave,
    wave_kernel,
)


@st.composite
def grids_with_delays(draw: st.DrawFn, max_side: int = 8, max_delay: int = 30):  # type: ignore[no-untyped-def]
    rows = draw(st.integers(1, max_side))
    cols = draw(st.integers(2 if rows == 1 else 1, max_side))
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    exclude = draw(st.lists(st.sampled_from(cells), max_size=len(cells) // 3, unique=True))
    rotation = draw(st.floats(0, 90))
    spacing = draw(st.floats(0.5, 10))
    g = Grid.create(rows, cols, spacing, rotation, exclude=exclude)
    active = np.nonzero(g.active)[0]
    if active.size < 2:
        g = Grid.create(rows, cols, spacing, rotation)
        active = np.nonzero(g.active)[0]
    delays = np.array(draw(st.lists(st.integers(1, max_delay), min_size=g.n_edges,
                                    max_size=g.n_edges)), dtype=np.int64)
    start = int(draw(st.sampled_from(active.tolist())))
    return g, delays, start


@settings(max_examples=150, deadline=None)
@given(grids_with_delays())
def test_event_engine_equals_time_stepped_oracle(case) -> None:  # type: ignore[no-untyped-def]
    g, delays, start = case
    a = event_wave(g, delays, start)
    b = stepped_wave(g, delays, start)
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.pred, b.pred)
    np.testing.assert_array_equal(a.path_cm, b.path_cm)
    for goal in np.nonzero(a.times > 0)[0]:
        ga = event_wave(g, delays, start, int(goal))
        gb = stepped_wave(g, delays, start, int(goal))
        assert ga.path_to(int(goal)) == gb.path_to(int(goal))
        # stopping at the goal: exactly the neurons with t <= t_goal fired
        fired = a.times != NOT_FIRED
        np.testing.assert_array_equal(ga.times != NOT_FIRED, fired & (a.times <= a.times[goal]))
        np.testing.assert_array_equal(gb.times, ga.times)


@settings(max_examples=150, deadline=None)
@given(grids_with_delays(max_side=12, max_delay=255))
def test_first_spike_times_are_scipy_shortest_distances(case) -> None:  # type: ignore[no-untyped-def]
    g, delays, start = case
    m = csr_matrix((delays.astype(float), (g.edge_src, g.edge_dst)), shape=(g.n, g.n))
    dist = dijkstra(m, directed=True, indices=start)
    wave = event_wave(g, delays, start)
    reached = np.isfinite(dist)
    np.testing.assert_array_equal(wave.times[reached], dist[reached].astype(np.int64))
    assert np.all(wave.times[~reached] == NOT_FIRED)


@settings(max_examples=100, deadline=None)
@given(grids_with_delays())
def test_traced_paths_are_causal_and_tie_broken(case) -> None:  # type: ignore[no-untyped-def]
    g, delays, start = case
    w = event_wave(g, delays, start)
    for i in np.nonzero(w.times > 0)[0]:
        j = int(w.pred[i])
        e = g.edge_id(j, int(i))
        assert w.times[j] + delays[e] == w.times[i]  # causal
        # no other causal predecessor has a shorter (length, index) key
        for k in range(g.n):
            if w.times[k] == NOT_FIRED or g.chebyshev(k, int(i)) != 1 or not g.active[k]:
                continue
            ek = g.edge_id(k, int(i))
            if w.times[k] + delays[ek] == w.times[i]:
                key = (w.path_cm[k] + g.edge_length_cm[ek], k)
                assert (w.path_cm[i], j) <= key


def test_uniform_planner_takes_fewest_hops_then_shortest_euclidean() -> None:
    g = Grid.create(7, 7, 4.7)
    p = plan(g, np.ones(g.n_edges), g.index(0, 0), g.index(2, 6))
    assert p.length == 7 and p.goal_time == 6
    # 6 hops with 2 diagonals is the only shortest-Euclidean choice; straight moves carry
    # no extra length, so ties go to the lowest node index along the way
    diagonals = sum(1 for a, b in zip(p.path, p.path[1:], strict=False) if abs(a - b) in (6, 8))
    assert diagonals == 2
    assert p.cost == 6.0


def test_delay_rounding_is_half_up_and_at_least_one() -> None:
    d = delays_from_weights(np.array([0.2, 1.0, 1.49, 1.5, 2.5, 3.5, 254.5]))
    assert d.tolist() == [1, 1, 1, 2, 3, 4, 255]  # banker's rounding would give 2 for 2.5


def test_costly_cells_are_avoided() -> None:
    g = Grid.create(5, 5, 1.0)
    w = np.ones(g.n_edges)
    centre = g.index(2, 2)
    w[g.edge_dst == centre] = 10.0
    p = plan(g, w, g.index(2, 0), g.index(2, 4))
    assert centre not in p.path
    assert p.cost == pytest.approx(4.0)


def test_unreachable_goal_and_bad_cells_are_clear_errors() -> None:
    g = Grid.create(3, 3, 1.0, exclude=[(0, 1), (1, 1), (2, 1)])
    w = np.ones(g.n_edges)
    with pytest.raises(FieldnavError, match="cannot be reached"):
        plan(g, w, g.index(0, 0), g.index(0, 2))
    with pytest.raises(FieldnavError, match="cannot be reached"):
        plan(g, w, g.index(0, 0), g.index(0, 2), engine="stepped")
    with pytest.raises(FieldnavError, match="not an active cell"):
        plan(g, w, g.index(1, 1), g.index(0, 0))


def test_eligibility_formula_matches_step_by_step_decay() -> None:
    g = Grid.create(6, 6, 1.0)
    rng = np.random.default_rng(3)
    delays = rng.integers(1, 9, g.n_edges)
    wave = stepped_wave(g, delays, 0, g.n - 1)
    tau = 25.0
    e = wave.eligibility(tau)
    # simulate eq. 6 literally: e = 1 on firing, then e <- e - e / tau every step
    sim = np.zeros(g.n)
    for t in range(wave.goal_time + 1):
        sim -= sim / tau
        sim[wave.times == t] = 1.0
    np.testing.assert_allclose(e, sim, rtol=1e-12)
    assert e[g.n - 1] == 1.0 and e[0] == pytest.approx((1 - 1 / tau) ** wave.goal_time)
    assert np.all(e[wave.times == NOT_FIRED] == 0.0)
    raster = spike_raster(wave, tau)
    np.testing.assert_array_equal(raster[-1], e)
    np.testing.assert_array_equal(eligibility_at(wave.times, wave.goal_time, tau), e)


def _reference_plan(g: Grid, weights: np.ndarray, start: int, goal: int):  # type: ignore[no-untyped-def]
    """The composed engine the fused plan kernel replaces: delays, wave, trace-back, cost."""
    wave = event_wave(g, delays_from_weights(weights), start, goal)
    path = wave.path_to(goal)
    return wave, path, path_cost(g, weights, path)


@settings(max_examples=150, deadline=None)
@given(grids_with_delays(max_side=10), st.integers(0, 2**32 - 1))
def test_fused_plan_is_bit_identical_to_the_composed_engine(case, seed) -> None:  # type: ignore[no-untyped-def]
    g, delays, start = case
    rng = np.random.default_rng(seed)
    # float weights, some exactly on a half (the rounding edge), some below 1
    w = np.where(rng.random(g.n_edges) < 0.2, delays + 0.5, 0.5 + rng.random(g.n_edges) * 12)
    reach = event_wave(g, delays_from_weights(w), start)
    for goal in rng.permutation(np.nonzero(reach.times > 0)[0])[:6]:
        p = plan(g, w, start, int(goal))
        wave, path, cost = _reference_plan(g, w, start, int(goal))
        assert p.path == path
        assert p.cost == cost  # the same left-to-right float sum, bit for bit
        np.testing.assert_array_equal(p.wave.times, wave.times)
        np.testing.assert_array_equal(p.wave.pred, wave.pred)
        np.testing.assert_array_equal(p.wave.path_cm, wave.path_cm)
        s = plan(g, w, start, int(goal), engine="stepped")
        assert s.path == path and s.cost == cost


def test_plan_refuses_bad_weights_with_one_sentence() -> None:
    g = Grid.create(3, 3, 1.0)
    w = np.ones(g.n_edges)
    with pytest.raises(FieldnavError, match="expected 40 edge weights"):
        plan(g, w[:-1], 0, 8)
    for bad in (np.nan, 2.0**31, np.inf):
        w2 = w.copy()
        w2[5] = bad
        with pytest.raises(FieldnavError, match="too large to be a spike delay"):
            plan(g, w2, 0, 8)
    w2 = w.copy()
    w2[:] = -np.inf  # below 1 is a delay of 1, as in delays_from_weights
    assert plan(g, w2, 0, 8).path == plan(g, w, 0, 8).path


def test_large_delays_use_the_wide_kernel_layout() -> None:
    g = Grid.create(6, 6, 2.0)
    rng = np.random.default_rng(5)
    delays = rng.integers(200, 400, g.n_edges)  # above 255: int32 slots instead of bytes
    assert kernel_delays(g, delays)[0].dtype == np.int32
    assert kernel_delays(g, np.minimum(delays, 255))[0].dtype == np.uint8
    a = event_wave(g, delays, 0)
    b = stepped_wave(g, delays, 0)
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.pred, b.pred)


def test_paths_too_long_for_32_bits_use_the_64_bit_records() -> None:
    g = Grid.create(4, 4, 1e7)  # 10,000 km cells: path lengths beyond 2**31 cm
    rng = np.random.default_rng(8)
    delays = rng.integers(1, 5, g.n_edges)
    a = event_wave(g, delays, 0)
    b = stepped_wave(g, delays, 0)
    assert a.path_cm.max() >= 2**31
    np.testing.assert_array_equal(a.path_cm, b.path_cm)
    np.testing.assert_array_equal(a.pred, b.pred)


def test_reused_conversions_follow_weights_changed_in_place() -> None:
    # plan and event_wave keep the converted delays of recent weights; a change in place (as
    # learning makes) must be seen on the next call, never an answer for the old weights
    g = Grid.create(5, 5, 1.0)
    w = np.ones(g.n_edges)
    d = np.ones(g.n_edges, dtype=np.int64)
    centre = g.index(2, 2)
    assert centre in plan(g, w, g.index(2, 0), g.index(2, 4)).path
    assert event_wave(g, d, g.index(2, 0)).pred[g.index(2, 3)] == centre
    w[g.edge_dst == centre] = 10.0
    d[g.edge_dst == centre] = 10
    assert centre not in plan(g, w, g.index(2, 0), g.index(2, 4)).path
    a, b = event_wave(g, d, g.index(2, 0)), stepped_wave(g, d, g.index(2, 0))
    np.testing.assert_array_equal(a.pred, b.pred)
    np.testing.assert_array_equal(a.times, b.times)
    w[5] = np.nan
    with pytest.raises(FieldnavError, match="too large"):
        plan(g, w, 0, 24)


def test_a_delay_changed_in_place_by_256_is_seen() -> None:
    # the kept copy of delays below 256 is one byte each: a value 256 higher has the same low
    # byte, and must still count as a change
    g = Grid.create(6, 6, 1.0)
    d = np.random.default_rng(3).integers(1, 20, g.n_edges).astype(np.int32)
    event_wave(g, d, 0)
    assert kernel_delays(g, d)[0].dtype == np.uint8
    d[g.edge_src == g.index(1, 1)] += 256
    delay8, maxd = kernel_delays(g, d)
    assert delay8.dtype == np.int32 and maxd >= 257
    a, b = event_wave(g, d, 0), stepped_wave(g, d, 0)
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.pred, b.pred)


def test_spikes_left_over_after_the_last_firing_stay_inside_order() -> None:
    # the delivery loop writes each spike's target to order[fired] before knowing whether it
    # fires; once every neuron has fired, the stale spikes still queued must not write past it
    g = Grid.create(7, 7, 1.0)
    d = np.random.default_rng(4).integers(1, 256, g.n_edges).astype(np.int64)
    delay8, maxd = kernel_delays(g, d)
    dir_length, regular = g.direction_lengths
    out = np.empty((3, g.n), dtype=np.int64)
    buf = np.full(g.n + 8, -7, dtype=np.int64)  # order is buf[:n], followed by sentinels
    fired = wave_kernel(g.offsets8, delay8, g.length8, dir_length, regular, maxd, 24, -1,
                        out[0], out[1], out[2], buf[: g.n])
    assert fired == g.n and (buf[g.n:] == -7).all()
    oracle = stepped_wave(g, d, 24)
    np.testing.assert_array_equal(out[0], oracle.times)
    np.testing.assert_array_equal(out[1], oracle.pred)
    assert sorted(buf[: g.n].tolist()) == list(range(g.n))
    assert (np.diff(out[0][buf[: g.n]]) >= 0).all()  # firing order


def test_a_grid_without_edges_fires_only_its_start() -> None:
    g = Grid.create(3, 1, 1.0, exclude=[(1, 0)])
    assert g.n_edges == 0
    for _ in range(3):  # fresh buffers hold garbage: nothing may be read as an edge
        w = event_wave(g, np.zeros(0, dtype=np.int64), 2)
        assert w.times.tolist() == [-1, -1, 0] and w.pred.tolist() == [-1, -1, -1]
