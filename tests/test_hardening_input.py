"""Hostile or wrong input (issue 12): every parameter in range, no unknown device fields, YAML
alias bombs and huge values refused in one bounded sentence."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from fieldnav.core.config import MAX_QUOTE_CHARS, Section, load_yaml_mapping, load_yaml_text
from fieldnav.core.errors import FieldnavError
from fieldnav.core.params import RANGES, Parameters, parse_parameters
from fieldnav.core.site import load_site
from tests.conftest import SITES, run_cli

SITE = SITES / "aldrich-park.yaml"


def site_with(tmp_path: Path, dotted: str, value: Any) -> Path:
    """The Aldrich Park site file with one dotted field set (or added)."""
    data = yaml.safe_load(SITE.read_text())
    if isinstance(data.get("sim"), str):
        data["sim"] = str(SITES / data["sim"])
    node = data
    *parents, leaf = dotted.split(".")
    for p in parents:
        node = node.setdefault(p, {})
    node[leaf] = value
    out = tmp_path / "site.yaml"
    out.write_text(yaml.safe_dump(data))
    return out


def test_every_numeric_parameter_has_a_range() -> None:
    numeric = {k for k, v in Parameters().flat().items()
               if isinstance(v, int | float) and not isinstance(v, bool)}
    assert numeric == set(RANGES)


def test_defaults_lie_inside_their_ranges() -> None:
    parse_parameters(Section(Parameters().as_dict(), "defaults"))


OUT_OF_RANGE = [
    ("navigation.stale_after", 1e9),  # disables the safety stop
    ("navigation.stale_after", 2.5),
    ("navigation.stale_after", 0.0),
    ("navigation.speed", 1e9),
    ("navigation.speed", 2.01),
    ("navigation.control_hz", 1e9),
    ("navigation.control_hz", 0.5),
    ("navigation.aligned_rad", 0.0),
    ("navigation.aligned_rad", 4.0),
    ("navigation.turn_rate", 50.0),
    ("navigation.steer_rate", -1.0),
    ("navigation.avoid_turn_rate", 0.0),
    ("navigation.waypoint_timeout", 1e9),
    ("navigation.arrival_radius", 0.0),
    ("navigation.steer_threshold_rad", 7.0),
    ("learning.initial_weight", 1e300),
    ("learning.initial_weight", 0.5),
    ("learning.tau", 1e12),
    ("exploration.step_scale", 0.0),
    ("exploration.max_draws", 0),
    ("costs.obstacle.max_range", 100.0),
    ("costs.obstacle.min_consecutive", 1000),
    ("costs.current.scale", 0.0),
    ("costs.roughness.scale", -1.0),
    ("analysis.min_separation", 10**9),
]


@pytest.mark.parametrize(("key", "value"), OUT_OF_RANGE)
def test_out_of_range_parameter_names_file_and_field(tmp_path: Path, key: str, value: float) -> None:
    path = site_with(tmp_path, key, value)
    with pytest.raises(FieldnavError) as err:
        load_site(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {key} must be")
    assert "\n" not in msg


def test_range_message_reads_as_one_sentence(tmp_path: Path) -> None:
    path = site_with(tmp_path, "navigation.stale_after", 1e9)
    with pytest.raises(FieldnavError, match=re.escape(
            "navigation.stale_after must be in [0.05, 2] (a safety ceiling")):
        load_site(path)


def test_the_edges_of_each_range_are_accepted(tmp_path: Path) -> None:
    for key, r in RANGES.items():
        inside = ([] if r.low_open else [r.low]) + ([] if r.high_open else [r.high])
        for value in inside:
            if key == "costs.obstacle.min_range" and value >= 0.9:
                continue  # must stay below max_range
            if key == "costs.obstacle.max_range" and value <= 0.05:
                continue
            v: float = int(value) if isinstance(getattr_dotted(key), int) else value
            load_site(site_with(tmp_path, key, v))


def getattr_dotted(key: str) -> Any:
    obj: Any = Parameters()
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def test_retrain_set_is_range_checked_too() -> None:
    with pytest.raises(FieldnavError, match=r"^--set: learning\.initial_weight must be in"):
        Parameters().with_overrides({"learning.initial_weight": 1e300})


@pytest.mark.parametrize("device", ["gnss", "imu"])
def test_unknown_device_field_is_refused(tmp_path: Path, device: str) -> None:
    path = site_with(tmp_path, f"devices.{device}.buad", 9600)
    from fieldnav.rig.robot import parse_devices

    data = yaml.safe_load(path.read_text())
    with pytest.raises(FieldnavError, match=rf"unknown field devices\.{device}\.buad"):
        parse_devices(data["devices"], str(path))


# ------------------------------------------------------------------------- alias bombs

def bomb(levels: int = 9, width: int = 9) -> str:
    """The classic billion laughs: ``width ** levels`` strings from a few hundred bytes."""
    lines = ['a0: &a0 ["lol"]']
    for i in range(1, levels + 1):
        refs = ", ".join(f"*a{i - 1}" for _ in range(width))
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + "\n"


BOMB_FIELDS = ["grid.spacing_m", "name", "learning.rate", "costs.maps", "grid.exclude"]


@pytest.mark.parametrize("field", BOMB_FIELDS)
def test_alias_bomb_in_a_typed_field_is_refused_unexpanded(tmp_path: Path, field: str) -> None:
    text = SITE.read_text()
    *parents, leaf = field.split(".")
    head = bomb()
    # replace the field's value with the top of the bomb
    data_lines = text.splitlines()
    if parents:
        idx = next(i for i, ln in enumerate(data_lines) if ln.startswith(f"{parents[0]}:"))
        j = next(i for i in range(idx + 1, len(data_lines))
                 if data_lines[i].strip().startswith(f"{leaf}:"))
        data_lines[j] = f"  {leaf}: *a9"
    else:
        j = next(i for i, ln in enumerate(data_lines) if ln.startswith(f"{leaf}:"))
        data_lines[j] = f"{leaf}: *a9"
    path = tmp_path / "bomb.yaml"
    path.write_text(head + "\n".join(data_lines) + "\n")
    r = run_cli("plan", str(path), "--from", "0,0", "--to", "1,1", timeout=60)
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert len(r.stderr) < 2000
    assert str(path) in r.stderr


def test_bomb_is_measured_not_expanded() -> None:
    with pytest.raises(FieldnavError, match="expands to more than"):
        load_yaml_text(bomb(), "x.yaml")


def test_a_modest_bomb_loads_but_its_error_quotes_a_bounded_value() -> None:
    data = load_yaml_text(bomb(levels=5, width=9), "x.yaml")  # 59,049 leaves: allowed
    sec = Section({"spacing_m": data["a5"]}, "x.yaml", "grid.")
    with pytest.raises(FieldnavError) as err:
        sec.number("spacing_m")
    assert len(str(err.value)) < len("x.yaml: grid.spacing_m must be a number, got ") + MAX_QUOTE_CHARS + 1


def test_retrain_set_alias_bomb_is_one_sentence(sim_session: Path) -> None:
    value = bomb().replace("\n", "\n")
    r = run_cli("retrain", str(sim_session), "--set", f"costs.maps={value}")
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "expands to more than" in r.stderr and len(r.stderr) < 2000


def test_huge_config_file_is_refused_by_size(tmp_path: Path) -> None:
    path = tmp_path / "huge.yaml"
    with path.open("wb") as f:
        f.truncate(17 * 1024 * 1024)
    with pytest.raises(FieldnavError, match="bytes, more than any config file"):
        load_yaml_mapping(path)



def test_a_device_named_as_a_site_or_checkpoint_is_refused_not_read_to_the_end(
        tmp_path: Path) -> None:
    """/dev/zero has no size to check up front: what is read is bounded instead."""
    with pytest.raises(FieldnavError, match=r"/dev/zero: holds more than 16,777,216 bytes"):
        load_yaml_mapping(Path("/dev/zero"))
    r = run_cli("import-legacy", "/dev/zero", "--out", str(tmp_path / "out"), timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "/dev/zero: holds more than 268,435,456 bytes" in r.stderr



def test_a_fifo_nobody_writes_to_is_one_sentence_not_a_hang(tmp_path: Path) -> None:
    import os
    import threading

    fifo = tmp_path / "site.yaml"
    os.mkfifo(fifo)
    r = run_cli("plan", str(fifo), "--from", "0,0", "--to", "1,1", timeout=60)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"{fifo}: is a pipe nothing wrote to within 10 s" in r.stderr

    def write() -> None:  # a FIFO with its writer still reads (as `<(...)` does)
        with fifo.open("w") as f:
            f.write("name: x\n")

    writer = threading.Thread(target=write)
    writer.start()
    assert load_yaml_mapping(fifo) == {"name": "x"}
    writer.join(timeout=10)


def test_deep_nesting_is_one_sentence() -> None:
    with pytest.raises(FieldnavError, match=r"nested too deeply|expands to more"):
        load_yaml_text("[" * 100_000 + "]" * 100_000, "deep.yaml")


def test_long_hex_integer_is_quoted_boundedly() -> None:
    data = load_yaml_text("rows: 0x" + "f" * 20000, "x.yaml")
    sec = Section(data, "x.yaml", "grid.")
    with pytest.raises(FieldnavError) as err:
        sec.integer("rows", minimum=1, maximum=4096)
    assert len(str(err.value)) < 200


def test_long_unknown_field_name_is_clipped() -> None:
    sec = Section({"x" * 10**6: 1}, "x.yaml")
    with pytest.raises(FieldnavError) as err:
        sec.reject_unknown()
    assert len(str(err.value)) < 200


def test_ranges_are_finite_and_ordered() -> None:
    for key, r in RANGES.items():
        assert math.isfinite(r.low) and math.isfinite(r.high) and r.low < r.high, key
    assert dataclasses.is_dataclass(Parameters)


# ------------------------------------------------- recursive aliases, bad characters, YAML 1.2 floats

SELF_ALIASES = [
    "name: x\nfoo: &a [*a]\n",
    "foo: &a {k: *a}\n",
    "foo: &a [1, {deeper: [2, *a]}]\n",
    "&a {*a: 1}\n",  # as its own key
]


@pytest.mark.timeout(10)  # the old node count never ended on these (and grew ~40 MB/s)
@pytest.mark.parametrize("text", SELF_ALIASES)
def test_an_alias_inside_itself_is_refused_at_once(text: str) -> None:
    with pytest.raises(FieldnavError, match=r"^x\.yaml: an alias refers to itself \(a recursive "
                       r"structure, anchored at line \d+, column \d+\), which no config field"):
        load_yaml_text(text, "x.yaml")


@pytest.mark.timeout(10)
def test_the_same_anchor_used_twice_is_not_a_cycle() -> None:
    data = load_yaml_text("a: &s [1, [2]]\nb: *s\nc: [*s, *s]\n", "x.yaml")
    assert data["b"] == data["c"][1] == [1, [2]]


@pytest.mark.parametrize("value", ["&a [*a]", "{k: &a [*a]}"])
def test_retrain_set_recursive_alias_is_one_sentence(sim_session: Path, value: str) -> None:
    r = run_cli("retrain", str(sim_session), "--set", f"learning.tau={value}", timeout=30)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "--set learning.tau: an alias refers to itself" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(("char", "code"), [("\x00", "#x0000"), ("\x07", "#x0007"), ("\x1b", "#x001b")])
def test_a_character_yaml_refuses_names_file_line_and_column(
        tmp_path: Path, char: str, code: str) -> None:
    path = tmp_path / "site.yaml"
    path.write_text(f"name: x\ngrid:\n  rows: 7{char}\n")
    with pytest.raises(FieldnavError) as err:
        load_yaml_mapping(path)
    assert str(err.value) == (f"{path}: is not valid YAML at line 3, column 10 (unacceptable "
                              f"character {code}: special characters are not allowed)")


def test_a_bad_character_in_a_set_value_is_one_sentence() -> None:
    with pytest.raises(FieldnavError, match=r"^--set x: is not valid YAML at line 1, column 2 "
                                            r"\(unacceptable character #x0000"):
        load_yaml_text("1\x00", "--set x")


@pytest.fixture
def nul_session(sim_session: Path, tmp_path: Path) -> Path:
    """A copy of the simulated session whose session.yaml holds a NUL byte, in a runs layout."""
    import shutil

    copy = tmp_path / "runs" / "aldrich-park" / sim_session.name
    shutil.copytree(sim_session, copy)
    with (copy / "session.yaml").open("ab") as f:
        f.write(b"note: a\x00b\n")
    return copy


@pytest.mark.parametrize("command", ["replay", "retrain", "explore"])
def test_a_nul_in_session_yaml_is_one_sentence(nul_session: Path, tmp_path: Path,
                                               command: str) -> None:
    args = {"replay": ["replay", str(nul_session)],
            "retrain": ["retrain", str(nul_session), "--out", str(tmp_path / "w.npz")],
            "explore": ["explore", str(SITE), "--sim", "--resume", str(nul_session)]}[command]
    r = run_cli(*args, timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert f"{nul_session / 'session.yaml'}: is not valid YAML at line " in r.stderr
    assert "unacceptable character #x0000" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_sessions_lists_a_session_yaml_with_a_nul_as_unreadable(nul_session: Path) -> None:
    r = run_cli("sessions", "aldrich-park", "--runs", str(nul_session.parent.parent), timeout=120)
    assert "Traceback" not in r.stderr
    assert "unreadable" in r.stdout
    assert "unacceptable character #x0000" in r.stdout + r.stderr


EXPONENT_FLOATS = [("1e9", 1e9), ("1e-300", 1e-300), ("1e4", 1e4), ("1E4", 1e4), ("-1e+9", -1e9),
                   (".5e3", 500.0), ("5.e3", 5000.0), ("2.5e-1", 0.25), ("1.0e+9", 1e9)]


@pytest.mark.parametrize(("text", "value"), EXPONENT_FLOATS)
def test_exponent_floats_read_as_numbers_as_in_yaml_1_2(text: str, value: float) -> None:
    got = load_yaml_text(f"v: {text}\n", "x.yaml")["v"]
    assert isinstance(got, float) and got == value


STAY_STRINGS = ["aldrich-park", "/dev/ttyUSB0", "COM3", "deadbeef", "7e1234x", "e9", "1e", "1e+",
                "1.2.3", "v1e9", "1e9.5", "1_000e3", "1e9 m", "'1e9'", '"1e4"', "09"]


@pytest.mark.parametrize("text", STAY_STRINGS)
def test_strings_that_only_look_numeric_stay_strings(text: str) -> None:
    assert isinstance(load_yaml_text(f"v: {text}\n", "x.yaml")["v"], str)


def test_ints_and_1_1_floats_read_as_before() -> None:
    data = load_yaml_text("a: 10\nb: 0x1e5\nc: 1.5\nd: .inf\ne: 010\nf: 1_000\n", "x.yaml")
    assert data == {"a": 10, "b": 485, "c": 1.5, "d": math.inf, "e": 8, "f": 1000}
    assert isinstance(data["a"], int) and isinstance(data["e"], int)


def test_the_global_safe_loader_is_unchanged() -> None:
    load_yaml_text("v: 1e9\n", "x.yaml")
    assert yaml.safe_load("v: 1e9\n") == {"v": "1e9"}


@pytest.mark.parametrize(("text", "shown"), [("1e9", "1e+09"), ("1e-300", "1e-300"), ("1e4", "10000")])
def test_an_exponent_float_out_of_range_gets_the_range_message(
        tmp_path: Path, text: str, shown: str) -> None:
    path = tmp_path / "site.yaml"
    lines = SITE.read_text().replace("sim: ", f"sim: {SITES}/").splitlines()
    lines = [f"  stale_after: {text}" if ln.strip().startswith("stale_after:") else ln for ln in lines]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FieldnavError) as err:
        load_site(path)
    assert str(err.value).startswith(
        f"{path}: navigation.stale_after must be in [0.05, 2] (a safety ceiling")
    assert str(err.value).endswith(f"got {shown}")


def test_retrain_set_exponent_float_gets_the_range_message(sim_session: Path) -> None:
    r = run_cli("retrain", str(sim_session), "--set", "learning.tau=1e12", timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "learning.tau must be in" in r.stderr and "got 1e+12" in r.stderr


def test_a_name_yaml_reads_as_a_number_says_to_quote_it() -> None:
    sec = Section(load_yaml_text("name: 1e3\n", "x.yaml"), "x.yaml")
    with pytest.raises(FieldnavError, match=re.escape(
            "x.yaml: name must be a string, got 1000.0 (YAML reads it as a number; put it in quotes")):
        sec.string("name")
    assert Section(load_yaml_text("name: '1e3'\n", "x.yaml"), "x.yaml").string("name") == "1e3"


def test_dump_yaml_round_trips_through_the_reader() -> None:
    from fieldnav.core.config import dump_yaml

    data = {"site": "1e3", "host": "2E5", "n": 1e9, "tiny": 1e-300, "port": "/dev/ttyUSB0",
            "versions": {"numpy": "2.1.0"}, "list": [1, "1e9", 2.5]}
    assert load_yaml_text(dump_yaml(data), "x.yaml") == data
    assert list(yaml.safe_load(dump_yaml(data))) == list(data)  # still plain YAML, order kept


# ------------------------------------------------------------------------ duplicate keys

DUPLICATES = [
    ("name: x\nrows: 7\nrows: 8\n", "rows appears twice in one mapping, at lines 2 and 3"),
    ("grid:\n  rows: 7\n  cols: 7\n  rows: 8\n", "grid.rows appears twice in one mapping, at lines 2 and 4"),
    ("grid:\n  rows: 7\n  'rows': 8\n", "grid.rows appears twice in one mapping, at lines 2 and 3"),
    ("grid: {rows: 7, rows: 8}\n", "grid.rows appears twice in one mapping, at line 1, columns 8 and 17"),
    ("l:\n  - {a: 1}\n  - {b: 1, b: 2}\n", "l[1].b appears twice in one mapping, at line 3"),
    ("m:\n  1: a\n  1.0: b\n", "m.1.0 appears twice in one mapping, at lines 2 and 3"),
]


@pytest.mark.parametrize(("text", "said"), DUPLICATES)
def test_a_key_given_twice_is_refused_naming_file_line_and_key(
        tmp_path: Path, text: str, said: str) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(FieldnavError) as err:
        load_yaml_mapping(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {said}")
    assert msg.endswith("(only one can hold: remove the other)") and "\n" not in msg


def test_a_duplicate_in_the_shipped_site_is_caught_by_load_site(tmp_path: Path) -> None:
    path = tmp_path / "site.yaml"
    text = SITE.read_text().replace("sim: ", f"sim: {SITES}/")
    path.write_text(text.replace("  tau: 25", "  tau: 25\n  tau: 50", 1))
    with pytest.raises(FieldnavError, match=r"learning\.tau appears twice in one mapping, at lines"):
        load_site(path)


def test_merge_keys_may_be_overridden() -> None:
    data = load_yaml_text("base: &b {x: 1, y: 2}\nd:\n  <<: *b\n  x: 3\n", "x.yaml")
    assert data["d"] == {"x": 3, "y": 2}
