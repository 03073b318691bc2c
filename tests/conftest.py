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
