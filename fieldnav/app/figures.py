"""Figures a researcher would put in a paper: weight maps (Figs 4, 6), learned-vs-naive
distributions, and example learned and naive routes on the site (Figs 5, 7).

Conventions every figure keeps: one colour scale per cost map (the maps have different units,
SPEC 6, so each has its own colour bar; every panel of the same map uses the same limits), a key
that says what an arrow means, edges never updated drawn as such rather than as cheap ones, and
legends and keys outside the axes so that no cell is hidden.
"""

from __future__ import annotations

import io
from itertools import pairwise
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerPatch
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrow
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

from fieldnav.core.analysis import MapAnalysis, example_pair
from fieldnav.core.files import atomic_write_bytes
from fieldnav.core.planner import plan
from fieldnav.core.visits import initial_weight, never_updated
from fieldnav.core.weights import Weights

CMAP = "magma_r"
NEVER_COLOUR = "0.62"
NEVER_STYLE = (0, (2.5, 2.0))  # dashes: an edge never updated
NEVER_GID = "never-updated"  # the gid of the artist drawing never-updated edges
KEY_GID = "key"  # the gid of a figure's key (legend) of the encoding
ROUTES = (("tab:cyan", "learned", 3.0), ("tab:gray", "naive", 5.0))  # colour, name, width


def map_norm(weights: Weights, name: str) -> Normalize:
    """The one colour scale of a cost map: from the initial weight (the cheapest a weight can
    be) to the largest learned weight. Every panel that shows this map uses it."""
    lo = initial_weight(weights)
    w = weights.of(name)[~never_updated(weights)]
    hi = float(w.max()) if w.size else lo + 1.0  # nothing learned: a unit span, not a dot
    return Normalize(vmin=lo, vmax=max(hi, lo + 1e-6))


def _cell_size(n: int) -> float:
    return 170.0 if n <= 100 else 30.0


def draw_weight_map(ax: Axes, weights: Weights, name: str, norm: Normalize,
                    entered: NDArray[np.bool_] | None = None, labels: bool = True,
                    colorbar: bool = True) -> None:
    """Cells coloured by mean incoming weight; one arrow per directed edge j -> i, drawn from j
    towards i on its right-hand side, coloured by its weight and shorter the costlier (as in the
    paper's Figs 4 and 6). Edges never updated are grey dashes, never coloured as cheap."""
    g = weights.grid
    w = weights.of(name)
    xy = g.xy
    untouched = never_updated(weights)
    a, b = xy[g.edge_src], xy[g.edge_dst]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])[:, None]
    u = d / np.maximum(length, 1e-12)
    side = np.column_stack([u[:, 1], -u[:, 0]]) * g.spacing_m * 0.07  # keep the two directions apart
    vmin, vmax = norm.vmin, norm.vmax
    assert vmin is not None and vmax is not None  # map_norm always sets both
    rel = np.clip((w - vmin) / max(vmax - vmin, 1e-9), 0.0, 1.0)
    frac = 0.62 - 0.3 * rel  # costly edges draw shorter arrows
    tail = a + u * g.spacing_m * 0.16 + side
    tip = tail + u * (length * frac[:, None] - g.spacing_m * 0.16)
    live = ~untouched
    if live.any():
        ax.quiver(tail[live, 0], tail[live, 1], (tip - tail)[live, 0], (tip - tail)[live, 1],
                  w[live], cmap=CMAP, norm=norm, angles="xy", scale_units="xy", scale=1.0,
                  width=0.0035 if g.n <= 100 else 0.0022, headwidth=4, headlength=4.5,
                  headaxislength=4, zorder=2)
    if untouched.any():
        full = tail + u * (length * 0.62 - g.spacing_m * 0.16)
        segs = list(np.stack([tail[untouched], full[untouched]], axis=1))
        ax.add_collection(LineCollection(segs, colors=NEVER_COLOUR, linestyles=[NEVER_STYLE],
                                         linewidths=0.8 if g.n <= 100 else 0.5, zorder=1,
                                         gid=NEVER_GID))
    act = g.active
    means = weights.incoming_means(name)
    # a cell is hollow when nothing was learned about entering it: never entered where the
    # file records visits, otherwise every incoming edge still at the initial weight
    into_untouched = np.bincount(g.edge_dst, weights=(~untouched).astype(float), minlength=g.n) == 0
    hollow = act & (~entered if entered is not None else into_untouched)
    full_cells = act & ~hollow
    s = _cell_size(g.n)
    ax.scatter(xy[full_cells, 0], xy[full_cells, 1], c=means[full_cells], cmap=CMAP,
                    norm=norm, s=s, edgecolors="black", linewidths=0.5, zorder=3)
    if hollow.any():
        ax.scatter(xy[hollow, 0], xy[hollow, 1], s=s, facecolors="white", edgecolors="0.45",
                   linewidths=0.8, linestyles="--", zorder=3, gid="hollow-cells")
    if (~act).any():
        ax.scatter(xy[~act, 0], xy[~act, 1], marker="x", c="0.6", s=25, zorder=2,
                   gid="excluded-cells")
    if labels and g.n <= 100:
        for node in np.nonzero(act)[0]:
            r, c = g.cell(int(node))
            ax.annotate(f"{r},{c}", xy[node], xytext=(0, -13), textcoords="offset points",
                        ha="center", va="top", fontsize=7, color="0.2", zorder=4)
    if colorbar:
        # from the norm, not from the cells: a map with no entered cell still has its scale
        cb = ax.figure.colorbar(ScalarMappable(norm=norm, cmap=CMAP), ax=ax, shrink=0.85, pad=0.02)
        cb.set_label(f"{name} weight D[j→i] = spike delay (cell: mean of incoming)")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    pad = g.spacing_m * 0.7
    ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
    ax.set_ylim(xy[:, 1].min() - pad, xy[:, 1].max() + pad)


def _arrow_patch(legend: Any, orig_handle: Artist, xdescent: float, ydescent: float,
                 width: float, height: float, fontsize: float) -> FancyArrow:
    """A legend handle drawn as the arrow it stands for (its length taken from the handle)."""
    orig = orig_handle
    assert isinstance(orig, FancyArrow)
    frac = float(getattr(orig, "_key_frac", 1.0))
    return FancyArrow(0, height / 2, width * frac, 0, width=height * 0.18,
                      head_width=height * 0.7, head_length=height * 0.6,
                      length_includes_head=True, color=orig.get_facecolor())


def encoding_key(fig: Figure, weights: Weights, entered: NDArray[np.bool_] | None,
                 extra: list[tuple[Artist, str]] | None = None) -> None:
    """The figure's key, below every panel: what an arrow, a dash and a cell mean."""
    cmap = plt.get_cmap(CMAP)
    cheap = FancyArrow(0, 0, 1, 0, color=cmap(0.12))
    costly = FancyArrow(0, 0, 1, 0, color=cmap(0.9))
    costly._key_frac = 0.5  # type: ignore[attr-defined]
    g = weights.grid
    s = _cell_size(g.n) ** 0.5 * 0.8
    start = initial_weight(weights)
    items: list[tuple[Artist, str]] = [
        (cheap, "edge j→i (from cell j towards i, on its right): light and long = cheap, "
                f"weight near {start:g} (a spike crosses in {start:g} step)"),
        (costly, "dark and short = costly: weight D[j→i] = delay of a spike sent along it "
                 "(colour bar)"),
        (Line2D([], [], color=NEVER_COLOUR, linestyle=NEVER_STYLE, lw=1.2),
         f"edge never updated: weight still the initial {start:g} in every map (no data)"),
        (Line2D([], [], marker="o", ls="", ms=s, mfc=cmap(0.5), mec="black"),
         "cell: mean weight of the edges entering it"),
        (Line2D([], [], marker="o", ls="", ms=s, mfc="white", mec="0.45"),
         "cell never entered (visits recorded)" if entered is not None
         else "cell with no updated incoming edge"),
    ]
    if (~g.active).any():
        items.append((Line2D([], [], marker="x", ls="", color="0.6"), "excluded cell"))
    items += extra or []
    leg = fig.legend([h for h, _ in items], [t for _, t in items], loc="outside lower center",
                     ncols=2, fontsize=8, frameon=False,
                     handler_map={FancyArrow: HandlerPatch(patch_func=_arrow_patch)})
    leg.set_gid(KEY_GID)


def _panels(count: int, width: float = 6.4, height: float = 5.6) -> tuple[Figure, list[Axes]]:
    """At most three panels a row, laid out so that colour bars and the key fit outside."""
    ncols = min(3, count)
    nrows = -(-count // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows + 1.2),
                             squeeze=False, layout="constrained")
    flat = [ax for row in axes for ax in row]
    for ax in flat[count:]:
        ax.set_visible(False)
    return fig, flat[:count]


def weight_map_figure(weights: Weights, maps: list[str], title: str,
                      entered: NDArray[np.bool_] | None = None) -> Figure:
    """One panel per cost map, each with its own colour bar: the maps' costs have different
    units (SPEC 6: squared scaled amperes, an obstacle fraction mapped to 1..5)."""
    fig, axes = _panels(len(maps))
    for ax, name in zip(axes, maps, strict=True):
        draw_weight_map(ax, weights, name, map_norm(weights, name), entered)
        ax.set_title(f"{name} cost map")
    encoding_key(fig, weights, entered)
    fig.suptitle(title)
    return fig


def _legend_below(ax: Axes, ncols: int = 2) -> None:
    """The axes' legend under its x label, never over the data."""
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncols=ncols,
              frameon=False)


def _p_text(p: float, method: str) -> str:
    """As the table prints it: a p-value that underflowed is below 1e-300, not 0, and one from
    the asymptotic distribution says so (see ``fieldnav.core.analysis.ks_2samp_test``)."""
    text = "< 1e-300" if p == 0.0 else f"= {p:.3g}"
    return text + ", asymptotic" if method == "asymp" else text


def cost_bins(costs: NDArray[np.float64], about: int = 40) -> NDArray[np.float64]:
    """About ``about`` bins up to the 99th percentile, of width 1/k (or a whole number) with
    whole numbers at bin centres: many routes cost exactly an integer (edges still at 1.0, an
    obstacle-free map), and bins that straddle integers unevenly draw a comb that is not there."""
    lo = float(costs.min())
    hi = max(float(np.percentile(costs, 99)), lo + 1.0)  # every cost equal: still a unit span
    raw = (hi - lo) / about
    width = 1.0 / max(1, round(1.0 / raw)) if raw < 1.0 else float(np.ceil(raw))
    first = np.floor(lo) - width / 2
    while first + width <= lo:
        first += width
    out: NDArray[np.float64] = np.arange(first, hi + width, width)
    return out


def distributions_figure(results: dict[str, MapAnalysis], title: str) -> Figure:
    maps = list(results)
    fig, axes = plt.subplots(2, len(maps), figsize=(5.4 * len(maps), 8.0), squeeze=False,
                             layout="constrained")
    for col, name in enumerate(maps):
        r = results[name]
        ax = axes[0][col]
        bins = cost_bins(np.concatenate([r.learned_cost, r.naive_cost]))
        ax.hist(r.naive_cost, bins=bins, histtype="stepfilled", alpha=0.35, color="tab:gray",
                label=f"naive (median {np.median(r.naive_cost):.2f})")
        ax.hist(r.learned_cost, bins=bins, histtype="step", lw=2, color="tab:blue",
                label=f"learned (median {np.median(r.learned_cost):.2f})")
        p_cost = _p_text(r.ks_p("cost"), r.ks_method("cost"))
        ax.set_title(f"{name}: path cost  (KS p {p_cost})")
        ax.set_xlabel(f"{name} cost of path (learned weights; top 1% beyond the axis)")
        ax.set_ylabel("pairs")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        _legend_below(ax)
        ax = axes[1][col]
        lo = int(min(r.learned_length.min(), r.naive_length.min()))
        top = int(max(r.learned_length.max(), r.naive_length.max()))
        edges = np.arange(lo - 0.5, top + 1.5)  # one bin per whole number of waypoints
        ax.hist([r.naive_length, r.learned_length], bins=edges, color=["tab:gray", "tab:blue"],
                label=[f"naive (median {np.median(r.naive_length):g})",
                       f"learned (median {np.median(r.learned_length):g})"], rwidth=0.85)
        p_length = _p_text(r.ks_p("length"), r.ks_method("length"))
        ax.set_title(f"{name}: path length  (KS p {p_length})")
        ax.set_xlabel("waypoints in path")
        ax.set_ylabel("pairs")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        _legend_below(ax)
    fig.suptitle(title)
    return fig


def example_paths_figure(
    weights: Weights, results: dict[str, MapAnalysis], title: str,
    pair: tuple[int, int] | None = None, entered: NDArray[np.bool_] | None = None,
) -> Figure:
    """Per map: the learned route against the naive one for one (start, goal) pair, over that
    map's weights drawn on the same colour scale as in the weight-map figure."""
    g = weights.grid
    maps = list(results)
    if pair is None:
        pair = example_pair(weights, results)
    start, goal = pair
    naive = plan(g, np.ones(g.n_edges), start, goal)
    fig, axes = _panels(len(maps), height=6.4)
    for ax, name in zip(axes, maps, strict=True):
        draw_weight_map(ax, weights, name, map_norm(weights, name), entered, labels=False)
        learned = plan(g, weights.of(name), start, goal)
        w = weights.of(name)
        said: list[str] = []
        # the naive route first and wider, so the learned one stays visible where they agree
        for route, (colour, label, lw) in ((naive.path, ROUTES[1]), (learned.path, ROUTES[0])):
            pts = g.xy[route]
            cost = sum(float(w[g.edge_id(a, b)]) for a, b in pairwise(route))
            ax.add_collection(LineCollection([pts], colors=colour, linewidths=lw, zorder=4,
                                             alpha=0.9, gid=f"{label}-route"))
            said.insert(0, f"{label}: cost {cost:.2f}, {len(route)} waypoints")
        ax.scatter([g.xy[start, 0]], [g.xy[start, 1]], marker="o", s=160, c="limegreen",
                   edgecolors="k", zorder=5)
        ax.scatter([g.xy[goal, 0]], [g.xy[goal, 1]], marker="*", s=260, c="gold", edgecolors="k",
                   zorder=5)
        # the numbers go in the title, the styles in the key: nothing is drawn over the cells
        ax.set_title(f"routes planned on the {name} map, {g.cell(start)} to {g.cell(goal)}\n"
                     + "; ".join(said), fontsize=10)
    routes: list[tuple[Artist, str]] = [
        (Line2D([], [], color=c, lw=lw), f"{label} route (cost under that panel's map)")
        for c, label, lw in ROUTES]
    routes += [(Line2D([], [], marker="o", ls="", ms=11, mfc="limegreen", mec="k"), "start"),
               (Line2D([], [], marker="*", ls="", ms=15, mfc="gold", mec="k"), "goal")]
    encoding_key(fig, weights, entered, routes)
    fig.suptitle(title)
    return fig


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    return plt


def png_bytes(fig: Figure) -> bytes:
    """The figure rendered to PNG in memory (and closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=130, format="png")
    plt.close(fig)
    return buf.getvalue()


def save_figure(fig: Figure, path: Path) -> None:
    """Render in memory, then replace the file atomically: a PNG on disk is always complete."""
    atomic_write_bytes(path, png_bytes(fig))
