"""The installed command line: numba's cache stays out of the package (issue 11)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_PROBE = """
import numpy as np
from fieldnav.core.grid import Grid
from fieldnav.core.planner import plan
g = Grid.create(3, 3, 1.0, 0.0)
plan(g, np.ones(g.n_edges), 0, g.n - 1)  # compiles (and caches) the event kernel
import numba
print(numba.config.CACHE_DIR)
"""


def _run(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**base, **env}, timeout=300)


def test_numba_caches_in_the_user_cache_not_in_the_package(tmp_path: Path) -> None:
    r = _run(_PROBE, XDG_CACHE_HOME=str(tmp_path))
    assert r.returncode == 0, r.stderr
    cache = tmp_path / "fieldnav" / "numba"
    assert r.stdout.strip() == str(cache)
    # the kernels compiled at import (cache=True) were written there
    assert list(cache.rglob("*.nbi")), sorted(cache.rglob("*"))


def test_a_users_numba_cache_dir_wins(tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    r = _run(_PROBE, XDG_CACHE_HOME=str(tmp_path / "xdg"), NUMBA_CACHE_DIR=str(mine))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(mine)
    assert not (tmp_path / "xdg").exists()


def test_a_cache_that_cannot_be_written_falls_back_to_a_temporary_one(tmp_path: Path) -> None:
    """Run as another user with this home (a service account, `sudo -u`), every kernel
    refused to compile: `RuntimeError: cannot cache function 'scatter8': no locator
    available`. (Root writes anywhere, so the cache here is under a file, not read-only.)"""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    temp = tmp_path / "tmp"
    temp.mkdir()
    r = _run(_PROBE, XDG_CACHE_HOME=str(blocker / "cache"), TMPDIR=str(temp))
    assert r.returncode == 0, r.stderr
    cache = temp / f"fieldnav-numba-{os.getuid()}"
    assert r.stdout.strip() == str(cache)
    assert list(cache.rglob("*.nbi")), sorted(cache.rglob("*"))


def test_a_temporary_cache_someone_else_can_write_is_not_used(tmp_path: Path) -> None:
    """The fallback's name is predictable: one made first by another user, writable by others,
    would let them plant the pickled kernels numba loads."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    temp = tmp_path / "tmp"
    temp.mkdir()
    planted = temp / f"fieldnav-numba-{os.getuid()}"
    planted.mkdir()
    planted.chmod(0o777)
    r = _run(_PROBE, XDG_CACHE_HOME=str(blocker / "cache"), TMPDIR=str(temp))
    assert r.returncode == 0, r.stderr
    used = Path(r.stdout.strip())
    assert used.parent == temp and used != planted and used.name.startswith("fieldnav-numba-")
    assert not any(planted.iterdir())
