"""Shared test helpers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SITES = ROOT / "sites"
FIXTURES = ROOT / "fixtures"


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run ``fieldnav`` in a real subprocess: real exit codes, real stdout/stderr."""
    env = dict(os.environ, COLUMNS="120", NO_COLOR="1")
    return subprocess.run(
        [sys.executable, "-m", "fieldnav", *args], capture_output=True, text=True,
        cwd=cwd or ROOT, timeout=timeout, env=env,
    )


@pytest.fixture
def cli():  # type: ignore[no-untyped-def]
    return run_cli


def _aldrich_session(tmp_path_factory: pytest.TempPathFactory, trials: int) -> Path:
    """A simulated session of Aldrich Park (seed 5), made through the CLI."""
    import json

    runs = tmp_path_factory.mktemp(f"runs{trials}")
    r = run_cli("explore", str(SITES / "aldrich-park.yaml"), "--sim", "--trials", str(trials),
                "--seed", "5", "--runs", str(runs), "--json", timeout=900)
    assert r.returncode == 0, r.stderr
    return Path(json.loads(r.stdout)["session"])


@pytest.fixture(scope="session")
def sim_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-trial simulated session of Aldrich Park, made once."""
    return _aldrich_session(tmp_path_factory, 3)


@pytest.fixture(scope="session")
def eight_trial_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An 8-trial one: enough logs for replay's and retrain's worker pools (copies of three
    logs under other numbers are refused by retrain)."""
    return _aldrich_session(tmp_path_factory, 8)
