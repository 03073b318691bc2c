import math

import numpy as np
import pytest

from fieldnav.core.errors import FieldnavError
from fieldnav.core.geo import to_geodetic, to_local
from fieldnav.core.grid import Grid


def test_edge_counts_8_connected() -> None:
    g = Grid.create(7, 7, 4.7)
    # horizontal + vertical + two diagonals, both directions
    assert g.n_edges == 2 * (7 * 6 * 2 + 6 * 6 * 2) == 312
    for e in range(g.n_edges):
        assert g.chebyshev(int(g.edge_src[e]), int(g.edge_dst[e])) == 1


def test_excluded_cells_have_no_edges() -> None:
    g = Grid.create(3, 3, 1.0, exclude=[(1, 1)])
    centre = g.index(1, 1)
    assert not g.active[centre]
    assert centre not in set(g.edge_src.tolist()) | set(g.edge_dst.tolist())
    # the ring of 8 cells: 8 orthogonal pairs + 4 diagonals across the corners, both ways
    assert g.n_edges == 24
    with pytest.raises(FieldnavError, match="excluded"):
        g.require_active(1, 1)
    with pytest.raises(FieldnavError, match="outside"):
        g.require_active(3, 0)


def test_coordinates_rotation_and_lengths() -> None:
    g = Grid.create(2, 2, 10.0, rotation_deg=90.0)
    # col axis points north after a 90 deg CCW rotation, row axis points west
    np.testing.assert_allclose(g.xy[g.index(0, 1)], [0.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(g.xy[g.index(1, 0)], [-10.0, 0.0], atol=1e-9)
    diag = g.edge_id(g.index(0, 0), g.index(1, 1))
    assert g.edge_length_cm[diag] == math.floor(100 * 10 * math.sqrt(2) + 0.5) == 1414


def test_lengths_are_whole_centimetres_rounded_half_up() -> None:
    # 0.125 m is exactly 12.5 cm in binary: SPEC 3 rounds it up (numpy's rint would give 12)
    g = Grid.create(1, 2, 0.125)
    assert g.edge_length_cm.tolist() == [13, 13]
    assert g.length8[g.slot8].tolist() == [13, 13]
    assert g.direction_lengths[1]  # one length per direction: the kernel's regular-grid path


def test_surveyed_positions_win() -> None:
    datum = (33.6459, -117.8427)
    lat, lon = to_geodetic(3.0, 4.0, datum)
    g = Grid.create(2, 2, 10.0, datum=datum, surveyed={(1, 1): (float(lat), float(lon))})
    np.testing.assert_allclose(g.xy[g.index(1, 1)], [3.0, 4.0], atol=1e-6)
    np.testing.assert_allclose(g.xy[g.index(0, 1)], [10.0, 0.0], atol=1e-9)


def test_geo_round_trip() -> None:
    datum = (33.6405, -117.83)
    ll = to_geodetic([12.5, -40.0], [7.0, 99.0], datum)
    xy = to_local(ll[:, 0], ll[:, 1], datum)
    np.testing.assert_allclose(xy, [[12.5, 7.0], [-40.0, 99.0]], atol=1e-6)
    # one degree of latitude is about 111 km here
    assert 110_000 < to_local(datum[0] + 1, datum[1], datum)[1] < 112_000


def test_the_edge_count_without_building_the_edges_is_the_edges_count() -> None:
    """n_edges counts on the active mask until the edges are built (a 3000 x 3000 site-init
    built 72 million edges for its summary line and ran out of memory)."""
    rng = np.random.default_rng(3)
    for rows, cols in ((1, 1), (1, 7), (6, 1), (5, 8), (13, 9)):
        cells = [(r, c) for r in range(rows) for c in range(cols) if rng.random() < 0.3]
        fresh, built = (Grid.create(rows, cols, 2.0, exclude=cells) for _ in range(2))
        assert built.edge_src.size == fresh.n_edges  # fresh: counted; built: its arrays
        assert built.n_edges == fresh.n_edges
