"""The simulated world: surfaces, relief, trees and pedestrians, parsed from a site's `sim:`.

Coordinates are local east/north metres about the site datum (waypoint cell (0, 0) is at (0, 0)).
Exact geometry (`surface_at`, `height_at`, ...) is vectorised numpy for tests and tools; the hot
loops of the physics and the LiDAR use rasters of the same geometry (`World.raster`, 0.1 m cells)
built once, lazily, so that a simulated second costs microseconds, not milliseconds.

The `sim:` section (every length in metres, currents in amperes)::

    surfaces:                        # name -> how it drives and whether the LiDAR sees it
      grass: {current_a: 0.115,      # per-side rolling current at 0.5 m/s on the flat
              current_noise_a: 0.02, # sd of the per-sample current noise (default 0)
              traversability: free,  # free | slow | impassable (default free)
              speed_factor: 1.0,     # ground speed / wheel speed when slow (0 < f <= 1)
              lidar_height_m: 0.08,  # vegetation height; seen if above scan_plane_height_m
              color: "#7fb55a"}      # optional, for `fieldnav sim show`
    default_surface: grass
    regions:                         # later entries win
      - {type: polygon, surface: S, points: [[x, y], ...]}         # >= 3 points
      - {type: circle, surface: S, x: X, y: Y, radius: R}
      - {type: road, surface: S, points: [[x, y], ...], width: W}  # polyline, >= 2 points
    obstacles:
      trees: [{x: X, y: Y, radius: R, height: H}]   # trunks: block the robot, seen by LiDAR
    relief:
      hills: [{x: X, y: Y, sigma: S, height: H}]    # Gaussian; height < 0 makes a pit
      crevasses: [{points: [[x, y], ...], depth: D, width: W}]  # ditches, cos^2 profile
      hollows: [{x: X, y: Y, radius: R, depth: D, wall: W}]  # flat floor, steep cos^2 wall
    pedestrians:                     # moving cylinders, a pure function of time
      - {path: [[x, y], ...], speed_mps: 1.2, radius: 0.25, mode: bounce | loop,
         offset_s: 0, every_s: 150, visible_s: 40}   # optional: "comes by now and then"
    scan_plane_height_m: 0.3         # optional: the LiDAR mount height used for visibility
    raster_res_m: 0.1                # optional
    extent: [xmin, ymin, xmax, ymax] # optional: the simulated area (default: features + 15 m)

A site's `sim:` mapping becomes a World with `world_from_mapping(site.sim, site.source)`.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from fieldnav.core.config import Section, quote
from fieldnav.core.errors import FieldnavError

FloatArray = NDArray[np.float64]
Traversability = Literal["free", "slow", "impassable"]
TRAVERSABILITY: tuple[str, ...] = ("free", "slow", "impassable")


@dataclass(frozen=True, slots=True)
class Surface:
    """How a kind of ground drives (current, speed) and whether the LiDAR sees it."""

    name: str
    current_a: float  # per-side rolling current at 0.5 m/s on the flat
    current_noise_a: float  # standard deviation of per-sample current noise
    traversability: Traversability
    speed_factor: float = 1.0  # ground speed / wheel speed on a `slow` surface
    lidar_height_m: float = 0.0  # vegetation height; seen when above the scan plane
    color: str | None = None  # for render only


@dataclass(frozen=True, slots=True)
class PolygonRegion:
    surface: int
    points: FloatArray  # (n, 2)


@dataclass(frozen=True, slots=True)
class CircleRegion:
    surface: int
    x: float
    y: float
    radius: float


@dataclass(frozen=True, slots=True)
class RoadRegion:
    """A polyline with a width: a road, a track, a strip of anything."""

    surface: int
    points: FloatArray  # (n, 2)
    width: float


Region = PolygonRegion | CircleRegion | RoadRegion


@dataclass(frozen=True, slots=True)
class Tree:
    x: float
    y: float
    radius: float
    height: float


@dataclass(frozen=True, slots=True)
class Hill:
    """A Gaussian bump (height > 0) or pit (height < 0)."""

    x: float
    y: float
    sigma: float
    height: float


@dataclass(frozen=True, slots=True)
class Crevasse:
    """A linear ditch (rain-cut): depth at the centre line, cos^2 profile across `width`."""

    points: FloatArray  # (n, 2)
    depth: float
    width: float


@dataclass(frozen=True, slots=True)
class Hollow:
    """A washed-out hole: a flat floor `depth` down within `radius`, then a steep wall
    (cos^2 profile over `wall` metres) up to the surrounding ground. Dropping in over the
    wall pitches the robot down hard; driving out is a climb."""

    x: float
    y: float
    radius: float
    depth: float
    wall: float


@dataclass(frozen=True, slots=True)
class Pedestrian:
    """A walking cylinder, a pure function of time: along `path` at `speed_mps`.

    `mode` loop: path is closed and walked round; bounce: walked there and back. With
    `every_s`, the person only appears for `visible_s` out of every `every_s` seconds (walking the
    path from its start each time): "occasional foot traffic".
    """

    path: FloatArray  # (n, 2)
    speed_mps: float
    radius: float = 0.25
    mode: Literal["loop", "bounce"] = "bounce"
    offset_s: float = 0.0
    every_s: float | None = None
    visible_s: float | None = None

    def position(self, t: float) -> tuple[float, float] | None:
        """Where the person is at time `t`, or None while away."""
        tt = t + self.offset_s
        if self.every_s is not None:
            tt = tt % self.every_s
            if self.visible_s is not None and tt >= self.visible_s:
                return None
        pts = self.path.tolist()
        if self.mode == "loop" and pts[0] != pts[-1]:
            pts.append(pts[0])
        lens = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(pts)]
        total = sum(lens)
        if total <= 0.0:
            return float(pts[0][0]), float(pts[0][1])
        s = tt * self.speed_mps
        if self.mode == "loop":
            s %= total
        else:
            s %= 2.0 * total
            if s > total:
                s = 2.0 * total - s
        for k, seg in enumerate(lens):
            if s <= seg or k == len(lens) - 1:
                f = 0.0 if seg == 0.0 else min(s / seg, 1.0)
                a, b = pts[k], pts[k + 1]
                return a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
            s -= seg
        raise AssertionError("unreachable")


@dataclass(frozen=True, slots=True)
class Raster:
    """The world sampled on a regular grid (node (i, j) at x0 + j*res, y0 + i*res)."""

    x0: float
    y0: float
    res: float
    height: FloatArray  # ground height, bilinear between nodes
    top: NDArray[np.float32]  # ground + vegetation above the scan plane: what a beam can hit
    smooth: FloatArray  # the hills alone, on a coarse grid (cache-friendly), bilinear
    smooth_res: float  # its node spacing (a multiple of `res`, same origin)
    detail_max: NDArray[np.float32]  # (levels, ., .): block maxima of top - smooth
    slope_max: NDArray[np.float32]  # (levels, ., .): block maxima of |grad smooth|
    step_radius: FloatArray  # metres, increasing: the safe step of each level
    step_block: NDArray[np.int64]  # block size of each level, in cells
    top_slope: NDArray[np.float32]  # per level-0 block (+ neighbours): max |grad top|
    surface: NDArray[np.int64]  # surface index per node (nearest node)
    clearance: FloatArray  # distance to the nearest impassable node, metres (inf if none)
    speed_factor: FloatArray  # per surface index
    current_a: FloatArray  # per surface index
    current_noise_a: FloatArray  # per surface index


@dataclass(eq=False)
class World:
    """A site's simulated terrain. Immutable in use; the raster is built once on demand."""

    surfaces: tuple[Surface, ...]
    default_surface: int
    regions: tuple[Region, ...] = ()
    trees: tuple[Tree, ...] = ()
    hills: tuple[Hill, ...] = ()
    crevasses: tuple[Crevasse, ...] = ()
    hollows: tuple[Hollow, ...] = ()
    pedestrians: tuple[Pedestrian, ...] = ()
    extent: tuple[float, float, float, float] | None = None  # xmin, ymin, xmax, ymax
    scan_plane_height_m: float = 0.3
    raster_res_m: float = 0.1
    _raster: Raster | None = field(default=None, repr=False, compare=False)

    # ---- exact geometry (vectorised) -------------------------------------------------------

    def surface_index(self, name: str) -> int:
        for i, s in enumerate(self.surfaces):
            if s.name == name:
                return i
        raise KeyError(name)

    def surface_at(self, x: Any, y: Any) -> NDArray[np.int64]:
        """Index into `surfaces` of the ground at each point (later regions win)."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        out = np.full(xa.shape, self.default_surface, dtype=np.int64)
        for reg in self.regions:
            out[_region_contains(reg, xa, ya)] = reg.surface
        return out

    def height_at(self, x: Any, y: Any) -> FloatArray:
        """Ground height (m) relative to the datum plane: hills, pits and crevasses."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        h = self._smooth_height(xa, ya)
        for cr in self.crevasses:
            h -= cr.depth * _crevasse_profile(cr, xa, ya)
        return h

    def _smooth_height(self, xa: FloatArray, ya: FloatArray) -> FloatArray:
        """Hills and hollows (a hollow reaches everywhere: its cos^2 is not exactly 0 beyond
        its wall)."""
        h = np.zeros(xa.shape)
        for hill in self.hills:
            r2 = (xa - hill.x) ** 2 + (ya - hill.y) ** 2
            h += hill.height * np.exp(-0.5 * r2 / hill.sigma**2)
        for ho in self.hollows:
            d = np.hypot(xa - ho.x, ya - ho.y)
            u = np.clip((d - ho.radius) / ho.wall, 0.0, 1.0)
            h -= ho.depth * np.cos(0.5 * np.pi * u) ** 2
        return h

    def height_grid(self, xs: FloatArray, ys: FloatArray) -> FloatArray:
        """``height_at`` on the grid of axes ``xs`` (columns) and ``ys`` (rows), bit for bit,
        with each crevasse worked out only near it (beyond its half width it adds exactly 0):
        the raster's build spent most of its time on crevasses and roads everywhere."""
        gx, gy = np.meshgrid(xs, ys)
        h = self._smooth_height(gx, gy)
        for cr in self.crevasses:
            rows, cols = _near(xs, ys, cr.points, 0.5 * cr.width)
            h[rows, cols] -= cr.depth * _crevasse_profile(cr, gx[rows, cols], gy[rows, cols])
        return h

    def surface_grid(self, xs: FloatArray, ys: FloatArray) -> NDArray[np.int64]:
        """``surface_at`` on the grid of axes ``xs`` and ``ys``, bit for bit, with each region
        tested only near it (nothing outside a region's bounding box is inside it)."""
        gx, gy = np.meshgrid(xs, ys)
        out = np.full(gx.shape, self.default_surface, dtype=np.int64)
        for reg in self.regions:
            rows, cols = _near(xs, ys, *_region_reach(reg))
            win = out[rows, cols]
            win[_region_contains(reg, gx[rows, cols], gy[rows, cols])] = reg.surface
        return out

    def gradient_at(self, x: Any, y: Any) -> tuple[FloatArray, FloatArray]:
        """(dh/dx, dh/dy) by a 1 cm central difference of the exact height."""
        xa = np.asarray(x, dtype=float)
        ya = np.asarray(y, dtype=float)
        e = 0.005
        gx = (self.height_at(xa + e, ya) - self.height_at(xa - e, ya)) / (2 * e)
        gy = (self.height_at(xa, ya + e) - self.height_at(xa, ya - e)) / (2 * e)
        return gx, gy

    def blocked(self, x: Any, y: Any, radius: float = 0.3) -> NDArray[np.bool_]:
        """True where a robot disc of `radius` would touch a tree or impassable ground.

        Trees are exact; impassable ground is tested on the raster (0.1 m cells).
        """
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return self.clearance_at(xa, ya) < radius

    def clearance_at(self, x: Any, y: Any) -> FloatArray:
        """Distance (m) from each point to the nearest tree edge or impassable ground."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        r = self.raster
        i = np.clip(np.rint((ya - r.y0) / r.res).astype(np.int64), 0, r.clearance.shape[0] - 1)
        j = np.clip(np.rint((xa - r.x0) / r.res).astype(np.int64), 0, r.clearance.shape[1] - 1)
        c: FloatArray = r.clearance[i, j].astype(float)
        for t in self.trees:
            c = np.minimum(c, np.hypot(xa - t.x, ya - t.y) - t.radius)
        return c

    def pedestrians_at(self, t: float) -> FloatArray:
        """(k, 3) array of x, y, radius of the people present at time `t`."""
        rows = []
        for p in self.pedestrians:
            pos = p.position(t)
            if pos is not None:
                rows.append((pos[0], pos[1], p.radius))
        return np.array(rows, dtype=float).reshape(-1, 3)

    def lidar_visible(self, surface: int) -> bool:
        return self.surfaces[surface].lidar_height_m > self.scan_plane_height_m

    # ---- raster ----------------------------------------------------------------------------

    def bounds(self) -> tuple[float, float, float, float]:
        """The simulated area: `extent`, else every feature plus a 15 m margin."""
        if self.extent is not None:
            return self.extent
        xs: list[float] = [0.0]
        ys: list[float] = [0.0]
        for reg in self.regions:
            if isinstance(reg, CircleRegion):
                xs += [reg.x - reg.radius, reg.x + reg.radius]
                ys += [reg.y - reg.radius, reg.y + reg.radius]
            else:
                xs += list(reg.points[:, 0])
                ys += list(reg.points[:, 1])
        for t in self.trees:
            xs.append(t.x)
            ys.append(t.y)
        for h in self.hills:
            xs.append(h.x)
            ys.append(h.y)
        for c in self.crevasses:
            xs += list(c.points[:, 0])
            ys += list(c.points[:, 1])
        for ho in self.hollows:
            xs.append(ho.x)
            ys.append(ho.y)
        m = 15.0
        return min(xs) - m, min(ys) - m, max(xs) + m, max(ys) + m

    @property
    def raster(self) -> Raster:
        if self._raster is None:
            self._raster = self._build_raster()
        return self._raster

    def _build_raster(self) -> Raster:
        xmin, ymin, xmax, ymax = self.bounds()
        res = self.raster_res_m
        nx = math.ceil((xmax - xmin) / res) + 1
        ny = math.ceil((ymax - ymin) / res) + 1
        xs = xmin + res * np.arange(nx)
        ys = ymin + res * np.arange(ny)
        height = self.height_grid(xs, ys)
        surf = self.surface_grid(xs, ys)
        veg = np.array([s.lidar_height_m for s in self.surfaces])
        visible = veg > self.scan_plane_height_m
        top = height + np.where(visible[surf], veg[surf], 0.0)
        # Pyramids for the LiDAR march. Level k splits the raster in blocks of b_k cells
        # ((b_k - 1) * res = radius_k) and stores, over each block and its 8 neighbours (everything
        # within radius_k of any point of the block), the highest detail (vegetation, ruts:
        # top - hills) and the steepest hill slope. A beam at clearance c above the hills
        # can then safely advance radius_k while c - radius_k * (descent + slope) > detail.
        # The hills are smooth: a 0.5 m grid (small enough to stay in cache) represents them
        # to a few mm; the margin below covers the difference to the fine bilinear surface.
        cf = 5
        sres = res * cf
        cys = ymin + sres * np.arange(-(-ny // cf) + 1)
        cxs = xmin + sres * np.arange(-(-nx // cf) + 1)
        cgx, cgy = np.meshgrid(cxs, cys)
        smooth = np.zeros_like(cgx)
        for hill in self.hills:
            smooth += hill.height * np.exp(-0.5 * ((cgx - hill.x) ** 2 + (cgy - hill.y) ** 2)
                                           / hill.sigma**2)
        fine_smooth = ndimage.map_coordinates(
            smooth, [np.broadcast_to(np.arange(ny)[:, None] / cf, (ny, nx)),
                     np.broadcast_to(np.arange(nx)[None, :] / cf, (ny, nx))],
            order=1, mode="nearest")
        detail = top - fine_smooth + 0.01
        sx = np.abs(np.diff(smooth, axis=1)) / sres
        sy = np.abs(np.diff(smooth, axis=0)) / sres
        slope_c = np.zeros_like(smooth)
        slope_c[:, :-1] = np.maximum(slope_c[:, :-1], sx)
        slope_c[:, 1:] = np.maximum(slope_c[:, 1:], sx)
        sy_full = np.zeros_like(smooth)
        sy_full[:-1] = np.maximum(sy_full[:-1], sy)
        sy_full[1:] = np.maximum(sy_full[1:], sy)
        slope_c = ndimage.maximum_filter(np.hypot(slope_c, sy_full), size=3, mode="nearest")
        slope = np.repeat(np.repeat(slope_c, cf, axis=0), cf, axis=1)[:ny, :nx] * 1.02 + 1e-6
        radii = np.array([0.3, 0.8, 2.0, 5.0, 12.0])
        # a step of (b - 1) cells keeps every node the bilinear interpolation touches inside
        # the block's neighbourhood
        blocks = [round(rad / res) + 1 for rad in radii]
        radii = np.array([(b - 1) * res for b in blocks])
        ny0, nx0 = -(-top.shape[0] // blocks[0]), -(-top.shape[1] // blocks[0])
        pyramids = []
        for field_ in (detail, slope):
            pyr = np.full((len(blocks), ny0, nx0), np.inf, dtype=np.float32)
            for k, b in enumerate(blocks):
                nyb, nxb = -(-top.shape[0] // b), -(-top.shape[1] // b)
                pad = np.full((nyb * b, nxb * b), -np.inf)
                pad[: top.shape[0], : top.shape[1]] = field_
                bm = pad.reshape(nyb, b, nxb, b).max(axis=(1, 3))
                bm = ndimage.maximum_filter(bm, size=3, mode="nearest")
                # float32 must not make a block look lower than it is: round up
                pyr[k, :nyb, :nxb] = np.nextafter(bm.astype(np.float32), np.float32(np.inf))
            pyramids.append(pyr)
        block_cells = np.array(blocks, dtype=np.int64)
        # steepest slope of the full surface near each level-0 block: lets the fine march
        # take steps of clearance / (descent + slope) instead of one cell at a time
        tx = np.abs(np.diff(top, axis=1)) / res
        ty = np.abs(np.diff(top, axis=0)) / res
        ex = np.zeros_like(top)
        ex[:, :-1] = tx
        ex[:, 1:] = np.maximum(ex[:, 1:], tx)
        ey = np.zeros_like(top)
        ey[:-1] = ty
        ey[1:] = np.maximum(ey[1:], ty)
        b0 = blocks[0]
        nyb, nxb = -(-top.shape[0] // b0), -(-top.shape[1] // b0)
        pad = np.zeros((nyb * b0, nxb * b0))
        pad[: top.shape[0], : top.shape[1]] = np.hypot(ex, ey)
        ts = ndimage.maximum_filter(pad.reshape(nyb, b0, nxb, b0).max(axis=(1, 3)), size=3,
                                    mode="nearest")
        top_slope = np.nextafter((ts * 1.02 + 1e-6).astype(np.float32), np.float32(np.inf))
        imp = np.array([s.traversability == "impassable" for s in self.surfaces])[surf]
        if imp.any():
            clearance = ndimage.distance_transform_edt(~imp) * res - 0.5 * res
        else:
            clearance = np.full(surf.shape, np.inf)
        return Raster(
            x0=xmin, y0=ymin, res=res, height=height, top=top.astype(np.float32),
            smooth=smooth, smooth_res=sres,
            detail_max=pyramids[0], slope_max=pyramids[1], step_radius=radii,
            step_block=block_cells, top_slope=top_slope, surface=surf,
            clearance=np.asarray(clearance, dtype=float),
            speed_factor=np.array([s.speed_factor for s in self.surfaces]),
            current_a=np.array([s.current_a for s in self.surfaces]),
            current_noise_a=np.array([s.current_noise_a for s in self.surfaces]),
        )


# ---- geometry helpers ----------------------------------------------------------------------


def _segment_distance(
    ax: float, ay: float, bx: float, by: float, x: FloatArray, y: FloatArray
) -> FloatArray:
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    if ll == 0.0:
        return np.asarray(np.hypot(x - ax, y - ay))
    u = np.clip(((x - ax) * dx + (y - ay) * dy) / ll, 0.0, 1.0)
    return np.asarray(np.hypot(x - (ax + u * dx), y - (ay + u * dy)))


def _polyline_distance(points: FloatArray, x: FloatArray, y: FloatArray) -> FloatArray:
    d = np.full(np.shape(x), np.inf)
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        d = np.minimum(d, _segment_distance(a[0], a[1], b[0], b[1], x, y))
    if len(points) == 1:
        d = np.hypot(x - points[0, 0], y - points[0, 1])
    return d


def _polygon_contains(points: FloatArray, x: FloatArray, y: FloatArray) -> NDArray[np.bool_]:
    """Even-odd rule, vectorised over the points."""
    inside = np.zeros(np.shape(x), dtype=bool)
    n = len(points)
    for k in range(n):
        x1, y1 = points[k]
        x2, y2 = points[(k + 1) % n]
        if y1 == y2:
            continue
        crosses = (y1 > y) != (y2 > y)
        xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xc)
    return inside


def _crevasse_profile(cr: Crevasse, x: FloatArray, y: FloatArray) -> FloatArray:
    """The crevasse's cos^2 profile at each point: 1 on its centre line, exactly 0 from its
    half width out."""
    d = _polyline_distance(cr.points, x, y)
    half = 0.5 * cr.width
    return np.where(d < half, np.cos(0.5 * np.pi * d / half) ** 2, 0.0)


def _region_reach(reg: Region) -> tuple[FloatArray, float]:
    """A region's outline points and how far beyond their bounding box it reaches."""
    if isinstance(reg, CircleRegion):
        return np.array([[reg.x, reg.y]]), reg.radius
    if isinstance(reg, RoadRegion):
        return reg.points, 0.5 * reg.width
    return reg.points, 0.0


def _near(xs: FloatArray, ys: FloatArray, points: FloatArray,
          reach: float) -> tuple[slice, slice]:
    """The rows and columns of the grid of axes ``xs`` and ``ys`` (increasing) within ``reach``
    of the bounding box of ``points``, with two cells (at least 1 mm) to spare against rounding."""
    margin = reach + 2.0 * max(abs(float(xs[1] - xs[0])) if len(xs) > 1 else 0.0,
                               abs(float(ys[1] - ys[0])) if len(ys) > 1 else 0.0, 0.0005)
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    cols = slice(int(np.searchsorted(xs, lo[0], "left")), int(np.searchsorted(xs, hi[0], "right")))
    rows = slice(int(np.searchsorted(ys, lo[1], "left")), int(np.searchsorted(ys, hi[1], "right")))
    return rows, cols


def _region_contains(reg: Region, x: FloatArray, y: FloatArray) -> NDArray[np.bool_]:
    if isinstance(reg, CircleRegion):
        return np.asarray((x - reg.x) ** 2 + (y - reg.y) ** 2 <= reg.radius**2)
    if isinstance(reg, RoadRegion):
        return _polyline_distance(reg.points, x, y) <= 0.5 * reg.width
    return _polygon_contains(reg.points, x, y)


# ---- YAML ----------------------------------------------------------------------------------


def _points(sec: Section, key: str, minimum: int) -> FloatArray:
    raw = sec.sequence(key)
    try:
        arr = np.array(raw, dtype=float)
    except (TypeError, ValueError):
        raise sec.fail(key, f"must be a list of [x, y] pairs in metres, got {quote(raw)}") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < minimum or not np.isfinite(arr).all():
        raise sec.fail(key, f"must be a list of at least {minimum} [x, y] pairs, got {quote(raw)}")
    if any(isinstance(v, bool) for p in raw for v in p):
        raise sec.fail(key, f"must be a list of [x, y] numbers, got {quote(raw)}")
    return arr


def _only(sec: Section, *known: str) -> Section:
    """Name a typo before any 'missing field' it causes (`curent_a` rather than `current_a`)."""
    for key in sec:
        if key not in known:
            raise sec.fail(str(key), f"is not a known field (known: {', '.join(known)})")
    return sec


def _items(sec: Section, key: str) -> list[Section]:
    """Each element of a list of mappings, as a Section named `key[i].`."""
    out = []
    for i, item in enumerate(sec.sequence(key, [])):
        if not isinstance(item, dict):
            raise sec.fail(f"{key}[{i}]", f"must be a mapping, got {quote(item)}")
        out.append(Section(item, sec.source, f"{sec.name(key)}[{i}]."))
    return out


def _parse_surface(name: str, s: Section) -> Surface:
    _only(s, "current_a", "current_noise_a", "traversability", "speed_factor",
          "lidar_height_m", "color")
    trav = s.string("traversability", "free", choices=TRAVERSABILITY)
    surf = Surface(
        name=name,
        current_a=s.number("current_a", minimum=0.0),
        current_noise_a=s.number("current_noise_a", 0.0, minimum=0.0),
        traversability=trav,  # type: ignore[arg-type]
        speed_factor=s.number("speed_factor", 1.0, minimum=0.0, maximum=1.0,
                              exclusive_minimum=True),
        lidar_height_m=s.number("lidar_height_m", 0.0, minimum=0.0),
        color=_colour(s) if s.has("color") else None,
    )
    s.reject_unknown()
    return surf


_HEX_COLOUR = re.compile(r"#([0-9a-fA-F]{3,4}|[0-9a-fA-F]{6}|[0-9a-fA-F]{8})")


def _colour(s: Section) -> str:
    """A colour `sim show` can draw: #rgb, #rrggbb (with alpha) or one of matplotlib's names,
    found here rather than as matplotlib's traceback when the world is drawn."""
    value = s.string("color")
    if _HEX_COLOUR.fullmatch(value):
        return value
    from matplotlib.colors import is_color_like  # only for a name: 0.4 s to import

    if value.startswith("#") or not is_color_like(value):
        raise s.fail("color", f"must be a colour (#rrggbb, #rgb or a name such as 'olive'), "
                              f"got {quote(value)}")
    return value


def parse_world(sec: Section) -> World:
    """Build a World from a site's `sim:` mapping; every error names the file and the field."""
    surf_sec = sec.section("surfaces", required=True)
    names = [str(k) for k in surf_sec]
    if not names:
        raise sec.fail("surfaces", "must define at least one surface")
    surfaces = tuple(_parse_surface(n, surf_sec.section(n, required=True)) for n in names)
    index = {n: i for i, n in enumerate(names)}

    def surface_ref(s: Section, key: str = "surface") -> int:
        name = s.string(key)
        if name not in index:
            raise s.fail(key, f"names no surface defined under sim.surfaces "
                              f"(known: {', '.join(names)}), got {name!r}")
        return index[name]

    default = surface_ref(sec, "default_surface")
    regions: list[Region] = []
    for r in _items(sec, "regions"):
        kind = r.string("type", choices=("polygon", "circle", "road"))
        _only(r, "type", "surface", *{"polygon": ("points",), "circle": ("x", "y", "radius"),
                                      "road": ("points", "width")}[kind])
        surf = surface_ref(r)
        reg: Region
        if kind == "polygon":
            reg = PolygonRegion(surf, _points(r, "points", 3))
        elif kind == "circle":
            reg = CircleRegion(surf, r.number("x"), r.number("y"),
                               r.number("radius", minimum=0.0, exclusive_minimum=True))
        else:
            reg = RoadRegion(surf, _points(r, "points", 2),
                             r.number("width", minimum=0.0, exclusive_minimum=True))
        r.reject_unknown()
        regions.append(reg)

    obs = sec.section("obstacles")
    trees = []
    for t in _items(obs, "trees"):
        _only(t, "x", "y", "radius", "height")
        trees.append(Tree(t.number("x"), t.number("y"),
                          t.number("radius", minimum=0.0, exclusive_minimum=True),
                          t.number("height", 5.0, minimum=0.0, exclusive_minimum=True)))
        t.reject_unknown()
    obs.reject_unknown()

    rel = sec.section("relief")
    hills = []
    for h in _items(rel, "hills"):
        _only(h, "x", "y", "sigma", "height")
        hills.append(Hill(h.number("x"), h.number("y"),
                          h.number("sigma", minimum=0.0, exclusive_minimum=True),
                          h.number("height")))
        h.reject_unknown()
    crevasses = []
    for c in _items(rel, "crevasses"):
        _only(c, "points", "depth", "width")
        crevasses.append(Crevasse(_points(c, "points", 2),
                                  c.number("depth", minimum=0.0, exclusive_minimum=True),
                                  c.number("width", minimum=0.0, exclusive_minimum=True)))
        c.reject_unknown()
    hollows = []
    for h in _items(rel, "hollows"):
        _only(h, "x", "y", "radius", "depth", "wall")
        hollows.append(Hollow(h.number("x"), h.number("y"), h.number("radius", minimum=0.0),
                              h.number("depth", minimum=0.0, exclusive_minimum=True),
                              h.number("wall", minimum=0.0, exclusive_minimum=True)))
        h.reject_unknown()
    rel.reject_unknown()

    peds = []
    for p in _items(sec, "pedestrians"):
        _only(p, "path", "speed_mps", "radius", "mode", "offset_s", "every_s", "visible_s")
        every = p.number("every_s", minimum=0.0, exclusive_minimum=True) if p.has("every_s") \
            else None
        visible = p.number("visible_s", minimum=0.0, exclusive_minimum=True) \
            if p.has("visible_s") else None
        if visible is not None and every is None:
            raise p.fail("visible_s", "needs every_s (how often the person comes by)")
        peds.append(Pedestrian(
            path=_points(p, "path", 1),
            speed_mps=p.number("speed_mps", 1.2, minimum=0.0),
            radius=p.number("radius", 0.25, minimum=0.0, exclusive_minimum=True),
            mode=p.string("mode", "bounce", choices=("loop", "bounce")),  # type: ignore[arg-type]
            offset_s=p.number("offset_s", 0.0),
            every_s=every,
            visible_s=visible,
        ))
        p.reject_unknown()

    extent: tuple[float, float, float, float] | None = None
    if sec.has("extent"):
        raw = sec.sequence("extent")
        ok = len(raw) == 4 and all(isinstance(v, int | float) and not isinstance(v, bool)
                                   for v in raw)
        if not ok or not (raw[0] < raw[2] and raw[1] < raw[3]):
            raise sec.fail("extent", f"must be [xmin, ymin, xmax, ymax] in metres, got {quote(raw)}")
        extent = (float(raw[0]), float(raw[1]), float(raw[2]), float(raw[3]))
    plane = sec.number("scan_plane_height_m", 0.3, minimum=0.0)
    res = sec.number("raster_res_m", 0.1, minimum=0.02, maximum=0.5)
    sec.reject_unknown()
    return World(
        surfaces=surfaces, default_surface=default, regions=tuple(regions), trees=tuple(trees),
        hills=tuple(hills), crevasses=tuple(crevasses), hollows=tuple(hollows),
        pedestrians=tuple(peds), extent=extent,
        scan_plane_height_m=plane, raster_res_m=res,
    )


def world_from_mapping(data: dict[str, Any], source: str = "<sim>") -> World:
    """Convenience for tests and tools: parse a plain mapping as a `sim:` section."""
    if not isinstance(data, dict):
        raise FieldnavError(f"{source}: sim must be a mapping of fields")
    return parse_world(Section(data, source, "sim."))
