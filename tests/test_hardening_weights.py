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
