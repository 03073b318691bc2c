"""Malformed ``.npz`` checkpoints (issue 12): one clear sentence naming file and member, never a
traceback, whatever a member is replaced by."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import fieldnav.core.weights as weights_mod
from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid
from fieldnav.core.weights import Weights, load_weights, save_weights
from tests.conftest import run_cli


def _saved(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    g = Grid.create(4, 5, 3.0, 15.0, (33.6, -117.8), exclude=[(1, 1)])
    w = Weights.uniform(g, ("current", "obstacle"), site="demo")
    path = tmp_path / "good.weights.npz"
    save_weights(w, path)
    with np.load(path) as z:
        return path, {k: z[k] for k in z.files}


def _write(path: Path, arrays: dict[str, Any]) -> Path:
    np.savez(path, **arrays)
    return path


def test_two_by_two_datum(tmp_path: Path) -> None:
    _, arrays = _saved(tmp_path)
    arrays["grid_datum"] = np.zeros((2, 2))
    bad = _write(tmp_path / "bad.npz", arrays)
    with pytest.raises(FieldnavError, match=r"bad\.npz: member 'grid_datum' must be a float "
                                            r"shape \(2\), it is a float64 array of shape \(2, 2\)"):
        load_weights(bad)


def test_member_without_npy_suffix(tmp_path: Path) -> None:
    good, _ = _saved(tmp_path)
    bad = tmp_path / "bad.npz"
    buf = io.BytesIO()
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            name = "values" if info.filename == "values.npy" else info.filename
            dst.writestr(name, data)
    bad.write_bytes(buf.getvalue())
    with pytest.raises(FieldnavError, match=r"member 'values' is not a \.npy array"):
        load_weights(bad)


def test_float32_values_says_the_dtype(tmp_path: Path) -> None:
    _, arrays = _saved(tmp_path)
    arrays["values"] = arrays["values"].astype(np.float32)
    bad = _write(tmp_path / "bad.npz", arrays)
    with pytest.raises(FieldnavError) as err:
        load_weights(bad)
    msg = str(err.value)
    assert "float32" in msg and "float64" in msg


def test_huge_declared_grid_is_refused_before_allocating(tmp_path: Path) -> None:
    _, arrays = _saved(tmp_path)
    arrays["grid_shape"] = np.array([100_000, 100_000])
    bad = _write(tmp_path / "bad.npz", arrays)
    with pytest.raises(FieldnavError, match="100000 x 100000 cells is outside"):
        load_weights(bad)


def test_zip_bomb_is_refused_by_its_declared_size(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    good, _ = _saved(tmp_path)
    bad = tmp_path / "bomb.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info, src.read(info))
        dst.writestr("pad.npy", bytes(1 << 22))  # 4 MiB of zeros: a few kB deflated
    monkeypatch.setattr(weights_mod, "MAX_UNPACKED_BYTES", 1 << 21)  # the bound, scaled down
    with pytest.raises(FieldnavError, match="would unpack to"):
        load_weights(bad)
    load_weights(good)  # well under the bound


REPLACEMENTS: list[Any] = [
    np.zeros((2, 2)), np.zeros(0), np.array(1.5), np.array("text"), np.array([1, 2, 3]),
    np.array([True, False]), np.zeros((3, 3, 3), dtype=np.float32), np.array([-5, -5]),
    np.array([np.nan, np.inf]), np.array(["a", "a"]), np.array(b"bytes"),
    np.array([[1, 2], [3, 4]], dtype=np.int8), np.array([4096 * 4096, 1]),
]
MEMBERS = ["format", "site", "grid_shape", "grid_spacing_m", "grid_rotation_deg", "grid_datum",
           "grid_active", "grid_xy", "grid_surveyed", "edge_src", "edge_dst", "maps", "values",
           "provenance"]


@pytest.mark.parametrize("member", MEMBERS)
def test_any_member_replaced_by_anything_is_one_sentence(tmp_path: Path, member: str) -> None:
    _, arrays = _saved(tmp_path)
    for i, repl in enumerate(REPLACEMENTS):
        bad = _write(tmp_path / f"bad{i}.npz", arrays | {member: repl})
        try:
            load_weights(bad)
        except FieldnavError as exc:
            assert str(exc).startswith(str(bad)), str(exc)
            assert "\n" not in str(exc)
        # a replacement that happens to be valid (e.g. a site name) is allowed to load


def test_object_array_is_never_unpickled(tmp_path: Path) -> None:
    _, arrays = _saved(tmp_path)
    arrays["maps"] = np.array([{"a": 1}], dtype=object)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)  # allow_pickle on save is the default
    with pytest.raises(FieldnavError, match="corrupt or truncated"):
        load_weights(bad)


def test_plan_with_a_malformed_checkpoint_is_one_sentence(tmp_path: Path) -> None:
    _, arrays = _saved(tmp_path)
    arrays["grid_datum"] = np.zeros((2, 2))
    bad = _write(tmp_path / "bad.npz", arrays)
    r = run_cli("plan", str(bad), "--from", "0,0", "--to", "1,1")
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "grid_datum" in r.stderr


# ---- what the .npy headers claim, and what the weights can be (the audit's crafted inputs)

def _forge_header(path: Path, arrays: dict[str, Any], member: str, shape: tuple[int, ...]) -> Path:
    """An .npz whose ``member`` has an .npy header claiming ``shape`` over its real data."""
    with zipfile.ZipFile(path, "w") as zf:
        for name, arr in arrays.items():
            b = io.BytesIO()
            np.save(b, arr)
            data = b.getvalue()
            if name == member:
                hlen = int.from_bytes(data[8:10], "little")
                header = f"{{'descr': '{arr.dtype.str}', 'fortran_order': False, 'shape': {shape}, }}"
                header = header.ljust(hlen - 1) + "\n"
                assert len(header) == hlen
                data = data[:10] + header.encode("latin1") + data[10 + hlen:]
            zf.writestr(name + ".npy", data)
    return path


@pytest.mark.parametrize(("member", "shape"), [("values", (2, 10**14)), ("grid_xy", (10**9, 2))])
def test_a_header_claiming_a_huge_shape_is_refused_before_allocating(
        tmp_path: Path, member: str, shape: tuple[int, ...]) -> None:
    """The header's shape asks numpy for 1.6 PB (16 GB): it was a MemoryError traceback (or an
    EOF message not naming the member); the member's real size is checked first."""
    _, arrays = _saved(tmp_path)
    bad = _forge_header(tmp_path / "hdr.weights.npz", arrays, member, shape)
    with pytest.raises(FieldnavError, match=rf"hdr\.weights\.npz: member '{member}' claims a "
                                            rf"float64 array of shape \({shape[0]}, {shape[1]}\)"):
        load_weights(bad)


@pytest.mark.parametrize(("factor", "message"), [
    (-1.0, r"member 'values' holds a weight of -1 on map 'current', edge \(0, 0\) -> \(0, 1\), "
           r"and a weight \(a cost\) is never negative"),
    (0.0, r"member 'values' has every weight of map 'current' at 0"),
    (1e9, r"member 'values' holds a weight of 1e\+09 on map 'current', edge \(0, 0\) -> "
          r"\(0, 1\), above 1048575, the largest spike delay the planner handles"),
    (1e15, r"member 'values' holds a weight of 1e\+15"),
    (2**20, r"member 'values' holds a weight of 1\.04858e\+06"),
], ids=["negative", "zero", "1e9", "1e15", "max+1"])
def test_weights_no_cost_map_holds_are_refused_naming_file_and_member(
        tmp_path: Path, factor: float, message: str) -> None:
    """Negative weights planned a route costing -6, all-zero ones were accepted, 1e9 ran the
    planner out of memory and 1e15 was refused only by the planner, without naming the file."""
    _, arrays = _saved(tmp_path)
    bad = _write(tmp_path / "bad.weights.npz", arrays | {"values": arrays["values"] * factor})
    with pytest.raises(FieldnavError, match=r"bad\.weights\.npz: " + message):
        load_weights(bad)


def test_weights_the_model_produces_still_load(tmp_path: Path) -> None:
    """The bounds are the model's: a current below 0.1 A costs below 1 (real sessions hold
    0.6), one edge can learn a cost of 0 (learning.rate 1), and MAX_WEIGHT itself is a delay
    the planner handles."""
    w = load_weights(_saved(tmp_path)[0])
    w.values[0, :3] = [0.6, 0.0, 2**20 - 1]  # 2**20 - 1: MAX_WEIGHT
    save_weights(w, tmp_path / "model.weights.npz")
    np.testing.assert_array_equal(load_weights(tmp_path / "model.weights.npz").values, w.values)


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, 1e300, -2e7])
def test_non_finite_or_far_cell_positions_are_refused(tmp_path: Path, bad_value: float) -> None:
    """A NaN position crashed analyze's figure (matplotlib: axis limits cannot be NaN); one
    at 1e300 m loaded, and plan and analyze printed a numpy warning over garbage lengths."""
    _, arrays = _saved(tmp_path)
    xy = arrays["grid_xy"].copy()
    xy[7, 1] = bad_value
    bad = _write(tmp_path / "xy.weights.npz", arrays | {"grid_xy": xy})
    with pytest.raises(FieldnavError, match=r"xy\.weights\.npz: member 'grid_xy' holds a "
                                            r"position .* for cell \(1, 2\) that is not finite "
                                            r"or lies over 10,000 km from the datum"):
        load_weights(bad)


def test_a_grid_of_one_cell_or_without_edges_is_refused(tmp_path: Path) -> None:
    """A 1 x 1 grid loaded, and `analyze` ended in a traceback (a reduction of no edges);
    site files and site-init refuse a single waypoint already."""
    _, arrays = _saved(tmp_path)
    one = {"grid_shape": np.array([1, 1]), "grid_active": np.array([True]),
           "grid_xy": np.zeros((1, 2)), "edge_src": np.zeros(0, np.int64),
           "edge_dst": np.zeros(0, np.int64), "values": np.zeros((2, 0))}
    arrays.pop("grid_surveyed", None)
    bad = _write(tmp_path / "one.weights.npz", arrays | one)
    r = run_cli("analyze", str(bad), "--json")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert " ".join(r.stderr.split()) == (
        f"error: {bad}: its grid has 1 active cell; a weight set needs at least two")
    apart = Grid.create(1, 3, 3.0, 0.0, (33.6, -117.8), exclude=[(0, 1)])  # two, not neighbours
    w = Weights.uniform(apart, ("current",))
    save_weights(w, tmp_path / "apart.weights.npz")
    with pytest.raises(FieldnavError, match=r"apart\.weights\.npz: no two of its grid's active "
                                            r"cells are neighbours"):
        load_weights(tmp_path / "apart.weights.npz")


@pytest.mark.parametrize("command", [("plan", "--from", "0,0", "--to", "3,4"), ("analyze",)])
def test_plan_and_analyze_with_oversized_weights_are_one_sentence(
        tmp_path: Path, command: tuple[str, ...]) -> None:
    _, arrays = _saved(tmp_path)
    bad = _write(tmp_path / "big.weights.npz", arrays | {"values": arrays["values"] * 1e15})
    r = run_cli(command[0], str(bad), *command[1:])
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert f"{bad}: member 'values' holds a weight of 1e+15" in " ".join(r.stderr.split())
