import itertools
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import ks_2samp

from fieldnav.core.analysis import (
    analyze,
    ks_2samp_test,
    quartiles_of_sorted,
    sorted_lengths,
)
from fieldnav.core.grid import Grid
from fieldnav.core.planner import plan
from fieldnav.core.weights import Weights


@pytest.mark.parametrize(
    ("side", "spacing", "pairs", "quartiles"),
    [(7, 4.7, 1032, [5, 6, 6]), (6, 8.3, 396, [5, 5, 6])],
)
def test_naive_lengths_match_the_papers_tables(side, spacing, pairs, quartiles) -> None:  # type: ignore[no-untyped-def]
    w = Weights.uniform(Grid.create(side, side, spacing), ("current", "obstacle"))
    s = analyze(w)["current"].summary()
    assert s["pairs"] == pairs
    assert s["naive"]["length"] == quartiles
    assert s["learned"]["length"] == quartiles
    assert s["ks_p"] == {"cost": 1.0, "length": 1.0}


def test_each_pair_matches_an_individual_plan() -> None:
    g = Grid.create(6, 5, 2.0, rotation_deg=20, exclude=[(2, 2), (3, 1)])
    rng = np.random.default_rng(11)
    w = Weights.uniform(g, ("current",))
    w.values[0] = 1.0 + rng.random(g.n_edges) * 9
    r = analyze(w, min_separation=3)["current"]
    for k in rng.choice(r.pairs, 40, replace=False):
        s, t = int(r.pair_start[k]), int(r.pair_goal[k])
        learned = plan(g, w.of("current"), s, t)
        naive = plan(g, np.ones(g.n_edges), s, t)
        assert r.learned_cost[k] == learned.cost  # same left-to-right sum, bit for bit
        assert r.learned_length[k] == learned.length
        naive_cost = sum(w.of("current")[g.edge_id(a, b)] for a, b in itertools.pairwise(naive.path))
        assert r.naive_cost[k] == pytest.approx(naive_cost, rel=1e-15)
        assert r.naive_length[k] == naive.length
        assert g.chebyshev(s, t) >= 3


def test_learned_paths_avoid_a_costly_region() -> None:
    g = Grid.create(7, 7, 4.7)
    w = Weights.uniform(g, ("current",))
    rows, cols = np.divmod(g.edge_dst, g.cols)
    costly = (rows >= 2) & (rows <= 4) & (cols >= 2) & (cols <= 4)
    w.values[0][costly] = 12.0
    s = analyze(w)["current"].summary()
    assert s["learned"]["cost"][1] < s["naive"]["cost"][1]
    assert s["ks_p"]["cost"] < 1e-3
    assert s["learned"]["length"][1] >= s["naive"]["length"][1]


@settings(max_examples=25, deadline=None)
@given(st.integers(10_001, 30_000), st.integers(10_001, 30_000), st.floats(0, 0.2),
       st.booleans(), st.integers(0, 2**32 - 1))
def test_fast_ks_equals_scipy_on_large_samples(n1, n2, shift, discrete, seed) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 1, n1)
    b = rng.normal(shift, 1, n2)
    if discrete:
        a, b = np.round(a * 2), np.round(b * 2)
    assert ks_2samp_test(a, b)[0] == ks_2samp(a, b).pvalue


def test_small_samples_use_scipy_exactly() -> None:
    a = np.array([1.0, 2.0, 3.0, 4.0])
    b = np.array([2.5, 3.5, 9.0])
    assert ks_2samp_test(a, b)[0] == ks_2samp(a, b).pvalue
    assert ks_2samp_test(a, b) == (ks_2samp(a, b, method="exact").pvalue, "exact")


def _lengths(fours: int, fives: int) -> np.ndarray:  # type: ignore[type-arg]
    return np.array([4.0] * fours + [5.0] * fives)


def test_where_scipys_exact_p_fails_the_asymptotic_p_is_said_not_warned() -> None:
    """Path lengths of a real analysis (264 pairs, lengths 4 and 5 only, p near 1): scipy's
    exact computation fails there and it falls back with a RuntimeWarning. The analysis
    returns that same p, names its method, and no warning reaches the user."""
    a, b = _lengths(164, 100), _lengths(168, 96)
    with pytest.warns(RuntimeWarning, match="Exact calculation unsuccessful"):
        expected = ks_2samp(a, b).pvalue  # what scipy does on its own
    assert expected == ks_2samp(a, b, method="asymp").pvalue
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning left would raise here
        assert ks_2samp_test(a, b) == (expected, "asymp")
    big = np.arange(20_000.0)
    assert ks_2samp_test(big, big + 0.5)[1] == "asymp"  # beyond 10,000: Smirnov's formula


def test_other_warnings_of_the_ks_test_still_reach_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    import fieldnav.core.analysis as analysis

    def warns_otherwise(a: object, b: object) -> object:
        warnings.warn("something else", RuntimeWarning, stacklevel=1)
        return ks_2samp(a, b)  # type: ignore[arg-type]

    monkeypatch.setattr(analysis, "ks_2samp", warns_otherwise)
    with pytest.warns(RuntimeWarning, match="something else"):
        assert ks_2samp_test(np.arange(5.0), np.arange(6.0))[1] == "exact"


def test_the_summary_names_each_p_values_method() -> None:
    g = Grid.create(5, 5, 4.0, 0.0, (33.6, -117.8))
    w = Weights.uniform(g, ("current",))
    rng = np.random.default_rng(3)
    w.values[0] = 1.0 + 9.0 * rng.random(g.n_edges)
    r = analyze(w, ["current"], 3)["current"]
    s = r.summary()
    for measure in ("cost", "length"):
        p, method = ks_2samp_test(r.sorted_samples[f"learned_{measure}"],
                                  r.sorted_samples[f"naive_{measure}"])
        assert s["ks_p"][measure] == p and s["ks_method"][measure] == method == r.ks_method(measure)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0, 1e6, allow_nan=False), min_size=1, max_size=60))
def test_quartiles_of_a_sorted_sample_are_numpys_bit_for_bit(values) -> None:  # type: ignore[no-untyped-def]
    x = np.sort(np.array(values))
    assert quartiles_of_sorted(x) == [float(v) for v in np.percentile(x, [25, 50, 75])]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(1, 40), min_size=1, max_size=200))
def test_lengths_sorted_by_counting_equal_a_sort(values) -> None:  # type: ignore[no-untyped-def]
    x = np.array(values, dtype=np.int64)
    np.testing.assert_array_equal(sorted_lengths(x), np.sort(x).astype(np.float64))
