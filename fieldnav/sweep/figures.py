"""Figures of a sweep: learning curves with their band over seeds, and each parameter set's
learned-against-naive median costs with their intervals (how robust the paper's finding is)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from fieldnav.core.text import plural


def _save(fig: Figure, path: Path) -> None:
    """Render to a temporary file and rename, so a PNG on disk is always complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    tmp.replace(path)


def _nan(values: list[float | None]) -> list[float]:
    return [float("nan") if v is None else float(v) for v in values]


def _key_below(fig: Figure, axes: list[Axes]) -> None:
    """One legend for all panels (they share their entries), below them, never over the data."""
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="outside lower center",
                   ncols=min(3, len(handles)), fontsize=7, frameon=False)


def curves_figure(site: str, groups: list[dict[str, Any]]) -> Figure:
    """Per cost map: median measured route cost against trial number, one line per parameter
    set, with the 95% interval over seeds as a band."""
    maps = list(dict.fromkeys(m for g in groups for m in g["curves"]))
    fig, axes = plt.subplots(1, max(1, len(maps)), figsize=(5.5 * max(1, len(maps)), 4.6),
                             squeeze=False, layout="constrained")
    for ax, m in zip(axes[0], maps, strict=False):
        for g in groups:
            c = g["curves"].get(m)
            if c is None:
                continue
            line = ax.plot(c["trial"], _nan(c["median"]),
                           label=f"{g['label']} ({plural(len(g['seeds']), 'seed')})")
            ax.fill_between(c["trial"], _nan(c["lo"]), _nan(c["hi"]), color=line[0].get_color(),
                            alpha=0.2, linewidth=0)
        ax.set_title(f"{site}: {m} cost of the driven route")
        ax.set_xlabel("trial")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # trials are whole numbers
        ax.set_ylabel(f"measured {m} cost (median, 95% interval)")
    _key_below(fig, list(axes[0]))
    return fig


def findings_figure(site: str, groups: list[dict[str, Any]]) -> Figure:
    """Per cost map: each parameter set's median learned and naive route cost (the Tables'
    50th percentile), median over seeds with the 95% interval as error bars."""
    maps = list(dict.fromkeys(m for g in groups for m in g["maps"]))
    fig, axes = plt.subplots(1, max(1, len(maps)), figsize=(5.5 * max(1, len(maps)), 4.6),
                             squeeze=False, layout="constrained")
    for ax, m in zip(axes[0], maps, strict=False):
        for k, planner in enumerate(("learned", "naive")):
            xs, ys, lo, hi = [], [], [], []
            for i, g in enumerate(groups):
                cell = g["maps"].get(m)
                if cell is None or cell[planner]["cost"][1]["median"] is None:
                    continue
                s = cell[planner]["cost"][1]
                xs.append(i + (k - 0.5) * 0.2)
                ys.append(s["median"])
                lo.append(s["median"] - s["lo"])
                hi.append(s["hi"] - s["median"])
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=planner)
        ax.set_xticks(range(len(groups)), [g["label"] for g in groups], rotation=20, fontsize=7,
                      ha="right")
        ax.set_title(f"{site}: median {m} cost of a route")
        ax.set_ylabel("median over pairs (median over seeds, 95% interval)")
    _key_below(fig, list(axes[0]))
    return fig


def write_figures(summary: dict[str, Any], out: Path) -> list[Path]:
    written = []
    sites = list(dict.fromkeys(g["site"] for g in summary["groups"]))
    for site in sites:
        groups = [g for g in summary["groups"] if g["site"] == site and g["seeds"]]
        if not groups:
            continue
        for name, make in (("curves", curves_figure), ("findings", findings_figure)):
            path = out / f"{site}-{name}.png"
            _save(make(site, groups), path)
            written.append(path)
    return written
