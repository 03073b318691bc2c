import zipfile
from pathlib import Path

import numpy as np
import pytest

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid
from fieldnav.core.weights import Weights, check_matches_grid, load_weights, save_weights


def _weights() -> Weights:
    g = Grid.create(4, 5, 3.0, 15.0, (33.6, -117.8), exclude=[(1, 1)])
    w = Weights.uniform(g, ("current", "obstacle"), site="demo")
    w.values[:] = 1 + np.random.default_rng(0).random(w.values.shape) * 4
    w.provenance = {"trial": 3, "parameters": {"learning.rate": 0.5}}
    return w


def test_round_trip_is_exact_and_self_contained(tmp_path: Path) -> None:
    w = _weights()
    digest = save_weights(w, tmp_path / "a.weights.npz")
    assert len(digest) == 64
    r = load_weights(tmp_path / "a.weights.npz")
    np.testing.assert_array_equal(r.values, w.values)
    assert r.maps == w.maps and r.site == "demo"
    assert r.grid.same_layout(w.grid)
    np.testing.assert_array_equal(r.grid.xy, w.grid.xy)
    assert r.provenance["trial"] == 3
    assert r.content_hash() == w.content_hash()
    assert [p.name for p in tmp_path.iterdir()] == ["a.weights.npz"]  # no temporary left


def test_truncated_and_corrupt_files_are_clear_errors(tmp_path: Path) -> None:
    path = tmp_path / "a.weights.npz"
    save_weights(_weights(), path)
    data = path.read_bytes()
    for cut in (0, 10, len(data) // 2, len(data) - 5):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(FieldnavError, match=str(bad.name)):
            load_weights(bad)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(FieldnavError, match=r"not an \.npz archive"):  # not numpy's pickle advice
        load_weights(text)


def test_tampered_values_are_detected(tmp_path: Path) -> None:
    w = _weights()
    path = tmp_path / "a.npz"
    save_weights(w, path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["values"][0, 0] += 1.0
    np.savez(tmp_path / "b.npz", **arrays)
    with pytest.raises(FieldnavError, match="recorded hash"):
        load_weights(tmp_path / "b.npz")


def test_foreign_npz_and_grid_mismatch(tmp_path: Path) -> None:
    np.savez(tmp_path / "other.npz", x=np.arange(3))
    with pytest.raises(FieldnavError, match="not a fieldnav weights file"):
        load_weights(tmp_path / "other.npz")
    with pytest.raises(FieldnavError, match="no such weights file"):
        load_weights(tmp_path / "missing.npz")
    w = _weights()
    with pytest.raises(FieldnavError, match="does not match"):
        check_matches_grid(w, Grid.create(4, 5, 3.0), "w.npz", "site.yaml")
    assert zipfile.is_zipfile(tmp_path / "other.npz")


def test_incoming_means_by_hand() -> None:
    g = Grid.create(1, 3, 1.0, exclude=[(0, 2)])  # cells 0 and 1: edges 0->1 and 1->0
    w = Weights.uniform(g, ("current",))
    w.values[0, g.edge_id(0, 1)] = 3.0
    w.values[0, g.edge_id(1, 0)] = 5.0
    means = w.incoming_means("current")
    assert means[0] == 5.0 and means[1] == 3.0 and np.isnan(means[2])
