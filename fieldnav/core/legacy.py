"""Import checkpoints of the original lab's field code (``wp_N.pkl``) without executing them.

The legacy format is a pickle of plain lists, dicts, tuples and numpy float64 scalars.  A plain
``pickle.load`` would run any code the file names, so the unpickler here resolves exactly two
globals (numpy's scalar and dtype reconstructors), checks that they build plain numbers, and
refuses everything else.  See ``shared/data/README.md`` in the project's brief for the layout.
"""

from __future__ import annotations

import io
import math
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
from fieldnav.core.weights import Weights, file_sha256

LEGACY_MAPS = ("current", "obstacle", "gps_accuracy", "wifi", "slope", "blocked")
# the original lab's checkpoints are 130 kB (243 cells): room for grids far larger
MAX_LEGACY_BYTES = 256 << 20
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


def _num(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float | np.floating | np.integer):
        raise TypeError(f"expected a number, got {type(x).__name__}")
    v = float(x)
    if not math.isfinite(v):
        raise ValueError("non-finite number")
    return v


def _cell_key(x: Any) -> tuple[int, int]:
    if not (isinstance(x, tuple) and len(x) == 2 and all(isinstance(v, int) for v in x)):
        raise TypeError(f"expected a (row, col) tuple, got {x!r}")
    return int(x[0]), int(x[1])


def parse_legacy(obj: Any, source: str, trip: int | None = None) -> LegacyCheckpoint:
    """Build a grid and weights from the unpickled structure, checking its shape as we go."""
    try:
        shape, numcosts, points, cells = obj
        rows, cols = (int(v) for v in shape)
        numcosts = int(numcosts)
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
            rc = id_to_cell[int(cid)]
            if not (0 <= rc[0] < rows and 0 <= rc[1] < cols):
                raise ValueError(f"cell {rc} outside the {rows} x {cols} grid")
            latlon[rc] = (_num(pos[0]), _num(pos[1]))
            if not isinstance(wgts, dict):
                raise TypeError("cell weights must be a dict")
            raw_weights[rc] = {}
            for nb, ws in wgts.items():
                values = [_num(w) for w in ws]
                if len(values) != numcosts:
                    raise ValueError(f"cell {rc} has {len(values)} costs, expected {numcosts}")
                raw_weights[rc][int(nb)] = values
            visitation[rc] = int(entry[4]) if len(entry) > 4 else 0
    except FieldnavError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise FieldnavError(f"{source}: does not have the legacy checkpoint layout ({exc})") from None
    if len(latlon) < 2:
        raise FieldnavError(f"{source}: has fewer than two cells")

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
    if np.any(table < 1.0 - 1e-9):
        raise FieldnavError(f"{source}: has edge weights below 1, which no cost map allows")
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
