"""Legacy import on small files built here in the original format (plain pickles)."""

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from fieldnav.core.errors import FieldnavError
from fieldnav.core.geo import to_geodetic
from fieldnav.core.legacy import LEGACY_MAPS, load_legacy

DATUM = (33.6459, -117.8427)


def make_legacy(rows: int = 4, cols: int = 5, missing: tuple[tuple[int, int], ...] = ((1, 3),),
                rotation_deg: float = 20.0, spacing: float = 5.0) -> list:  # type: ignore[type-arg]
    """The original code's layout: [[rows, cols], numcosts, points, cells]."""
    theta = np.deg2rad(rotation_deg)
    points: dict = {}  # type: ignore[type-arg]
    ids = {}
    for r in range(rows):
        for c in range(cols):
            if (r, c) in missing:
                continue
            i = len(ids)
            ids[(r, c)] = i
            points[(r, c)] = i
            points[i] = (r, c)
    cells = []
    for (r, c), i in ids.items():
        x, y = c * spacing, r * spacing
        e = np.cos(theta) * x - np.sin(theta) * y
        n = np.sin(theta) * x + np.cos(theta) * y
        lat, lon = to_geodetic(e, n, DATUM)
        wgts = {}
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nb = (r + dr, c + dc)
                if (dr or dc) and nb in ids:
                    # weight of edge i -> nb; encode the pair in the value to check directions
                    wgts[ids[nb]] = [np.float64(1.0 + i / 100 + ids[nb] / 10000)] + [1.0] * 5
        cells.append([i, (np.float64(lat), np.float64(lon)), wgts, {k: 0 for k in wgts}, 1])
    return [[rows, cols], 6, points, cells]


def test_import_maps_edges_and_geometry(tmp_path: Path) -> None:
    path = tmp_path / "wp_7.pkl"
    path.write_bytes(pickle.dumps(make_legacy(), protocol=4))
    ckpt = load_legacy(path)
    g = ckpt.grid
    assert (g.rows, g.cols) == (4, 5) and not g.active[g.index(1, 3)]
    assert ckpt.trip == 7 and ckpt.edges_missing == 0 and ckpt.edges_extra == 0
    assert ckpt.weights.maps == LEGACY_MAPS
    assert g.spacing_m == pytest.approx(5.0, abs=1e-3)
    assert g.rotation_deg == pytest.approx(20.0, abs=1e-3)
    np.testing.assert_allclose(g.xy[0], [0, 0], atol=1e-3)
    ids = {}
    for r in range(4):
        for c in range(5):
            if (r, c) != (1, 3):
                ids[g.index(r, c)] = len(ids)
    cur = ckpt.weights.of("current")
    for e in range(g.n_edges):
        j, i = int(g.edge_src[e]), int(g.edge_dst[e])
        assert cur[e] == pytest.approx(1.0 + ids[j] / 100 + ids[i] / 10000)
    assert ckpt.weights.provenance["trial"] == 7


class _Evil:
    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (os.system, ("touch /tmp/fieldnav-pwned",))


def test_code_in_a_pickle_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "wp_1.pkl"
    data = make_legacy()
    data.append(_Evil())
    path.write_bytes(pickle.dumps(data))
    with pytest.raises(FieldnavError, match=r"refusing to load posix\.system"):
        load_legacy(path)
    assert not Path("/tmp/fieldnav-pwned").exists()


def test_object_arrays_and_garbage_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "wp_2.pkl"
    path.write_bytes(pickle.dumps([np.array([1, 2], dtype=object)]))
    with pytest.raises(FieldnavError, match="refusing"):
        load_legacy(path)
    path.write_bytes(pickle.dumps(make_legacy())[:200])
    with pytest.raises(FieldnavError, match="not a readable legacy checkpoint"):
        load_legacy(path)
    path.write_bytes(pickle.dumps({"not": "a checkpoint"}))
    with pytest.raises(FieldnavError, match="layout"):
        load_legacy(path)
