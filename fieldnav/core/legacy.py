"""Import checkpoints of the original lab's field code (``wp_N.pkl``) without executing them.

The legacy format is a pickle of plain lists, dicts, tuples and numpy float64 scalars.  A plain
``pickle.load`` would run any code the file names, so the unpickler here resolves exactly two
globals (numpy's scalar and dtype reconstructors), checks that they build plain numbers, and
refuses everything else.  See ``shared/data/README.md`` in the project's brief for the layout.
"""

from __future__ import annotations

import io
import math
import operator
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.config import read_input
from fieldnav.core.errors import FieldnavError
from fieldnav.core.geo import to_geodetic, to_local
from fieldnav.core.grid import Grid
from fieldnav.core.weights import MAX_WEIGHT, Weights, file_sha256

LEGACY_MAPS = ("current", "obstacle", "gps_accuracy", "wifi", "slope", "blocked")
# the original lab's checkpoints are 130 kB (243 cells): room for grids far larger
MAX_LEGACY_BYTES = 256 << 20
# A legacy grid lists its active cells; the rest of its rows x cols are excluded, and each of
# those costs work (and a line of the imported site file: 0.1 ms a cell, 4096 x 4096 would take
# half an hour and tens of GB) while taking no room in the file. So the grid may have at most
# this many times the cells the file holds (the original campaign's: 289 cells, 243 held), or
# LEGACY_GRID_FLOOR cells whatever it holds (64 x 64, imported in half a second), bounding the
# import by the file's own size.
MAX_GRID_PER_HELD_CELL = 4
LEGACY_GRID_FLOOR = 64 * 64
# A visit count is written as an int64 (the figures' and provenance's visits).
MAX_VISITS = 2**63 - 1
_NUMERIC_KINDS = "biuf"


def _safe_dtype(*args: Any) -> np.dtype[Any]:
    dt: np.dtype[Any] = np.dtype(*args)
    if dt.kind not in _NUMERIC_KINDS:
        raise pickle.UnpicklingError(f"refusing numpy dtype {dt!s} (only plain numbers)")
    return dt


def _safe_scalar(dtype: Any, data: Any = None) -> Any:
    if not isinstance(dtype, np.dtype) or dtype.kind not in _NUMERIC_KINDS:
        raise pickle.UnpicklingError("refusing a numpy scalar that is not a plain number")
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise pickle.UnpicklingError("refusing a numpy scalar with malformed data")
    return np.frombuffer(data, dtype=dtype)[0]


_ALLOWED = {
    ("numpy.core.multiarray", "scalar"): _safe_scalar,
    ("numpy._core.multiarray", "scalar"): _safe_scalar,
    ("numpy", "dtype"): _safe_dtype,
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"refusing to load {module}.{name}: legacy checkpoints hold only plain data"
            ) from None


def safe_unpickle(data: bytes, source: str) -> Any:
    """Unpickle plain containers and numeric numpy scalars only; anything else is refused."""
    try:
        return _RestrictedUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as exc:
        if str(exc).startswith("refusing"):
            raise FieldnavError(f"{source}: {exc}") from None
        raise FieldnavError(f"{source}: is not a readable legacy checkpoint ({exc})") from None
    except (EOFError, ValueError, TypeError, IndexError, KeyError, AttributeError,
            MemoryError, OverflowError, RecursionError) as exc:
        raise FieldnavError(f"{source}: is not a readable legacy checkpoint ({exc!r})") from None


@dataclass(frozen=True, eq=False)
class LegacyCheckpoint:
    grid: Grid
    weights: Weights
    trip: int | None
    visitation: dict[tuple[int, int], int]
    edges_missing: int  # grid edges absent from the file (kept at 1.0)
    edges_extra: int  # file edges that are not 8-neighbour pairs (ignored)


def _num(x: Any, source: str, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float | np.floating | np.integer):
        raise TypeError(f"expected a number, got {type(x).__name__}")
    try:
        v = float(x)
    except OverflowError:  # a Python int beyond a float's range
        raise FieldnavError(f"{source}: {what} is a whole number of {int(x).bit_length()} bits, "
                            "too large for a float") from None
    if not math.isfinite(v):
        raise FieldnavError(f"{source}: {what} is not a finite number ({v})")
    return v


def _visits(x: Any, source: str, rc: tuple[int, int]) -> int:
    """A cell's visit count: a whole number from 0 to MAX_VISITS, else one sentence."""
    if isinstance(x, bool) or not isinstance(x, int | np.integer):
        raise FieldnavError(f"{source}: cell {rc} has a visit count that is not a whole number "
                            f"(a {type(x).__name__})")
    v = int(x)
    if v < 0 or v > MAX_VISITS:
        shown = str(v) if v.bit_length() <= 64 else f"of {v.bit_length()} bits"
        raise FieldnavError(f"{source}: cell {rc} has a visit count {shown}, not a count from 0 "
                            "to 2**63 - 1")
    return v


def _whole(x: Any, what: str) -> int:
    """A whole number (17 or 17.0), not one truncated from 17.5."""
    if not isinstance(x, bool):
        try:
            return operator.index(x)  # int, numpy's integers
        except TypeError:
            if isinstance(x, float | np.floating) and float(x).is_integer():
                return int(x)
    raise ValueError(f"{what} must be a whole number, got {x!r}")


def _cell_key(x: Any) -> tuple[int, int]:
    if not (isinstance(x, tuple) and len(x) == 2 and all(isinstance(v, int) for v in x)):
        raise TypeError(f"expected a (row, col) tuple, got {x!r}")
    return int(x[0]), int(x[1])


def parse_legacy(obj: Any, source: str, trip: int | None = None) -> LegacyCheckpoint:
    """Build a grid and weights from the unpickled structure, checking its shape as we go."""
    try:
        shape, numcosts, points, cells = obj
        rows, cols = (_whole(v, "each side of the grid") for v in shape)
        numcosts = _whole(numcosts, "the number of costs")
        if not (1 <= rows <= 4096 and 1 <= cols <= 4096 and 1 <= numcosts <= 64):
            raise ValueError(f"implausible sizes {rows} x {cols}, {numcosts} costs")
        if not isinstance(points, dict) or not isinstance(cells, list):
            raise TypeError("points must be a dict and cells a list")
        id_to_cell: dict[int, tuple[int, int]] = {}
        for k, v in points.items():
            if isinstance(k, int) and not isinstance(k, bool):
                id_to_cell[k] = _cell_key(v)
        latlon: dict[tuple[int, int], tuple[float, float]] = {}
        raw_weights: dict[tuple[int, int], dict[int, list[float]]] = {}
        visitation: dict[tuple[int, int], int] = {}
        for entry in cells:
            cid, pos, wgts = entry[0], entry[1], entry[2]
            if int(cid) not in id_to_cell:
                raise ValueError(f"cell id {cid!r} is not one of the points")
            rc = id_to_cell[int(cid)]
            if not (0 <= rc[0] < rows and 0 <= rc[1] < cols):
                raise ValueError(f"cell {rc} outside the {rows} x {cols} grid")
            if rc in latlon:  # the second would replace the first's position and weights
                raise FieldnavError(f"{source}: cell {rc} is listed twice (id {int(cid)}); "
                                    f"the file is damaged")
            lat = _num(pos[0], source, f"cell {rc}'s latitude")
            lon = _num(pos[1], source, f"cell {rc}'s longitude")
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise FieldnavError(f"{source}: cell {rc} is at ({lat:g}, {lon:g}), not a latitude "
                                    "in [-90, 90] and a longitude in [-180, 180]")
            latlon[rc] = (lat, lon)
            if not isinstance(wgts, dict):
                raise TypeError("cell weights must be a dict")
            raw_weights[rc] = {}
            for nb, ws in wgts.items():
                values = [_num(w, source, f"a weight of cell {rc} (to neighbour {nb!r})")
                          for w in ws]
                if len(values) != numcosts:
                    raise ValueError(f"cell {rc} has {len(values)} costs, expected {numcosts}")
                raw_weights[rc][int(nb)] = values
            visitation[rc] = _visits(entry[4], source, rc) if len(entry) > 4 else 0
    except FieldnavError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise FieldnavError(f"{source}: does not have the legacy checkpoint layout ({exc})") from None
    if len(latlon) < 2:
        raise FieldnavError(f"{source}: has fewer than two cells")
    if rows * cols > max(LEGACY_GRID_FLOOR, MAX_GRID_PER_HELD_CELL * len(latlon)):
        raise FieldnavError(
            f"{source}: its grid of {rows} x {cols} cells is more than {MAX_GRID_PER_HELD_CELL} "
            f"times the {len(latlon)} cells the file holds (and over {LEGACY_GRID_FLOOR}): its "
            "shape is damaged or forged")

    active_cells = sorted(latlon)
    # Fit cell (row, col) -> local metres (affine) to recover spacing, rotation and cell (0, 0).
    ref = latlon[active_cells[0]]
    cells_rc = np.array(active_cells, dtype=np.float64)
    ll = np.array([latlon[c] for c in active_cells])
    xy = to_local(ll[:, 0], ll[:, 1], ref)
    design = np.column_stack([np.ones(len(cells_rc)), cells_rc[:, 1], cells_rc[:, 0]])
    coef, *_ = np.linalg.lstsq(design, xy, rcond=None)
    origin, col_axis, row_axis = coef[0], coef[1], coef[2]
    spacing = float((np.hypot(*col_axis) + np.hypot(*row_axis)) / 2)
    rotation = math.degrees(math.atan2(col_axis[1], col_axis[0]))
    datum_ll = to_geodetic(origin[0], origin[1], ref)
    datum = (float(datum_ll[0]), float(datum_ll[1]))
    if not (math.isfinite(spacing) and spacing > 0 and -90 <= datum[0] <= 90
            and -180 <= datum[1] <= 180):
        raise FieldnavError(f"{source}: its cells' positions do not form a grid (spacing "
                            f"{spacing:g} m, cell (0, 0) at ({datum[0]:g}, {datum[1]:g}))")
    exclude = [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in latlon]
    grid = Grid.create(rows, cols, spacing, rotation, datum, exclude, latlon)

    names = tuple(LEGACY_MAPS[i] if i < len(LEGACY_MAPS) else f"cost{i}" for i in range(numcosts))
    table = np.ones((numcosts, grid.n_edges))
    seen = 0
    extra = 0
    for src_rc, nbrs in raw_weights.items():
        j = grid.index(*src_rc)
        for nb_id, ws in nbrs.items():
            dst_rc = id_to_cell.get(nb_id)
            if dst_rc is None or dst_rc not in latlon:
                extra += 1
                continue
            i = grid.index(*dst_rc)
            if grid.chebyshev(i, j) != 1:
                extra += 1
                continue
            table[:, grid.edge_id(j, i)] = ws
            seen += 1

    def where(flat: int) -> str:
        m, e = divmod(flat, grid.n_edges)
        src, dst = grid.cell(int(grid.edge_src[e])), grid.cell(int(grid.edge_dst[e]))
        return f"{table.flat[flat]:g} on map {names[m]!r}, edge {src} -> {dst}"

    if table.size and table.min() < 1.0 - 1e-9:
        raise FieldnavError(f"{source}: has an edge weight below 1 ({where(int(np.argmin(table)))}), "
                            "which no cost map allows")
    if table.size and table.max() > MAX_WEIGHT:
        raise FieldnavError(f"{source}: has an edge weight of {where(int(np.argmax(table)))}, above "
                            f"{MAX_WEIGHT}, the largest spike delay the planner handles")
    w = Weights(grid, names, np.maximum(table, 1.0), site="")
    return LegacyCheckpoint(grid, w, trip, visitation, grid.n_edges - seen, extra)


def load_legacy(path: Path) -> LegacyCheckpoint:
    data = read_input(path, MAX_LEGACY_BYTES)
    m = re.search(r"(\d+)", path.stem)
    ckpt = parse_legacy(safe_unpickle(data, str(path)), str(path), int(m.group(1)) if m else None)
    ckpt.weights.provenance.update(
        {
            "source": "legacy-import",
            "legacy_file": path.name,
            "parent_sha256": file_sha256(path),
            "trial": ckpt.trip,
        }
    )
    return ckpt
