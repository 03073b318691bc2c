"""Sessions under crashes, full disks and a second process (issue 12)."""

from __future__ import annotations

import contextlib
import datetime as real_dt
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import load_site
from fieldnav.trial import session as session_mod
from fieldnav.trial.session import create_session, open_session
from tests.conftest import ROOT, SITES, run_cli

SITE = SITES / "aldrich-park.yaml"


def explore_cmd(*extra: str) -> list[str]:
    return [sys.executable, "-m", "fieldnav", "explore", str(SITE), "--sim", *extra]


def wait_for(cond: object, limit: float = 300.0) -> None:
    end = time.monotonic() + limit
    while not cond():  # type: ignore[operator]
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        time.sleep(0.05)


def test_second_resume_is_refused_and_a_kill_releases_the_lock(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    first = subprocess.Popen(explore_cmd("--trials", "3", "--seed", "2", "--runs", str(runs)),
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: list(runs.glob("aldrich-park/*/trial-0001.mcap.partial")))
        session = next(runs.glob("aldrich-park/*"))
        assert open_session(session).in_use()
        second = run_cli("explore", str(SITE), "--sim", "--trials", "3", "--resume",
                         str(session), timeout=120)
        assert second.returncode != 0
        assert f"{session}: is in use by another fieldnav process" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
    assert not open_session(session).in_use()  # the kernel released it with the process
    # what a killed run can leave behind: temporaries of a checkpoint and of session.yaml
    (session / ".trial-0001.weights.npz.k1l2.tmp").write_bytes(b"half")
    (session / ".session.yaml.x9y8.tmp").write_text("half")
    r = run_cli("explore", str(SITE), "--sim", "--trials", "1", "--resume", str(session),
                "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    assert not list(session.glob(".*.tmp"))
    assert (session / "trial-0001.weights.npz").exists()


def test_the_lock_is_released_after_a_run_in_the_same_process(tmp_path: Path) -> None:
    site = load_site(SITE)
    s = create_session(site, 1, 1, True, tmp_path)
    with s.locked():
        assert s.in_use()  # another open file description sees it held
        with pytest.raises(FieldnavError, match="is in use by another fieldnav process"), \
                s.locked():
            pass
    assert not s.in_use()
    with s.locked():
        pass


class _FixedNow:
    """``datetime`` whose ``now`` is one fixed instant: two explores in the same second."""

    UTC = real_dt.UTC

    class datetime:
        @staticmethod
        def now(tz: object = None) -> real_dt.datetime:
            return real_dt.datetime(2026, 12, 15, 1, 2, 3, tzinfo=real_dt.UTC)


@contextlib.contextmanager
def _lying_exists() -> Iterator[None]:
    """Every ``exists()`` says no: the other explore creates its directory just after this
    one looked (the race of two processes started in the same second)."""
    orig = Path.exists
    Path.exists = lambda self, **kw: False  # type: ignore[method-assign]
    try:
        yield
    finally:
        Path.exists = orig  # type: ignore[method-assign]


def test_two_explores_in_the_same_second_get_distinct_sessions(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(session_mod, "dt", _FixedNow)
    site = load_site(SITE)
    taken = tmp_path / "aldrich-park" / "20261215-010203-seed1"
    taken.mkdir(parents=True)  # the other process's session
    with _lying_exists():
        s = create_session(site, 1, 1, True, tmp_path)
    assert s.path.name == "20261215-010203-seed1-2"
    assert (s.path / "session.yaml").exists()


def test_a_session_killed_before_its_first_session_yaml_is_reported(tmp_path: Path) -> None:
    broken = tmp_path / "aldrich-park" / "20261215-010203-seed1"
    broken.mkdir(parents=True)
    (broken / ".session.yaml.a1b2.tmp").write_text("site: aldri")  # the write it was killed in
    for args in (("explore", str(SITE), "--sim", "--resume", str(broken)),
                 ("replay", str(broken))):
        r = run_cli(*args)
        assert r.returncode != 0
        assert "has no session.yaml and no trials: it was stopped while being created" in r.stderr
        assert "Traceback" not in r.stderr


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A real filesystem that can be filled: a 64 MB tmpfs (needs root) with a filler left."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mnt)], check=True)
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(mnt: Path, leave: int = 0) -> None:
    """Fill the disk, leaving about ``leave`` bytes."""
    st = os.statvfs(mnt)
    free = st.f_bavail * st.f_frsize
    with (mnt / "filler").open("wb") as f, contextlib.suppress(OSError):
        f.write(bytes(max(0, free - leave)))


def test_disk_full_while_writing_session_yaml_is_one_sentence(tiny_disk: Path) -> None:
    _fill(tiny_disk)
    r = run_cli("explore", str(SITE), "--sim", "--trials", "1", "--runs", str(tiny_disk))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "session.yaml: cannot be written: no space left on the device" in r.stderr
    assert not list(tiny_disk.rglob(".*.tmp"))  # the failed write took its temporary with it


def test_disk_full_mid_session_keeps_every_completed_trial(tiny_disk: Path) -> None:
    r = run_cli("explore", str(SITE), "--sim", "--trials", "1", "--seed", "3", "--runs",
                str(tiny_disk), "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    session = Path(json.loads(r.stdout)["session"])
    _fill(tiny_disk, leave=4096)
    r = run_cli("explore", str(SITE), "--sim", "--trials", "3", "--resume", str(session),
                timeout=600)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "no space left on" in r.stderr.lower()
    assert (session / "trial-0001.weights.npz").exists()
    (tiny_disk / "filler").unlink()
    r = run_cli("replay", str(session))
    assert r.returncode == 0, r.stderr + r.stdout


def test_read_only_filesystem_is_one_sentence(tiny_disk: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_disk)], check=True)
    r = run_cli("explore", str(SITE), "--sim", "--trials", "1", "--runs", str(tiny_disk))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "the filesystem is read-only" in r.stderr


def test_wrong_output_paths_are_one_sentence(tmp_path: Path, sim_session: Path) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    a_dir = tmp_path / "a-dir"
    a_dir.mkdir()
    cases = [
        ("explore", str(SITE), "--sim", "--trials", "1", "--runs", str(a_file)),
        ("explore", str(SITE), "--sim", "--trials", "1", "--runs", str(a_file / "sub")),
        ("retrain", str(sim_session), "--out", str(a_dir)),
        ("retrain", str(sim_session), "--out", str(a_file / "w.npz")),
        ("analyze", str(sim_session), "--out", str(a_file)),
        ("analyze", str(sim_session), "--out", str(a_file / "figs")),
        ("plan", str(SITE), "--from", "0,0", "--to", "3,3", "--raster", str(a_file / "r.csv")),
        ("site-init", "x", "--datum", "33.6,-117.8", "--rows", "3", "--cols", "3",
         "--spacing", "4", "--out", str(a_file / "x.yaml")),
    ]
    for args in cases:
        r = run_cli(*args, timeout=600)
        assert r.returncode != 0, args
        assert "Traceback" not in r.stderr, (args, r.stderr)
        assert str(a_file) in r.stderr or str(a_dir) in r.stderr, (args, r.stderr)
        assert r.stderr.strip().count("\n") == 0, (args, r.stderr)
