"""Every input a newcomer tripped over (issue 11), through the real CLI: one sentence that names
the culprit, a non-zero exit, no traceback, nothing half-written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import FIXTURES, ROOT, SITES, run_cli

ALDRICH = str(SITES / "aldrich-park.yaml")


def _clean_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode != 0, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    assert r.stdout.strip() == "", r.stdout
    for n in needles:
        assert n in r.stderr, r.stderr


def _file(tmp_path: Path, name: str = "a-file", text: str = "x\n") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


def test_an_out_or_runs_option_naming_a_file(tmp_path: Path) -> None:
    f = _file(tmp_path)
    _clean_error(run_cli("analyze", ALDRICH, "--out", str(f)), f"--out {f}: is a file")
    pkl = tmp_path / "wp_1.pkl"
    pkl.write_bytes(b"\x80\x04N.")
    _clean_error(run_cli("import-legacy", str(pkl), "--out", str(f)), f"--out {f}: is a file")
    _clean_error(run_cli("explore", ALDRICH, "--sim", "--trials", "1", "--runs", str(f)),
                 f"--runs {f}: is a file")
    assert f.read_text() == "x\n"


def test_replay_of_a_missing_log_says_so(tmp_path: Path) -> None:
    missing = tmp_path / "nonexistent.mcap"
    _clean_error(run_cli("replay", str(missing)), f"{missing}: no such file or directory")


def test_a_weights_file_that_is_not_an_npz(tmp_path: Path) -> None:
    fake = _file(tmp_path, "fake.npz", "hello\n")
    r = run_cli("analyze", str(fake))
    _clean_error(r, "fake.npz: is not a fieldnav weights file")
    assert "allow_pickle" not in r.stderr


def test_a_misspelt_required_field_is_named_as_unknown(tmp_path: Path) -> None:
    site = _file(tmp_path, "typo.yaml", "name: typo\ndatum: {lat: 33.6, lon: -117.8}\n"
                 "grid: {rows: 3, cols: 3, spacng_m: 4}\n")
    r = run_cli("analyze", str(site))
    _clean_error(r, "unknown field grid.spacng_m", "did you mean grid.spacing_m")
    assert "missing field" not in r.stderr


def test_decoding_a_dump_of_another_protocol() -> None:
    mip = FIXTURES / "microstrain-mip-stream.bin"
    r = run_cli("decode", "nmea", str(mip))
    _clean_error(r, "nothing in its", "looks like NMEA 0183", f"fieldnav decode mip {mip}")
    assert r.returncode == 1


def test_retrain_refuses_a_map_no_log_measures(sim_session: Path, tmp_path: Path) -> None:
    out = tmp_path / "w.npz"
    r = run_cli("retrain", str(sim_session), "--set", "costs.maps=[current, wifi]", "--out", str(out))
    _clean_error(r, "--set costs.maps", "'wifi'", "current, obstacle, roughness")
    assert not out.exists()


def test_a_site_without_a_world_gets_one_actionable_message(tmp_path: Path) -> None:
    r = run_cli("site-init", "bare", "--datum", "33.6,-117.8", "--rows", "3", "--cols", "3",
                "--spacing", "4", "--out", str(tmp_path / "bare.yaml"))
    assert r.returncode == 0, r.stderr
    site = str(tmp_path / "bare.yaml")
    advice = f"fieldnav sim init {site} --template flat"
    for args in (("explore", site, "--sim", "--trials", "1", "--runs", str(tmp_path / "runs")),
                 ("doctor", site, "--sim", "--seconds", "0.5"),
                 ("sim", "show", site, "--out", str(tmp_path / "w.png"))):
        _clean_error(run_cli(*args), f"{site}: has no simulated world", advice)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "w.png").exists()
    _clean_error(run_cli("site-init", "x", "--datum", "33.6,-117.8", "--rows", "3", "--cols", "3",
                         "--spacing", "4", "--out", str(tmp_path / "x.yaml"),
                         "--sim-template", "mars"), "--sim-template must be one of flat")
    assert not (tmp_path / "x.yaml").exists()


def test_site_init_with_a_sim_template_runs_at_once(tmp_path: Path) -> None:
    site = tmp_path / "park.yaml"
    r = run_cli("site-init", "park", "--datum", "33.6,-117.8", "--rows", "3", "--cols", "3",
                "--spacing", "4", "--out", str(site), "--sim-template", "flat")
    assert r.returncode == 0, r.stderr
    assert "sim: park.sim.yaml" in site.read_text() and (tmp_path / "park.sim.yaml").exists()
    r = run_cli("explore", str(site), "--sim", "--trials", "1", "--runs", str(tmp_path / "runs"),
                "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["completed"] + json.loads(r.stdout)["ended_early"] == 1
    # the shipped worlds, too (the installed package carries copies of sites/*.sim.yaml)
    for name in ("aldrich-park", "university-hills"):
        out = tmp_path / f"{name}-copy.yaml"
        r = run_cli("site-init", "copy", "--datum", "33.6,-117.8", "--rows", "3", "--cols", "3",
                    "--spacing", "4", "--out", str(out), "--sim-template", name)
        assert r.returncode == 0, r.stderr
        r = run_cli("sim", "show", str(out), "--out", str(tmp_path / "shown"))
        assert r.returncode == 0 and (tmp_path / "shown" / f"{name}-copy-world.png").exists(), r


@pytest.mark.parametrize("name", ["aldrich-park", "university-hills"])
def test_packaged_worlds_equal_the_shipped_ones(name: str) -> None:
    packaged = ROOT / "fieldnav" / "sim" / "worlds" / f"{name}.yaml"
    assert packaged.read_bytes() == (SITES / f"{name}.sim.yaml").read_bytes()


def test_sim_show_out_dir_writes_inside_it_and_says_where(tmp_path: Path) -> None:
    target = tmp_path / "figs"
    r = run_cli("sim", "show", ALDRICH, "--out", str(target))
    assert r.returncode == 0, r.stderr
    png = target / "aldrich-park-world.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and f"wrote {png}" in r.stdout
    assert not target.with_name("figs.png").exists()
    _clean_error(run_cli("sim", "show", ALDRICH, "--out", str(tmp_path / "w.jpg")), "must name a .png")


def test_help_renders_examples_whole_and_flags_without_types() -> None:
    r = run_cli("retrain", "--help")
    assert "--set 'costs.maps=[current, obstacle, roughness]'" in r.stdout, r.stdout
    for cmd in (("explore",), ("analyze",), ("replay",), ("sessions",), ("decode",), ("doctor",),
                ("site-init",), ("sim", "show"), ("sim", "init"), ("plan",)):
        r = run_cli(*cmd, "--help")
        assert r.returncode == 0 and "Example" in r.stdout, cmd
        assert "<bool>" not in r.stdout, (cmd, r.stdout)


def test_an_unknown_sim_transport_is_named(tmp_path: Path) -> None:
    for cmd in (("explore", ALDRICH, "--sim", "--trials", "1", "--runs", str(tmp_path / "r")),
                ("doctor", ALDRICH, "--sim", "--seconds", "0.5")):
        _clean_error(run_cli(*cmd, "--sim-transport", "pty"),
                     "--sim-transport must be one of in-process, os, got 'pty'")
    assert not (tmp_path / "r").exists()


def test_a_sim_transport_without_sim_is_refused(tmp_path: Path) -> None:
    for cmd in (("explore", ALDRICH, "--trials", "1", "--runs", str(tmp_path / "r")),
                ("doctor", ALDRICH, "--seconds", "0.5")):
        _clean_error(run_cli(*cmd, "--sim-transport", "os"),
                     "--sim-transport only applies with --sim")
    assert not (tmp_path / "r").exists()


def test_ctrl_c_inside_a_numba_kernel_is_an_interrupt_not_a_traceback() -> None:
    """Ctrl-C late in `analyze` landed in the planner kernel, and numba's dispatcher returned it
    wrapped: `SystemError: CPUDispatcher(...) returned a result with an exception set`, a
    traceback and exit 1. Raised the way CPython wraps it (the KeyboardInterrupt its cause)."""
    code = ("import sys, fieldnav.app.cli as cli\n"
            "def app():\n"
            "    try:\n"
            "        raise KeyboardInterrupt\n"
            "    except KeyboardInterrupt as exc:\n"
            "        raise SystemError('CPUDispatcher(<function _plan_kernel>) returned a result '\n"
            "                          'with an exception set') from exc\n"
            "cli.app = app\n"
            "cli.main()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    assert "interrupted" in r.stderr
    other = code.replace("KeyboardInterrupt", "ValueError")
    r = subprocess.run([sys.executable, "-c", other], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 1 and "SystemError" in r.stderr  # a real bug still shows itself


def test_ctrl_c_while_the_command_line_loads_is_an_interrupt_not_a_traceback() -> None:
    """The script loads typer, rich, numpy and numba for about a second; a Ctrl-C then came out
    of an import as a traceback. A real SIGINT, delivered as numpy is imported."""
    code = ("import builtins, signal, sys\n"
            "real = builtins.__import__\n"
            "def imp(name, *args, **kwargs):\n"
            "    if name == 'numpy':\n"
            "        signal.raise_signal(signal.SIGINT)\n"
            "    return real(name, *args, **kwargs)\n"
            "builtins.__import__ = imp\n"
            "sys.argv = ['fieldnav', '--version']\n"
            "from fieldnav.app.entry import main\n"
            "main()\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert (r.returncode, r.stderr, r.stdout) == (130, "interrupted\n", ""), r.stderr
    r = subprocess.run([sys.executable, "-m", "fieldnav", "--version"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)  # uninterrupted, it runs the command
    assert r.returncode == 0 and "0.1.0" in r.stdout, r.stderr


def test_analyze_min_separation_out_of_range_is_one_sentence() -> None:
    """2**63 - 1 was an IndexError traceback, 10**20 an OverflowError from the memory budget."""
    for value in ("0", "10001", "9223372036854775807", "99999999999999999999"):
        _clean_error(run_cli("analyze", ALDRICH, "--min-separation", value),
                     f"--min-separation must be a whole number of cells in [1, 10000], got "
                     f"{value}")


def test_analyze_of_one_cost_map_given_twice_is_one_sentence() -> None:
    """`--cost current --cost current` compared the map with itself ("routes differ between
    the current and current maps for 0 of 1032 pairs"); the site file refuses the same."""
    _clean_error(run_cli("analyze", ALDRICH, "--cost", "current", "--cost", "obstacle",
                         "--cost", "current"),
                 "--cost current is given twice: each map is analysed once")


def test_a_device_given_as_a_log_or_a_world_file_is_named_as_one(tmp_path: Path) -> None:
    """`replay /dev/zero` said "give either one session directory or trial log files, not
    both"; a site whose `sim:` named /dev/zero said "/dev/zero, which does not exist"."""
    _clean_error(run_cli("replay", "/dev/zero"),
                 "/dev/zero: is not a regular file (a device, pipe or socket)")
    site = tmp_path / "s.yaml"
    site.write_text((SITES / "aldrich-park.yaml").read_text().replace(
        "sim: aldrich-park.sim.yaml", "sim: /dev/zero"))
    _clean_error(run_cli("doctor", str(site), "--sim", "--seconds", "1"),
                 "sim names /dev/zero, which is not a regular file")


def test_a_standard_output_that_cannot_be_written_is_named_as_such() -> None:
    """To /dev/full the sentence named "fieldnav" as the culprit; with fd 1 closed the
    output went nowhere and the exit status was 0."""
    import os

    env = dict(os.environ, COLUMNS="120", NO_COLOR="1")
    cmd = [sys.executable, "-m", "fieldnav", "plan", ALDRICH, "--from", "0,0", "--to", "6,6",
           "--json"]
    with open("/dev/full", "w") as full:
        r = subprocess.run(cmd, stdout=full, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                           env=env, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip() == ("error: standard output: cannot be written: no space left on "
                                "the device (the disk is full)")
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=120,
                       preexec_fn=lambda: os.close(1))  # fd 1 closed as the program starts
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip() == ("error: standard output is closed: send it to a file or to "
                                "/dev/null (`> out.txt`)")


@pytest.mark.parametrize("as_json", [True, False], ids=["json-by-click", "lines-by-rich"])
def test_a_reader_that_stops_early_gets_the_status_of_sigpipe_and_no_word(as_json: bool) -> None:
    """`decode ... | head -1` exited 1 without a word, as it does when nothing decodes, so a
    script under `set -o pipefail` could not tell the two apart; now 141, as `yes | head`.
    JSON lines go out through click, the text lines through rich: each handles the pipe."""
    import os

    env = dict(os.environ, COLUMNS="120", NO_COLOR="1")
    cmd = [sys.executable, "-m", "fieldnav", "decode", "cola",
           str(FIXTURES / "sick-lms111-colab.hex")] + (["--json"] if as_json else [])
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT,
                          env=env) as proc:
        assert proc.stdout is not None and proc.stderr is not None
        first = proc.stdout.readline()
        assert first.startswith(b"{" if as_json else b"> request"), first
        proc.stdout.close()  # the reader goes, as `head -1` does, with most still to come
        err = proc.stderr.read()
        assert proc.wait(timeout=120) == 141, err
    assert err == b""
