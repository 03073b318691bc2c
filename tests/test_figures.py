"""The figures a paper takes: one colour scale per compared map, never-updated edges drawn as
such, integer ticks for lengths and trials, and no legend over the data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.quiver import Quiver

from fieldnav.app import figures
from fieldnav.core.analysis import analyze
from fieldnav.core.grid import Grid
from fieldnav.core.visits import entered_cells, never_updated
from fieldnav.core.weights import Weights, load_weights, save_weights
from fieldnav.sweep.figures import curves_figure, findings_figure


def small_weights() -> Weights:
    """A 5 x 5 grid where the robot entered the cells of row 0 and column 4 only."""
    g = Grid.create(5, 5, 4.0, 0.0, (33.6, -117.8))
    w = Weights.uniform(g, ("current", "obstacle"))
    rng = np.random.default_rng(3)
    for r, c in [(0, 1), (0, 2), (0, 3), (0, 4), (1, 4), (2, 4), (3, 4)]:
        into = g.edge_dst == g.index(r, c)
        w.values[0, into] = 1.0 + 9.0 * rng.random(int(into.sum()))  # current: up to 10
        w.values[1, into] = 1.0 + 2.0 * rng.random(int(into.sum()))  # obstacle: up to 3
    return w


def data_axes(fig: Figure) -> list[Axes]:
    """The panels (not the colour bars: those have no quiver or scatter of their own)."""
    return [ax for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>"]


def norms(ax: Axes) -> set[tuple[float, float]]:
    """The colour limits of every coloured artist in a panel."""
    out = set()
    for a in [*ax.collections]:
        if isinstance(a, Quiver | PathCollection) and a.get_array() is not None:
            out.add((float(a.norm.vmin), float(a.norm.vmax)))
    return out


def legends(fig: Figure) -> list[Legend]:
    found = list(fig.legends)
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            found.append(leg)
    return found


def assert_no_legend_over_data(fig: Figure) -> None:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    legs = legends(fig)
    assert legs, "the figure has no legend or key"
    for leg in legs:
        box = leg.get_window_extent(renderer)
        for ax in data_axes(fig):
            assert not box.overlaps(ax.get_window_extent(renderer)), (leg, ax.get_title())


@pytest.fixture(scope="module")
def weights() -> Weights:
    return small_weights()


def test_panels_of_one_map_share_one_colour_scale(weights: Weights) -> None:
    results = analyze(weights, ["current", "obstacle"], 3)
    wmap = figures.weight_map_figure(weights, ["current", "obstacle"], "t")
    paths = figures.example_paths_figure(weights, results, "t")
    for fig in (wmap, paths):
        panels = data_axes(fig)
        assert len(panels) == 2
        # one colour bar per map: the maps have different units (SPEC 6)
        assert sum(ax.get_label() == "<colorbar>" for ax in fig.axes) == 2
        for ax, name in zip(panels, ("current", "obstacle"), strict=True):
            updated = weights.of(name)[~never_updated(weights)]
            assert norms(ax) == {(1.0, float(updated.max()))}, name
    # the weight map and the example routes of a map: the same limits
    for a, b in zip(data_axes(wmap), data_axes(paths), strict=True):
        assert norms(a) == norms(b)
    assert norms(data_axes(wmap)[0]) != norms(data_axes(wmap)[1])


def test_never_updated_edges_are_dashed_grey_not_cheap_arrows(weights: Weights) -> None:
    fig = figures.weight_map_figure(weights, ["current"], "t")
    (ax,) = data_axes(fig)
    untouched = never_updated(weights)
    assert 0 < untouched.sum() < weights.grid.n_edges
    (q,) = [a for a in ax.collections if isinstance(a, Quiver)]
    assert int((~untouched).sum()) == q.N  # no arrow for an edge never updated
    assert float(np.min(q.get_array())) > 1.0  # so no arrow says "cheap" without data
    (never,) = [a for a in ax.collections if a.get_gid() == figures.NEVER_GID]
    assert isinstance(never, LineCollection)
    assert len(never.get_segments()) == int(untouched.sum())
    _offset, dashes = never.get_linestyles()[0]
    assert dashes  # dashed, not solid
    key = next(leg for leg in fig.legends if leg.get_gid() == figures.KEY_GID)
    texts = [t.get_text() for t in key.get_texts()]
    assert any("never updated" in t for t in texts) and any("j→i" in t for t in texts)
    # cells never entered (visits recorded) are hollow: no colour for them either
    entered = np.zeros(weights.grid.n, dtype=bool)
    entered[[weights.grid.index(0, 1), weights.grid.index(3, 4)]] = True
    fig = figures.weight_map_figure(weights, ["current"], "t", entered)
    (ax,) = data_axes(fig)
    (hollow,) = [a for a in ax.collections if a.get_gid() == "hollow-cells"]
    assert len(hollow.get_offsets()) == weights.grid.n - 2
    figures.pyplot().close("all")


def test_keys_and_legends_sit_outside_the_panels(weights: Weights) -> None:
    results = analyze(weights, ["current", "obstacle"], 3)
    for fig in (figures.weight_map_figure(weights, ["current", "obstacle"], "t"),
                figures.example_paths_figure(weights, results, "t"),
                figures.distributions_figure(results, "t")):
        assert_no_legend_over_data(fig)
    figures.pyplot().close("all")


def integer_ticks(values: np.ndarray) -> bool:  # type: ignore[type-arg]
    return bool(np.all(np.isclose(values, np.round(values))))


def test_lengths_and_trials_have_integer_ticks(weights: Weights) -> None:
    results = analyze(weights, ["current", "obstacle"], 3)
    fig = figures.distributions_figure(results, "t")
    fig.canvas.draw()
    length_axes = [ax for ax in fig.axes if ax.get_xlabel() == "waypoints in path"]
    assert len(length_axes) == 2
    for ax in length_axes:
        assert integer_ticks(ax.get_xticks()) and integer_ticks(ax.get_yticks())
    # a sweep of 3 trials: matplotlib alone would tick 1.00, 1.25, ...
    curve = {"trial": [1, 2, 3], "median": [5.0, 4.0, 3.5], "lo": [4.0, 3.0, 3.0],
             "hi": [6.0, 5.0, 4.0], "n": [2, 2, 2]}
    stat = {"median": 5.0, "lo": 4.5, "hi": 5.5, "n": 2}
    cell = {p: {"cost": [stat, stat, stat]} for p in ("learned", "naive")}
    groups = [{"label": f"learning.tau={t}", "seeds": [1, 2], "curves": {"current": curve},
               "maps": {"current": cell}} for t in (10, 25)]
    fig = curves_figure("aldrich-park", groups)
    fig.canvas.draw()
    (ax,) = data_axes(fig)
    assert integer_ticks(ax.get_xticks())
    assert_no_legend_over_data(fig)
    assert_no_legend_over_data(findings_figure("aldrich-park", groups))
    figures.pyplot().close("all")


def test_entered_cells_from_a_session_chain_and_from_legacy_visits(tmp_path: Path) -> None:
    w = small_weights()
    g = w.grid
    reached = [[[0, 0], [0, 1], [0, 2]], [[0, 2], [1, 3], [2, 4]]]
    for n, cells in enumerate(reached, start=1):
        w.provenance = {"trial": n, "session": "s1", "reached": cells}
        save_weights(w, tmp_path / f"trial-{n:04d}.weights.npz")
    last = tmp_path / "trial-0002.weights.npz"
    entered = entered_cells(load_weights(last), last)
    assert entered is not None
    assert sorted(g.cell(int(i)) for i in np.nonzero(entered)[0]) == [(0, 1), (0, 2), (1, 3),
                                                                      (2, 4)]
    # the start of trial 1 was never entered; a broken chain records nothing
    (tmp_path / "trial-0001.weights.npz").unlink()
    assert entered_cells(load_weights(last), last) is None
    assert entered_cells(load_weights(last), None) is None
    # a legacy import's visit counts
    w.provenance = {"source": "legacy-import", "visits": [0, 3] + [0] * (g.n - 2)}
    got = entered_cells(w, None)
    assert got is not None and got.tolist() == [False, True] + [False] * (g.n - 2)
    json.dumps(w.provenance)


@pytest.mark.parametrize("costs", [np.arange(4.0, 18.0).repeat(3),
                                   np.linspace(3.7, 31.0, 500), np.array([4.0, 4.0, 4.0])])
def test_cost_bins_centre_whole_numbers_and_cover_the_data(costs: np.ndarray) -> None:  # type: ignore[type-arg]
    bins = figures.cost_bins(costs)
    assert bins[0] <= costs.min() and bins[-1] >= np.percentile(costs, 99)
    width = np.diff(bins)
    assert np.allclose(width, width[0]) and 5 <= len(width) <= 120
    whole = np.arange(np.ceil(costs.min()), np.floor(np.percentile(costs, 99)) + 1)
    idx = np.searchsorted(bins, whole) - 1
    centres = (bins[idx] + bins[idx + 1]) / 2
    assert np.allclose(centres, whole)  # a route costing exactly n sits mid-bin, never on an edge


def test_the_table_and_the_titles_say_which_p_values_are_asymptotic() -> None:
    """Over 10,000 pairs scipy's p comes from Smirnov's limit distribution, not the exact one:
    a paper must say so, and the table and figure titles now do (they had printed both alike)."""
    from rich.console import Console

    from fieldnav.app.commands.core import ASYMPTOTIC_NOTE, analysis_table

    def shown(results: dict[str, object]) -> tuple[str, list[str]]:
        summary = {"maps": {m: r.summary() for m, r in results.items()},  # type: ignore[attr-defined]
                   "min_separation": 4}
        console = Console(record=True, width=240)
        console.print(analysis_table("test", summary))
        fig = figures.distributions_figure(results, "test")  # type: ignore[arg-type]
        return console.export_text(), [ax.get_title() for ax in fig.axes]

    few = analyze(small_weights())  # 5 x 5: a few dozen pairs, exact p
    assert {r.ks_method(m) for r in few.values() for m in ("cost", "length")} == {"exact"}
    text, titles = shown(dict(few))
    assert "*" not in text and "asymptotic" not in text
    assert titles and not any("asymptotic" in t for t in titles)

    g = Grid.create(12, 12, 4.0, 0.0, (33.6, -117.8))  # over 10,000 pairs: asymptotic p
    w = Weights.uniform(g, ("current",))
    w.values[0] = 1.0 + 9.0 * np.random.default_rng(5).random(w.values.shape[1])
    many = analyze(w)
    assert many["current"].pairs > 10_000
    assert {many["current"].ks_method(m) for m in ("cost", "length")} == {"asymp"}
    text, titles = shown(dict(many))
    naive_rows = [line for line in text.splitlines() if "Naive-" in line]
    assert len(naive_rows) == 2 and all(line.rstrip(" │").endswith("*") for line in naive_rows)
    words = " ".join(text.split())  # the caption wraps to the table's width
    assert " ".join(ASYMPTOTIC_NOTE.split()) in words and "the others exact" not in words
    assert all(t.endswith(", asymptotic)") for t in titles if "KS p" in t)
    mixed = many["current"].summary()
    mixed["ks_method"] = {"cost": "asymp", "length": "exact"}  # type: ignore[index]
    console = Console(record=True, width=240)
    console.print(analysis_table("test", {"maps": {"current": mixed}, "min_separation": 4}))
    text = console.export_text()
    rows = [line.rstrip(" │") for line in text.splitlines() if "Naive-" in line]
    assert [row.endswith("*") for row in rows] == [True, False]
    assert "the others exact" in " ".join(text.split())
