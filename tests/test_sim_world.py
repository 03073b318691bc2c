"""The simulated world: geometry queries, the shipped site worlds, YAML errors, render, CLI."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from fieldnav.core.config import load_yaml_mapping
from fieldnav.core.errors import FieldnavError
from fieldnav.sim.world import World, world_from_mapping
from tests.helpers import command_app

ROOT = Path(__file__).resolve().parent.parent
SITES = ROOT / "sites"


def load(name: str) -> World:
    return world_from_mapping(load_yaml_mapping(SITES / f"{name}.sim.yaml"), name)


@pytest.fixture(scope="module")
def aldrich() -> World:
    return load("aldrich-park")


@pytest.fixture(scope="module")
def hills() -> World:
    return load("university-hills")


def cells(rows: int, spacing: float) -> dict[tuple[int, int], tuple[float, float]]:
    return {(r, c): (c * spacing, r * spacing) for r in range(rows) for c in range(rows)}


BASE: dict[str, Any] = {
    "surfaces": {
        "grass": {"current_a": 0.12},
        "road": {"current_a": 0.1, "traversability": "free"},
        "rock": {"current_a": 0.5, "traversability": "impassable"},
        "tall": {"current_a": 0.13, "traversability": "slow", "speed_factor": 0.8,
                 "lidar_height_m": 0.7},
    },
    "default_surface": "grass",
}


def world(**extra: Any) -> World:
    return world_from_mapping({**BASE, **extra}, "t.yaml")


# ---- geometry ------------------------------------------------------------------------------


def test_regions_later_entries_win_and_shapes_are_exact() -> None:
    w = world(regions=[
        {"type": "polygon", "surface": "tall", "points": [[0, 0], [10, 0], [10, 10], [0, 10]]},
        {"type": "circle", "surface": "rock", "x": 5, "y": 5, "radius": 1},
        {"type": "road", "surface": "road", "width": 2, "points": [[-5, 8], [15, 8]]},
    ])
    g, road, rock, tall = (w.surface_index(n) for n in ("grass", "road", "rock", "tall"))
    xs = np.array([-1.0, 1.0, 5.0, 5.9, 6.1, 5.0, 5.0, 12.0, 12.0])
    ys = np.array([5.0, 1.0, 5.0, 5.0, 5.0, 8.99, 9.01, 8.0, 9.5])
    assert w.surface_at(xs, ys).tolist() == [g, tall, rock, rock, tall, road, tall, road, g]
    assert int(w.surface_at(5.0, 5.0)) == rock  # scalars work too


def test_relief_hill_pit_and_crevasse() -> None:
    w = world(relief={
        "hills": [{"x": 0, "y": 0, "sigma": 5, "height": 2.0},
                  {"x": 30, "y": 0, "sigma": 3, "height": -1.0}],
        "crevasses": [{"points": [[10, -5], [10, 5]], "depth": 0.2, "width": 1.0}],
    })
    assert w.height_at(0.0, 0.0) == pytest.approx(2.0)
    assert w.height_at(5.0, 0.0) == pytest.approx(2.0 * math.exp(-0.5))
    assert w.height_at(30.0, 0.0) == pytest.approx(-1.0, abs=1e-6)
    def hill(x: float) -> float:
        return 2.0 * math.exp(-0.5 * x * x / 25)

    assert float(w.height_at(10.0, 0.0)) == pytest.approx(hill(10.0) - 0.2)
    assert float(w.height_at(10.25, 0.0)) == pytest.approx(hill(10.25) - 0.1)
    assert float(w.height_at(10.5, 0.0)) == pytest.approx(hill(10.5))  # the edge of the ditch
    gx, gy = w.gradient_at(np.array([3.0, 0.0]), np.array([0.0, 3.0]))
    assert gx[0] < 0 and abs(gy[0]) < 1e-6  # downhill away from the summit
    assert gy[1] < 0 and abs(gx[1]) < 1e-6
    # the raster agrees with the exact height
    r = w.raster
    i, j = round((0 - r.y0) / r.res), round((10 - r.x0) / r.res)
    assert r.height[i, j] == pytest.approx(float(w.height_at(r.x0 + j * r.res,
                                                             r.y0 + i * r.res)))


def test_hollow_has_a_flat_floor_and_a_steep_wall() -> None:
    w = world(relief={"hollows": [{"x": 0, "y": 0, "radius": 1.5, "depth": 0.2, "wall": 0.5}]})
    d = np.array([0.0, 1.0, 1.5, 1.75, 2.0, 3.0])
    h = w.height_at(d, 0.0 * d)
    assert h.tolist() == pytest.approx([-0.2, -0.2, -0.2, -0.1, 0.0, 0.0])
    gx, _ = w.gradient_at(1.75, 0.0)
    assert float(gx) == pytest.approx(0.2 * math.pi / 1.0, rel=1e-3)  # steepest mid-wall


def test_blocked_by_trees_and_impassable_ground() -> None:
    w = world(regions=[{"type": "circle", "surface": "rock", "x": 10, "y": 0, "radius": 1}],
              obstacles={"trees": [{"x": 0, "y": 5, "radius": 0.4, "height": 8}]})
    x = np.array([0.0, 0.0, 0.0, 8.75, 8.5, 20.0])
    y = np.array([4.35, 4.25, 3.0, 0.0, 0.0, 0.0])
    assert w.blocked(x, y, 0.3).tolist() == [True, False, False, True, False, False]
    assert w.clearance_at(0.0, 3.0) == pytest.approx(1.6)


def test_pedestrians_are_a_function_of_time() -> None:
    w = world(pedestrians=[
        {"path": [[0, 0], [10, 0]], "speed_mps": 1.0, "mode": "bounce"},
        {"path": [[0, 5], [4, 5]], "speed_mps": 2.0, "every_s": 60, "visible_s": 10,
         "radius": 0.3},
    ])
    p = w.pedestrians_at(3.0)
    assert p.shape == (2, 3)
    assert p[0].tolist() == pytest.approx([3.0, 0.0, 0.25])
    assert p[1].tolist() == pytest.approx([2.0, 5.0, 0.3])  # 6 m walked: 4 there, 2 back
    assert w.pedestrians_at(13.0)[0].tolist() == pytest.approx([7.0, 0.0, 0.25])  # bounced
    assert w.pedestrians_at(30.0).shape == (1, 3)  # the second one is away
    assert w.pedestrians_at(61.0)[1].tolist() == pytest.approx([2.0, 5.0, 0.3])
    assert np.array_equal(w.pedestrians_at(61.0), w.pedestrians_at(61.0))


# ---- the shipped worlds ----------------------------------------------------------------------


def test_aldrich_park_features(aldrich: World) -> None:
    names = [s.name for s in aldrich.surfaces]
    grid = cells(7, 4.7)
    xy = np.array(list(grid.values()))
    surf = [names[i] for i in aldrich.surface_at(xy[:, 0], xy[:, 1])]
    by_cell = dict(zip(grid, surf, strict=True))
    assert [by_cell[(r, 4)] for r in range(5)] == ["dirt"] * 5  # the dirt road, column 4
    assert surf.count("grass") >= 30  # mostly grass
    assert "pavement" in surf
    grass, pave = (aldrich.surfaces[aldrich.surface_index(n)] for n in ("grass", "pavement"))
    dirt = aldrich.surfaces[aldrich.surface_index("dirt")]
    assert abs(grass.current_a - pave.current_a) < 0.02 < dirt.current_a - grass.current_a
    # washed-out hollows at (1,4)..(3,4), rain-cut ruts along the dirt road
    holes = {(round(h.y / 4.7), round(h.x / 4.7)) for h in aldrich.hollows}
    assert holes == {(1, 4), (2, 4), (3, 4)}
    assert all(h.radius > 1.0 for h in aldrich.hollows)  # the robot stops on the floor
    assert len(aldrich.crevasses) >= 5
    for r in (1, 2, 3):
        near = [c for c in aldrich.crevasses
                if np.min(np.hypot(c.points[:, 0] - 18.8, c.points[:, 1] - r * 4.7)) < 3.5]
        assert near, r
    # trees near several waypoints, never on one
    d = np.array([[math.hypot(t.x - x, t.y - y) - t.radius for t in aldrich.trees]
                  for x, y in xy])
    assert ((d < 3.0).any(axis=1)).sum() >= 8
    assert aldrich.pedestrians


def test_university_hills_features(hills: World) -> None:
    names = [s.name for s in hills.surfaces]
    grid = cells(6, 8.3)
    xy = np.array(list(grid.values()))
    by_cell = dict(zip(grid, (names[i] for i in hills.surface_at(xy[:, 0], xy[:, 1])),
                       strict=True))
    block = {(r, c): by_cell[(r, c)] for r in (1, 2) for c in (3, 4)}
    assert set(block.values()) == {"brush", "scrub"}  # scrub brush in the south-east
    assert [k for k, v in block.items() if v == "scrub"] == [(1, 4), (2, 3)]  # stuck cells
    assert [by_cell[(5, c)] for c in range(6)] == ["road"] * 6  # the north side
    nw = [by_cell[(r, c)] for r in (3, 4) for c in range(3)]
    assert nw.count("tall_grass") >= 3
    brush, scrub, tall = (hills.surfaces[hills.surface_index(n)]
                          for n in ("brush", "scrub", "tall_grass"))
    for s in (brush, scrub, tall):
        assert s.lidar_height_m > hills.scan_plane_height_m  # all seen as obstacles
    assert scrub.traversability == "impassable" and tall.traversability != "impassable"
    assert tall.current_a < 1.2 * hills.surfaces[hills.surface_index("dirt")].current_a
    # dense clumps cover a good part of the SE quarter
    gx, gy = np.meshgrid(np.arange(20, 45, 0.5), np.arange(-3, 20, 0.5))
    frac = float(np.mean(hills.surface_at(gx, gy) == hills.surface_index("scrub")))
    assert 0.05 < frac < 0.5


@pytest.mark.parametrize("name,rows,spacing", [("aldrich-park", 7, 4.7),
                                               ("university-hills", 6, 8.3)])
def test_every_waypoint_is_reachable(name: str, rows: int, spacing: float) -> None:
    w = load(name)
    grid = cells(rows, spacing)
    # the robot (radius 0.3 m) fits on every waypoint with room to spare, except the two
    # University Hills waypoints deliberately inside scrub (where it gets stuck, Table II)
    stuck = {(1, 4), (2, 3)} if name == "university-hills" else set()
    xy = np.array([p for k, p in grid.items() if k not in stuck])
    assert np.all(w.clearance_at(xy[:, 0], xy[:, 1]) > 0.3 + 0.7)
    for k in stuck:
        assert w.clearance_at(*grid[k]) < 0


# ---- YAML errors --------------------------------------------------------------------------


@pytest.mark.parametrize("patch,field", [
    ({"surfaces": {"grass": {"curent_a": 0.1}}}, "sim.surfaces.grass.curent_a"),
    ({"surfaces": {"grass": {"current_a": "lots"}}}, "sim.surfaces.grass.current_a"),
    ({"surfaces": {"grass": {"current_a": 0.1, "traversability": "maybe"}}},
     "sim.surfaces.grass.traversability"),
    ({"default_surface": "lava"}, "sim.default_surface"),
    ({"regions": [{"type": "circle", "surface": "grass", "x": 0, "y": 0, "radius": 1},
                  {"type": "road", "surface": "lava", "points": [[0, 0], [1, 1]], "width": 1}]},
     "sim.regions[1].surface"),
    ({"regions": [{"type": "polygon", "surface": "grass", "points": [[0, 0], [1, 1]]}]},
     "sim.regions[0].points"),
    ({"regions": [{"type": "blob", "surface": "grass"}]}, "sim.regions[0].type"),
    ({"regions": [{"type": "road", "surface": "grass", "points": [[0, 0], [1, 1]],
                   "widht": 1}]}, "sim.regions[0].widht"),
    ({"obstacles": {"trees": [{"x": 0, "y": 0, "radius": -1}]}}, "sim.obstacles.trees[0].radius"),
    ({"obstacles": {"bushes": []}}, "sim.obstacles.bushes"),
    ({"relief": {"crevasses": [{"points": [[0, 0], [1, 0]], "depth": 0.1}]}},
     "sim.relief.crevasses[0].width"),
    ({"relief": {"hollows": [{"x": 0, "y": 0, "radius": 1, "depth": 0.1, "wal": 1}]}},
     "sim.relief.hollows[0].wal"),
    ({"pedestrians": [{"path": [[0, 0]], "visible_s": 5}]}, "sim.pedestrians[0].visible_s"),
    ({"extent": [0, 0, -1, 5]}, "sim.extent"),
    ({"colour": "red"}, "sim.colour"),
    # `sim show` drew these as matplotlib's traceback (Invalid RGBA argument)
    ({"surfaces": {"grass": {"current_a": 0.1, "color": "greenish"}}},
     "sim.surfaces.grass.color must be a colour (#rrggbb, #rgb or a name such as 'olive'), "
     "got 'greenish'"),
    ({"surfaces": {"grass": {"current_a": 0.1, "color": "#12"}}}, "sim.surfaces.grass.color"),
])
def test_yaml_errors_name_the_field(patch: dict[str, Any], field: str) -> None:
    data = {**BASE, **patch}
    with pytest.raises(FieldnavError) as err:
        world_from_mapping(data, "sites/x.yaml")
    msg = str(err.value)
    assert msg.startswith("sites/x.yaml: ")
    assert field in msg


def test_a_surface_colour_may_be_hex_or_a_name() -> None:
    for colour in ("#7fb55a", "#abc", "#7fb55a80", "olive", "tab:green"):
        data = {**BASE, "surfaces": {"grass": {"current_a": 0.1, "color": colour}}}
        assert world_from_mapping(data, "sites/x.yaml").surfaces[0].color == colour


def test_missing_surfaces_is_named() -> None:
    with pytest.raises(FieldnavError, match=r"sim\.surfaces"):
        world_from_mapping({"default_surface": "grass"}, "s.yaml")


# ---- render and CLI -------------------------------------------------------------------------


def test_render_writes_a_png(tmp_path: Path, aldrich: World) -> None:
    from fieldnav.sim.render import render_world

    out = render_world(aldrich, cells(7, 4.7), tmp_path / "w.png", title="aldrich")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 50_000


def _app() -> typer.Typer:
    from fieldnav.app.commands.sim import register

    app: typer.Typer = command_app(register)
    return app


def test_sim_show_on_a_site_file_and_on_a_snippet(tmp_path: Path) -> None:
    sim = load_yaml_mapping(SITES / "university-hills.sim.yaml")
    site = {"name": "uh", "datum": {"lat": 33.64, "lon": -117.83},
            "grid": {"rows": 6, "cols": 6, "spacing_m": 8.3, "exclude": [[5, 5]]}, "sim": sim}
    path = tmp_path / "uh.yaml"
    path.write_text(yaml.safe_dump(site), encoding="utf-8")
    runner = CliRunner()
    res = runner.invoke(_app(), ["sim", "show", str(path), "--out", str(tmp_path / "a.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "a.png").stat().st_size > 50_000
    res = runner.invoke(_app(), ["sim", "show", str(SITES / "aldrich-park.sim.yaml"), "--out",
                                 str(tmp_path / "b.png"), "--rows", "7", "--cols", "7",
                                 "--spacing", "4.7"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "b.png").exists()


def test_sim_show_never_leaves_half_a_png_and_refuses_a_grid_it_cannot_draw(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """savefig wrote straight over --out: a full disk left a truncated PNG in place of the old
    one, and the error named 'fieldnav'. NaN or infinite grid options were a traceback, 0 and
    negative spacings drew a degenerate grid, 3000 x 3000 waypoints ran out of memory."""
    import errno
    import os

    from .conftest import run_cli

    out = tmp_path / "w.png"
    out.write_bytes(b"the old picture")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("fieldnav.core.files.os.fsync", full)
    res = CliRunner().invoke(_app(), ["sim", "show", str(SITES / "aldrich-park.yaml"), "--out",
                                      str(out)])
    assert res.exit_code != 0
    assert f"{out}: cannot be written: no space left on the device" in str(res.exception)
    assert out.read_bytes() == b"the old picture"
    assert [p.name for p in tmp_path.iterdir()] == ["w.png"]  # no temporary left either
    monkeypatch.undo()
    for args, message in (
            (["--rows", "5", "--cols", "5", "--spacing", "nan"],
             "--spacing must be a positive number of metres, got nan"),
            (["--rows", "5", "--cols", "5", "--spacing", "0"],
             "--spacing must be a positive number of metres, got 0.0"),
            (["--rows", "5", "--cols", "5", "--spacing", "5", "--rotation", "inf"],
             "--rotation must be a number of degrees in [-360, 360], got inf"),
            (["--rows", "3000", "--cols", "3000", "--spacing", "1"],
             "--rows x --cols is 3000 x 3000 = 9,000,000 waypoints, more than sim show draws "
             "(1,048,576); give --rows, --cols and --spacing to draw a part")):
        r = run_cli("sim", "show", str(SITES / "aldrich-park.yaml"), "--out", str(out), *args)
        assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
        assert message in " ".join(r.stderr.split()), r.stderr
    assert out.read_bytes() == b"the old picture"
    assert os.listdir(tmp_path) == ["w.png"]


def test_sim_show_uses_the_side_file_of_a_site_without_sim(tmp_path: Path) -> None:
    site = {"name": "ap", "datum": {"lat": 33.64, "lon": -117.84},
            "grid": {"rows": 7, "cols": 7, "spacing_m": 4.7}}
    (tmp_path / "ap.yaml").write_text(yaml.safe_dump(site), encoding="utf-8")
    runner = CliRunner()
    res = runner.invoke(_app(), ["sim", "show", str(tmp_path / "ap.yaml"), "-o",
                                 str(tmp_path / "ap.png")])
    assert res.exit_code != 0 and "ap.sim.yaml" in str(res.exception)
    (tmp_path / "ap.sim.yaml").write_text((SITES / "aldrich-park.sim.yaml").read_text("utf-8"),
                                          encoding="utf-8")
    res = runner.invoke(_app(), ["sim", "show", str(tmp_path / "ap.yaml"), "-o",
                                 str(tmp_path / "ap.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "ap.png").exists()


def test_sim_show_reports_a_bad_field(tmp_path: Path) -> None:
    path = tmp_path / "bad.sim.yaml"
    path.write_text(yaml.safe_dump({**BASE, "default_surface": "lava"}), encoding="utf-8")
    res = CliRunner().invoke(_app(), ["sim", "show", str(path), "--out", str(tmp_path / "x.png")])
    assert res.exit_code != 0
    assert isinstance(res.exception, FieldnavError)
    assert "sim.default_surface" in str(res.exception)


# ---- the raster's grids, worked out near each feature ---------------------------------------

_coord = st.floats(-20.0, 20.0, allow_nan=False).map(lambda v: round(v, 3))
_points = st.lists(st.tuples(_coord, _coord), min_size=2, max_size=5)


@st.composite
def _worlds(draw: st.DrawFn) -> World:
    surfaces = ["grass", "road", "rock", "tall"]
    regions: list[dict[str, Any]] = []
    for _ in range(draw(st.integers(0, 5))):
        kind = draw(st.sampled_from(["polygon", "circle", "road"]))
        surface = draw(st.sampled_from(surfaces))
        if kind == "circle":
            regions.append({"type": "circle", "surface": surface, "x": draw(_coord),
                            "y": draw(_coord), "radius": draw(st.floats(0.05, 8.0))})
        elif kind == "road":
            regions.append({"type": "road", "surface": surface, "points": draw(_points),
                            "width": draw(st.floats(0.1, 6.0))})
        else:
            pts = draw(st.lists(st.tuples(_coord, _coord), min_size=3, max_size=6))
            regions.append({"type": "polygon", "surface": surface, "points": pts})
    crevasses = [{"points": draw(_points), "depth": draw(st.floats(0.01, 0.5)),
                  "width": draw(st.floats(0.1, 4.0))} for _ in range(draw(st.integers(0, 4)))]
    hollows = [{"x": draw(_coord), "y": draw(_coord), "radius": draw(st.floats(0.2, 3.0)),
                "depth": draw(st.floats(0.01, 0.3)), "wall": draw(st.floats(0.1, 1.0))}
               for _ in range(draw(st.integers(0, 2)))]
    hills = [{"x": draw(_coord), "y": draw(_coord), "sigma": draw(st.floats(1.0, 10.0)),
              "height": draw(st.floats(-0.5, 0.5))} for _ in range(draw(st.integers(0, 2)))]
    return world(regions=regions, relief={"crevasses": crevasses, "hollows": hollows,
                                          "hills": hills})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(w=_worlds(), res=st.sampled_from([0.05, 0.1, 0.37]),
       x0=st.floats(-25.0, 0.0), y0=st.floats(-25.0, 0.0),
       nx=st.one_of(st.integers(1, 3), st.just(600)), ny=st.one_of(st.integers(1, 3), st.just(560)))
def test_grids_near_each_feature_equal_the_pointwise_geometry(w: World, res: float, x0: float,
                                                               y0: float, nx: int, ny: int) -> None:
    """The raster's height and surface grids skip what lies far from each crevasse and region
    (their build had spent most of a session's start there); they must equal the pointwise
    ``height_at`` / ``surface_at`` bit for bit, features at and across the grid's edges
    included."""
    xs = x0 + res * np.arange(min(nx, int(30 / res)))  # a single row or column too
    ys = y0 + res * np.arange(min(ny, int(28 / res)))
    gx, gy = np.meshgrid(xs, ys)
    assert w.height_grid(xs, ys).tobytes() == w.height_at(gx, gy).tobytes()
    np.testing.assert_array_equal(w.surface_grid(xs, ys), w.surface_at(gx, gy))


def test_grids_near_each_feature_on_the_shipped_worlds(aldrich: World, hills: World) -> None:
    for w in (aldrich, hills):
        x0, y0, x1, y1 = w.bounds()
        xs = x0 + 0.1 * np.arange(math.ceil((x1 - x0) / 0.1) + 1)
        ys = y0 + 0.1 * np.arange(math.ceil((y1 - y0) / 0.1) + 1)
        gx, gy = np.meshgrid(xs, ys)
        assert w.height_grid(xs, ys).tobytes() == w.height_at(gx, gy).tobytes()
        np.testing.assert_array_equal(w.surface_grid(xs, ys), w.surface_at(gx, gy))
