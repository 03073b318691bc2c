"""Figures a researcher would put in a paper: weight maps (Figs 4, 6), learned-vs-naive
distributions, and example learned and naive routes on the site (Figs 5, 7)."""

from __future__ import annotations

import io
from itertools import pairwise
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from fieldnav.core.analysis import MapAnalysis, example_pair
from fieldnav.core.files import atomic_write_bytes
from fieldnav.core.planner import plan
from fieldnav.core.weights import Weights

CMAP = "magma_r"


def draw_weight_map(ax: Axes, weights: Weights, name: str, labels: bool = True) -> None:
    """Cells coloured by mean incoming weight; one arrow per directed edge, shorter and darker
    the costlier it is (as in the paper's Figs 4 and 6)."""
    g = weights.grid
    w = weights.of(name)
    xy = g.xy
    means = weights.incoming_means(name)
    vmax = max(float(np.nanmax(w)), 1.0 + 1e-9)
    norm = Normalize(vmin=1.0, vmax=vmax)
    a, b = xy[g.edge_src], xy[g.edge_dst]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])[:, None]
    u = d / np.maximum(length, 1e-12)
    side = np.column_stack([-u[:, 1], u[:, 0]]) * g.spacing_m * 0.06  # keep the two directions apart
    rel = (w - 1.0) / max(vmax - 1.0, 1e-9)
    frac = 0.62 - 0.42 * rel  # costly edges draw shorter arrows
    tail = a + u * g.spacing_m * 0.16 + side
    tip = tail + u * (length * frac[:, None] - g.spacing_m * 0.16)
    # One quiver call: arrows coloured by cost and shortened the costlier they are.
    ax.quiver(tail[:, 0], tail[:, 1], tip[:, 0] - tail[:, 0], tip[:, 1] - tail[:, 1], w,
              cmap=CMAP, norm=norm, angles="xy", scale_units="xy", scale=1.0,
              width=0.0035 if g.n <= 100 else 0.0022, headwidth=4, headlength=4.5,
              headaxislength=4, zorder=2)
    act = g.active
    sc = ax.scatter(xy[act, 0], xy[act, 1], c=means[act], cmap=CMAP, norm=norm,
                    s=(170 if g.n <= 100 else 28), edgecolors="black", linewidths=0.5, zorder=3)
    if (~act).any():
        ax.scatter(xy[~act, 0], xy[~act, 1], marker="x", c="0.6", s=25, zorder=2,
                   label="excluded")
    if labels and g.n <= 100:
        for node in np.nonzero(act)[0]:
            r, c = g.cell(int(node))
            ax.annotate(f"{r},{c}", xy[node], xytext=(0, -12), textcoords="offset points",
                        ha="center", fontsize=6, color="0.25")
    cb = ax.figure.colorbar(sc, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label(f"{name} cost (mean of incoming weights)")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    pad = g.spacing_m * 0.7
    ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
    ax.set_ylim(xy[:, 1].min() - pad, xy[:, 1].max() + pad)


def _panels(count: int, width: float = 6.4, height: float = 5.8) -> tuple[Figure, list[Axes]]:
    """At most three panels a row; unused panels are hidden."""
    ncols = min(3, count)
    nrows = -(-count // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    flat = [ax for row in axes for ax in row]
    for ax in flat[count:]:
        ax.set_visible(False)
    return fig, flat[:count]


def weight_map_figure(weights: Weights, maps: list[str], title: str) -> Figure:
    fig, axes = _panels(len(maps))
    for ax, name in zip(axes, maps, strict=True):
        draw_weight_map(ax, weights, name)
        ax.set_title(f"{name} cost map")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def distributions_figure(results: dict[str, MapAnalysis], title: str) -> Figure:
    maps = list(results)
    fig, axes = plt.subplots(2, len(maps), figsize=(5.2 * len(maps), 7.0), squeeze=False)
    for col, name in enumerate(maps):
        r = results[name]
        ax = axes[0][col]
        hi = float(np.percentile(np.concatenate([r.learned_cost, r.naive_cost]), 99))
        bins = np.linspace(float(min(r.learned_cost.min(), r.naive_cost.min())), hi, 40)
        ax.hist(r.naive_cost, bins=bins, histtype="stepfilled", alpha=0.35, color="tab:gray",
                label=f"naive (median {np.median(r.naive_cost):.2f})")
        ax.hist(r.learned_cost, bins=bins, histtype="step", lw=2, color="tab:blue",
                label=f"learned (median {np.median(r.learned_cost):.2f})")
        ax.set_title(f"{name}: path cost  (KS p = {r.ks_p('cost'):.3g})")
        ax.set_xlabel(f"{name} cost of path (learned weights)")
        ax.set_ylabel("pairs")
        ax.legend(fontsize=8)
        ax = axes[1][col]
        lo = int(min(r.learned_length.min(), r.naive_length.min()))
        top = int(max(r.learned_length.max(), r.naive_length.max()))
        edges = np.arange(lo - 0.5, top + 1.5)
        ax.hist([r.naive_length, r.learned_length], bins=edges, color=["tab:gray", "tab:blue"],
                label=["naive", "learned"], rwidth=0.85)
        ax.set_title(f"{name}: path length  (KS p = {r.ks_p('length'):.3g})")
        ax.set_xlabel("waypoints in path")
        ax.set_ylabel("pairs")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def example_paths_figure(
    weights: Weights, results: dict[str, MapAnalysis], title: str,
    pair: tuple[int, int] | None = None,
) -> Figure:
    """Per map: the learned route against the naive one for one (start, goal) pair."""
    g = weights.grid
    maps = list(results)
    if pair is None:
        pair = example_pair(weights, results)
    start, goal = pair
    naive = plan(g, np.ones(g.n_edges), start, goal)
    fig, axes = _panels(len(maps))
    for ax, name in zip(axes, maps, strict=True):
        draw_weight_map(ax, weights, name, labels=False)
        learned = plan(g, weights.of(name), start, goal)
        w = weights.of(name)
        for route, colour, label, lw in (
            (naive.path, "tab:gray", "naive", 5),
            (learned.path, "tab:cyan", "learned", 3),
        ):
            pts = g.xy[route]
            cost = sum(float(w[g.edge_id(a, b)]) for a, b in pairwise(route))
            ax.add_collection(LineCollection([pts], colors=colour, linewidths=lw, zorder=4,
                                             alpha=0.9, label=f"{label}: cost {cost:.2f}, "
                                             f"{len(route)} waypoints"))
        ax.scatter([g.xy[start, 0]], [g.xy[start, 1]], marker="o", s=160, c="limegreen",
                   edgecolors="k", zorder=5, label=f"start {g.cell(start)}")
        ax.scatter([g.xy[goal, 0]], [g.xy[goal, 1]], marker="*", s=260, c="gold", edgecolors="k",
                   zorder=5, label=f"goal {g.cell(goal)}")
        ax.legend(fontsize=7, loc="upper left", framealpha=0.85)
        ax.set_title(f"routes planned on the {name} map")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    return plt


def save_figure(fig: Figure, path: Path) -> None:
    """Render in memory, then replace the file atomically: a PNG on disk is always complete."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=130, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
