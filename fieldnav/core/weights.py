"""Weight sets (SPEC 2) and their self-contained, atomically written ``.npz`` files.

A weights file carries everything needed to use it without the site file: the grid (shape,
active mask, cell coordinates, datum), the cost-map names, one float64 per directed edge per
map, and provenance (trial number, parameters, hash of the file it was derived from).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_bytes
from fieldnav.core.grid import Grid
from fieldnav.core.text import plural

FORMAT = "fieldnav-weights/1"
MAX_XY_M = 1e7  # a cell's local position: within 10,000 km of the datum
FloatArray = NDArray[np.float64]


@dataclass(eq=False)
class Weights:
    """One weight set per cost map: ``values[m, e]`` = D_m[src(e) -> dst(e)]."""

    grid: Grid
    maps: tuple[str, ...]
    values: FloatArray
    site: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def uniform(grid: Grid, maps: tuple[str, ...], value: float = 1.0, site: str = "") -> Weights:
        return Weights(grid, tuple(maps), np.full((len(maps), grid.n_edges), float(value)), site)

    def copy(self) -> Weights:
        return Weights(self.grid, self.maps, self.values.copy(), self.site, dict(self.provenance))

    def map_index(self, name: str) -> int:
        if name not in self.maps:
            raise FieldnavError(
                f"unknown cost map {name!r}; this weight set has {', '.join(self.maps)}"
            )
        return self.maps.index(name)

    def of(self, name: str) -> FloatArray:
        row: FloatArray = self.values[self.map_index(name)]
        return row

    def incoming_means(self, name: str) -> FloatArray:
        """Mean weight of the edges entering each cell (NaN for cells with none): the value a
        cell shows on the paper's weight maps and in the logs' cost grids."""
        g = self.grid
        sums = np.bincount(g.edge_dst, weights=self.of(name), minlength=g.n)
        counts = np.bincount(g.edge_dst, minlength=g.n)
        means: FloatArray = np.full(g.n, np.nan)
        np.divide(sums, counts, out=means, where=counts > 0)
        return means

    def content_hash(self) -> str:
        """SHA-256 of what the weights mean (maps, edges, values), independent of file layout."""
        h = hashlib.sha256()
        h.update(json.dumps(list(self.maps)).encode())
        h.update(self.grid.edge_src.astype("<i8").tobytes())
        h.update(self.grid.edge_dst.astype("<i8").tobytes())
        h.update(np.ascontiguousarray(self.values, dtype="<f8").tobytes())
        return h.hexdigest()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_weights(weights: Weights, path: Path) -> str:
    """Write atomically (temporary file, fsync, rename); returns the file's SHA-256."""
    data = weights_bytes(weights)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def weights_bytes(weights: Weights) -> bytes:
    """The weights file's bytes (an ``.npz``), for a caller writing it with other files."""
    g = weights.grid
    surveyed = g.surveyed if g.surveyed is not None else np.full((g.n, 2), np.nan)
    provenance = dict(weights.provenance)
    provenance["content_sha256"] = weights.content_hash()
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        format=np.array(FORMAT),
        site=np.array(weights.site),
        grid_shape=np.array([g.rows, g.cols], dtype=np.int64),
        grid_spacing_m=np.array(g.spacing_m),
        grid_rotation_deg=np.array(g.rotation_deg),
        grid_datum=np.array(g.datum, dtype=np.float64),
        grid_active=g.active,
        grid_xy=g.xy,
        grid_surveyed=surveyed,
        edge_src=g.edge_src,
        edge_dst=g.edge_dst,
        maps=np.array(list(weights.maps)),
        values=np.ascontiguousarray(weights.values, dtype=np.float64),
        provenance=np.array(json.dumps(provenance, sort_keys=True, default=str)),
    )
    return buf.getvalue()


_REQUIRED = (
    "format", "grid_shape", "grid_spacing_m", "grid_rotation_deg", "grid_datum", "grid_active",
    "grid_xy", "edge_src", "edge_dst", "maps", "values",
)


# A weights file is read whole; refuse one that would unpack past this (a zip bomb, or a grid no
# site file allows: 4096 x 4096 cells with 3 maps is about 3.3 GB).
MAX_UNPACKED_BYTES = 4 * 1024**3
MAX_GRID_SIDE = 4096

# What a weight can be (SPEC 2, 6): the cost of entering a cell, learned from
# learning.initial_weight (>= 1) towards measured costs, which are never negative (the current
# cost is a square, the obstacle and roughness costs start at 1). Weights below 1 are real (a
# current below 0.1 A costs less than 1; the planner's delay is then 1), negative ones are not.
MIN_WEIGHT = 0.0
# The largest weight the planner can take as a spike delay. Its bucket queue keeps one bucket
# per step up to the largest delay, rounded up to a power of two, and allocates about 284 bytes
# per bucket for every wave (one set per analysis thread; a plan call clears its buckets, about
# 20 ms at this bound): 300 MB at 2**20 - 1; a delay of 2**24 does not fit in 4 GB at all and
# 1e9 needs 300 GB (a MemoryError, not a plan). The planner's own MAX_DELAY (2**30) only keeps
# delays inside int32. 2**20 - 1 is 100 times initial_weight's ceiling (1e4) and a current
# cost of (102 A * 10) ** 2.
MAX_WEIGHT = 2**20 - 1


def _describe(a: Any) -> str:
    if not isinstance(a, np.ndarray):
        return f"not an array ({type(a).__name__})"
    return f"{a.dtype} array of shape {a.shape}"


def _need(path: Path, arrays: dict[str, Any], name: str, kinds: str,
          shape: tuple[int, ...] | None) -> NDArray[Any]:
    """The member ``name`` as an array of one of the dtype ``kinds`` ('f', 'i', 'b', 'U', ...)
    and the given shape (``-1`` = any length), or one sentence naming the member."""
    a = arrays[name]
    ok = isinstance(a, np.ndarray) and a.dtype.kind in kinds
    if ok and shape is not None:
        ok = a.ndim == len(shape) and all(w in (-1, h) for h, w in zip(a.shape, shape, strict=True))
    if not ok:
        names = {"f": "float", "i": "integer", "u": "integer", "b": "bool", "U": "string"}
        want = "/".join(dict.fromkeys(names.get(k, k) for k in kinds))
        dims = "scalar" if shape == () else (
            f"shape ({', '.join('N' if d == -1 else str(d) for d in shape)})" if shape else "any shape")
        raise FieldnavError(f"{path}: member {name!r} must be a {want} {dims}, "
                            f"it is a {_describe(a)}")
    out: NDArray[Any] = a
    return out


def _read_members(path: Path) -> dict[str, Any]:
    """Every member of the ``.npz`` (no pickles), with a bound on what it unpacks to."""
    try:
        with path.open("rb") as f:
            magic = f.read(4)
    except OSError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if magic != b"PK\x03\x04":  # else numpy would take it for a pickle and advise loading it so
        raise FieldnavError(f"{path}: is not a fieldnav weights file (not an .npz archive)")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
        unpacked = sum(i.file_size for i in infos)
        if unpacked > MAX_UNPACKED_BYTES:
            raise FieldnavError(
                f"{path}: would unpack to {unpacked / 1e9:.1f} GB, more than any weights file "
                f"({MAX_UNPACKED_BYTES / 1e9:.1f} GB); refusing to read it")
        odd = [i.filename for i in infos if not i.filename.endswith(".npy")]
        if odd:
            raise FieldnavError(f"{path}: not a fieldnav weights file (member {odd[0][:60]!r} "
                                "is not a .npy array)")
        with zipfile.ZipFile(path) as zf:
            for info in infos:
                _check_header(path, zf, info)
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _REQUIRED if k not in z.files]
            if missing:
                raise FieldnavError(f"{path}: not a fieldnav weights file (no {missing[0]!r})")
            return {k: z[k] for k in z.files}
    except FieldnavError:
        raise
    except MemoryError:
        raise FieldnavError(f"{path}: its members do not fit in the memory available") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, NotImplementedError,
            RuntimeError, OverflowError) as exc:
        raise FieldnavError(f"{path}: is corrupt or truncated ({str(exc)[:120]})") from None


def _check_header(path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> None:
    """Refuse a member whose ``.npy`` header claims more data than the member holds, before
    numpy allocates what the header claims (a forged shape asks for petabytes)."""
    name = info.filename[:-4][:60]
    with zf.open(info) as f:
        prefix = f.read(len(np.lib.format.MAGIC_PREFIX))
        if prefix != np.lib.format.MAGIC_PREFIX:
            return  # numpy reads it as raw bytes, never allocating; a required member is refused
        version = tuple(f.read(2))
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise FieldnavError(f"{path}: member {name!r} is a .npy version "
                                f"{version[0]}.{version[1]} array, not 1.0 or 2.0")
        held = info.file_size - f.tell()
    if dtype.hasobject:  # a pickle: refused by np.load below, whatever its size
        return
    claimed = math.prod(shape) * dtype.itemsize
    if claimed > held:
        raise FieldnavError(f"{path}: member {name!r} claims a {dtype} array of shape {shape} "
                            f"({claimed:,} bytes) but holds only {max(held, 0):,} bytes")


def load_weights(path: Path) -> Weights:
    """Read and check a weights file; a corrupt, truncated, foreign or malformed file is one
    clear sentence naming the file and the member at fault, never a traceback."""
    if not path.exists():
        raise FieldnavError(f"{path}: no such weights file")
    arrays = _read_members(path)
    fmt = _need(path, arrays, "format", "U", ())
    if str(fmt) != FORMAT:
        raise FieldnavError(f"{path}: unsupported weights format {str(fmt)[:60]!r}")
    shape = _need(path, arrays, "grid_shape", "iu", (2,))
    rows, cols = (int(v) for v in shape)
    if not (1 <= rows <= MAX_GRID_SIDE and 1 <= cols <= MAX_GRID_SIDE):
        raise FieldnavError(f"{path}: its grid of {rows} x {cols} cells is outside "
                            f"1..{MAX_GRID_SIDE} per side")
    n = rows * cols
    spacing = float(_need(path, arrays, "grid_spacing_m", "fiu", ()))
    rotation = float(_need(path, arrays, "grid_rotation_deg", "fiu", ()))
    if not (math.isfinite(spacing) and spacing > 0 and math.isfinite(rotation)):
        raise FieldnavError(f"{path}: its grid spacing {spacing:g} m or rotation {rotation:g} deg "
                            "is not a finite positive spacing and finite angle")
    datum_a = _need(path, arrays, "grid_datum", "f", (2,))
    datum = (float(datum_a[0]), float(datum_a[1]))
    if not (-90 <= datum[0] <= 90 and -180 <= datum[1] <= 180):
        raise FieldnavError(f"{path}: its datum ({datum[0]:g}, {datum[1]:g}) is not a latitude, "
                            "longitude")
    active = _need(path, arrays, "grid_active", "b", (n,)).astype(np.bool_)
    if int(active.sum()) < 2:  # a site needs two as well; analyze had nothing to reduce
        raise FieldnavError(f"{path}: its grid has {plural(int(active.sum()), 'active cell')}; "
                            "a weight set needs at least two")
    xy = _need(path, arrays, "grid_xy", "f", (n, 2)).astype(np.float64)
    bad_xy = np.nonzero(~(np.abs(xy) <= MAX_XY_M).all(axis=1))[0]  # NaN fails the test too
    if bad_xy.size:
        r, c = divmod(int(bad_xy[0]), cols)
        raise FieldnavError(f"{path}: member 'grid_xy' holds a position "
                            f"({xy[bad_xy[0], 0]:g}, {xy[bad_xy[0], 1]:g}) m for cell ({r}, {c}) "
                            f"that is not finite or lies over {MAX_XY_M / 1e6:g},000 km from "
                            "the datum")
    surveyed = arrays.get("grid_surveyed")
    if surveyed is not None:
        surveyed = _need(path, arrays, "grid_surveyed", "f", (n, 2)).astype(np.float64)
    edge_src = _need(path, arrays, "edge_src", "iu", (-1,))
    edge_dst = _need(path, arrays, "edge_dst", "iu", (-1,))
    grid = Grid(rows, cols, spacing, rotation, datum, active, surveyed)
    # The stored coordinates are the truth (they may come from a survey); keep them exactly.
    grid.__dict__["xy"] = xy
    if not (np.array_equal(edge_src, grid.edge_src) and np.array_equal(edge_dst, grid.edge_dst)):
        raise FieldnavError(f"{path}: its edge list does not match its grid")
    if grid.n_edges == 0:
        raise FieldnavError(f"{path}: no two of its grid's active cells are neighbours, so it "
                            "has no edges to weigh")
    maps = tuple(str(m) for m in _need(path, arrays, "maps", "U", (-1,)).tolist())
    if not maps or len(set(maps)) != len(maps):
        raise FieldnavError(f"{path}: its cost-map names {list(maps)[:8]} are empty or repeated")
    values = arrays["values"]
    expected = (len(maps), grid.n_edges)
    if not isinstance(values, np.ndarray) or values.dtype != np.float64 or values.shape != expected:
        raise FieldnavError(f"{path}: member 'values' must be a float64 array of shape "
                            f"{expected}, it is a {_describe(values)}")
    if not np.all(np.isfinite(values)):
        raise FieldnavError(f"{path}: weights contain NaN or infinite values")
    _check_weight_values(path, grid, maps, values)
    prov_raw = arrays.get("provenance", np.array("{}"))
    site_raw = arrays.get("site", np.array(""))
    _need(path, arrays | {"provenance": prov_raw, "site": site_raw}, "provenance", "U", ())
    _need(path, arrays | {"provenance": prov_raw, "site": site_raw}, "site", "U", ())
    try:
        provenance = json.loads(str(prov_raw))
    except (json.JSONDecodeError, RecursionError):
        raise FieldnavError(f"{path}: its provenance record is not valid JSON") from None
    if not isinstance(provenance, dict):
        raise FieldnavError(f"{path}: its provenance record is not a JSON object")
    w = Weights(grid, maps, values, str(site_raw), provenance)
    stored = provenance.get("content_sha256")
    if stored is not None and stored != w.content_hash():
        raise FieldnavError(f"{path}: weights do not match their recorded hash (file damaged)")
    return w


def _check_weight_values(path: Path, grid: Grid, maps: tuple[str, ...], values: FloatArray) -> None:
    """Every weight in [MIN_WEIGHT, MAX_WEIGHT], and no map zero throughout (SPEC 2): else one
    sentence naming the file, the member, the map and the first edge at fault."""
    if not values.size:
        return

    def where(flat: int) -> str:
        m, e = divmod(flat, values.shape[1])
        src, dst = grid.cell(int(grid.edge_src[e])), grid.cell(int(grid.edge_dst[e]))
        return f"on map {maps[m]!r}, edge {src} -> {dst}"

    low = int(np.argmin(values))
    if values.flat[low] < MIN_WEIGHT:
        raise FieldnavError(f"{path}: member 'values' holds a weight of {values.flat[low]:g} "
                            f"{where(low)}, and a weight (a cost) is never negative")
    high = int(np.argmax(values))
    if values.flat[high] > MAX_WEIGHT:
        raise FieldnavError(f"{path}: member 'values' holds a weight of {values.flat[high]:g} "
                            f"{where(high)}, above {MAX_WEIGHT}, the largest spike delay the "
                            "planner handles")
    zero = [m for m, row in zip(maps, values, strict=True) if not row.any()]
    if zero:
        raise FieldnavError(f"{path}: member 'values' has every weight of map {zero[0]!r} at 0, "
                            "which no learned cost map holds (weights start at "
                            "learning.initial_weight >= 1)")


def check_matches_grid(weights: Weights, grid: Grid, weights_path: str, site_source: str) -> None:
    if not weights.grid.same_layout(grid):
        raise FieldnavError(
            f"{weights_path}: its {weights.grid.rows} x {weights.grid.cols} grid does not match "
            f"the grid of {site_source} ({grid.rows} x {grid.cols})"
        )
