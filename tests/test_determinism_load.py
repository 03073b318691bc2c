"""Same seed, same bytes, with both cores busy: no driver wait may depend on the host's speed.

The motors driver used to wait for CAN replies with a real-time timeout; under load a reply
could come "late" and a 50 Hz status sample went missing, changing a segment's cost. Here the
reply timeout is set far below any scheduling delay (0.1 ms), so a real-time wait would miss
replies at once; on the injected clock it cannot.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import yaml

from fieldnav.sim.load import cpu_hog, differences, session_fingerprint

from .conftest import SITES, run_cli


def tight_site(tmp_path: Path) -> Path:
    """Aldrich Park with a 0.1 ms motor reply timeout (and its simulated world beside it)."""
    data = yaml.safe_load((SITES / "aldrich-park.yaml").read_text())
    data["devices"]["motors"]["reply_timeout_s"] = 0.0001
    site = tmp_path / "aldrich-park.yaml"
    site.write_text(yaml.safe_dump(data))
    shutil.copy(SITES / "aldrich-park.sim.yaml", tmp_path / "aldrich-park.sim.yaml")
    return site


def explore(site: Path, runs: Path) -> Path:
    r = run_cli("explore", str(site), "--sim", "--trials", "2", "--seed", "3", "--runs", str(runs),
                "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    return Path(json.loads(r.stdout)["session"])


def test_same_seed_same_bytes_with_both_cores_busy(tmp_path: Path) -> None:
    site = tight_site(tmp_path)
    quiet = explore(site, tmp_path / "quiet")
    with cpu_hog():
        busy = explore(site, tmp_path / "busy")
    a, b = session_fingerprint(quiet), session_fingerprint(busy)
    assert len(a) == 4  # two checkpoints, two logs
    assert differences(a, b) == []


def test_a_fingerprint_without_versions_sets_aside_only_the_interpreter_record(
        tmp_path: Path) -> None:
    """`benchmarks/interpreters.py` compares sessions run under two Pythons, whose checkpoints
    record different versions; anything else that differs still counts."""
    from fieldnav.core.site import load_site
    from fieldnav.core.weights import Weights, save_weights

    grid = load_site(SITES / "aldrich-park.yaml").grid
    sessions = []
    for i, (python, value) in enumerate([("3.11.7", 1.0), ("3.11.2", 1.0), ("3.11.2", 2.0)]):
        session = tmp_path / f"s{i}"
        session.mkdir()
        w = Weights.uniform(grid, ("current", "obstacle"), value)
        w.provenance = {"trial": 1, "versions": {"python": python, "numpy": "2.4.6"}}
        save_weights(w, session / "trial-0001.weights.npz")
        sessions.append(session)
    with_versions = [session_fingerprint(s) for s in sessions]
    without = [session_fingerprint(s, versions=False) for s in sessions]
    assert differences(with_versions[0], with_versions[1]) == ["trial-0001.weights.npz"]
    assert differences(without[0], without[1]) == []
    assert differences(without[1], without[2]) == ["trial-0001.weights.npz"]  # the values
