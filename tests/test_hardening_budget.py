"""Grids that cannot fit (issue 12): plan and analyze refuse up front, with the estimate."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fieldnav.core.analysis import pair_goals
from fieldnav.core.budget import analysis_bytes, count_pairs, plan_bytes
from fieldnav.core.grid import Grid
from tests.conftest import ROOT, SITES


def big_site(tmp_path: Path, rows: int, cols: int) -> Path:
    data = yaml.safe_load((SITES / "aldrich-park.yaml").read_text())
    data["grid"].update(rows=rows, cols=cols, exclude=[])
    data.pop("sim", None)
    path = tmp_path / "big.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def run(*args: str, budget: float | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    if budget is not None:
        env["FIELDNAV_MEMORY_BUDGET"] = str(int(budget))
    return subprocess.run([sys.executable, "-m", "fieldnav", *args], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=300)


@pytest.mark.parametrize(("rows", "cols", "k", "exclude"), [
    (16, 18, 4, []), (7, 9, 4, [(1, 1), (3, 3)]), (9, 11, 1, [(0, 0)]), (5, 7, 6, []),
    (1, 40, 3, [(0, 5)]),
])
def test_pair_count_matches_the_pair_list(rows: int, cols: int, k: int,
                                          exclude: list[tuple[int, int]]) -> None:
    g = Grid.create(rows, cols, 1.0, exclude=exclude)
    assert count_pairs(g, k) == pair_goals(g, k)[2].size


def test_estimates_grow_with_the_grid() -> None:
    assert plan_bytes(4096 * 4096, 2) > 10e9
    assert analysis_bytes(Grid.create(1024, 1024, 1.0), 4, 1) > 1e14


def test_plan_on_the_largest_grid_is_refused_with_the_estimate(tmp_path: Path) -> None:
    site = big_site(tmp_path, 4096, 4096)
    r = run("plan", str(site), "--from", "0,0", "--to", "1,1", budget=4e9)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "MemoryError" not in r.stderr
    assert re.search(r"planning on its 4096 x 4096 grid needs about 1[0-9]\.[0-9] GB", r.stderr)
    # the budget, or less when the machine has less free just now
    assert re.search(r"only ([0-3]\.[0-9]|4\.0) GB is available", r.stderr), r.stderr


def test_a_ulimit_counts_as_memory_and_site_init_of_a_huge_grid_builds_no_edges(
        tmp_path: Path) -> None:
    """Under `ulimit -v 4000000` the estimate used free RAM only, and a 3000 x 3000 plan died
    in an _ArrayMemoryError traceback; site-init of it wrote the file, then ran out of memory
    counting edges for its summary."""
    limit = "import resource; resource.setrlimit(resource.RLIMIT_AS, (4_000_000_000,) * 2)"
    code = f"{limit}; import sys; from fieldnav.app.cli import main; sys.argv[0] = 'fieldnav'; main()"
    site = tmp_path / "huge.yaml"
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1")
    r = subprocess.run([sys.executable, "-c", code, "site-init", "huge", "--datum", "33,-117",
                        "--rows", "3000", "--cols", "3000", "--spacing", "1", "--out", str(site)],
                       capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert r.returncode == 0 and "71964004 edges" in r.stdout, r.stderr
    r = subprocess.run([sys.executable, "-c", code, "plan", str(site), "--from", "0,0", "--to",
                        "1,1"], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert re.search(r"planning on its 3000 x 3000 grid needs about \d+\.\d GB of memory, only "
                     r"[0-4]\.\d GB is available", r.stderr), r.stderr


def test_analyze_on_1024_squared_is_refused_with_the_estimate(tmp_path: Path) -> None:
    site = big_site(tmp_path, 1024, 1024)
    r = run("analyze", str(site), "--json")
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "analysing every pair of its 1024 x 1024 grid needs about" in r.stderr


def test_a_grid_that_fits_still_plans(tmp_path: Path) -> None:
    site = big_site(tmp_path, 64, 64)
    r = run("plan", str(site), "--from", "0,0", "--to", "63,63", "--json", budget=4e9)
    assert r.returncode == 0, r.stderr
