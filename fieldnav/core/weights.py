"""Weight sets (SPEC 2) and their self-contained, atomically written ``.npz`` files.

A weights file carries everything needed to use it without the site file: the grid (shape,
active mask, cell coordinates, datum), the cost-map names, one float64 per directed edge per
map, and provenance (trial number, parameters, hash of the file it was derived from).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_bytes
from fieldnav.core.grid import Grid

FORMAT = "fieldnav-weights/1"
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
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


_REQUIRED = (
    "format", "grid_shape", "grid_spacing_m", "grid_rotation_deg", "grid_datum", "grid_active",
    "grid_xy", "edge_src", "edge_dst", "maps", "values",
)


def load_weights(path: Path) -> Weights:
    """Read and check a weights file; a corrupt, truncated or foreign file is one clear error."""
    if not path.exists():
        raise FieldnavError(f"{path}: no such weights file")
    try:
        with path.open("rb") as f:
            magic = f.read(4)
    except OSError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if magic != b"PK\x03\x04":  # else numpy would take it for a pickle and advise loading it so
        raise FieldnavError(f"{path}: is not a fieldnav weights file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _REQUIRED if k not in z.files]
            if missing:
                raise FieldnavError(f"{path}: not a fieldnav weights file (no {missing[0]!r})")
            arrays = {k: z[k] for k in z.files}
    except FieldnavError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise FieldnavError(f"{path}: is corrupt or truncated ({exc})") from None
    if str(arrays["format"]) != FORMAT:
        raise FieldnavError(f"{path}: unsupported weights format {str(arrays['format'])!r}")
    rows, cols = (int(v) for v in arrays["grid_shape"])
    active = arrays["grid_active"].astype(np.bool_)
    xy = arrays["grid_xy"].astype(np.float64)
    if active.shape != (rows * cols,) or xy.shape != (rows * cols, 2):
        raise FieldnavError(f"{path}: grid arrays do not match its {rows} x {cols} shape")
    surveyed = arrays.get("grid_surveyed")
    datum = tuple(float(v) for v in arrays["grid_datum"])
    grid = Grid(
        rows, cols, float(arrays["grid_spacing_m"]), float(arrays["grid_rotation_deg"]),
        (datum[0], datum[1]), active,
        surveyed.astype(np.float64) if surveyed is not None else None,
    )
    # The stored coordinates are the truth (they may come from a survey); keep them exactly.
    grid.__dict__["xy"] = xy
    if not (
        np.array_equal(arrays["edge_src"], grid.edge_src)
        and np.array_equal(arrays["edge_dst"], grid.edge_dst)
    ):
        raise FieldnavError(f"{path}: its edge list does not match its grid")
    maps = tuple(str(m) for m in arrays["maps"].tolist())
    values = arrays["values"]
    if values.dtype != np.float64 or values.shape != (len(maps), grid.n_edges):
        raise FieldnavError(
            f"{path}: weights have shape {values.shape}, expected {(len(maps), grid.n_edges)}"
        )
    if not np.all(np.isfinite(values)):
        raise FieldnavError(f"{path}: weights contain NaN or infinite values")
    try:
        provenance = json.loads(str(arrays.get("provenance", "{}")))
    except json.JSONDecodeError:
        raise FieldnavError(f"{path}: its provenance record is not valid JSON") from None
    w = Weights(grid, maps, values, str(arrays.get("site", "")), provenance)
    stored = provenance.get("content_sha256")
    if stored is not None and stored != w.content_hash():
        raise FieldnavError(f"{path}: weights do not match their recorded hash (file damaged)")
    return w


def check_matches_grid(weights: Weights, grid: Grid, weights_path: str, site_source: str) -> None:
    if not weights.grid.same_layout(grid):
        raise FieldnavError(
            f"{weights_path}: its {weights.grid.rows} x {weights.grid.cols} grid does not match "
            f"the grid of {site_source} ({grid.rows} x {grid.cols})"
        )
