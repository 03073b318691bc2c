"""Workers of replay and retrain die with their parent (issue 12): a SIGKILL of the command
must not leave its pool's processes running, reparented to PID 1."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT


def children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def running(pid: int) -> bool:
    """Alive and not a zombie (a reaped or zombie worker does no work and holds no memory)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def eight_trials(eight_trial_session: Path, tmp_path: Path) -> Path:
    """A session of eight trial logs: enough for the pool. Without the retrain cache an earlier
    test may have left: retrain reads logs in the pool only when they are not cached yet."""
    copy = tmp_path / eight_trial_session.name
    shutil.copytree(eight_trial_session, copy, ignore=shutil.ignore_patterns(".cache"))
    return copy


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("command", ["replay", "retrain"])
def test_sigkill_of_the_command_takes_its_workers(eight_trial_session: Path, tmp_path: Path,
                                                  command: str) -> None:
    session = eight_trials(eight_trial_session, tmp_path)
    args = [sys.executable, "-m", "fieldnav", command, str(session)]
    if command == "retrain":
        args += ["--out", str(tmp_path / "r.npz")]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        end = time.monotonic() + 120
        while time.monotonic() < end and proc.poll() is None:
            workers = [p for p in children(proc.pid) if running(p)]
            if len(workers) >= 2:
                break
            time.sleep(0.02)
        assert len(workers) >= 2, "the pool never started"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    end = time.monotonic() + 20  # guard against a hang only: never asserted as a duration
    while time.monotonic() < end and any(running(p) for p in workers):
        time.sleep(0.05)
    survivors = [p for p in workers if running(p)]
    for p in survivors:  # clean up what the defect left, then fail
        with __import__("contextlib").suppress(OSError):
            __import__("os").kill(p, signal.SIGKILL)
    assert not survivors, f"workers {survivors} outlived their parent"
