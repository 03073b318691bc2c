from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid
from fieldnav.core.learning import eprop_update
from fieldnav.core.levy import levy_destination, mantegna_sigma
from fieldnav.core.params import ExplorationParams, LearningParams
from fieldnav.core.planner import plan
from fieldnav.core.weights import MAX_WEIGHT, Weights, load_weights, save_weights


def _setup() -> tuple[Grid, Weights]:
    g = Grid.create(4, 4, 1.0)
    return g, Weights.uniform(g, ("current", "obstacle"))


def test_eq5_by_hand_target_eligibility() -> None:
    g, w = _setup()
    path = [g.index(0, 0), g.index(1, 1), g.index(2, 2)]
    e = np.zeros(g.n)
    e[path[1]], e[path[2]] = 0.9, 1.0
    e[g.index(0, 1)] = 0.5  # a neighbour that fired: irrelevant under 'target'
    new, changes = eprop_update(w, path, {"current": [3.0, 5.0]}, e, LearningParams())
    into_1 = g.edge_dst == path[1]
    into_2 = g.edge_dst == path[2]
    np.testing.assert_allclose(new.of("current")[into_1], 1 + 0.5 * 0.9 * (3.0 - 1))
    np.testing.assert_allclose(new.of("current")[into_2], 1 + 0.5 * 1.0 * (5.0 - 1))
    untouched = ~(into_1 | into_2)
    np.testing.assert_array_equal(new.of("current")[untouched], 1.0)
    np.testing.assert_array_equal(new.of("obstacle"), 1.0)  # no observation, no update
    assert len(changes) == int(into_1.sum() + into_2.sum())
    np.testing.assert_array_equal(w.values, 1.0)  # the input is not modified



def test_a_cost_past_the_largest_delay_moves_the_weight_only_to_it(tmp_path: Path) -> None:
    """(scale x amps) ** 2 at an extreme scale: the checkpoint must still load and plan."""
    g, w = _setup()
    path = [g.index(0, 0), g.index(1, 1)]
    e = np.ones(g.n)
    new, changes = eprop_update(w, path, {"current": [2.25e6]}, e,
                                LearningParams(rate=1.0))
    into = g.edge_dst == path[1]
    np.testing.assert_array_equal(new.of("current")[into], MAX_WEIGHT)
    assert {c.cost for c in changes} == {MAX_WEIGHT}
    save_weights(new, tmp_path / "w.npz")
    assert np.array_equal(load_weights(tmp_path / "w.npz").values, new.values)


def test_source_eligibility_uses_the_senders_trace() -> None:
    g, w = _setup()
    path = [g.index(0, 0), g.index(0, 1)]
    e = np.zeros(g.n)
    e[g.index(0, 0)] = 0.8  # only this neighbour fired
    e[path[1]] = 1.0
    new, _ = eprop_update(w, path, {"current": [2.0]}, e,
                          LearningParams(eligibility="source"))
    changed = np.nonzero(new.of("current") != 1.0)[0]
    assert [(int(g.edge_src[k]), int(g.edge_dst[k])) for k in changed] == [(path[0], path[1])]
    assert new.of("current")[changed[0]] == pytest.approx(1 + 0.5 * 0.8 * 1.0)


def test_missing_observations_and_early_end() -> None:
    g, w = _setup()
    path = [g.index(0, 0), g.index(0, 1), g.index(0, 2)]
    e = np.ones(g.n)
    new, _ = eprop_update(w, path[:2], {"current": [float("nan")], "obstacle": [None]}, e,
                          LearningParams())
    np.testing.assert_array_equal(new.values, 1.0)
    with pytest.raises(FieldnavError, match="segment costs"):
        eprop_update(w, path[:2], {"current": [1.0, 2.0]}, e, LearningParams())


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(1.0, 50.0), min_size=1, max_size=6), st.floats(0.01, 1.0))
def test_weights_move_towards_cost_and_stay_in_range(costs, rate) -> None:  # type: ignore[no-untyped-def]
    g, w = _setup()
    path = [g.index(0, c) for c in range(min(4, len(costs) + 1))]
    obs = costs[: len(path) - 1]
    e = np.linspace(0.2, 1.0, g.n)
    new, _ = eprop_update(w, path, {"current": obs}, e, LearningParams(rate=rate))
    v = new.of("current")
    assert np.all(v >= 1.0)
    assert np.all(v <= max(obs) + 1e-12)
    for cell, c in zip(path[1:], obs, strict=False):
        into = g.edge_dst == cell
        assert np.all(np.abs(v[into] - c) <= np.abs(1.0 - c) + 1e-12)


def test_repeated_learning_converges_and_changes_the_plan() -> None:
    g = Grid.create(5, 5, 1.0)
    w = Weights.uniform(g, ("current",))
    wall = [g.index(r, 2) for r in range(1, 5)]
    for _ in range(30):
        path = [g.index(r, 2) for r in range(5)]
        e = np.ones(g.n)
        w, _ = eprop_update(w, path, {"current": [20.0] * 4}, e, LearningParams())
    into_wall = np.isin(g.edge_dst, wall)
    np.testing.assert_allclose(w.of("current")[into_wall], 20.0, rtol=1e-6)
    p = plan(g, w.of("current"), g.index(3, 0), g.index(3, 4))
    assert not set(p.path) & set(wall)


def test_mantegna_sigma_for_beta_1_5() -> None:
    assert mantegna_sigma(1.5) == pytest.approx(0.6965745, rel=1e-6)


def test_levy_destinations_are_valid_and_reproducible() -> None:
    g = Grid.create(7, 7, 4.7, exclude=[(3, 3), (3, 4)])
    params = ExplorationParams()
    a = np.random.default_rng(7)
    b = np.random.default_rng(7)
    cur = g.index(0, 0)
    seq_a, seq_b = [], []
    for _ in range(300):
        nxt = levy_destination(g, cur, a, params)
        seq_b.append(levy_destination(g, cur, b, params))
        seq_a.append(nxt)
        r0, c0 = g.cell(cur)
        r1, c1 = g.cell(nxt)
        assert g.active[nxt] and np.hypot(r1 - r0, c1 - c0) > 1.0
        cur = nxt
    assert seq_a == seq_b
    assert len(set(seq_a)) > 20  # it explores


def test_levy_falls_back_after_max_draws() -> None:
    g = Grid.create(1, 3, 1.0)
    rng = np.random.default_rng(0)
    dest = levy_destination(g, g.index(0, 0), rng, ExplorationParams(max_draws=1, step_scale=1e-9))
    assert dest == g.index(0, 2)
