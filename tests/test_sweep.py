"""`fieldnav sweep`: grid expansion, the interval over seeds, and a tiny sweep on a 2-worker
Dask LocalCluster whose points must equal the same `explore` run by hand, resume where a crash
left them, and fail one at a time."""

from __future__ import annotations

import contextlib
import io
import json
import logging
import shutil
import threading
import time
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import binom

from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import load_site
from fieldnav.core.weights import load_weights as load_weights_file
from fieldnav.sweep.aggregate import aggregate, csv_text, markdown, median_interval
from fieldnav.sweep.engine import _check_sweep_file
from fieldnav.sweep.spec import Point, build_spec, file_digest, parse_seeds, parse_set, set_label

from .conftest import SITES, run_cli

AP = SITES / "aldrich-park.yaml"


# ---------------------------------------------------------------------- the grid
def test_seeds_and_sets_parse() -> None:
    assert parse_seeds("1-5") == [1, 2, 3, 4, 5]
    assert parse_seeds("7,1,2,2") == [1, 2, 7]
    assert parse_seeds("1-3,10") == [1, 2, 3, 10]
    for bad in ("5-1", "a", "1,,2", "-3"):
        with pytest.raises(FieldnavError, match="--seeds"):
            parse_seeds(bad)
    # a range that would fill the memory is refused before it is expanded, naming its source
    with pytest.raises(FieldnavError, match=r"^s\.yaml: seeds: range '1-100000000' holds "
                                            r"100,000,000 seeds, more than a sweep takes"):
        parse_seeds("1-100000000", "s.yaml: seeds")
    with pytest.raises(FieldnavError, match="more than 100,000 seeds"):
        parse_seeds("0-60000,100000-160000")
    assert len(parse_seeds("1-100000")) == 100_000
    assert parse_set("learning.tau=10,25,50") == ("learning.tau", [10, 25, 50])
    assert parse_set("costs.maps=[current],[current, obstacle]") == (
        "costs.maps", [["current"], ["current", "obstacle"]])
    assert parse_set("learning.eligibility=target,source") == (
        "learning.eligibility", ["target", "source"])
    for bad in ("learning.tau", "=1,2", "learning.tau=", "learning.tau=[1,"):
        with pytest.raises(FieldnavError, match="--set"):
            parse_set(bad)
    # a flag is read with the bounds of a config file: an alias bomb is refused, not expanded
    bomb = "&a [1,1,1,1,1,1,1,1,1]" + "".join(
        f", &{b} [{', '.join([f'*{a}'] * 9)}]" for a, b in zip("abcdef", "bcdefg", strict=True))
    with pytest.raises(FieldnavError, match=r"--set learning.tau .*expands to more than"):
        parse_set(f"learning.tau={bomb}")


def test_grid_expands_sites_sets_and_seeds_with_stable_names() -> None:
    spec = build_spec([AP, SITES / "university-hills.yaml"], "1-3", 4,
                      ["learning.tau=10,50", "learning.rate=0.3,0.5"])
    points = spec.points()
    assert len(points) == 2 * 4 * 3
    assert len({p.relpath for p in points}) == len(points)
    assert points[0].relpath == Path("points/aldrich-park/learning.rate=0.3,learning.tau=10/seed-1")
    site = spec.site_for(points[0])
    assert site.params.learning.tau == 10 and site.params.learning.rate == 0.3
    assert spec.sites["aldrich-park"].params.learning.tau == 25  # the loaded site is untouched
    # names depend on the definition only, and odd characters are replaced but kept unique
    assert set_label({"learning.tau": 10}) == set_label({"learning.tau": 10})
    a = set_label({"costs.maps": ["current"]})
    b = set_label({"costs.maps": ["obstacle"]})
    assert a != b and "/" not in a and " " not in a and "[" not in a


def test_spec_file_and_bad_parameters(tmp_path: Path) -> None:
    spec_file = tmp_path / "tau.yaml"
    spec_file.write_text(f"sites: [{AP}]\nseeds: 1-2\ntrials: 7\nset:\n  learning.tau: [10, 50]\n")
    spec = build_spec([spec_file], None, None, [])
    assert (spec.seeds, spec.trials, spec.sets) == ([1, 2], 7, {"learning.tau": [10, 50]})
    spec = build_spec([spec_file], "4", 3, ["learning.tau=30"])  # flags win
    assert (spec.seeds, spec.trials, spec.sets) == ([4], 3, {"learning.tau": [30]})
    with pytest.raises(FieldnavError, match=r"unknown parameter 'learning\.taux'"):
        build_spec([AP], "1", 2, ["learning.taux=1,2"])
    with pytest.raises(FieldnavError, match=r"learning\.tau must be in \(1, "):
        build_spec([AP], "1", 2, ["learning.tau=10,0.5"])
    with pytest.raises(FieldnavError, match="listed twice"):
        build_spec([AP], "1", 2, ["learning.tau=10,10"])
    # 10 and 10.0 are one point; null is no value; a key twice let the last one win
    with pytest.raises(FieldnavError, match="listed twice"):
        build_spec([AP], "1", 2, ["learning.tau=10,10.0"])
    with pytest.raises(FieldnavError, match=r"learning\.tau needs a value, got null"):
        build_spec([AP], "1", 2, ["learning.tau=null"])
    with pytest.raises(FieldnavError, match=r"--set learning\.tau is given twice"):
        build_spec([AP], "1", 2, ["learning.tau=10,25", "learning.tau=50"])
    spec_file.write_text(f"sites: [{AP}]\nset:\n  learning.tau: [10, 10.0]\n")
    with pytest.raises(FieldnavError, match="listed twice"):
        build_spec([spec_file], None, None, [])
    spec_file.write_text(f"sites: [{AP}]\ntrials: 0\n")  # the file's field, not --trials
    with pytest.raises(FieldnavError, match=r"tau\.yaml: trials must be at least 1, got 0"):
        build_spec([spec_file], None, None, [])
    bad = tmp_path / "bad.yaml"
    bad.write_text("sites: [x.yaml]\nseed: 3\n")
    with pytest.raises(FieldnavError, match="unknown field 'seed'"):
        build_spec([bad], None, None, [])
    # the file's set is named as the file's, not as an --set nobody gave
    for text, message in (
            (f"sites: [{AP}]\nset: {{learning.taux: [1, 2]}}\n",
             f"{bad}: set (learning.taux=1): unknown parameter 'learning.taux'"),
            (f"sites: [{AP}]\nset: {{learning.tau: []}}\n", f"{bad}: set learning.tau: no values"),
            ("sites: []\n", f"{bad}: sites is empty; list at least one site file"),
            # an empty list ran seed 1 without a word; a repeat was merged, where set refuses
            (f"sites: [{AP}]\nseeds: []\n", f"{bad}: seeds is empty; list at least one seed"),
            (f"sites: [{AP}]\nseeds: [1, 1]\n", f"{bad}: seeds lists 1 twice")):
        bad.write_text(text)
        with pytest.raises(FieldnavError) as err:
            build_spec([bad], None, None, [])
        assert str(err.value).startswith(message), err.value
    with pytest.raises(FieldnavError, match=r"^--set \(learning\.taux=1\): unknown parameter"):
        build_spec([AP], None, None, ["learning.taux=1"])


def test_cli_bad_input_is_one_sentence(tmp_path: Path) -> None:
    for args, culprit in ((["--seeds", "5-1"], "runs backwards"),
                          (["--set", "learning.taux=1,2"], "learning.taux"),
                          (["--workers", "0"], "--workers")):
        r = run_cli("sweep", str(AP), "--out", str(tmp_path / "s"), *args)
        assert r.returncode == 2, r.stderr
        assert culprit in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "s").exists()  # nothing written before the grid is valid


def test_a_sweep_that_never_ran_leaves_no_record(tmp_path: Path) -> None:
    """A wrong --scheduler left sweep.json behind, and an edited site was then refused as
    'changed since swept' although nothing had been swept."""
    out = tmp_path / "swx"
    r = run_cli("sweep", str(AP), "--trials", "1", "--scheduler", "tcp://127.0.0.1:abc",
                "--out", str(out))
    assert r.returncode != 0 and "cannot connect" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # a directory the user made stays, with its files
    r = run_cli("sweep", str(AP), "--trials", "1", "--scheduler", "tcp://127.0.0.1:abc",
                "--out", str(out))
    assert r.returncode != 0 and sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_edited_site_refuses_to_resume(tmp_path: Path) -> None:
    spec = build_spec([AP], "1", 2, [])
    _check_sweep_file(spec, tmp_path, spec.points())
    spec.site_digests["aldrich-park"] = "0" * 64
    with pytest.raises(FieldnavError, match="changed since"):
        _check_sweep_file(spec, tmp_path, spec.points())


def test_the_digest_covers_the_world_file_beside_a_site_too(tmp_path: Path) -> None:
    """A site without sim: simulates NAME.sim.yaml beside it; editing that world changed no
    digest, so a sweep directory took points of two worlds (the message says 'or sim file')."""
    site = tmp_path / "park.yaml"
    site.write_text(AP.read_text().replace("sim: aldrich-park.sim.yaml", ""))
    world = tmp_path / "park.sim.yaml"
    world.write_text((AP.parent / "aldrich-park.sim.yaml").read_text())
    before = build_spec([site], "1", 2, []).site_digests
    world.write_text(world.read_text() + "\n# edited\n")
    assert build_spec([site], "1", 2, []).site_digests != before
    inline = tmp_path / "inline.yaml"  # a site and its named world: as before this change
    inline.write_text(AP.read_text().replace("sim: aldrich-park.sim.yaml",
                                             f"sim: {AP.parent / 'aldrich-park.sim.yaml'}"))
    assert build_spec([inline], "1", 2, []).site_digests == {
        "aldrich-park": file_digest(inline, AP.parent / "aldrich-park.sim.yaml")}


# ---------------------------------------------------------------------- across seeds
def test_median_interval_is_the_order_statistic_interval() -> None:
    s = median_interval([5.0, 1.0, 3.0, 2.0, 4.0])
    assert (s["median"], s["lo"], s["hi"]) == (3.0, 1.0, 5.0)  # below 6 seeds: the range
    assert s["coverage"] == pytest.approx(1 - 2 * 0.5 ** 5)
    for n in (6, 10, 20, 50):
        x = list(np.random.default_rng(n).normal(size=n))
        s = median_interval(x)
        k = sorted(x).index(s["lo"]) + 1
        assert sorted(x)[n - k] == s["hi"]
        cov = 1 - 2 * binom.cdf(k - 1, n, 0.5)
        assert cov >= 0.95 and s["coverage"] == pytest.approx(cov)
        assert 1 - 2 * binom.cdf(k, n, 0.5) < 0.95  # the narrowest such pair
    assert median_interval([float("nan"), None])["n"] == 0  # type: ignore[list-item]


def _fake_result(cost: tuple[float, float], p: float, curve: list[float]) -> dict[str, Any]:
    summary = {"pairs": 10, "learned": {"cost": [cost[0] - 1, cost[0], cost[0] + 1], "length": [5, 6, 6]},
               "naive": {"cost": [cost[1] - 1, cost[1], cost[1] + 1], "length": [5, 6, 6]},
               "ks_p": {"cost": p, "length": 1.0}}
    return {"status": "done", "ended_early": 0,
            "analysis": {"min_separation": 4, "maps": {"current": summary}},
            "curve": [{"trial": i + 1, "cost": {"current": c}} for i, c in enumerate(curve)]}


def test_aggregate_counts_significant_seeds_and_builds_curves(tmp_path: Path) -> None:
    points = [Point("aldrich-park", (("learning.tau", 10),), s, 2) for s in (1, 2, 3, 4)]
    fakes = [_fake_result((5.0, 7.0), 1e-5, [3.0, 2.0]), _fake_result((6.0, 7.0), 1e-2, [4.0, 1.0]),
             _fake_result((8.0, 7.0), 1e-9, [5.0, 3.0])]  # seed 4 never finished
    for pt, fake in zip(points, fakes, strict=False):
        d = tmp_path / pt.relpath
        d.mkdir(parents=True)
        (d / "result.json").write_text(json.dumps(fake))
    summary = aggregate(points, tmp_path)
    assert summary["completed"] == 3
    (g,) = summary["groups"]
    assert g["seeds"] == [1, 2, 3] and g["missing_seeds"] == [4]
    c = g["maps"]["current"]
    assert c["significant_seeds"] == 1  # seed 2 not significant, seed 3 learned costlier
    assert c["learned"]["cost"][1]["median"] == 6.0 and c["naive"]["cost"][1]["median"] == 7.0
    assert g["curves"]["current"]["median"] == [4.0, 2.0]
    assert "| Current Cost | 5.00 [4.00, 7.00] | 6.00 [5.00, 8.00]" in markdown(summary)
    assert "3 seeds (1, 2, 3), interval coverage 75.0%, 2 trials each" in markdown(summary)
    assert "in 1 of 3 seeds" in markdown(summary)
    assert "aldrich-park,learning.tau=10,current,ks_p_cost,,3,1e-05" in csv_text(summary)
    # one seed and one trial read as English ("1 seeds" did not)
    (tmp_path / "one").mkdir()
    one = Point("aldrich-park", (("learning.tau", 10),), 1, 1)
    (tmp_path / "one" / one.relpath).mkdir(parents=True)
    (tmp_path / "one" / one.relpath / "result.json").write_text(json.dumps(fakes[0]))
    text = markdown(aggregate([one], tmp_path / "one"))
    assert "\n1 seed (1), " in text and ", 1 trial each." in text
    assert text.endswith("in 1 of 1 seed\n")


def test_damaged_sweep_records_are_one_sentence_and_a_damaged_result_runs_again(
        tmp_path: Path) -> None:
    """A sweep.json of the wrong shape was an AttributeError traceback; a result.json reduced
    to {"status": "done"} (or with a bad curve) a KeyError in the tables."""
    spec = build_spec([AP], "1", 2, [])
    for text in ("[]", "null", '{"sites": {"aldrich-park": "x"}}', '{"points": 5}'):
        out = tmp_path / f"s{len(text)}"
        out.mkdir()
        (out / "sweep.json").write_text(text)
        with pytest.raises(FieldnavError, match="is not a fieldnav sweep record"):
            _check_sweep_file(spec, out, spec.points())
    from fieldnav.sweep.point import read_result

    points = [Point("aldrich-park", (("learning.tau", 10),), s, 2) for s in (1, 2, 3)]
    good = _fake_result((5.0, 7.0), 1e-5, [3.0, 2.0])
    bad_curve = {**good, "curve": [{"cost": {"current": "x"}}]}
    for pt, result in zip(points, (good, {"status": "done"}, bad_curve), strict=True):
        d = tmp_path / "agg" / pt.relpath
        d.mkdir(parents=True)
        (d / "result.json").write_text(json.dumps(result))
    assert [read_result(tmp_path / "agg" / pt.relpath) is not None for pt in points] == \
        [True, False, False]  # the engine runs the two damaged points again
    (g,) = aggregate(points, tmp_path / "agg")["groups"]
    assert g["seeds"] == [1] and g["missing_seeds"] == [2, 3]


# ---------------------------------------------------------------------- a real sweep
def _contents(path: Path) -> dict[str, bytes]:
    """A checkpoint's arrays, byte for byte; the provenance without what names the session
    (its directory name is a timestamp, and the parent's file hash covers that name)."""
    with zipfile.ZipFile(path) as z:
        out = {n: z.read(n) for n in z.namelist() if n != "provenance.npy"}
        prov = json.loads(str(np.load(io.BytesIO(z.read("provenance.npy")))))
    for k in ("session", "parent_sha256"):
        prov.pop(k)
    out["provenance"] = json.dumps(prov, sort_keys=True).encode()
    return out


def test_tiny_sweep_on_two_workers_equals_explore_by_hand(tmp_path: Path) -> None:
    from fieldnav.sim.harness import SimRig
    from fieldnav.trial.explore import explore

    # tau = 10 by hand: a copy of the site file with the value edited, not the sweep's --set code
    hand = tmp_path / "hand-sites"
    hand.mkdir()
    shutil.copy(SITES / "aldrich-park.sim.yaml", hand)
    text = AP.read_text()
    assert "  tau: 25 " in text
    (hand / "aldrich-park.yaml").write_text(text.replace("  tau: 25 ", "  tau: 10 "))
    site10, site25 = load_site(hand / "aldrich-park.yaml"), load_site(AP)
    assert site10.params.learning.tau == 10

    def by_hand(site: Any, trials: int, runs: Path) -> Path:
        return explore(site, lambda s: SimRig(site, s), trials, 3, runs, sim=True).session

    out = tmp_path / "sweep"
    p10 = out / "points/aldrich-park/learning.tau=10/seed-3"
    p25 = out / "points/aldrich-park/learning.tau=25/seed-3"
    # a crash of the tau=10 point after its first trial, and a tau=25 point that cannot write
    by_hand(site10, 1, p10 / "runs")
    p25.mkdir(parents=True)
    (p25 / "runs").write_text("in the way\n")
    args = ("sweep", str(AP), "--seeds", "3", "--trials", "2", "--set", "learning.tau=10,25",
            "--workers", "2", "--out", str(out), "--json")
    r = run_cli(*args, timeout=600)
    assert r.returncode == 1, r.stderr
    first = json.loads(r.stdout)
    assert (first["points"], first["completed"], first["failed"]) == (2, 1, 1)
    assert "learning.tau=25/seed-3" in r.stderr and "runs" in r.stderr
    assert "Traceback" not in r.stderr
    error = json.loads((p25 / "error.json").read_text())
    assert error["status"] == "failed" and "runs" in error["error"]
    res10 = json.loads((p10 / "result.json").read_text())
    assert res10["resumed"] and res10["completed"] + res10["ended_early"] == 2
    assert {res10["cpu"]} <= {0, 1}

    # run it again: the finished point is skipped, the failed one runs
    (p25 / "runs").unlink()
    stamp = (p10 / "result.json").stat().st_mtime_ns
    r = run_cli(*args, timeout=600)
    assert r.returncode == 0, r.stderr
    second = json.loads(r.stdout)
    assert (second["completed"], second["failed"]) == (2, 0)
    assert (p10 / "result.json").stat().st_mtime_ns == stamp
    assert not (p25 / "error.json").exists()

    # each point's checkpoints are those of the same explore run by hand
    for site, pd in ((site10, p10), (site25, p25)):
        mine = by_hand(site, 2, tmp_path / f"hand-{site.params.learning.tau:g}")
        (theirs,) = (pd / "runs/aldrich-park").iterdir()
        for n in (1, 2):
            a = _contents(mine / f"trial-{n:04d}.weights.npz")
            b = _contents(theirs / f"trial-{n:04d}.weights.npz")
            differ = sorted(k for k in a if a[k] != b.get(k))
            if "provenance" in differ:  # name the fields, to tell a model change from a race
                pa, pb = json.loads(a["provenance"]), json.loads(b["provenance"])
                differ += [f"provenance.{k}" for k in pa if pa[k] != pb.get(k)]
            assert not differ, f"{pd} trial {n}: {differ}"

    res25 = json.loads((p25 / "result.json").read_text())
    assert len(res25["curve"]) == 2 and all(c["segments"] >= 1 for c in res25["curve"])

    summary = json.loads(Path(second["summary"]).read_text())
    assert [g["label"] for g in summary["groups"]] == ["learning.tau=10", "learning.tau=25"]
    assert all(g["seeds"] == [3] for g in summary["groups"])
    assert (out / "summary.md").read_text().count("| Naive-Current Cost |") == 2
    assert (out / "figures/aldrich-park-curves.png").stat().st_size > 1000


def test_trial_costs_indexed_read_equals_the_log_reader(sim_session: Path, tmp_path: Path) -> None:
    from fieldnav.log import read_trial_log
    from fieldnav.sweep.point import trial_costs

    curve = trial_costs(sim_session, 3)
    assert [c["trial"] for c in curve] == [1, 2, 3]
    for c in curve:
        log = read_trial_log(sim_session / f"trial-{c['trial']:04d}.mcap")
        segs = [m.message for m in log.messages(topics=["/trial/segment_cost"])]
        assert c["segments"] == len(segs) >= 1
        for name in ("current", "obstacle"):
            assert c["cost"][name] == sum(s["costs"][name] for s in segs)
    # a log without its summary (cut off at the end) falls back to the salvaging reader
    copy = tmp_path / "s"
    copy.mkdir()
    data = (sim_session / "trial-0001.mcap").read_bytes()
    (copy / "trial-0001.mcap").write_bytes(data[: len(data) * 9 // 10])
    (short,) = trial_costs(copy, 3)
    assert short["segments"] <= curve[0]["segments"] and short["cost_map"] == curve[0]["cost_map"]


def test_changed_trials_refuse_to_reuse_a_point(tmp_path: Path) -> None:
    from fieldnav.sweep.engine import _check_point_dir

    (pt,) = build_spec([AP], "1", 2, []).points()
    d = tmp_path / pt.relpath
    d.mkdir(parents=True)
    (d / "point.json").write_text(json.dumps({**pt.definition(), "trials": 3}))
    with pytest.raises(FieldnavError, match="was run with 3 trials, not 2"):
        _check_point_dir(tmp_path, pt)
    (d / "point.json").write_text(json.dumps(pt.definition()))
    _check_point_dir(tmp_path, pt)


_RELEASE = threading.Event()


def _blocked_task() -> None:
    """A task that holds its worker thread until the test lets it go (pickled by name)."""
    _RELEASE.wait(60)


def test_running_counts_at_most_one_point_per_worker_thread() -> None:
    from distributed import Client, LocalCluster

    from fieldnav.sweep.engine import _running

    _RELEASE.clear()
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,  # in-process comms
                      dashboard_address="127.0.0.1:0") as cluster, Client(cluster) as client:
        futs = {client.submit(_blocked_task, pure=False): None for _ in range(3)}
        for _ in range(100):  # until the scheduler has handed the worker its share
            if sum(len(t) for t in client.processing().values()) >= 1:
                break
            time.sleep(0.1)
        assert sum(len(t) for t in client.processing().values()) >= 1
        assert _running(client, futs) == 1  # one worker thread: one runs, whatever is queued
        _RELEASE.set()
        client.gather(list(futs))
        assert _running(client, futs) == 0


# ---------------------------------------------------------------------- a retrain sweep
def test_retrain_sweep_on_two_workers_equals_retrain_by_hand(sim_session: Path,
                                                             tmp_path: Path) -> None:
    """Two sessions x two values of tau on a 2-worker LocalCluster through the CLI: each point's
    weights are those of the uncached `retrain` of that session; a second run skips them all; a
    session whose logs changed since is retrained again; a point that cannot write fails alone."""
    from fieldnav.trial.replay import retrain

    a, b = tmp_path / "a" / sim_session.name, tmp_path / "b" / "other-session"
    shutil.copytree(sim_session, a)
    shutil.copytree(sim_session, b)
    out = tmp_path / "rs"
    args = ("retrain", str(a), str(b), "--set", "learning.tau=10,50", "--set",
            "costs.current.scale=9", "--workers", "2", "--out", str(out), "--json")
    blocked = out / "points/aldrich-park/other-session/costs.current.scale=9,learning.tau=50"
    blocked.mkdir(parents=True)
    (blocked / "point.json").mkdir()  # the point cannot write its definition
    r = run_cli(*args, timeout=600)
    assert r.returncode == 1, r.stderr
    first = json.loads(r.stdout)
    assert (first["points"], first["completed"], first["failed"]) == (4, 3, 1)
    assert "other-session/costs.current.scale=9,learning.tau=50" in r.stderr
    assert "Traceback" not in r.stderr
    (blocked / "point.json").rmdir()
    r = run_cli(*args, timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["completed"] == 4
    for session in (a, b):
        for tau in (10, 50):
            ov = {"costs.current.scale": 9, "learning.tau": tau}
            pd = out / "points/aldrich-park" / session.name / set_label(ov)
            want = retrain(session, ov, cache=False).weights
            got = load_weights_file(pd / "weights.npz")
            assert got.maps == want.maps
            np.testing.assert_array_equal(got.values, want.values)
            res = json.loads((pd / "result.json").read_text())
            assert res["trials"] == 3 and res["changed"] == ov
            assert set(res["analysis"]["maps"]) == {"current", "obstacle"}
    summary = json.loads(Path(json.loads(r.stdout)["summary"]).read_text())
    assert summary["completed"] == 4 and len(summary["rows"]) == 4
    # piped, as in a log file: plain lines, in English, never a bar or a line broken in a path
    text = run_cli(*args[:-1], timeout=600)
    assert text.returncode == 0, text.stderr
    lines = text.stderr.splitlines()
    assert lines[0] == f"retrain sweep: 2 sessions x 2 parameter sets = 4 retrains into {out}"
    assert "points: 4/4 ended (done 4, failed 0, running 0)" in lines, text.stderr
    assert any(ln.startswith("4 of 4 retrains finished (4 from an earlier run), 0 failed")
               for ln in lines), text.stderr
    assert "━" not in text.stderr and "\x1b" not in text.stderr
    # again: nothing to do; then one session's log changes and only its points run again
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("result.json")}
    r = run_cli(*args, timeout=600)
    assert r.returncode == 0 and {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # (its last trial taken away: a log put in another trial's place is refused by retrain)
    (b / "trial-0003.mcap").unlink()
    (b / "trial-0003.weights.npz").unlink()
    r = run_cli(*args, timeout=600)
    assert r.returncode == 0, r.stderr
    rerun = {p for p in stamps if p.stat().st_mtime_ns != stamps[p]}
    assert rerun == {p for p in stamps if "other-session" in str(p)} and len(rerun) == 2
    ov = {"costs.current.scale": 9, "learning.tau": 10}
    np.testing.assert_array_equal(
        load_weights_file(out / "points/aldrich-park/other-session" / set_label(ov) /
                          "weights.npz").values, retrain(b, ov, cache=False).weights.values)
    # a narrower command into the same --out: the summary is its own, and the points it did
    # not ask for (still on disk, matched by the weights glob) are said, not left silent
    fewer = ("retrain", str(a), "--set", "learning.tau=10,50", "--set", "costs.current.scale=9",
             "--workers", "1", "--out", str(out))
    r = run_cli(*fewer, "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["earlier_points"] == 2
    r = run_cli(*fewer, timeout=600)
    assert (f"note: {out} also holds 2 points of earlier commands that this one did not ask "
            f"for: they are not in this summary, and retrain.json lists every point the "
            f"directory has held") in r.stderr, r.stderr


def _listening(port: int) -> list[str]:
    """The local addresses (hex, as /proc/net/tcp* spells them) listening on ``port``."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError), open(table) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                address, hex_port = local.rsplit(":", 1)
                if state == "0A" and int(hex_port, 16) == port:
                    found.append(address)
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads /proc/net/tcp")
def test_the_local_clusters_dashboard_listens_on_loopback_only(tmp_path: Path) -> None:
    """The dashboard's address was ':8787', which Dask binds on every interface (0.0.0.0):
    a sweep on a laptop in a park served its dashboard to the park's network."""
    from urllib.parse import urlparse

    from fieldnav.sweep.engine import Progress, run_tasks

    seen: list[tuple[str | None, list[str]]] = []

    def on_dashboard(link: str | None) -> None:
        port = urlparse(link).port if link else None
        seen.append((link, _listening(port) if port else []))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # 8787 taken: Dask takes another port
        run_tasks([], tmp_path, 1, None, Progress(), lambda _p: None, on_dashboard)
    ((link, addresses),) = seen
    if link is None:
        pytest.skip("no dashboard (bokeh is missing)")
    assert urlparse(link).hostname == "127.0.0.1"
    assert addresses and set(addresses) == {"0100007F"}, addresses  # 127.0.0.1, nothing else


def test_a_local_clusters_workers_are_quiet_when_it_closes(tmp_path: Path) -> None:
    """A heartbeat in flight as the scheduler closed made a worker log a CommClosedError with a
    whole traceback (Dask's ERROR level), on the user's terminal after every point had been
    reported. Each worker, when it closes, says what level its Dask loggers had by then."""
    from fieldnav.sweep.engine import Progress, Task, run_tasks

    seen = tmp_path / "levels"
    seen.mkdir()

    def probe(where: str) -> dict[str, Any]:
        import logging
        import os

        from distributed import get_worker

        class Teardown:
            def teardown(self, worker: Any) -> None:
                level = logging.getLogger("distributed").getEffectiveLevel()
                (Path(where) / str(os.getpid())).write_text(str(level))

        get_worker().plugins["fieldnav-test-teardown"] = Teardown()
        return {"status": "done"}

    (tmp_path / "p").mkdir()
    task = Task(Path("p"), {}, probe, (str(seen),))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # 8787 taken: Dask takes another port
        run_tasks([task], tmp_path, 1, None, Progress(), lambda _p: None, None)
    levels = [int(f.read_text()) for f in seen.iterdir()]
    assert levels == [logging.CRITICAL]


def test_a_sweep_stopped_by_sigterm_says_so_and_the_same_command_goes_on(tmp_path: Path) -> None:
    """SIGTERM (`timeout`, a batch system's end of time) ended a sweep with 143 and not a
    word: no count of what finished, no way on; a Dask ERROR line could follow it."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "sw"
    args = ["sweep", str(AP), "--seeds", "1-2", "--trials", "1", "--workers", "1",
            "--no-figures", "--out", str(out)]
    env = dict(os.environ, COLUMNS="120", NO_COLOR="1")
    proc = subprocess.Popen([sys.executable, "-m", "fieldnav", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    lines = []
    for line in proc.stderr:  # piped: one line each time a point ends
        lines.append(line)
        if line.startswith("points: 1/2 ended"):
            proc.send_signal(signal.SIGTERM)  # the second point is running
            break
    rest = proc.stderr.read()
    assert proc.wait(timeout=120) == 143, "".join(lines) + rest
    assert ("stopped by SIGTERM: 1 of 2 points finished, 0 failed; run the same command again "
            "to go on") in rest, rest
    assert "ERROR" not in rest and "Traceback" not in rest and "leaked" not in rest, rest
    r = run_cli(*args, "--json", timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["completed"] == 2
