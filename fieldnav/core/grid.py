"""The waypoint grid (SPEC 1): cells, their local coordinates and the 8-connected directed edges."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.errors import FieldnavError
from fieldnav.core.geo import to_geodetic, to_local

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Neighbour offsets (drow, dcol) in a fixed order; the edge list is sorted by (src, dst) anyway.
OFFSETS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
MAX_EDGE_M = (2**31) / 100.0  # the planner kernel's int32 centimetres: about 21,475 km


@dataclass(frozen=True, eq=False)
class Grid:
    """An R x C grid of waypoints; node index = row * cols + col; row 0 south, col 0 west.

    ``active`` marks usable cells; ``surveyed`` holds per-cell (lat, lon) that win over the
    computed position (NaN where not surveyed).
    """

    rows: int
    cols: int
    spacing_m: float
    rotation_deg: float = 0.0
    datum: tuple[float, float] = (0.0, 0.0)
    active: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=np.bool_))
    surveyed: FloatArray | None = None

    @staticmethod
    def create(
        rows: int,
        cols: int,
        spacing_m: float,
        rotation_deg: float = 0.0,
        datum: tuple[float, float] = (0.0, 0.0),
        exclude: list[tuple[int, int]] | None = None,
        surveyed: dict[tuple[int, int], tuple[float, float]] | None = None,
    ) -> Grid:
        if rows < 1 or cols < 1:
            raise FieldnavError(f"a grid needs at least one row and column, got {rows} x {cols}")
        active = np.ones(rows * cols, dtype=np.bool_)
        for r, c in exclude or []:
            if not (0 <= r < rows and 0 <= c < cols):
                raise FieldnavError(f"excluded cell ({r}, {c}) is outside the {rows} x {cols} grid")
            active[r * cols + c] = False
        surveyed_arr: FloatArray | None = None
        if surveyed:
            surveyed_arr = np.full((rows * cols, 2), np.nan)
            for (r, c), latlon in surveyed.items():
                if not (0 <= r < rows and 0 <= c < cols):
                    raise FieldnavError(
                        f"surveyed cell ({r}, {c}) is outside the {rows} x {cols} grid"
                    )
                surveyed_arr[r * cols + c] = latlon
        return Grid(rows, cols, float(spacing_m), float(rotation_deg), datum, active, surveyed_arr)

    # ----------------------------------------------------------------- cells and coordinates
    @property
    def n(self) -> int:
        return self.rows * self.cols

    def index(self, row: int, col: int) -> int:
        return row * self.cols + col

    def cell(self, node: int) -> tuple[int, int]:
        return divmod(int(node), self.cols)

    def contains(self, row: int, col: int) -> bool:
        return 0 <= row < self.rows and 0 <= col < self.cols

    def is_active(self, row: int, col: int) -> bool:
        return self.contains(row, col) and bool(self.active[self.index(row, col)])

    def require_active(self, row: int, col: int, what: str = "cell") -> int:
        """Node index of an active cell, or a clear error naming the cell."""
        if not self.contains(row, col):
            raise FieldnavError(
                f"{what} ({row}, {col}) is outside the {self.rows} x {self.cols} grid"
            )
        if not self.active[self.index(row, col)]:
            raise FieldnavError(f"{what} ({row}, {col}) is an excluded cell")
        return self.index(row, col)

    @cached_property
    def xy(self) -> FloatArray:
        """Local east/north metres of every cell about the datum, shape (n, 2)."""
        r, c = np.divmod(np.arange(self.n), self.cols)
        theta = np.deg2rad(self.rotation_deg)
        x, y = c * self.spacing_m, r * self.spacing_m
        east = np.cos(theta) * x - np.sin(theta) * y
        north = np.sin(theta) * x + np.cos(theta) * y
        out = np.stack([east, north], -1).astype(np.float64)
        if self.surveyed is not None:
            known = ~np.isnan(self.surveyed[:, 0])
            if known.any():
                out[known] = to_local(self.surveyed[known, 0], self.surveyed[known, 1], self.datum)
        return out

    @cached_property
    def latlon(self) -> FloatArray:
        """Latitude/longitude of every cell, shape (n, 2)."""
        return to_geodetic(self.xy[:, 0], self.xy[:, 1], self.datum)

    # ------------------------------------------------------------------------------- edges
    @cached_property
    def _edges(self) -> tuple[IntArray, IntArray]:
        """Directed edges j -> i between active cells at Chebyshev distance 1, sorted (j, i)."""
        r, c = np.divmod(np.arange(self.n, dtype=np.int64), self.cols)
        srcs, dsts = [], []
        for dr, dc in OFFSETS:
            rr, cc = r + dr, c + dc
            ok = (rr >= 0) & (rr < self.rows) & (cc >= 0) & (cc < self.cols)
            nbr = np.where(ok, rr * self.cols + cc, 0)
            ok &= self.active & self.active[nbr]
            srcs.append(np.nonzero(ok)[0])
            dsts.append(nbr[ok])
        src = np.concatenate(srcs)
        dst = np.concatenate(dsts)
        order = np.lexsort((dst, src))
        return src[order].astype(np.int64), dst[order].astype(np.int64)

    @property
    def edge_src(self) -> IntArray:
        return self._edges[0]

    @property
    def edge_dst(self) -> IntArray:
        return self._edges[1]

    @property
    def n_edges(self) -> int:
        """How many edges, counted on the active mask unless they are built already: a summary
        of a 4096 x 4096 grid need not build its 134 million edges (site-init's did, and ran
        out of memory)."""
        if "_edges" in self.__dict__:
            return int(self._edges[0].size)
        a = self.active.reshape(self.rows, self.cols)
        n = 0
        for dr, dc in OFFSETS:
            r0, r1 = max(0, -dr), self.rows - max(0, dr)
            c0, c1 = max(0, -dc), self.cols - max(0, dc)
            n += int(np.count_nonzero(a[r0:r1, c0:c1] & a[r0 + dr:r1 + dr, c0 + dc:c1 + dc]))
        return n

    @cached_property
    def out_ptr(self) -> IntArray:
        """CSR row pointer over sources: edges of j are out_ptr[j]:out_ptr[j+1]."""
        counts = np.bincount(self.edge_src, minlength=self.n)
        return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    @cached_property
    def in_edges(self) -> tuple[IntArray, IntArray]:
        """(in_ptr, edge ids) so that edges entering i are ids[in_ptr[i]:in_ptr[i+1]]."""
        order = np.lexsort((self.edge_src, self.edge_dst)).astype(np.int64)
        counts = np.bincount(self.edge_dst, minlength=self.n)
        return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), order

    @cached_property
    def edge_length_cm(self) -> IntArray:
        """Euclidean edge lengths in whole centimetres, ``floor(100 * d + 0.5)`` (SPEC 3).

        The tie-break's currency: a centimetre is below any survey's precision and above the
        projection and storage artefacts (micrometres) that must not decide between routes.
        """
        d = self.xy[self.edge_dst] - self.xy[self.edge_src]
        return np.floor(100.0 * np.hypot(d[:, 0], d[:, 1]) + 0.5).astype(np.int64)

    @cached_property
    def slot8(self) -> IntArray:
        """Each edge's slot in the planner's eight-per-node layout: ``src * 8 + direction``,
        directions in ``OFFSETS`` order (which is also ascending target index)."""
        dr = self.edge_dst // self.cols - self.edge_src // self.cols
        dc = self.edge_dst % self.cols - self.edge_src % self.cols
        lut = np.full((3, 3), -1, dtype=np.int64)
        for k, (a, b) in enumerate(OFFSETS):
            lut[a + 1, b + 1] = k
        slots: IntArray = (self.edge_src * 8 + lut[dr + 1, dc + 1]).astype(np.int64)
        return slots

    @cached_property
    def slot8_32(self) -> NDArray[np.int32]:
        """``slot8`` as int32 for the planner kernel (a grid has at most 4096 x 4096 cells)."""
        return self.slot8.astype(np.int32)

    @cached_property
    def direction_lengths(self) -> tuple[NDArray[np.int32], bool]:
        """(length per direction, True if every edge of a direction has that length): on a
        regular grid the kernel reads eight numbers instead of a length per edge."""
        per = np.zeros(8, dtype=np.int32)
        regular = True
        for k in range(8):
            vals = self.length8[k::8][self.length8[k::8] > 0]
            if vals.size:
                per[k] = vals[0]
                regular = regular and bool(np.all(vals == vals[0]))
        return per, regular

    @cached_property
    def offsets8(self) -> IntArray:
        """Node-index offset of each of the eight directions."""
        return np.array([dr * self.cols + dc for dr, dc in OFFSETS], dtype=np.int64)

    @cached_property
    def length8(self) -> NDArray[np.int32]:
        """Edge lengths (whole centimetres) in the eight-per-node layout, 0 where no edge."""
        out = np.zeros(self.n * 8, dtype=np.int32)
        out[self.slot8] = self.edge_length_cm32
        return out

    @cached_property
    def edge_length_cm32(self) -> NDArray[np.int32]:
        """Edge lengths as int32 centimetres for the planner kernel (a path sum stays in int64)."""
        if self.edge_length_cm.size and self.edge_length_cm.max() >= 100 * MAX_EDGE_M:
            raise FieldnavError(f"grid edges of {MAX_EDGE_M / 1000:,.0f} km or more are not "
                                f"waypoint spacings")
        return self.edge_length_cm.astype(np.int32)

    @cached_property
    def edge8(self) -> NDArray[np.int32]:
        """Edge id of each slot of the eight-per-node layout, -1 where a node has no such edge."""
        out = np.full(self.n * 8, -1, dtype=np.int32)
        out[self.slot8] = np.arange(self.n_edges, dtype=np.int32)
        return out

    @cached_property
    def scratch(self) -> dict[str, Any]:
        """Per-grid working storage of the planner (converted delays, wave buffers): not part
        of what the grid is, kept here so that a plan finds it with one attribute lookup."""
        return {}

    @cached_property
    def active_list(self) -> list[bool]:
        """``active`` as a Python list: the planner checks a cell per call without numpy."""
        return [bool(a) for a in self.active]

    def edge_id(self, src: int, dst: int) -> int:
        """Index of edge src -> dst, or a clear error when the cells are not neighbours."""
        lo, hi = int(self.out_ptr[src]), int(self.out_ptr[src + 1])
        k = lo + int(np.searchsorted(self.edge_dst[lo:hi], dst))
        if k >= hi or self.edge_dst[k] != dst:
            raise FieldnavError(f"cells {self.cell(src)} and {self.cell(dst)} are not neighbours")
        return k

    def chebyshev(self, a: int, b: int) -> int:
        ra, ca = self.cell(a)
        rb, cb = self.cell(b)
        return max(abs(ra - rb), abs(ca - cb))

    def same_layout(self, other: Grid) -> bool:
        """True when two grids have the same cells, activity and (to 1 cm) coordinates."""
        return (
            self.rows == other.rows
            and self.cols == other.cols
            and bool(np.array_equal(self.active, other.active))
            and bool(np.allclose(self.xy, other.xy, rtol=0.0, atol=0.01))
        )
