"""`fieldnav replay` and `fieldnav retrain` on a real simulated session's logs."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from fieldnav.core.weights import load_weights, save_weights

from .conftest import SITES, run_cli


def _one(stdout: str) -> dict:  # type: ignore[type-arg]
    return json.loads(stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _summary(out: dict) -> dict:  # type: ignore[type-arg]
    return {k: out[k] for k in ("trials", "verified", "mismatches")}


def _parts(out: dict, trial: int) -> tuple[object, ...]:  # type: ignore[type-arg]
    """(start, wave, costs, weights, verified) of one trial: True, False or None (not checked)."""
    t = next(t for t in out["per_trial"] if t["trial"] == trial)
    return t["start"], t["wave"], t["costs"], t["weights"], t["verified"]


VERIFIED = (True, True, True, True, True)


def test_replay_verifies_every_trial_bit_for_bit(sim_session: Path) -> None:
    for extra in ([], ["--from-raw"]):
        r = run_cli("replay", str(sim_session), "--json", *extra)
        assert r.returncode == 0, r.stderr
        out = _one(r.stdout)
        assert _summary(out) == {"trials": 3, "verified": 3, "mismatches": []}
        assert [_parts(out, n) for n in (1, 2, 3)] == [VERIFIED] * 3


def test_replay_names_the_first_differing_value(sim_session: Path, tmp_path: Path) -> None:
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    w = load_weights(copy / "trial-0002.weights.npz")
    w.values[0, 7] += 1e-9
    save_weights(w, copy / "trial-0002.weights.npz")
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1
    out = _one(r.stdout)
    assert out["verified"] == 1  # trial 2's checkpoint and trial 3's start both differ now
    assert "trial 2: checkpoint weights differ" in out["mismatches"][0]
    assert "Traceback" not in r.stderr and "trial 2" in r.stderr
    assert _parts(out, 1) == VERIFIED
    assert _parts(out, 2) == (True, True, True, False, False)  # its checkpoint
    assert _parts(out, 3) == (False, True, True, True, False)  # its start: checkpoint 2
    table = run_cli("replay", str(copy)).stdout  # the table says which part differs
    cells = [line.split("│") for line in table.splitlines()]
    row2 = next("│".join(c) for c in cells if len(c) > 1 and c[1].strip() == "2")
    assert row2.count("match") == 3 and "differ" in row2 and row2.count("no") == 1


def test_a_lost_checkpoint_in_the_middle_of_the_chain_is_a_mismatch(sim_session: Path,
                                                                   tmp_path: Path) -> None:
    """Explore writes a trial's checkpoint before the next trial starts, so trial 2's missing
    checkpoint with trial 3 present is a loss: trial 3's start cannot be checked."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    (copy / "trial-0002.weights.npz").unlink()
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    out = _one(r.stdout)
    assert out["verified"] == 1
    assert out["mismatches"] == [
        "trial 2: its checkpoint trial-0002.weights.npz is missing, though session.yaml "
        "records 3 completed trials: removed or lost after the trial",
        "trial 3: checkpoint 2, which it started from, is missing"]
    assert _parts(out, 2) == (True, True, True, False, False)
    assert _parts(out, 3) == (False, True, True, True, False)


def test_a_damaged_checkpoint_is_its_trials_finding_not_the_end_of_the_replay(
        sim_session: Path, tmp_path: Path) -> None:
    """A checkpoint that does not load was one sentence and exit 2: every other trial went
    unchecked. Now it fails its own trial's weights and the next trial's start, and the rest
    is checked; the first checkpoint damaged too, the grid comes from another."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    ckpt2 = copy / "trial-0002.weights.npz"
    ckpt2.write_bytes(ckpt2.read_bytes()[:300])
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    out = _one(r.stdout)
    assert out["verified"] == 1
    assert out["mismatches"] == [
        f"trial 2: its checkpoint cannot be read: {ckpt2}: is corrupt or truncated (File is not "
        "a zip file)",
        f"trial 3: checkpoint 2, which it started from, cannot be read: {ckpt2}: is corrupt or "
        "truncated (File is not a zip file)"]
    assert _parts(out, 1) == VERIFIED
    assert _parts(out, 2) == (True, True, True, False, False)
    assert _parts(out, 3) == (False, True, True, True, False)
    (copy / "trial-0001.weights.npz").write_bytes(b"junk")
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    out = _one(r.stdout)
    assert out["verified"] == 0 and out["trials"] == 3
    assert _parts(out, 3) == (False, True, True, True, False)


def test_truncated_log_is_salvaged(sim_session: Path, tmp_path: Path) -> None:
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    log = copy / "trial-0003.mcap"
    data = log.read_bytes()
    log.unlink()
    (copy / "trial-0003.weights.npz").unlink()  # the robot lost power mid-trial
    (copy / "trial-0003.mcap.partial").write_bytes(data[: len(data) * 2 // 3])
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 0, r.stderr
    # the unfinished trial had no checkpoint to compare: not counted as verified
    out = _one(r.stdout)
    assert _summary(out) == {"trials": 3, "verified": 2, "mismatches": []}
    assert _parts(out, 3) == (True, True, True, None, False)  # no checkpoint: not checked
    r = run_cli("replay", str(copy))
    assert "not checked" in r.stdout
    w = load_weights(copy / "trial-0001.weights.npz")
    w.values[0, 0] += 1e-9
    save_weights(w, copy / "trial-0001.weights.npz")  # trials 1 and 2 differ now, 3 as before
    r = run_cli("replay", str(copy))
    assert r.returncode == 1 and "2 of 3 trials do not match their logs" in r.stderr
    assert re.search(rf"{re.escape(str(copy))}/trial-0003\.mcap(\.partial)? (ends|is damaged)",
                     " ".join(r.stdout.split())) and "treated as ended early" in r.stdout, \
        r.stdout
    assert "not verified, nothing to verify" in r.stdout
    # the bytes read and the file's, not "100% of 600000 bytes" for a file read to its end
    read = len(data) * 2 // 3
    assert re.search(rf"(after byte [\d,]+ of {read:,} |ends after {read:,} bytes)",
                     " ".join(r.stdout.split())), r.stdout
    r = run_cli("replay", str(copy / "trial-0001.mcap"))
    assert r.returncode == 1 and "1 of 1 trial does not match its log;" in r.stderr, r.stderr


def test_a_completed_trial_with_a_damaged_log_is_not_verified(sim_session: Path,
                                                              tmp_path: Path) -> None:
    """One flipped bit in a finished log: its checkpoint can no longer be checked, so the trial
    is a mismatch (and a tampered checkpoint cannot hide behind the damage)."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    log = copy / "trial-0002.mcap"
    data = bytearray(log.read_bytes())
    data[len(data) // 2] ^= 0x10
    log.write_bytes(bytes(data))
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1
    out = _one(r.stdout)
    assert out["verified"] == 2 and len(out["mismatches"]) == 1
    assert "trial 2: completed" in out["mismatches"][0] and "cannot be verified" in \
        out["mismatches"][0]
    assert _parts(out, 2)[3:] == (None, False)  # its checkpoint could not be compared


def test_one_unreadable_log_does_not_hide_the_others(sim_session: Path, tmp_path: Path) -> None:
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    (copy / "trial-0001.mcap").write_bytes(b"not an mcap file at all")
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    out = _one(r.stdout)
    # trials 2 and 3 are verified: trial 2 starts from trial 1's checkpoint, which is intact
    assert out["trials"] == 3 and out["verified"] == 2
    assert "trial 1:" in out["mismatches"][0] and "not an MCAP file" in out["mismatches"][0]
    assert _parts(out, 1) == (None, None, None, None, False)  # nothing of it was compared
    assert _parts(out, 2) == _parts(out, 3) == VERIFIED


def test_every_log_named_is_replayed_or_refused(sim_session: Path, tmp_path: Path) -> None:
    """Logs were taken from the first one's session only: one of another session (a copy, say)
    was left out without a word, and the replay reported every trial it did check verified."""
    other = tmp_path / "other" / sim_session.name
    shutil.copytree(sim_session, other)
    r = run_cli("replay", str(sim_session / "trial-0001.mcap"), str(other / "trial-0002.mcap"),
                "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stdout == ""
    assert f"{other / 'trial-0002.mcap'}: is not a trial log of {sim_session}" in r.stderr
    partial = tmp_path / "partial" / sim_session.name
    shutil.copytree(sim_session, partial)
    (partial / "trial-0002.mcap.partial").write_bytes(b"")
    r = run_cli("replay", str(partial / "trial-0001.mcap"), str(partial / "trial-0002.mcap.partial"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "trial-0002.mcap.partial: is not one of the session's trial logs" in r.stderr
    r = run_cli("replay", str(sim_session), str(other))  # two sessions: one at a time
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"give one session directory (got 2: {sim_session}, {other}); replay them one by " \
        "one" in r.stderr, r.stderr
    r = run_cli("replay", str(sim_session), str(other / "trial-0002.mcap"))
    assert "give either one session directory or trial log files, not both" in r.stderr
    stray = tmp_path / "notes.bin"
    stray.write_bytes(b"not a log")
    r = run_cli("replay", str(stray))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{stray}: is not a trial log (no session.yaml beside it)" in r.stderr
    r = run_cli("replay", str(sim_session / "trial-0001.mcap"), str(sim_session / "trial-0003.mcap"),
                "--json")
    assert r.returncode == 0, r.stderr
    assert _summary(_one(r.stdout)) == {"trials": 2, "verified": 2, "mismatches": []}


def test_retrain_learns_only_from_completed_trials(sim_session: Path, tmp_path: Path) -> None:
    """A killed, not yet resumed session: the unfinished trial's partial log teaches nothing."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    (copy / "trial-0003.weights.npz").unlink()
    log = copy / "trial-0003.mcap"
    data = log.read_bytes()
    log.unlink()
    (copy / "trial-0003.mcap.partial").write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "retrained.npz"
    r = run_cli("retrain", str(copy), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    retrained = load_weights(out)
    assert retrained.provenance["trial"] == 2
    assert np.array_equal(retrained.values, load_weights(copy / "trial-0002.weights.npz").values)
    # the trial left out is said, not dropped without a word (a whole log without its
    # checkpoint too: a crash between the two, or a deleted checkpoint)
    note = ("trial 3: its log has no checkpoint (the session stopped before the trial "
            "completed, or the checkpoint was removed): not learnt")
    assert json.loads(r.stdout)["notes"] == [note] and f"note: {note}" in r.stderr, r.stderr
    (copy / "trial-0003.mcap.partial").unlink()
    (copy / "trial-0003.mcap").write_bytes(data)
    r = run_cli("retrain", str(copy), "--out", str(tmp_path / "again.npz"))
    assert r.returncode == 0 and f"note: {note}" in r.stderr, r.stderr
    assert r.stdout.startswith("retrained 2 trials"), r.stdout
    # a damaged checkpoint: learning needs only the log, but the damage is said
    ckpt = copy / "trial-0001.weights.npz"
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    r = run_cli("retrain", str(copy), "--out", str(tmp_path / "third.npz"), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["notes"][1].startswith(
        f"trial 1: learnt from its log, but its checkpoint does not load ({ckpt}: "), r.stdout
    assert np.array_equal(load_weights(tmp_path / "third.npz").values,
                          load_weights(tmp_path / "again.npz").values)



def test_retrain_refuses_a_session_that_lost_a_checkpoint_in_the_middle(
        sim_session: Path, tmp_path: Path) -> None:
    """Only the last trial may lack its checkpoint (unfinished); one lost in the middle is
    damage, and learning on without that trial gave other weights with exit 0."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    (copy / "trial-0002.weights.npz").unlink()
    r = run_cli("retrain", str(copy), "--out", str(tmp_path / "r.npz"))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "trial 2's checkpoint is missing although the session went on past it (trial 3 " \
        "has one)" in r.stderr
    assert not (tmp_path / "r.npz").exists()


def test_retrain_never_writes_over_the_sessions_own_files(sim_session: Path,
                                                          tmp_path: Path) -> None:
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    before = {f.name: f.read_bytes() for f in copy.iterdir() if f.is_file()}
    for name in ("trial-0003.weights.npz", "trial-0001.mcap", "session.yaml"):
        r = run_cli("retrain", str(copy), "--out", str(copy / name))
        assert r.returncode != 0 and "Traceback" not in r.stderr
        assert "is one of a session's own files" in r.stderr
    other = tmp_path / "notes.txt"
    other.write_text("mine")
    r = run_cli("retrain", str(copy), "--out", str(other))
    assert r.returncode != 0 and "exists and is not a weights file (.npz)" in r.stderr
    assert other.read_text() == "mine"
    assert {f.name: f.read_bytes() for f in copy.iterdir() if f.is_file()} == before
    r = run_cli("retrain", str(copy), "--set", "learning.tau=", "--out", str(tmp_path / "x.npz"))
    assert r.returncode != 0 and "--set learning.tau=: no value after '='" in r.stderr
    # a name without .npz: plan and analyze would not know the file for weights afterwards
    bare = tmp_path / "tau10"
    r = run_cli("retrain", str(copy), "--set", "learning.tau=10", "--out", str(bare))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"--out {bare}: a weights file's name ends in .npz" in r.stderr
    assert f"--out {bare}.weights.npz" in r.stderr and not bare.exists()
    bare.write_bytes((copy / "trial-0003.weights.npz").read_bytes())
    r = run_cli("analyze", str(bare))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "expected a site file (.yaml), a weights file (.npz) or a session directory" in r.stderr
    # another session's checkpoint is as much an only copy as this one's
    other_session = tmp_path / "other"
    shutil.copytree(sim_session, other_session)
    theirs = other_session / "trial-0001.weights.npz"
    kept = theirs.read_bytes()
    r = run_cli("retrain", str(copy), "--set", "learning.tau=10", "--out", str(theirs))
    assert r.returncode != 0 and "is one of a session's own files" in r.stderr, r.stderr
    assert theirs.read_bytes() == kept


def test_retrain_replaces_an_earlier_result_only_with_force(sim_session: Path,
                                                            tmp_path: Path) -> None:
    """An earlier retrain's file (minutes of work, other parameters) was overwritten without a
    word; site-init and import-legacy ask for --force, and so does retrain now. --force never
    reaches a session's own files."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    earlier = copy / "retrained.weights.npz"  # the default --out
    r = run_cli("retrain", str(copy), "--set", "learning.tau=10")
    assert r.returncode == 0, r.stderr
    kept = earlier.read_bytes()
    r = run_cli("retrain", str(copy), "--set", "learning.tau=50")
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"{earlier}: already exists (use --force to overwrite" in r.stderr, r.stderr
    assert earlier.read_bytes() == kept
    r = run_cli("retrain", str(copy), "--set", "learning.tau=50", "--force")
    assert r.returncode == 0, r.stderr
    assert earlier.read_bytes() != kept
    own = copy / "trial-0003.weights.npz"
    before = own.read_bytes()
    r = run_cli("retrain", str(copy), "--out", str(own), "--force")
    assert r.returncode != 0 and "is one of a session's own files" in r.stderr
    assert own.read_bytes() == before


def test_retrain_never_overwrites_a_file_that_appeared_while_it_learnt(
        sim_session: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The target is checked before minutes of work and again before writing: a second retrain
    aimed at the same file (both without --force) must not replace the first one's result."""
    from typer.testing import CliRunner

    import fieldnav.trial.replay as replay
    from fieldnav.app.cli import app
    from fieldnav.core.errors import FieldnavError

    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    out = tmp_path / "w.npz"
    real = replay.retrain

    def racing(*args: object, **kwargs: object) -> object:
        result = real(*args, **kwargs)  # type: ignore[arg-type]
        out.write_bytes(b"the other retrain's result")
        return result

    monkeypatch.setattr(replay, "retrain", racing)
    r = CliRunner().invoke(app, ["retrain", str(copy), "--out", str(out)])
    assert isinstance(r.exception, FieldnavError), r.output
    assert f"{out}: appeared while retraining" in str(r.exception)
    assert out.read_bytes() == b"the other retrain's result"


def test_retrain_set_values_are_one_value_each_and_meant(sim_session: Path,
                                                        tmp_path: Path) -> None:
    """null meant the default under another name; a key twice let the last one win; 10 and
    10.0 made two identical points of one sweep."""
    out = str(tmp_path / "r.weights.npz")
    for args, message in (
            (["--set", "learning.tau=null"], "learning.tau needs a value, got null"),
            (["--set", "learning.tau=~"], "learning.tau needs a value, got null"),
            (["--set", "learning.tau=10", "--set", "learning.tau=50"],
             "--set learning.tau is given twice"),
            (["--set", "learning.tau=10,10.0"], "--set learning.tau: a value is listed twice")):
        r = run_cli("retrain", str(sim_session), *args, "--out", out)
        assert r.returncode != 0 and "Traceback" not in r.stderr, (args, r.stderr)
        assert message in r.stderr, (args, r.stderr)
    assert not (tmp_path / "r.weights.npz").exists()


def test_retrain_learns_every_completed_trial_from_its_whole_log_or_refuses(
        sim_session: Path, tmp_path: Path) -> None:
    """A completed trial's truncated log taught other weights without a word; its deleted log
    made retrain learn one trial fewer, silently. Replay reports both; retrain now refuses."""
    cut = tmp_path / "cut"
    shutil.copytree(sim_session, cut)
    log = cut / "trial-0002.mcap"
    log.write_bytes(log.read_bytes()[:len(log.read_bytes()) // 2])
    for extra in ([], ["--no-cache"]):
        r = run_cli("retrain", str(cut), "--out", str(tmp_path / "c.npz"), *extra)
        assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
        text = " ".join(r.stderr.split())
        assert f"{log} ends in the middle of a record after byte " in text and \
            "trial 2 completed (it has a checkpoint), so it is not learnt from part of its log" \
            in text, r.stderr
    gone = tmp_path / "gone"
    shutil.copytree(sim_session, gone)
    (gone / "trial-0003.mcap").unlink()
    r = run_cli("retrain", str(gone), "--out", str(tmp_path / "g.npz"))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "trial 3 completed (it has a checkpoint) but its log is missing" in \
        " ".join(r.stderr.split())
    assert not (tmp_path / "c.npz").exists() and not (tmp_path / "g.npz").exists()



def test_a_session_record_edited_after_the_fact_is_caught(sim_session: Path,
                                                          tmp_path: Path) -> None:
    """tau 25 -> 30 in session.yaml: replay said 3/3 verified (each log says what it ran),
    and a resume ran the next trials with tau 30, silently."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    record = copy / "session.yaml"
    text = record.read_text()
    assert "    tau: 25.0\n" in text
    record.write_text(text.replace("    tau: 25.0\n", "    tau: 30.0\n"))
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    out = _one(r.stdout)
    assert out["verified"] == 0
    assert out["mismatches"][0] == ("trial 1: ran with learning.tau=25.0, but session.yaml "
                                    "records 30.0")
    r = run_cli("explore", str(SITES / "aldrich-park.yaml"), "--sim", "--resume", str(copy),
                "--trials", "4")
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "session.yaml: records learning.tau=30.0, but trial 3 ran with 25.0" in r.stderr
    assert not (copy / "trial-0004.mcap").exists()


def test_missing_trial_in_the_chain_is_reported(sim_session: Path, tmp_path: Path) -> None:
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy)
    (copy / "trial-0002.mcap").unlink()
    r = run_cli("replay", str(copy))
    assert r.returncode != 0 and "trial 2 is missing" in r.stderr and "Traceback" not in r.stderr


def test_retrain_reproduces_then_changes_the_weights(sim_session: Path, tmp_path: Path) -> None:
    same = tmp_path / "same.npz"
    r = run_cli("retrain", str(sim_session), "--out", str(same), "--json")
    assert r.returncode == 0, r.stderr
    assert _one(r.stdout) == {"trials": 3, "weights": str(same), "changed": {}, "notes": []}
    final = load_weights(sim_session / "trial-0003.weights.npz")
    np.testing.assert_array_equal(load_weights(same).values, final.values)

    other = tmp_path / "other.npz"
    r = run_cli("retrain", str(sim_session), "--set", "learning.tau=5", "--set",
                "costs.current.scale=12", "--set", "costs.maps=[current, obstacle, roughness]",
                "--out", str(other), "--json")
    assert r.returncode == 0, r.stderr
    assert _one(r.stdout)["changed"] == {"learning.tau": 5, "costs.current.scale": 12,
                                         "costs.maps": ["current", "obstacle", "roughness"]}
    w = load_weights(other)
    assert w.maps == ("current", "obstacle", "roughness")
    assert not np.array_equal(w.of("current"), final.of("current"))
    assert np.ptp(w.of("roughness")) > 0
    r = run_cli("analyze", str(other), "--cost", "roughness", "--json")
    assert r.returncode == 0, r.stderr
    r = run_cli("plan", str(other), "--from", "0,0", "--to", "6,6", "--cost", "roughness", "--json")
    assert r.returncode == 0, r.stderr


def test_retrain_rejects_unknown_keys(sim_session: Path) -> None:
    r = run_cli("retrain", str(sim_session), "--set", "learning.speed=3")
    assert r.returncode != 0 and "cannot be changed by retrain" in r.stderr
    r = run_cli("retrain", str(sim_session), "--set", "learning.rate=fast")
    assert r.returncode != 0 and "learning.rate must be a number" in r.stderr
    r = run_cli("retrain", str(sim_session), "--set", "costs.maps=[current, wifi]")
    assert r.returncode != 0 and "nothing in a trial log measures 'wifi', so retrain cannot " \
        "learn it (it can learn current, obstacle, roughness)" in r.stderr, r.stderr


def test_retrain_of_a_file_names_the_file(sim_session: Path, tmp_path: Path) -> None:
    """A trial log was taken as the session (its weights written "inside" the log's path), and
    any other file blamed the directory it is in."""
    log = sim_session / "trial-0001.mcap"
    r = run_cli("retrain", str(log))
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"error: {log}: is a file, not a session directory; retrain takes its session " \
           f"directory, {sim_session}" in r.stderr, r.stderr
    note = tmp_path / "notes.txt"
    note.write_text("x")
    r = run_cli("retrain", str(note), "--out", str(tmp_path / "w.npz"))
    assert f"error: {note}: is a file, not a session directory\n" in r.stderr, r.stderr
    assert not (tmp_path / "w.npz").exists()


def test_replay_from_raw_decodes_a_dbc_motors_session(tmp_path: Path) -> None:
    """A site whose motor controllers are described by a DBC: the simulator speaks the DBC,
    the session records it, and replay decodes the raw CAN frames with it (not with Puma)."""
    import yaml

    from .conftest import FIXTURES, SITES

    data = yaml.safe_load((SITES / "aldrich-park.yaml").read_text())
    data["devices"]["motors"].update({"protocol": "dbc", "dbc": {
        "file": str(FIXTURES / "fieldnav-test-motors.dbc"),
        "left_current": {"message": "MotorStatusLeft", "signal": "Current"},
        "right_current": {"message": "MotorStatusRight", "signal": "Current"},
        "left_speed": {"message": "MotorStatusLeft", "signal": "Speed"},
        "right_speed": {"message": "MotorStatusRight", "signal": "Speed"},
        "left_command": {"message": "DriveCommand", "signal": "LeftSpeed"},
        "right_command": {"message": "DriveCommand", "signal": "RightSpeed"},
    }})
    site = tmp_path / "aldrich-park.yaml"
    site.write_text(yaml.safe_dump(data))
    shutil.copy(SITES / "aldrich-park.sim.yaml", tmp_path / "aldrich-park.sim.yaml")
    r = run_cli("explore", str(site), "--sim", "--trials", "2", "--seed", "4", "--runs",
                str(tmp_path / "runs"), "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    session = Path(json.loads(r.stdout)["session"])
    meta = yaml.safe_load((session / "session.yaml").read_text())
    assert meta["devices"]["motors"]["protocol"] == "dbc"
    from fieldnav.log import read_trial_log

    log = read_trial_log(session / "trial-0001.mcap")
    assert log.topic_counts.get("/motors/status", 0) > 50  # status decoded live from the DBC
    for extra in ([], ["--from-raw"]):
        r = run_cli("replay", str(session), "--json", *extra)
        assert r.returncode == 0, r.stderr
        assert _summary(_one(r.stdout)) == {"trials": 2, "verified": 2, "mismatches": []}


def test_the_timeline_prints_each_trials_path_costs_and_events(sim_session: Path) -> None:
    """An event without fields read "finished: " (a bare colon), in the log and here."""
    r = run_cli("replay", str(sim_session), "--timeline")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    for n in (1, 2, 3):
        assert any(ln.startswith(f"trial {n}: (") and " -> (" in ln for ln in lines), r.stdout
    assert any(ln.strip().startswith("segment 1: current ") for ln in lines), r.stdout
    events = [ln.strip() for ln in lines if ln.startswith("  ") and not
              ln.strip().startswith("segment")]
    assert "finished" in events or "aborted" in " ".join(events), r.stdout
    assert not any(e.endswith(":") for e in events), events


def test_a_completed_trials_removed_checkpoint_is_a_mismatch_not_an_unfinished_trial(
        sim_session: Path, tmp_path: Path) -> None:
    """The last trial's checkpoint removed after the session completed: replay said the trial
    "did not complete" and passed (exit 0), though its log finished and session.yaml counts
    it; `sessions` listed the session as completed 2/3 without a word."""
    copy = tmp_path / "aldrich-park" / sim_session.name  # as `sessions --runs` lays them out
    shutil.copytree(sim_session, copy)
    (copy / "trial-0003.weights.npz").unlink()
    r = run_cli("replay", str(copy), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    out = _one(r.stdout)
    assert out["verified"] == 2
    assert out["mismatches"] == [
        "trial 3: its checkpoint trial-0003.weights.npz is missing, though session.yaml "
        "records 3 completed trials: removed or lost after the trial"]
    assert _parts(out, 3) == (True, True, True, False, False)
    r = run_cli("sessions", "--runs", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (f"{copy.name}: session.yaml records 3 completed trials, but the checkpoint of "
            f"trial 3 is missing (explore --resume runs it again)") in r.stdout, r.stdout


def test_retrain_refuses_a_log_that_is_not_its_trials(sim_session: Path, tmp_path: Path) -> None:
    """A copy of trial 1's log in trial 2's place was learnt as trial 2 without a word (29
    weights off in a review's session), cached or not; a log of another session's trial 2
    starts from other weights than checkpoint 1. Replay said both; retrain now refuses both."""
    swapped = tmp_path / "swapped" / sim_session.name
    shutil.copytree(sim_session, swapped)
    shutil.copy(sim_session / "trial-0001.mcap", swapped / "trial-0002.mcap")
    for extra in ([], ["--no-cache"], []):  # the last: after a first run filled the cache
        r = run_cli("retrain", str(swapped), "--set", "learning.tau=10", "--out",
                    str(tmp_path / "s.npz"), *extra)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert " ".join(r.stderr.split()) == (
            f"error: {swapped / 'trial-0002.mcap'}: its log says it is trial 1, not trial 2; "
            f"retrain learns each completed trial from its own log (`fieldnav replay {swapped}` "
            "shows the damage)")
        assert not (tmp_path / "s.npz").exists()
    other = run_cli("explore", str(SITES / "aldrich-park.yaml"), "--sim", "--trials", "2",
                    "--seed", "6", "--runs", str(tmp_path / "runs"), "--json", timeout=600)
    assert other.returncode == 0, other.stderr
    foreign = tmp_path / "foreign" / sim_session.name
    shutil.copytree(sim_session, foreign)
    shutil.copy(Path(_one(other.stdout)["session"]) / "trial-0002.mcap",
                foreign / "trial-0002.mcap")
    for extra in ([], ["--no-cache"]):
        r = run_cli("retrain", str(foreign), "--out", str(tmp_path / "f.npz"), *extra)
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert (f"{foreign / 'trial-0002.mcap'}: trial 2 did not start from checkpoint 1 (its "
                "logged start weights differ), so it is not this session's trial 2") in \
            " ".join(r.stderr.split()), r.stderr
    r = run_cli("retrain", str(sim_session), "--set", "learning.tau=10", "--out",
                str(tmp_path / "ok.npz"))
    assert r.returncode == 0, r.stderr  # the session itself is learnt as before


def test_replay_of_a_session_whose_last_log_is_gone_is_a_mismatch(sim_session: Path,
                                                                  tmp_path: Path) -> None:
    """With trial 3's log deleted (or a FIFO in its place) and its checkpoint kept, replay
    said "2/2 trials verified" and exit 0, while retrain refused the session."""
    import os

    for kind in ("deleted", "fifo"):
        copy = tmp_path / kind / sim_session.name
        shutil.copytree(sim_session, copy)
        (copy / "trial-0003.mcap").unlink()
        if kind == "fifo":
            os.mkfifo(copy / "trial-0003.mcap")
        r = run_cli("replay", str(copy), "--json")
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        out = _one(r.stdout)
        assert _summary(out) == {"trials": 3, "verified": 2, "mismatches": [
            "trial 3: completed (it has a checkpoint, trial-0003.weights.npz) but its log is "
            "missing, so nothing of it can be verified"]}
        assert _parts(out, 3) == (None, None, None, None, False)
