"""The core commands through a real subprocess: exit codes, stdout JSON, files, errors."""

import json
import pickle
from pathlib import Path

import numpy as np

from fieldnav.core.visits import entered_cells
from fieldnav.core.weights import load_weights

from .conftest import SITES, run_cli
from .test_legacy import make_legacy


def _one_json(stdout: str) -> dict:  # type: ignore[type-arg]
    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, stdout
    return json.loads(lines[0])  # type: ignore[no-any-return]


def test_plan_json() -> None:
    r = run_cli("plan", str(SITES / "aldrich-park.yaml"), "--from", "0,0", "--to", "6,6", "--json")
    assert r.returncode == 0, r.stderr
    out = _one_json(r.stdout)
    assert out == {"path": [[i, i] for i in range(7)], "goal_time": 6, "cost": 6.0, "length": 7}


def test_analyze_json_on_both_sites() -> None:
    for name, q in (("aldrich-park", [5.0, 6.0, 6.0]), ("university-hills", [5.0, 5.0, 6.0])):
        r = run_cli("analyze", str(SITES / f"{name}.yaml"), "--json")
        assert r.returncode == 0, r.stderr
        out = _one_json(r.stdout)
        assert out["min_separation"] == 4
        # what was analysed: a site file's uniform weights, no checkpoint, no session
        assert out["site"] == name and out["source"] == str(SITES / f"{name}.yaml")
        assert out["weights"] is None and out["session"] is None and out["retrained"] is None
        assert out["parameters"]["analysis.min_separation"] == 4
        for m in ("current", "obstacle"):
            assert out["maps"][m]["naive"]["length"] == q
            assert set(out["maps"][m]) == {"pairs", "learned", "naive", "ks_p", "ks_method",
                                           "ks_statistic"}


def test_site_init_then_plan(tmp_path: Path) -> None:
    site = tmp_path / "park.yaml"
    r = run_cli("site-init", "park", "--datum", "33.64,-117.84", "--rows", "4", "--cols", "5",
                "--spacing", "3", "--exclude", "1,1", "--exclude", "2,3", "--out", str(site))
    assert r.returncode == 0, r.stderr
    r = run_cli("plan", str(site), "--from", "0,0", "--to", "3,4", "--json")
    path = _one_json(r.stdout)["path"]
    assert [1, 1] not in path and [2, 3] not in path
    r = run_cli("site-init", "park", "--datum", "33.64,-117.84", "--rows", "4", "--cols", "5",
                "--spacing", "3", "--out", str(site))
    assert r.returncode != 0 and "already exists" in r.stderr
    r = run_cli("plan", str(site), "--from", "0,0", "--to", "0,1")  # a neighbour: one step
    assert r.returncode == 0, r.stderr
    assert "goal time 1 step, cost" in r.stdout, r.stdout  # was "1 steps"



def test_site_init_names_the_option_that_is_wrong_not_the_unwritten_file(tmp_path: Path) -> None:
    site = tmp_path / "park.yaml"
    base = ["site-init", "park", "--datum", "33.64,-117.84", "--rows", "3", "--cols", "5",
            "--spacing", "3", "--out", str(site)]
    for extra, message in (
            (["--exclude", "9,9"], "error: --exclude names cell (9, 9) outside the 3 x 5 grid"),
            (["--rotation", "1e9"],
             "error: --rotation must be a number of degrees in [-360, 360], got 1e+09"),
            # was written, reported, and refused by the first plan without naming the file
            (["--spacing", "1e9"], "error: --spacing 1e+09 puts neighbouring waypoints up to "
                                   "1,414,214 km apart"),
            (["--heading-offset", "999"], "error: --heading-offset must be <= 360, got 999"),
            # was written, then failed in explore: "the goal (2, 1) cannot be reached from (0, 0)"
            (["--exclude", "1,0", "--exclude", "1,1", "--exclude", "1,2", "--exclude", "1,3",
              "--exclude", "1,4"], "error: --exclude splits the grid into 2 parts that no "
                                   "waypoint joins (e.g. (0, 0) and (2, 0))"),
            (["--rows", "1", "--cols", "1"],  # blamed an --exclude nobody gave
             "error: --rows 1 and --cols 1 make a single waypoint; a site needs at least two")):
        r = run_cli(*base, *extra)
        assert r.returncode != 0 and "Traceback" not in r.stderr
        assert message in r.stderr and str(site) not in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_site_too_large_to_simulate_is_refused_before_anything_is_written(
        tmp_path: Path) -> None:
    """A 100 km grid is a valid site, but its 0.1 m raster would need 116 TiB."""
    site = tmp_path / "x.yaml"
    r = run_cli("site-init", "x", "--datum", "33,-117", "--rows", "5", "--cols", "5",
                "--spacing", "100000", "--sim-template", "flat", "--out", str(site))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "x.sim.yaml: the simulated world spans 400,030 m x 400,030 m" in r.stderr
    assert "more than the simulator holds (16,000,000)" in r.stderr
    assert list(tmp_path.iterdir()) == []
    r = run_cli("site-init", "x", "--datum", "33,-117", "--rows", "5", "--cols", "5",
                "--spacing", "100000", "--out", str(site))
    assert r.returncode == 0, r.stderr
    (tmp_path / "x.sim.yaml").write_text(  # the flat template's world, written by hand
        "surfaces:\n  grass: {current_a: 0.115, traversability: free, lidar_height_m: 0.08}\n"
        "default_surface: grass\nextent: [-15.0, -15.0, 400015.0, 400015.0]\n")
    r = run_cli("doctor", str(site), "--sim", "--seconds", "1")
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert "x.sim.yaml: the simulated world spans 400,030 m x 400,030 m" in r.stderr


def test_a_world_whose_span_overflows_or_whose_hill_is_a_mountain_is_handled(
        tmp_path: Path) -> None:
    """A tree at x: 1e308 made the world's span infinite, and the raster check a traceback
    (OverflowError); a 1e6 m hill had `sim show` draw 4 million contour lines (minutes and
    gigabytes) instead of a picture."""
    world = (SITES / "aldrich-park.sim.yaml").read_text()
    site = (SITES / "aldrich-park.yaml").read_text()
    far = tmp_path / "far.sim.yaml"
    far.write_text(world.replace("{x:   5.92,", "{x:   1e308,", 1))
    assert far.read_text() != world
    (tmp_path / "far.yaml").write_text(site.replace("sim: aldrich-park.sim.yaml",
                                                    "sim: far.sim.yaml"))
    for cmd in (["doctor", str(tmp_path / "far.yaml"), "--sim", "--seconds", "1"],
                ["explore", str(tmp_path / "far.yaml"), "--sim", "--trials", "1",
                 "--runs", str(tmp_path / "runs")]):
        r = run_cli(*cmd)
        assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
        assert " ".join(r.stderr.split()) == (
            f"error: {far}: the simulated world spans 1e+308 m x 74 m, countless "
            "raster cells of 0.1 m, more than the simulator holds (16,000,000); simulate a "
            "smaller grid, or set sim.raster_res_m coarser"), r.stderr
    assert not (tmp_path / "runs").exists()
    tall = tmp_path / "tall.sim.yaml"
    tall.write_text(world.replace("height: 0.48", "height: 1e6", 1))
    assert tall.read_text() != world
    (tmp_path / "tall.yaml").write_text(site.replace("sim: aldrich-park.sim.yaml",
                                                     "sim: tall.sim.yaml"))
    r = run_cli("sim", "show", str(tmp_path / "tall.yaml"), "--out", str(tmp_path / "t.png"),
                timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_analyze_uses_the_sites_min_separation_unless_told(tmp_path: Path) -> None:
    """The site's analysis.min_separation was checked, then ignored: analyze always used 4."""
    text = (SITES / "aldrich-park.yaml").read_text().replace("sim: aldrich-park.sim.yaml", "")
    site = tmp_path / "near.yaml"
    site.write_text(text.replace("  min_separation: 4 ", "  min_separation: 2 "))
    r = run_cli("analyze", str(site), "--json")
    assert r.returncode == 0, r.stderr
    assert _one_json(r.stdout)["min_separation"] == 2
    r = run_cli("analyze", str(site), "--json", "--min-separation", "3")
    assert _one_json(r.stdout)["min_separation"] == 3
    site.write_text(text.replace("  min_separation: 4 ", "  min_separation: 0 "))
    r = run_cli("analyze", str(site), "--json")
    assert r.returncode != 0 and "analysis.min_separation must be in [1, 10000]" in r.stderr
    # too far for the grid: the sentence names where the value came from (it had said
    # "lower --min-separation" of a value from the site file)
    site.write_text(text.replace("  min_separation: 4 ", "  min_separation: 100 "))
    for extra, whose in (([], f"{site}'s analysis.min_separation"),
                         (["--min-separation", "99"], "--min-separation")):
        r = run_cli("analyze", str(site), *extra)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        far = 99 if extra else 100
        assert " ".join(r.stderr.split()) == (
            f"error: no pair of cells is {far} or more apart on this grid ({whose}); give a "
            "lower --min-separation")



def test_site_init_writes_a_name_that_reads_back_as_itself(tmp_path: Path) -> None:
    """YAML reads a plain 1e3 as a number: site-init quotes such a name, and only such."""
    for name, line in (("1e3", "name: '1e3'"), ("park", "name: park")):
        site = tmp_path / f"{name}.yaml"
        r = run_cli("site-init", name, "--datum", "33,-117", "--rows", "3", "--cols", "3",
                    "--spacing", "5", "--out", str(site))
        assert r.returncode == 0, r.stderr
        assert line in site.read_text().splitlines()
        r = run_cli("plan", str(site), "--from", "0,0", "--to", "2,2", "--json")
        assert r.returncode == 0, r.stderr


def test_import_legacy_then_analyze_with_figures(tmp_path: Path) -> None:
    pkl = tmp_path / "wp_12.pkl"
    legacy = make_legacy(rows=7, cols=7, missing=((3, 3),))
    rng = np.random.default_rng(1)
    for cell in legacy[3]:  # make the current map costly in the north-east
        for nb, ws in cell[2].items():
            r, c = legacy[2][nb]
            ws[0] = float(1 + 8 * (r >= 4 and c >= 4) + rng.random())
    pkl.write_bytes(pickle.dumps(legacy, protocol=4))
    out = tmp_path / "imp"
    r = run_cli("import-legacy", str(pkl), "--out", str(out), "--name", "legacy-test")
    assert r.returncode == 0, r.stderr
    weights = out / "wp_12.weights.npz"
    assert (out / "legacy-test.yaml").exists() and weights.exists()
    # as site-init: a second import never replaces the first silently; --name is the option's
    before = weights.read_bytes()
    r = run_cli("import-legacy", str(pkl), "--out", str(out), "--name", "legacy-test")
    assert r.returncode != 0 and "legacy-test.yaml: already exists (use --force" in r.stderr
    r = run_cli("import-legacy", str(pkl), "--out", str(out), "--name", "../evil")
    assert r.returncode != 0 and "--name must be lower-case" in r.stderr
    r = run_cli("import-legacy", str(pkl), "--out", str(out), "--name", "legacy-test", "--force")
    assert r.returncode == 0, r.stderr
    assert weights.read_bytes() == before
    # the original code's visit counts come along (every cell of make_legacy says 1 visit)
    imported = load_weights(weights)
    entered = entered_cells(imported, weights)
    assert entered is not None and entered.tolist() == imported.grid.active.tolist()
    r = run_cli("plan", str(weights), "--from", "0,0", "--to", "6,6", "--cost", "current", "--json")
    assert r.returncode == 0, r.stderr
    r = run_cli("analyze", str(weights), "--cost", "current", "--json", "--out", str(tmp_path / "fig"))
    assert r.returncode == 0, r.stderr
    s = _one_json(r.stdout)["maps"]["current"]
    assert s["learned"]["cost"][1] < s["naive"]["cost"][1] and s["ks_p"]["cost"] < 1e-3
    for png in ("weights.png", "distributions.png", "example-paths.png"):
        data = (tmp_path / "fig" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    # --json prints the record --out writes: the tables and what they were computed from
    printed = _one_json(r.stdout)
    assert printed == json.loads((tmp_path / "fig" / "analysis.json").read_text())
    assert printed["weights"] == str(weights) and printed["site"] == "legacy-test"
    assert set(printed["maps"]["current"]["ks_statistic"]) == {"cost", "length"}


def _assert_clean_error(r, *needles: str) -> None:  # type: ignore[no-untyped-def]
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    assert r.stdout.strip() == ""
    for n in needles:
        assert n in r.stderr, r.stderr


def test_user_errors_are_one_clear_sentence(tmp_path: Path) -> None:
    aldrich = str(SITES / "aldrich-park.yaml")
    _assert_clean_error(run_cli("plan", aldrich, "--from", "0,0", "--to", "9,9"), "outside")
    _assert_clean_error(run_cli("plan", aldrich, "--from", "0,0", "--to", "x"), "--to must be ROW,COL")
    _assert_clean_error(run_cli("plan", aldrich, "--from", "0,0", "--to", "1,1", "--cost", "wifi"),
                        "unknown cost map 'wifi'")
    _assert_clean_error(run_cli("analyze", str(tmp_path / "none.npz")), "no such")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ndatum: {lat: 1, lon: 2}\ngrid: {rows: two, cols: 3, spacing_m: 1}\n")
    _assert_clean_error(run_cli("analyze", str(bad)), str(bad), "grid.rows")
    trunc = tmp_path / "t.weights.npz"
    trunc.write_bytes(b"PK\x03\x04garbage")
    _assert_clean_error(run_cli("analyze", str(trunc), "--out", str(tmp_path / "o")), "t.weights.npz")
    assert not (tmp_path / "o").exists()  # nothing half-written
    evil = tmp_path / "wp_1.pkl"
    evil.write_bytes(b"cos\nsystem\n(S'true'\ntR.")
    _assert_clean_error(run_cli("import-legacy", str(evil), "--out", str(tmp_path / "i")),
                        "refusing to load os.system")
    assert not (tmp_path / "i").exists()


def test_help_has_examples() -> None:
    for cmd in ("plan", "analyze", "site-init", "import-legacy"):
        r = run_cli(cmd, "--help")
        assert r.returncode == 0 and "Example" in r.stdout, cmd


def test_plan_exports_the_spike_raster(tmp_path: Path) -> None:
    csv = tmp_path / "raster.csv"
    r = run_cli("plan", str(SITES / "university-hills.yaml"), "--from", "0,0", "--to", "5,5",
                "--engine", "stepped", "--raster", str(csv), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["raster"] == str(csv)  # where it went, said
    rows = [line.split(",") for line in csv.read_text().splitlines()[1:]]
    assert len(rows) == 36  # every neuron of the 6 x 6 grid fired by goal time (step 5)
    steps = {(int(row), int(col)): int(step) for step, _n, row, col, _e in rows}
    assert steps[(0, 0)] == 0 and steps[(5, 5)] == 5 and steps[(3, 4)] == 4  # Chebyshev distance
    goal = next(r for r in rows if (r[2], r[3]) == ("5", "5"))
    assert float(goal[4]) == 1.0
    png = tmp_path / "raster.png"
    r = run_cli("plan", str(SITES / "university-hills.yaml"), "--from", "0,0", "--to", "5,5",
                "--raster", str(png))
    assert r.returncode == 0 and png.read_bytes()[:4] == b"\x89PNG"
    assert f"spike raster written to {png}" in r.stdout
    r = run_cli("plan", str(SITES / "university-hills.yaml"), "--from", "0,0", "--to", "5,5",
                "--raster", str(tmp_path / "raster.txt"))
    assert r.returncode != 0 and "--raster must name a .csv or .png file" in r.stderr
    typo = tmp_path / "no-such-dir" / "r.csv"  # was made, directories and all, without a word
    r = run_cli("plan", str(SITES / "university-hills.yaml"), "--from", "0,0", "--to", "5,5",
                "--raster", str(typo))
    assert r.returncode == 2 and not typo.parent.exists()
    assert f"--raster {typo}: its directory {typo.parent} does not exist" in r.stderr


def test_analyze_says_which_p_values_are_asymptotic_and_prints_no_python_warning(
        tmp_path: Path) -> None:
    """On these weights scipy's exact KS computation fails for the obstacle map's path lengths
    (ties, p near 1): its fallback warning must not reach the user; the record says it."""
    from fieldnav.core.weights import save_weights

    from .test_figures import small_weights

    weights = tmp_path / "small.npz"
    save_weights(small_weights(), weights)
    r = run_cli("analyze", str(weights), "--min-separation", "3", "--out", str(tmp_path / "fig"))
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and "Warning" not in r.stdout
    record = json.loads((tmp_path / "fig" / "analysis.json").read_text())
    assert record["maps"]["obstacle"]["ks_method"] == {"cost": "exact", "length": "asymp"}
    assert record["maps"]["current"]["ks_method"] == {"cost": "exact", "length": "exact"}
