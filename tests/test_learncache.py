"""Retrain's cache of what learning needs (issue 16, item 3): on a real simulated session, a
retrain from the cache -- cold, warm, with a learning change, with a cost change, from raw
bytes -- gives the weights of the uncached retrain array for array; a changed log or a damaged
cache file is never trusted."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fieldnav.core.errors import FieldnavError
from fieldnav.core.weights import load_weights
from fieldnav.trial.learncache import CACHE_DIR
from fieldnav.trial.replay import RetrainResult, retrain

from .conftest import run_cli


def _copy(sim_session: Path, tmp_path: Path) -> Path:
    """The session, copied without any cache (the shared session may have one from another
    test's retrain; each test here starts cold and writes its cache into its own copy)."""
    copy = tmp_path / sim_session.name
    shutil.copytree(sim_session, copy, ignore=shutil.ignore_patterns(".cache"))
    return copy


def _same(a: RetrainResult, b: RetrainResult) -> None:
    assert a.trials == b.trials and a.weights.maps == b.weights.maps
    np.testing.assert_array_equal(a.weights.values, b.weights.values)
    assert a.weights.values.tobytes() == b.weights.values.tobytes()  # -0.0 and NaN too
    assert a.weights.provenance == b.weights.provenance


CHANGES: list[dict[str, Any]] = [
    {},
    {"learning.tau": 5, "learning.rate": 0.3},  # learning only
    {"learning.eligibility": "source", "learning.initial_weight": 2.0},
    {"costs.current.scale": 12},  # costs, the scans' flags kept
    {"costs.obstacle.min_consecutive": 2, "costs.obstacle.max_range": 3.0,
     "costs.maps": ["current", "obstacle", "roughness"]},  # costs, every scan looked at again
    {"learning.learn_failed": False},  # learning, but it decides what is observed
]


def test_cached_retrain_equals_the_logs_cold_warm_and_changed(sim_session: Path,
                                                              tmp_path: Path) -> None:
    s = _copy(sim_session, tmp_path)
    final = load_weights(s / "trial-0003.weights.npz")
    cold = retrain(s, {})
    assert cold.cache["observations"] == "built" and cold.cache["samples_built"] == 3
    np.testing.assert_array_equal(cold.weights.values, final.values)
    assert (s / CACHE_DIR / "index.json").is_file()
    for ov in CHANGES:
        plain = retrain(s, ov, cache=False)
        first = retrain(s, ov)
        again = retrain(s, ov)
        _same(plain, first)
        _same(plain, again)
        assert again.cache["observations"] == "hit" and again.cache["hashed"] == 0
        costs_changed = any(k.startswith("costs.") for k in ov) or "learning.learn_failed" in ov
        # a learning-only change needs nothing but the observations already cached
        assert first.cache["observations"] == ("built" if costs_changed else "hit"), ov
        if costs_changed:  # from the cached samples, not from the logs
            assert first.cache["samples_hit"] == 3 and first.cache["samples_built"] == 0
    assert not np.array_equal(retrain(s, CHANGES[1]).weights.values, final.values)


def test_from_raw_has_its_own_cache_and_equals_its_uncached_retrain(sim_session: Path,
                                                                    tmp_path: Path) -> None:
    s = _copy(sim_session, tmp_path)
    retrain(s, {})  # the logged samples' cache must not serve the raw bytes' retrain
    for ov in ({}, {"costs.current.scale": 9}):
        plain = retrain(s, ov, from_raw=True, cache=False)
        cold = retrain(s, ov, from_raw=True)
        warm = retrain(s, ov, from_raw=True)
        _same(plain, cold)
        _same(plain, warm)
    assert cold.cache["samples_hit"] == 3 and warm.cache["observations"] == "hit"
    sources = {p.name.split(".")[1] for p in (s / CACHE_DIR / "samples").iterdir()}
    assert sources == {"logged", next(x for x in sources if x.startswith("raw-"))}


def test_the_worker_pool_builds_the_same_cache(eight_trial_session: Path,
                                               tmp_path: Path) -> None:
    s = _copy(eight_trial_session, tmp_path)
    ov = {"learning.tau": 10, "costs.current.scale": 7}
    plain = retrain(s, ov, cache=False, workers=1)
    pooled = retrain(s, ov, workers=2)  # 8 logs to read: read in worker processes
    assert pooled.cache["samples_built"] == 8 and pooled.cache["samples_hit"] == 0
    _same(plain, pooled)
    _same(plain, retrain(s, ov, workers=2))
    _same(retrain(s, {}, cache=False, workers=1), retrain(s, {}, workers=2))  # from samples


def test_a_changed_log_is_hashed_again_and_its_cache_not_trusted(sim_session: Path,
                                                                 tmp_path: Path) -> None:
    s = _copy(sim_session, tmp_path)
    retrain(s, {})
    samples_dir = s / CACHE_DIR / "samples"
    before = {p.name for p in samples_dir.iterdir()}
    # the same bytes written again (a copy back): hashed again, still a hit
    log = s / "trial-0002.mcap"
    data = log.read_bytes()
    log.unlink()
    log.write_bytes(data)
    same = retrain(s, {})
    assert same.cache["hashed"] == 1 and same.cache["observations"] == "hit"
    # trial 2's log swapped for trial 3's: another content, so another key, and then not
    # trial 2's own log: refused, as without the cache (it had been learnt as trial 2)
    shutil.copy(s / "trial-0003.mcap", log)
    for cache in (False, True):
        with pytest.raises(FieldnavError, match="its log says it is trial 3, not trial 2"):
            retrain(s, {"learning.tau": 7}, cache=cache)
    log.write_bytes(data)
    # one flipped bit: the log reads differently or not at all, exactly as without the cache
    original = (s / "trial-0001.mcap").read_bytes()
    raw = bytearray(original)
    raw[len(raw) // 2] ^= 0x10
    (s / "trial-0001.mcap").write_bytes(bytes(raw))
    outcomes = []
    for cache in (False, True):
        try:
            outcomes.append(retrain(s, {}, cache=cache))
        except FieldnavError as exc:
            outcomes.append(str(exc))  # type: ignore[arg-type]
    if isinstance(outcomes[0], str):
        assert outcomes[0] == outcomes[1]
    else:
        _same(outcomes[0], outcomes[1])  # type: ignore[arg-type]
    # the samples of logs no longer in the session are dropped (trial 3's, its files gone)
    (s / "trial-0001.mcap").write_bytes(original)
    (s / "trial-0003.mcap").unlink()
    (s / "trial-0003.weights.npz").unlink()
    assert retrain(s, {}).trials == 2
    after = {p.name for p in samples_dir.iterdir()}
    assert after < before and len(after) == 2


def test_a_damaged_cache_file_is_rebuilt_never_trusted(sim_session: Path, tmp_path: Path) -> None:
    s = _copy(sim_session, tmp_path)
    want = retrain(s, {"costs.current.scale": 11}, cache=False)
    retrain(s, {"costs.current.scale": 11})
    root = s / CACHE_DIR
    (obs,) = (root / "observations").iterdir()
    samples = sorted((root / "samples").iterdir())
    obs.write_bytes(obs.read_bytes()[: obs.stat().st_size // 2])  # truncated
    damaged = bytearray(samples[0].read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF  # one flipped byte inside the compressed ranges
    samples[0].write_bytes(bytes(damaged))
    samples[1].write_bytes(b"")
    (root / "index.json").write_text("{not json")
    got = retrain(s, {"costs.current.scale": 11})
    _same(want, got)
    assert got.cache["observations"] == "built" and got.cache["samples_built"] == 2
    assert got.cache["hashed"] == 3
    # a well-formed file made for another log is refused by its recorded key
    a, b = sorted((root / "samples").iterdir())[:2]
    shutil.copy(a, b)
    (obs2,) = (root / "observations").iterdir()
    obs2.unlink()
    got = retrain(s, {"costs.current.scale": 11})
    _same(want, got)
    assert got.cache["samples_built"] == 1


def test_cli_retrain_output_is_unchanged_and_no_cache_writes_none(sim_session: Path,
                                                                   tmp_path: Path) -> None:
    s = _copy(sim_session, tmp_path)
    out = tmp_path / "w.npz"
    r = run_cli("retrain", str(s), "--no-cache", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"trials": 3, "weights": str(out), "changed": {}, "notes": []}
    assert not (s / ".cache").exists()
    cached = tmp_path / "c.npz"
    for again in ([], ["--force"]):  # the second from the cache, over the first's file
        r = run_cli("retrain", str(s), "--set", "learning.tau=10", "--out", str(cached), *again)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == f"retrained 3 trials with learning.tau=10: wrote {cached}"
    assert (s / CACHE_DIR / "index.json").is_file()
    r = run_cli("retrain", str(s), "--set", "learning.tau=10", "--no-cache", "--out", str(out),
                "--force")
    assert r.returncode == 0, r.stderr
    np.testing.assert_array_equal(load_weights(out).values, load_weights(cached).values)


@pytest.mark.parametrize("args, culprit", [
    (["--set", "learning.tau=10,25"], "needs --out DIR"),
    (["--set", "learning.tau=10,10", "--out", "{tmp}/g"], "listed twice"),
    (["--set", "learning.speed=1,2", "--out", "{tmp}/g"], "cannot be changed by retrain"),
    (["--set", "learning.tau=10,0.5", "--out", "{tmp}/g"], "learning.tau must be in"),
    (["--set", "costs.maps=[current],[wifi]", "--out", "{tmp}/g"], "'wifi'"),
    (["--set", "learning.tau=10,25", "--from-raw", "--out", "{tmp}/g"], "--from-raw is for one"),
    (["--set", "learning.tau=10,25", "--force", "--out", "{tmp}/g"], "--force is for one"),
])
def test_retrain_sweep_bad_input_is_one_sentence(sim_session: Path, tmp_path: Path,
                                                 args: list[str], culprit: str) -> None:
    r = run_cli("retrain", str(sim_session), *[a.format(tmp=tmp_path) for a in args])
    assert r.returncode == 2, r.stderr
    assert culprit in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "g").exists()  # nothing written before the grid is valid
