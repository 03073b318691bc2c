"""Legacy import on small files built here in the original format (plain pickles)."""

import os
import pickle
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.core.analysis import analyze
from fieldnav.core.errors import FieldnavError
from fieldnav.core.geo import to_geodetic
from fieldnav.core.grid import Grid
from fieldnav.core.legacy import LEGACY_MAPS, load_legacy, parse_legacy

DATUM = (33.6459, -117.8427)


def make_legacy(rows: int = 4, cols: int = 5, missing: tuple[tuple[int, int], ...] = ((1, 3),),
                rotation_deg: float = 20.0, spacing: float = 5.0) -> list:  # type: ignore[type-arg]
    """The original code's layout: [[rows, cols], numcosts, points, cells]."""
    theta = np.deg2rad(rotation_deg)
    points: dict = {}  # type: ignore[type-arg]
    ids: dict[tuple[int, int], int] = {}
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
    ids: dict[int, int] = {}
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


# The geometry of the original campaign's 17 x 17 grid (shared/data/legacy-jackal-melodic,
# wp_350.pkl): cells on an exact affine lattice in degrees, two excluded blocks.  Only these
# few fitted numbers are used here, not the file.
WP350_ORIGIN = (33.6461714, -117.843657)
WP350_ROW = (4.23284964e-05, 1.54063128e-05)
WP350_COL = (-1.85066776e-05, 5.08466788e-05)
WP350_EXCLUDED = tuple((r, c) for r in range(4, 9) for c in range(5)) + tuple(
    (r, c) for r in range(14, 17) for c in range(10, 17))


def make_wp350_like(seed: int = 0) -> list:  # type: ignore[type-arg]
    """A legacy file with the real campaign's grid geometry and random learned weights."""
    rng = np.random.default_rng(seed)
    data = make_legacy(rows=17, cols=17, missing=WP350_EXCLUDED)
    points = data[2]
    for cell in data[3]:
        r, c = points[cell[0]]
        lat = WP350_ORIGIN[0] + r * WP350_ROW[0] + c * WP350_COL[0]
        lon = WP350_ORIGIN[1] + r * WP350_ROW[1] + c * WP350_COL[1]
        cell[1] = (np.float64(lat), np.float64(lon))
        for ws in cell[2].values():
            ws[0] = float(1.0 + rng.random() * 6)
            ws[1] = float(1.0 + rng.random() * 4)
    return data


def _same_analysis(a: dict, b: dict) -> None:  # type: ignore[type-arg]
    for name in a:
        for field in ("learned_cost", "naive_cost", "learned_length", "naive_length",
                      "pair_start", "pair_goal"):
            np.testing.assert_array_equal(getattr(a[name], field), getattr(b[name], field))


def test_a_checkpoint_and_its_site_file_give_identical_analyses(tmp_path: Path) -> None:
    from fieldnav.app.commands.core import import_legacy
    from fieldnav.core.site import load_site
    from fieldnav.core.weights import Weights, load_weights

    pkl = tmp_path / "wp_350.pkl"
    pkl.write_bytes(pickle.dumps(make_wp350_like(), protocol=4))
    import_legacy(pkl, tmp_path / "imp", "legacy")
    w = load_weights(tmp_path / "imp" / "wp_350.weights.npz")
    site = load_site(tmp_path / "imp" / "legacy.yaml")
    # every coordinate read back from the site file is the same double
    assert site.grid.datum == w.grid.datum == load_legacy(pkl).grid.datum
    np.testing.assert_array_equal(site.grid.surveyed, w.grid.surveyed)
    np.testing.assert_array_equal(site.grid.xy, w.grid.xy)
    assert site.grid.spacing_m == w.grid.spacing_m
    from_site = Weights(site.grid, w.maps, w.values, site="legacy")
    _same_analysis(analyze(w, ["current", "obstacle"]), analyze(from_site, ["current", "obstacle"]))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.35e-3))
def test_tie_rule_is_stable_to_sub_millimetre_noise_on_a_surveyed_grid(seed, radius) -> None:  # type: ignore[no-untyped-def]
    """Move every cell of the projected, surveyed grid by up to 0.35 mm: no edge length moves
    by a centimetre-rounding step, so every naive and learned route is the same.

    (The nearest edge length of this grid is 0.85 mm from a half-centimetre boundary, so
    0.35 mm per cell keeps every edge within it; the micrometre rule of the first SPEC
    changes lengths for any noise at all, and routes with them.)
    """
    ckpt = parse_legacy(make_wp350_like(), "wp350-like")
    g = ckpt.grid
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi, g.n)
    shift = radius * np.sqrt(rng.random(g.n))[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    moved_xy = g.xy + shift
    ll = to_geodetic(moved_xy[:, 0], moved_xy[:, 1], g.datum)
    surveyed = {g.cell(int(i)): (float(ll[i, 0]), float(ll[i, 1])) for i in np.nonzero(g.active)[0]}
    exclude = [g.cell(int(i)) for i in np.nonzero(~g.active)[0]]
    moved = Grid.create(g.rows, g.cols, g.spacing_m, g.rotation_deg, g.datum, exclude, surveyed)
    np.testing.assert_array_equal(moved.edge_length_cm, g.edge_length_cm)
    if radius > 1e-5:  # the noise is real: micrometre lengths would have moved
        um = np.rint(1e6 * np.hypot(*(g.xy[g.edge_dst] - g.xy[g.edge_src]).T))
        um_moved = np.rint(1e6 * np.hypot(*(moved.xy[moved.edge_dst] - moved.xy[moved.edge_src]).T))
        assert np.any(um != um_moved)
    from fieldnav.core.weights import Weights

    w_moved = Weights(moved, ckpt.weights.maps, ckpt.weights.values)
    _same_analysis(analyze(ckpt.weights, ["current"]), analyze(w_moved, ["current"]))


# ---- the audit's crafted legacy files: one sentence each, never a traceback or a hang

def _write_legacy(tmp_path: Path, data: list) -> Path:  # type: ignore[type-arg]
    path = tmp_path / "wp_3.pkl"
    path.write_bytes(pickle.dumps(data, protocol=4))
    return path


def test_a_weight_too_large_for_a_float_is_one_sentence(tmp_path: Path) -> None:
    """A weight of 10**400 was ``OverflowError: int too large to convert to float``."""
    data = make_legacy()
    first = data[3][0][2]
    first[next(iter(first))][0] = 10**400
    with pytest.raises(FieldnavError, match=r"wp_3\.pkl: a weight of cell \(0, 0\) \(to "
                                            r"neighbour 1\) is a whole number of 1329 bits"):
        load_legacy(_write_legacy(tmp_path, data))


@pytest.mark.parametrize("weight", [1e9, 1e300])
def test_weights_beyond_the_planner_are_refused(tmp_path: Path, weight: float) -> None:
    """They were imported, into a weights file no planner (and now no loader) takes."""
    data = make_legacy()
    for cell in data[3]:
        for ws in cell[2].values():
            ws[0] = weight
    with pytest.raises(FieldnavError, match=r"wp_3\.pkl: has an edge weight of "
                       + re.escape(f"{weight:g} on map 'current', edge (0, 0) -> (0, 1), above 1048575")):
        load_legacy(_write_legacy(tmp_path, data))


@pytest.mark.timeout(60)
def test_a_forged_grid_shape_is_refused_at_once(tmp_path: Path) -> None:
    """The shape edited to 4096 x 4096 over 19 cells hung import-legacy (16.7 million excluded
    cells for the site file); the grid is bounded by the cells the file holds."""
    data = make_legacy()
    data[0] = [4096, 4096]
    with pytest.raises(FieldnavError, match=r"wp_3\.pkl: its grid of 4096 x 4096 cells is more "
                                            r"than 4 times the 19 cells the file holds"):
        load_legacy(_write_legacy(tmp_path, data))
    data[0] = [60, 60]  # under 64 x 64 cells a grid may hold few (an import of half a second)
    assert load_legacy(_write_legacy(tmp_path, data)).grid.rows == 60


def test_a_forged_grid_shape_through_the_cli_is_one_sentence(tmp_path: Path) -> None:
    from tests.conftest import run_cli

    data = make_legacy()
    data[0] = [4096, 4096]
    r = run_cli("import-legacy", str(_write_legacy(tmp_path, data)), "--out", str(tmp_path / "o"),
                timeout=60)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "4096 x 4096 cells is more than 4 times" in " ".join(r.stderr.split())


@pytest.mark.parametrize(("index", "value"), [(0, 1033.6459), (0, -90.5), (1, 181.0),
                                              (1, -117.8427 - 1000)])
def test_positions_off_the_globe_are_refused(tmp_path: Path, index: int, value: float) -> None:
    """A latitude 1000 degrees off was accepted and the datum wrapped silently."""
    data = make_legacy()
    pos = list(data[3][2][1])
    pos[index] = np.float64(value)
    data[3][2][1] = tuple(pos)
    with pytest.raises(FieldnavError, match=r"wp_3\.pkl: cell \(0, 2\) is at .* not a latitude in "
                                            r"\[-90, 90\] and a longitude in \[-180, 180\]"):
        load_legacy(_write_legacy(tmp_path, data))


@pytest.mark.parametrize(("visits", "message"), [
    (-5, r"cell \(0, 1\) has a visit count -5, not a count from 0"),
    (2**70, r"cell \(0, 1\) has a visit count of 71 bits"),
    ("7", r"cell \(0, 1\) has a visit count that is not a whole number \(a str\)"),
    (2.5, r"cell \(0, 1\) has a visit count that is not a whole number \(a float\)"),
])
def test_visit_counts_must_be_counts(tmp_path: Path, visits: object, message: str) -> None:
    data = make_legacy()
    data[3][1][4] = visits
    with pytest.raises(FieldnavError, match=r"wp_3\.pkl: " + message):
        load_legacy(_write_legacy(tmp_path, data))
    data[3][1][4] = np.int64(3)  # a numpy integer is a count too
    assert load_legacy(_write_legacy(tmp_path, data)).visitation[(0, 1)] == 3


def test_force_over_a_directory_writes_neither_file(tmp_path: Path) -> None:
    """--force over a directory named like the weights file wrote the site file, then failed:
    half an import, the old site file gone."""
    from tests.conftest import run_cli

    out = tmp_path / "o"
    (out / "wp_3.weights.npz").mkdir(parents=True)
    (out / "aldrich-park-legacy.yaml").write_text("an earlier import's site file\n")
    r = run_cli("import-legacy", str(_write_legacy(tmp_path, make_legacy())), "--out", str(out),
                "--force", timeout=60)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"{out / 'wp_3.weights.npz'}: is a directory or device" in " ".join(r.stderr.split())
    assert (out / "aldrich-park-legacy.yaml").read_text() == "an earlier import's site file\n"
    r = run_cli("import-legacy", str(_write_legacy(tmp_path, make_legacy())), "--out", str(out),
                timeout=60)  # without --force: not advice to use --force, which is refused
    assert r.returncode != 0 and "--force" not in r.stderr, r.stderr


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.__setitem__(0, [4.5, 5]), "each side of the grid must be a whole number, got 4.5"),
    (lambda d: d.__setitem__(0, [float("inf"), 5]), "each side of the grid must be a whole number"),
    (lambda d: d.__setitem__(1, 2.5), "the number of costs must be a whole number, got 2.5"),
    # the second cell took the first one's id: one active cell was dropped, exit 0
    (lambda d: d[3][6].__setitem__(0, d[3][5][0]), "is listed twice (id "),
    (lambda d: d[3].append(list(d[3][2])), "is listed twice (id "),
])
def test_a_damaged_shape_or_a_cell_listed_twice_is_refused(tmp_path: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    data = make_legacy()
    edit(data)
    with pytest.raises(FieldnavError) as exc:
        load_legacy(_write_legacy(tmp_path, data))
    assert message in str(exc.value)
    assert make_legacy()[0] == [4, 5]  # 4.0 and 5.0 are whole numbers: still a grid
    data = make_legacy()
    data[0] = [4.0, np.float32(5.0)]
    assert load_legacy(_write_legacy(tmp_path, data)).grid.cols == 5


def test_an_unknown_cell_id_and_a_file_without_a_trip_number_read_plainly(tmp_path: Path) -> None:
    """A cell id missing from the points read "layout (0)" (a bare KeyError); a pickle not
    named wp_N was "imported x.pkl (trip None)"."""
    from tests.conftest import run_cli

    data = make_legacy()
    data[2] = {k: v for k, v in data[2].items() if k != data[3][0][0]}
    with pytest.raises(FieldnavError, match=r"layout \(cell id \d+ is not one of the points\)"):
        load_legacy(_write_legacy(tmp_path, data))
    plain = tmp_path / "checkpoint.pkl"
    plain.write_bytes(pickle.dumps(make_legacy(), protocol=4))
    r = run_cli("import-legacy", str(plain), "--out", str(tmp_path / "o"), timeout=60)
    assert r.returncode == 0, r.stderr
    assert f"imported {plain}: 4 x 5 grid" in " ".join(r.stdout.split()) and "None" not in r.stdout
