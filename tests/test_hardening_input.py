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
