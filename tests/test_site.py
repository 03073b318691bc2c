from pathlib import Path

import pytest
import yaml

from fieldnav.core.errors import FieldnavError
from fieldnav.core.params import Parameters
from fieldnav.core.site import load_site, render_site_yaml

from .conftest import SITES


@pytest.mark.parametrize(("name", "shape", "spacing", "avoid"), [
    ("aldrich-park", (7, 7), 4.7, True), ("university-hills", (6, 6), 8.3, False)])
def test_shipped_sites_load(name: str, shape: tuple[int, int], spacing: float, avoid: bool) -> None:
    site = load_site(SITES / f"{name}.yaml")
    assert (site.grid.rows, site.grid.cols) == shape
    assert site.grid.spacing_m == spacing
    assert site.params.navigation.obstacle_avoidance is avoid
    assert site.params.costs.maps == ("current", "obstacle")
    assert site.params.learning == Parameters().learning


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return p


def _base() -> dict:  # type: ignore[type-arg]
    return yaml.safe_load(render_site_yaml("t", 33.6, -117.8, 3, 4, 2.0))


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d["grid"].pop("rows"), "missing field grid.rows"),
    (lambda d: d["grid"].update(spacing_m="wide"), "grid.spacing_m must be a number"),
    (lambda d: d["grid"].update(spacing_m=-1), "grid.spacing_m must be > 0"),
    # such a site loaded, and its first plan failed without naming the file or the field
    (lambda d: d["grid"].update(spacing_m=1e9), "grid.spacing_m 1e+09 puts neighbouring "
     "waypoints up to 1,414,214 km apart; the planner takes edges shorter than 21,475 km"),
    (lambda d: d["grid"].update(exclude=[[9, 9]]), "grid.exclude names cell (9, 9) outside"),
    (lambda d: d["grid"].update(exclude=[[0]]), "grid.exclude entries must be"),
    (lambda d: d["learning"].update(eligibility="both"), "learning.eligibility must be target or source"),
    (lambda d: d["learning"].update(rate=0), "learning.rate must be in (0, 1]"),
    (lambda d: d["costs"].update(maps=["current", "noise"]), "costs.maps has unknown cost map 'noise'"),
    (lambda d: d["navigation"].update(sped=1.0), "unknown field navigation.sped"),
    (lambda d: d["navigation"].update(sped=d["navigation"].pop("speed")),
     "unknown field navigation.sped (did you mean navigation.speed?)"),
    # a misspelled optional section: its defaults were taken, with no hint of the typo's fix
    (lambda d: d.update(learnig=d.pop("learning")), "unknown field learnig (did you mean learning?)"),
    (lambda d: d["navigation"].update(zzz=1.0), "unknown field navigation.zzz"),
    (lambda d: d.update(name="Bad Name"), "name must be lower-case"),
    (lambda d: d["datum"].update(lat=123), "datum.lat must be <= 90"),
    (lambda d: d["costs"]["obstacle"].update(min_consecutive=1.5), "min_consecutive must be a whole number"),
    # a survey must be a place on Earth, once per cell (NaN and inf were taken, with warnings)
    (lambda d: d["grid"].update(surveyed=[[1, 1, float("nan"), -117.8]]),
     "grid.surveyed cell (1, 1) is surveyed at latitude nan, longitude -117.8: not a place"),
    (lambda d: d["grid"].update(surveyed=[[1, 0, 33.6, float("inf")]]),
     "longitude inf: not a place on Earth"),
    (lambda d: d["grid"].update(surveyed=[[1, 1, 33.6, -117.8], [1, 1, 33.7, -117.8]]),
     "grid.surveyed names cell (1, 1) twice"),
    (lambda d: d["grid"].update(surveyed=[[1.5, 1, 33.6, -117.8]]),
     "with whole row and col"),
    # YAML's words, not Python's ("got True")
    (lambda d: d["grid"].update(exclude=[True]), "must be [row, col] pairs of whole numbers, got true"),
    # a grid in two parts, and a single cell (was blamed on exclude nobody gave)
    (lambda d: d["grid"].update(rows=3, cols=3, exclude=[[1, 0], [1, 1], [1, 2]]),
     "grid.exclude splits the grid into 2 parts that no waypoint joins (e.g. (0, 0) and (2, 0))"),
    (lambda d: d["grid"].update(rows=1, cols=1),
     "grid.rows 1 and grid.cols 1 make a single waypoint; a site needs at least two"),
])
def test_bad_fields_are_named_with_the_file(tmp_path: Path, mutate, message: str) -> None:  # type: ignore[no-untyped-def]
    d = _base()
    mutate(d)
    p = _write(tmp_path, yaml.safe_dump(d))
    with pytest.raises(FieldnavError) as exc:
        load_site(p)
    assert str(p) in str(exc.value)
    assert message in str(exc.value)


def test_malformed_yaml_and_wrong_top_level(tmp_path: Path) -> None:
    with pytest.raises(FieldnavError, match=r"not valid YAML at line 3"):
        load_site(_write(tmp_path, "name: a\ngrid: [1, 2\n"))
    with pytest.raises(FieldnavError, match="top level must be a mapping"):
        load_site(_write(tmp_path, "- 1\n- 2\n"))
    with pytest.raises(FieldnavError, match="no such file"):
        load_site(tmp_path / "nope.yaml")
    binary = tmp_path / "w.npz"
    binary.write_bytes(b"PK\x03\x04\x14\x00\xf0\x80 not text")
    with pytest.raises(FieldnavError, match=r"w\.npz: is not a text file \(byte 6 is not UTF-8\); "
                                            "a YAML file was expected"):
        load_site(binary)


def test_rendered_site_is_valid_and_round_trips() -> None:
    text = render_site_yaml("x", 1.0, 2.0, 5, 6, 3.5, 10.0, [(1, 2)], obstacle_avoidance=False)
    assert "# " in text  # commented
    d = yaml.safe_load(text)
    assert d["grid"]["exclude"] == [[1, 2]]
    assert d["navigation"]["obstacle_avoidance"] is False


def test_a_site_copied_without_its_world_file_still_drives_and_plans(tmp_path: Path) -> None:
    """The simulated world's file is read only by what simulates: the stock Jackal's site file
    copied alone to the robot loads (doctor, plan, explore on hardware), and `--sim` names the
    field whose file is missing."""
    from fieldnav.core.site import require_sim_world, sim_world_mapping
    from fieldnav.sim.runtime import world_of

    from .conftest import run_cli

    site_file = tmp_path / "jackal-stock.yaml"
    site_file.write_text((SITES / "jackal-stock.yaml").read_text())
    site = load_site(site_file)
    assert site.sim is None and site.sim_file == tmp_path / "aldrich-park.sim.yaml"
    r = run_cli("plan", str(site_file), "--from", "0,0", "--to", "2,2", "--json")
    assert r.returncode == 0, r.stderr
    message = (f"{site_file}: sim names {tmp_path / 'aldrich-park.sim.yaml'}, which does not "
               "exist; give the simulated world's file (relative to the site file) or a mapping, "
               f"or write one there with `fieldnav sim init {site_file}`")
    for fn in (require_sim_world, sim_world_mapping, world_of):
        with pytest.raises(FieldnavError) as err:
            fn(site)
        assert str(err.value) == message
    r = run_cli("explore", str(site_file), "--sim", "--trials", "1", "--runs", str(tmp_path))
    assert r.returncode != 0 and message in " ".join(r.stderr.split()), r.stderr
    assert "Traceback" not in r.stderr
    r = run_cli("sim", "init", str(site_file), "--template", "aldrich-park")  # as it says
    assert r.returncode == 0, r.stderr
    assert (SITES / "aldrich-park.sim.yaml").read_text() in \
        (tmp_path / "aldrich-park.sim.yaml").read_text()  # the template, under a header
    mapping, source = sim_world_mapping(site) or ({}, "")
    assert source == str(tmp_path / "aldrich-park.sim.yaml") and "surfaces" in mapping
