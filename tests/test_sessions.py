"""Sessions as a newcomer meets them (issue 11): a failed start leaves nothing that looks like a
run, --resume keeps the session's own total, `fieldnav sessions` lists them, and piped output
says something after every trial."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

from .conftest import SITES, run_cli

ALDRICH = str(SITES / "aldrich-park.yaml")


def _explore(runs: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return run_cli("explore", ALDRICH, "--sim", "--runs", str(runs), *args, timeout=600)


def _meta(session: Path) -> dict:  # type: ignore[type-arg]
    return yaml.safe_load((session / "session.yaml").read_text())  # type: ignore[no-any-return]


def _sessions(runs: Path, *args: str) -> list[dict]:  # type: ignore[type-arg]
    r = run_cli("sessions", *args, "--runs", str(runs), "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)["sessions"]  # type: ignore[no-any-return]


def test_a_failed_start_leaves_no_running_session(tmp_path: Path) -> None:
    site = yaml.safe_load(Path(ALDRICH).read_text())
    site["devices"]["gnss"]["port"] = str(tmp_path / "no-such-port")
    site["sim"] = str(SITES / "aldrich-park.sim.yaml")
    path = tmp_path / "aldrich-park.yaml"
    path.write_text(yaml.safe_dump(site))
    runs = tmp_path / "runs"
    r = run_cli("explore", str(path), "--trials", "2", "--runs", str(runs))
    assert r.returncode != 0
    assert "no-such-port" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().endswith("; no trial began, so no session was kept")  # as README
    assert _sessions(runs) == []  # the empty session is gone, so it is not "the newest"
    assert not (runs / "aldrich-park").exists() or not any((runs / "aldrich-park").iterdir())


def test_resume_keeps_the_sessions_own_total_and_sessions_lists_it(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    r = _explore(runs, "--trials", "1", "--seed", "4")
    assert r.returncode == 0, r.stderr
    # piped: one line per trial and a summary, paths never split across lines
    assert "trial 1/1: " in r.stderr, r.stderr
    latest = run_cli("sessions", "aldrich-park", "--runs", str(runs), "--latest")
    session = Path(latest.stdout.strip())
    assert latest.returncode == 0 and (session / "session.yaml").exists(), latest
    lines = r.stderr.splitlines()
    assert f"session: {session}" in lines, r.stderr
    assert f"analyse: fieldnav analyze {session} --out figures" in lines, r.stderr
    assert "1 of 1 trial done" in r.stderr  # singular

    # a session planned for 2 that stopped after 1 (as after Ctrl-C): a bare --resume runs
    # the one that is left, not the --trials default of 20
    meta = _meta(session)
    meta.update(trials=2, status="interrupted")
    (session / "session.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    listed = _sessions(runs, "aldrich-park")
    assert [(s["status"], s["done"], s["planned"], s["seed"]) for s in listed] == \
        [("interrupted", 1, 2, 4)]
    r = _explore(runs, "--resume", str(session), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert (out["trials"], out["completed"] + out["ended_early"]) == (2, 2)
    assert _meta(session)["trials"] == 2 and _meta(session)["status"] == "completed"

    # resumed again: nothing to do, and the file is left as it was
    before = (session / "session.yaml").read_bytes()
    r = _explore(runs, "--resume", str(session))
    assert r.returncode == 0 and "nothing to run" in r.stderr, r.stderr
    assert (session / "session.yaml").read_bytes() == before
    # a total below what is done is refused, with the file untouched
    r = _explore(runs, "--resume", str(session), "--trials", "1")
    assert r.returncode != 0 and "already has 2 completed trials" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert (session / "session.yaml").read_bytes() == before

    listed = _sessions(runs)
    assert [(s["status"], s["done"], s["planned"], s["site"]) for s in listed] == \
        [("completed", 2, 2, "aldrich-park")]
    assert _sessions(runs, ALDRICH) == listed  # a site file names its site
    assert _sessions(runs, "university-hills") == []  # a site with no sessions yet: listed empty
    # a typo listed "no sessions" without a hint; a site with no sessions yet is not an error
    typo = run_cli("sessions", "aldrich-prk", "--runs", str(runs))
    assert typo.returncode == 0, typo.stderr
    assert f"no sessions in {runs} for site aldrich-prk; did you mean aldrich-park?" in \
        " ".join(typo.stdout.split())
    typo = run_cli("sessions", "aldrich-prk", "--runs", str(runs), "--json")
    assert json.loads(typo.stdout)["sessions"] == [] and "did you mean aldrich-park?" in typo.stderr
    typo = run_cli("sessions", "aldrich-prk", "--runs", str(runs), "--latest")
    assert typo.returncode != 0 and "holds no session of site aldrich-prk; did you mean " \
        "aldrich-park?" in " ".join(typo.stderr.split()), typo.stderr
    latest = run_cli("sessions", "--runs", str(runs), "--latest", "--json")  # had been a bare path
    assert latest.returncode == 0, latest.stderr
    assert json.loads(latest.stdout)["latest"] == listed[-1]
    assert listed[0]["last_checkpoint"].endswith("trial-0002.weights.npz")
    text = run_cli("sessions", "--runs", str(runs))
    assert str(session) in text.stdout.splitlines()[1], text.stdout


def test_a_killed_session_is_listed_as_died(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    import socket

    session = tmp_path / "runs" / "x" / "20260101-000000-seed0"
    session.mkdir(parents=True)
    (session / "session.yaml").write_text(yaml.safe_dump({
        "site": "x", "seed": 0, "trials": 5, "parameters": {}, "status": "running",
        "started": "2026-01-01T00:00:00Z", "pid": int(dead.stdout), "host": socket.gethostname()}))
    mine = session.with_name("20260101-000001-seed0")
    mine.mkdir()
    (mine / "session.yaml").write_text(yaml.safe_dump({
        "site": "x", "seed": 0, "trials": 5, "parameters": {}, "status": "running",
        "started": "2026-01-01T00:00:01Z", "pid": os.getpid(), "host": socket.gethostname()}))
    assert [s["status"] for s in _sessions(tmp_path / "runs", "x")] == ["died", "running"]


def test_sessions_errors_are_one_sentence(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("")
    r = run_cli("sessions", "--runs", str(f))
    assert r.returncode != 0 and "is a file" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("sessions", "--runs", str(tmp_path), "--latest")
    assert r.returncode != 0 and "holds no session" in r.stderr
    r = run_cli("sessions", "--runs", str(tmp_path))
    assert r.returncode == 0 and "no sessions" in r.stdout


def test_a_session_that_fails_after_a_trial_is_marked_failed(tmp_path: Path) -> None:
    from typing import Any

    import pytest

    from fieldnav.core.errors import FieldnavError
    from fieldnav.core.site import load_site
    from fieldnav.sim.harness import SimRig
    from fieldnav.trial.explore import explore

    site = load_site(Path(ALDRICH))

    class Failing:  # the simulated rig, whose devices vanish before trial 2
        def __init__(self, seed: int) -> None:
            self.inner = SimRig(site, seed)

        def __getattr__(self, name: str) -> Any:
            return getattr(self.inner, name)

        def begin_trial(self, trial: int, restore: Any) -> None:
            if trial == 2:
                raise FieldnavError("gnss: the receiver is gone")
            self.inner.begin_trial(trial, restore)

    with pytest.raises(FieldnavError, match="receiver is gone"):
        explore(site, Failing, 3, 1, tmp_path, sim=True)
    (info,) = _sessions(tmp_path)
    assert (info["status"], info["done"], info["planned"]) == ("failed", 1, 3)
    assert info["error"] == "gnss: the receiver is gone"


def test_resume_refuses_a_changed_grid_or_a_damaged_checkpoint_before_touching_the_session(
        tmp_path: Path) -> None:
    """Both used to be found only after the session was marked running again (a changed grid:
    failed, with a numpy-shaped sentence naming no file) or after a trial had been driven (a
    damaged earlier checkpoint, read when the session's outcomes are counted at its end)."""
    runs = tmp_path / "runs"
    r = _explore(runs, "--trials", "1", "--seed", "4")
    assert r.returncode == 0, r.stderr
    session = next((runs / "aldrich-park").iterdir())
    site = yaml.safe_load(Path(ALDRICH).read_text())
    site["grid"]["rows"] -= 1
    site["sim"] = str(SITES / "aldrich-park.sim.yaml")
    changed = tmp_path / "aldrich-park.yaml"
    changed.write_text(yaml.safe_dump(site))

    def files() -> dict[str, bytes]:
        return {p.name: p.read_bytes() for p in sorted(session.iterdir()) if p.is_file()}

    before = files()
    # another seed was used without a word (the session's own seed ran)
    r = _explore(runs, "--resume", str(session), "--trials", "2", "--seed", "5")
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert f"{session}: was started with --seed 4, and a session keeps its seed" in r.stderr
    assert files() == before
    r = run_cli("explore", str(changed), "--sim", "--resume", str(session), "--trials", "2")
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert f"{session / 'trial-0001.weights.npz'}: its 7 x 7 grid does not match the grid of " \
           f"{changed} (6 x 7)" in r.stderr, r.stderr
    assert files() == before

    # a second trial's files, then the first checkpoint damaged in the middle
    for suffix in (".weights.npz", ".mcap"):
        (session / f"trial-0002{suffix}").write_bytes(before[f"trial-0001{suffix}"])
    ckpt = session / "trial-0001.weights.npz"
    data = bytearray(ckpt.read_bytes())
    data[len(data) // 2:len(data) // 2 + 200] = bytes(200)
    ckpt.write_bytes(bytes(data))
    before = files()
    r = _explore(runs, "--resume", str(session), "--trials", "3")
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert f"{ckpt}: is corrupt or truncated" in r.stderr, r.stderr
    assert files() == before and not (session / "trial-0003.mcap.partial").exists()


def test_explore_warns_of_a_map_nothing_measures(tmp_path: Path) -> None:
    """costs.maps may list the paper's other maps (an imported legacy site does), but nothing
    measures wifi: explore said nothing while every trial on it learned nothing."""
    from fieldnav.trial.costs import unmeasured_maps

    assert unmeasured_maps(["current", "wifi", "slope"]) == \
        (["wifi", "slope"], ["current", "obstacle", "roughness"])
    assert unmeasured_maps(["obstacle", "roughness"])[0] == []
    site = yaml.safe_load(Path(ALDRICH).read_text())
    site["costs"]["maps"] = ["current", "wifi"]
    site["sim"] = str(SITES / "aldrich-park.sim.yaml")
    path = tmp_path / "aldrich-park.yaml"
    path.write_text(yaml.safe_dump(site))
    r = run_cli("explore", str(path), "--sim", "--trials", "1", "--runs", str(tmp_path / "runs"),
                timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stderr.startswith(
        f"warning: {path}: costs.maps lists wifi, which nothing on the robot measures: trials "
        "planned on it learn nothing for it (measured: current, obstacle, roughness)\n"), r.stderr


def test_resume_says_when_the_site_files_parameters_changed(tmp_path: Path) -> None:
    """An edited site file (here its tau and speed) was ignored on --resume without a word: the
    session rightly went on with its own parameters, and the user believed the new ones ran."""
    from fieldnav.core.weights import load_weights

    runs = tmp_path / "runs"
    r = _explore(runs, "--trials", "1", "--seed", "4")
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr
    session = next((runs / "aldrich-park").iterdir())
    r = _explore(runs, "--resume", str(session), "--trials", "2")  # the same site: no warning
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    site = yaml.safe_load(Path(ALDRICH).read_text())
    site["learning"]["tau"] = 10
    site["navigation"]["speed"] = 0.4
    site["sim"] = str(SITES / "aldrich-park.sim.yaml")
    edited = tmp_path / "aldrich-park.yaml"
    edited.write_text(yaml.safe_dump(site))
    r = run_cli("explore", str(edited), "--sim", "--resume", str(session), "--trials", "3")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert (f"warning: {edited}: its parameters changed since {session} began: learning.tau is "
            f"10.0 there but 25.0 in the session, navigation.speed is 0.4 there but 0.5 in the "
            f"session; the session goes on with its own" in r.stderr), r.stderr
    assert load_weights(session / "trial-0003.weights.npz").provenance["parameters"][
        "learning.tau"] == 25
    r = run_cli("explore", str(edited), "--sim", "--resume", str(session))  # nothing left to run
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
