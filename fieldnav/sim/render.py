"""A picture of a simulated world, to check a site's `sim:` section by eye before a session."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import to_rgb
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from fieldnav.core.files import atomic_write_bytes
from fieldnav.sim.world import World

_PALETTE = {
    "grass": "#7fb55a", "pavement": "#b4b4b4", "paved": "#b4b4b4", "road": "#d9c9a3",
    "dirt": "#c29a6b", "tall_grass": "#c9d36a", "brush": "#8a9a4b", "scrub": "#4d6a2c",
    "sand": "#e8d8a8", "water": "#6fa8dc", "gravel": "#a89f91", "mud": "#7b5e3b",
}
_FALLBACK = ("#e6c07b", "#9fc5e8", "#d5a6bd", "#b6d7a8", "#f9cb9c", "#a2c4c9")


def surface_colors(world: World) -> list[str]:
    """A colour per surface: its `color`, else one by name, else a fallback."""
    out = []
    for k, s in enumerate(world.surfaces):
        out.append(s.color or _PALETTE.get(s.name.lower(), _FALLBACK[k % len(_FALLBACK)]))
    return out


def render_world(
    world: World,
    grid_cells_xy: Mapping[tuple[int, int], tuple[float, float]] | None,
    out_png: Path,
    *,
    title: str | None = None,
    times_s: Sequence[float] = (),
) -> Path:
    """Draw surfaces, relief contours, crevasses, trees, pedestrian paths and the waypoints.

    `grid_cells_xy` maps (row, col) to local (x, y) metres; `times_s` marks where the
    pedestrians are at those times.
    """
    cells = dict(grid_cells_xy or {})
    if cells:
        xy = np.array(list(cells.values()), dtype=float)
        pad = 6.0
        xmin, ymin = xy.min(axis=0) - pad
        xmax, ymax = xy.max(axis=0) + pad
    else:
        xmin, ymin, xmax, ymax = world.bounds()
    res = max(0.05, max(xmax - xmin, ymax - ymin) / 700.0)
    xs = np.arange(xmin, xmax + res, res)
    ys = np.arange(ymin, ymax + res, res)
    gx, gy = np.meshgrid(xs, ys)
    surf = world.surface_at(gx, gy)
    height = world.height_at(gx, gy)

    colors = surface_colors(world)
    rgb = np.array([to_rgb(c) for c in colors])
    # hill shading: light from the north-west, so the relief reads at a glance
    dzdy, dzdx = np.gradient(height, res)
    shade = np.clip(1.0 + 0.5 * (-dzdx + dzdy) / np.sqrt(1 + dzdx**2 + dzdy**2), 0.7, 1.15)
    img = np.clip(rgb[surf] * shade[..., None], 0, 1)

    fig, ax = plt.subplots(figsize=(9.5, 8.6), dpi=130)
    ax.imshow(img, origin="lower", extent=(xs[0] - res / 2, xs[-1] + res / 2,
                                           ys[0] - res / 2, ys[-1] + res / 2),
              interpolation="bilinear", zorder=0)
    # hills only (smooth part): crevasses would crowd the contour lines
    if world.hills:
        hills_only = np.zeros_like(height)
        for h in world.hills:
            hills_only += h.height * np.exp(-0.5 * ((gx - h.x) ** 2 + (gy - h.y) ** 2)
                                            / h.sigma**2)
        span = float(hills_only.max() - hills_only.min())
        if span > 0.05:
            # every 0.25 m, or a rounder step on tall relief: a 1 km hill asked for 4,000
            # levels (and 1e6 m for 4 million: minutes and gigabytes before a picture)
            step = max(0.25, float(np.ceil(span / 40 / 0.25) * 0.25))
            levels = np.arange(np.floor(hills_only.min() / step) * step,
                               hills_only.max() + step, step)
            cs = ax.contour(gx, gy, hills_only, levels=levels, colors="#5b4636",
                            linewidths=0.6, alpha=0.55, zorder=1)
            ax.clabel(cs, fmt="%.2g m", fontsize=6, inline=True)
    for ho in world.hollows:
        ax.add_patch(Circle((ho.x, ho.y), ho.radius + 0.5 * ho.wall, facecolor="#5a3a1e",
                            edgecolor="#3b2414", alpha=0.55, lw=1.2, zorder=2))
    for cr in world.crevasses:
        ax.plot(cr.points[:, 0], cr.points[:, 1], color="#3b2414",
                lw=max(1.2, cr.width * 3.2), solid_capstyle="round", alpha=0.85, zorder=2)
    for p in world.pedestrians:
        path = p.path if p.mode == "bounce" else np.vstack((p.path, p.path[:1]))
        ax.plot(path[:, 0], path[:, 1], ls=(0, (4, 3)), color="#c2185b", lw=1.3, zorder=3)
        for t in times_s:
            pos = p.position(t)
            if pos is not None:
                ax.add_patch(Circle(pos, p.radius, color="#c2185b", zorder=6))
    for tree in world.trees:
        ax.add_patch(Circle((tree.x, tree.y), max(tree.radius * 4.0, 1.0), color="#2e7d32",
                            alpha=0.35, lw=0, zorder=4))
        ax.add_patch(Circle((tree.x, tree.y), tree.radius, facecolor="#5d4037", edgecolor="black",
                            lw=0.6, zorder=5))
    if cells:
        pts = np.array(list(cells.values()), dtype=float)
        ax.scatter(pts[:, 0], pts[:, 1], s=26, c="white", edgecolors="black", linewidths=0.8,
                   zorder=7)
        for (r, c), (x, y) in cells.items():
            ax.annotate(f"({r},{c})", (x, y), xytext=(3, 3), textcoords="offset points",
                        fontsize=6.5, zorder=8,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.7})
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    if title:
        ax.set_title(title)
    handles: list[Patch | Line2D] = []
    present = set(np.unique(surf).tolist())
    for k, s in enumerate(world.surfaces):
        if k in present:
            tags: list[str] = [s.traversability]
            if s.traversability == "slow":
                tags[0] = f"slow x{s.speed_factor:g}"
            if world.lidar_visible(k):
                tags.append("LiDAR-visible")
            handles.append(Patch(color=colors[k], label=f"{s.name} ({s.current_a:g} A; "
                                                        f"{', '.join(tags)})"))
    if world.crevasses:
        handles.append(Line2D([], [], color="#3b2414", lw=3, label="crevasse (rut)"))
    if world.hollows:
        handles.append(Line2D([], [], marker="o", ls="", markersize=9, markerfacecolor="#5a3a1e",
                              markeredgecolor="#3b2414", alpha=0.7, label="washed-out hollow"))
    if world.trees:
        handles.append(Line2D([], [], marker="o", ls="", markerfacecolor="#5d4037",
                              markeredgecolor="black", label="tree trunk"))
    if world.pedestrians:
        handles.append(Line2D([], [], color="#c2185b", ls="--", label="pedestrian path"))
    if cells:
        handles.append(Line2D([], [], marker="o", ls="", markerfacecolor="white",
                              markeredgecolor="black", label="waypoint (row,col)"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5,
              frameon=False)
    out_png = Path(out_png)
    buf = io.BytesIO()  # rendered whole first: a full disk never leaves half a PNG in its place
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(out_png, buf.getvalue())
    return out_png


__all__ = ["render_world", "surface_colors"]
