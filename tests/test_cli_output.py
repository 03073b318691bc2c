"""What the commands print and write (issue 11): counts in doctor's window, decode lines with
their values, analysis.json that stands alone, titles that say what a retrain changed."""

from __future__ import annotations

import json
from pathlib import Path

from .conftest import FIXTURES, SITES, run_cli


def test_doctor_counts_only_its_window() -> None:
    r = run_cli("doctor", str(SITES / "aldrich-park.yaml"), "--sim", "--seconds", "1", "--json")
    assert r.returncode == 0, r.stderr
    for name, rep in json.loads(r.stdout)["devices"].items():
        # the start-ups (the IMU's ACKed set-up, the GNSS setup lines) come before the window
        assert rep["messages"] <= rep["expected_hz"] * 1.0 + 1, (name, rep)


def test_decode_text_shows_imu_values_and_cola_requests() -> None:
    r = run_cli("decode", "mip", str(FIXTURES / "microstrain-mip-stream.bin"))
    assert r.returncode == 0, r.stderr
    assert "accel_g=[" in r.stdout and "gyro_rad_s=[" in r.stdout
    r = run_cli("decode", "cola", str(FIXTURES / "sick-lms111-colab.hex"))
    assert r.returncode == 0, r.stderr
    sent = [ln for ln in r.stdout.splitlines() if ln.startswith("> ")]
    assert sent and all(ln.startswith("> request ") for ln in sent), sent[:3]
    assert any(ln.startswith("< reply ") for ln in r.stdout.splitlines())


def test_analysis_json_says_what_it_analysed_and_retrain_titles_say_what_changed(
        sim_session: Path, tmp_path: Path) -> None:
    r = run_cli("analyze", str(sim_session), "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "a" / "analysis.json").read_text())
    assert rec["site"] == "aldrich-park" and rec["trial"] == 3
    assert rec["session"] == sim_session.name and rec["weights"].endswith("trial-0003.weights.npz")
    assert rec["parameters"]["learning.tau"] == 25
    for s in rec["maps"].values():
        assert 0.0 <= s["ks_statistic"]["cost"] <= 1.0 and "ks_p" in s

    w = tmp_path / "tau10.weights.npz"
    r = run_cli("retrain", str(sim_session), "--set", "learning.tau=10", "--out", str(w))
    assert r.returncode == 0 and "retrained 3 trials with learning.tau=10" in r.stdout, r.stdout
    r = run_cli("analyze", str(w), "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "b" / "analysis.json").read_text())
    assert rec["retrained"] == {"learning.tau": 10}
    assert rec["label"] == "aldrich-park retrained with learning.tau=10 after trial 3"
    assert rec["parameters"]["learning.tau"] == 10


def test_text_that_looks_like_rich_markup_is_printed_as_written(tmp_path: Path) -> None:
    """User text (paths, cost map names, quoted values) is never read as rich markup: '[/]'
    crashed the error printer, '[x]' and '[bold]' vanished from messages."""
    r = run_cli("plan", str(tmp_path / "nope[/].yaml"), "--from", "0,0", "--to", "1,1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"error: {tmp_path}/nope[/].yaml: no such file" in r.stderr
    r = run_cli("plan", str(SITES / "aldrich-park.yaml"), "--from", "0,0", "--to", "1,1",
                "--cost", "[bold]wifi")
    assert r.returncode != 0 and "unknown cost map '[bold]wifi'" in r.stderr
    bad = tmp_path / "exclude.yaml"
    text = (SITES / "aldrich-park.yaml").read_text().replace("sim: aldrich-park.sim.yaml", "")
    bad.write_text(text.replace("  exclude: []", "  exclude: [[1]]"))
    assert "  exclude: [[1]]" in bad.read_text()
    r = run_cli("plan", str(bad), "--from", "0,0", "--to", "1,1")
    assert "grid.exclude entries must be [row, col] pairs" in r.stderr, r.stderr
