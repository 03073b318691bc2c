"""Retrain's cache of what learning needs, per session, so each trial log is read once.

Two levels, under ``SESSION/.cache/retrain/``:

- ``samples/<log sha256>.<source>.npz``, one per trial log: the samples in the reduced form the
  meters use (:class:`~fieldnav.trial.observe.ReducedSamples`), the start cell, the logged spike
  times and goal time, and the segment boundaries.  A retrain that changes ``costs.*``
  recomputes every segment's costs from these, not from the MCAP.
- ``observations/<logs>-<costs>.npz``, one per set of logs and cost parameters: every trial's
  observation (reached cells, each map's cost per segment) and wave.  ``learning.learn_failed``
  is part of its key (it decides whether a timed-out segment is learnt); the other
  ``learning.*`` are not, so a retrain that changes only those is the E-Prop loop over this one
  file.

Keys are contents, never names: the SHA-256 of each log (``index.json`` remembers it with the
log's size, mtime, ctime and inode, so an unchanged log is not hashed again; ctime cannot be set
back by hand, so a log rewritten in place is hashed anew), the source of the samples (``logged``
messages, or ``raw`` bytes decoded again with the session's recorded devices: its own key) and
a digest of the code that reads and measures, so an edited meter cannot meet a stale cache.  A
file that does not load, or whose recorded key is not the expected one, is rebuilt from the log,
never trusted; a log that cannot be read fails exactly as it does without the cache.  A session
directory that cannot be written just goes uncached.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import fieldnav
from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_bytes, atomic_write_text
from fieldnav.core.params import ObstacleCostParams, Parameters
from fieldnav.core.planner import NOT_FIRED, eligibility_at
from fieldnav.trial.costs import imu_value, motor_value
from fieldnav.trial.observe import ReducedSamples, Samples, TrialObservation
from fieldnav.trial.replay import (
    Chain,
    Segment,
    TrialData,
    check_learnt_log,
    open_chain,
    read_completed_trial,
    session_raw_tools,
    trial_samples,
)

FORMAT = 1
CACHE_DIR = Path(".cache") / "retrain"
_CODE = ("trial/replay.py", "trial/observe.py", "trial/costs.py", "trial/learncache.py",
         "trial/record.py", "log/reader.py", "log/timebase.py")


@lru_cache(maxsize=1)
def code_digest() -> str:
    """The code that turns a log into costs: a cache made by other code is not this one's."""
    h = hashlib.sha256(fieldnav.__version__.encode())
    base = Path(fieldnav.__file__).parent
    for rel in _CODE:
        h.update(rel.encode() + b"\0" + (base / rel).read_bytes())
    return h.hexdigest()[:16]


def file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _canonical(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"))


# ------------------------------------------------------------------------ one trial's record
@dataclass
class TrialRecord:
    """What retrain needs from one trial log."""

    start: tuple[int, int]
    trial: int  # as its log says: a swapped log is refused (replay.check_learnt_log)
    weights_hash: str  # of its start weights, as logged
    spike_times: NDArray[np.int64]  # NOT_FIRED where a neuron did not fire
    goal_time: int
    seg_cells: NDArray[np.int64]  # (segments, 2)
    seg_t0: NDArray[np.float64]
    seg_t1: NDArray[np.float64]
    seg_failed: NDArray[np.bool_]
    samples: ReducedSamples

    def observe(self, chain: Chain, params: Parameters) -> TrialObservation:
        """The trial's observation, through the same chain as the uncached retrain."""
        g = chain.grid
        obs = TrialObservation(g.index(*self.start), params.costs.maps)
        for k in range(self.seg_t0.size):
            cell = (int(self.seg_cells[k, 0]), int(self.seg_cells[k, 1]))
            seg = Segment(k, cell, float(self.seg_t0[k]), float(self.seg_t1[k]), {}, {},
                          bool(self.seg_failed[k]))
            seg.observe(obs, g, self.samples, params)
        return obs


def reduce_samples(samples: Samples) -> ReducedSamples:
    """Samples in the form the meters keep them (see :class:`ReducedSamples`)."""
    motors = sorted(samples.motors, key=lambda m: m.t)
    imu = sorted(samples.imu, key=lambda s: s.t)
    scans = sorted(samples.scans, key=lambda s: s.t)
    angle_sets: dict[bytes, int] = {}
    angles: list[NDArray[np.float64]] = []
    index: list[int] = []
    ranges: list[NDArray[np.float64]] = []
    for s in scans:
        a = np.asarray(s.angles_rad, dtype=np.float64)  # as obstacle_in_scan converts them
        key = a.tobytes() + repr(a.shape).encode()
        if key not in angle_sets:
            angle_sets[key] = len(angles)
            angles.append(a)
        index.append(angle_sets[key])
        ranges.append(np.asarray(s.ranges_m, dtype=np.float64).ravel())
    offsets = np.zeros(len(scans) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([r.size for r in ranges])
    return ReducedSamples(
        np.array([m.t for m in motors], dtype=np.float64),
        np.array([motor_value(m) for m in motors], dtype=np.float64),
        np.array([s.t for s in imu], dtype=np.float64),
        np.array([imu_value(s) for s in imu], dtype=np.float64),
        np.array([s.t for s in scans], dtype=np.float64),
        offsets,
        np.concatenate(ranges) if ranges else np.zeros(0, dtype=np.float64),
        angles,
        np.array(index, dtype=np.int64),
    )


def make_record(td: TrialData, samples: Samples) -> TrialRecord:
    assert td.start is not None and td.wave_msg is not None
    spikes = np.asarray([NOT_FIRED if v is None else v for v in td.wave_msg["spike_times"]],
                        dtype=np.int64)
    segs = td.segments
    return TrialRecord(
        (int(td.start.start[0]), int(td.start.start[1])), int(td.start.trial),
        str(td.start.weights_hash), spikes, int(td.wave_msg["goal_time"]),
        np.array([s.cell for s in segs], dtype=np.int64).reshape(-1, 2),
        np.array([s.t_start for s in segs], dtype=np.float64),
        np.array([s.t_end for s in segs], dtype=np.float64),
        np.array([s.failed for s in segs], dtype=np.bool_),
        reduce_samples(samples))


def _encode_ranges(r: NDArray[np.float64]) -> NDArray[Any]:
    """Millimetres in 16 bits when that gives back every range bit for bit, else float64."""
    if r.size and bool(np.all(np.isfinite(r))):
        mm = np.rint(r * 1000.0)
        if mm.min() >= 0.0 and mm.max() <= 65535.0:
            small = mm.astype(np.uint16)
            if np.array_equal(_decode_ranges(small).view(np.uint64), r.view(np.uint64)):
                return small
    return r


def _decode_ranges(r: NDArray[Any]) -> NDArray[np.float64]:
    if r.dtype == np.uint16:
        return r.astype(np.float64) / 1000.0
    return np.asarray(r, dtype=np.float64)


def _record_arrays(rec: TrialRecord, meta: dict[str, Any]) -> dict[str, NDArray[Any]]:
    s = rec.samples
    out: dict[str, NDArray[Any]] = {
        "meta": np.array(_canonical(meta)),
        "start": np.array(rec.start, dtype=np.int64), "trial": np.array(rec.trial),
        "weights_hash": np.array(rec.weights_hash), "spike_times": rec.spike_times,
        "goal_time": np.array(rec.goal_time, dtype=np.int64), "seg_cells": rec.seg_cells,
        "seg_t0": rec.seg_t0, "seg_t1": rec.seg_t1, "seg_failed": rec.seg_failed,
        "motor_t": s.motor_t, "motor_v": s.motor_v, "imu_t": s.imu_t, "imu_z": s.imu_z,
        "scan_t": s.scan_t, "scan_offsets": s.scan_offsets,
        "scan_ranges": _encode_ranges(s.scan_ranges), "scan_angle_index": s.scan_angle_index,
        "angle_sizes": np.array([a.size for a in s.scan_angles], dtype=np.int64),
        "angles": (np.concatenate(s.scan_angles) if s.scan_angles
                   else np.zeros(0, dtype=np.float64)),
    }
    # the flags the build computed (for its obstacle parameters): a retrain that changes other
    # cost parameters need not look at a scan again
    for p, flags in s.flags.items():
        out["flag_params"] = np.array(_canonical(dataclasses.asdict(p)))
        out["flags"] = flags
        break
    return out


def _record_from_arrays(z: Any) -> TrialRecord:
    """Rebuild a record, checking that its arrays fit together (a damaged file is refused)."""
    offsets = np.asarray(z["scan_offsets"], dtype=np.int64)
    ranges = _decode_ranges(z["scan_ranges"])
    sizes = np.asarray(z["angle_sizes"], dtype=np.int64)
    flat = np.asarray(z["angles"], dtype=np.float64)
    bounds = np.concatenate(([0], np.cumsum(sizes)))
    angles = [flat[bounds[k]:bounds[k + 1]] for k in range(sizes.size)]
    scan_t = np.asarray(z["scan_t"], dtype=np.float64)
    index = np.asarray(z["scan_angle_index"], dtype=np.int64)
    cells = np.asarray(z["seg_cells"], dtype=np.int64)
    t0, t1 = np.asarray(z["seg_t0"]), np.asarray(z["seg_t1"])
    failed = np.asarray(z["seg_failed"], dtype=np.bool_)
    motor_t, motor_v = np.asarray(z["motor_t"]), np.asarray(z["motor_v"])
    imu_t, imu_z = np.asarray(z["imu_t"]), np.asarray(z["imu_z"])
    if (offsets.size != scan_t.size + 1 or offsets[0] != 0 or offsets[-1] != ranges.size
            or np.any(np.diff(offsets) < 0) or bounds[-1] != flat.size
            or index.size != scan_t.size or (index.size and (index.min() < 0
                                                             or index.max() >= sizes.size))
            or cells.shape != (t0.size, 2) or t1.size != t0.size or failed.size != t0.size
            or motor_t.size != motor_v.size or imu_t.size != imu_z.size):
        raise ValueError("the arrays of the cached record do not fit together")
    samples = ReducedSamples(motor_t, motor_v, imu_t, imu_z, scan_t, offsets, ranges, angles,
                             index)
    if "flag_params" in z:
        p = ObstacleCostParams(**json.loads(str(z["flag_params"])))
        flags = np.asarray(z["flags"], dtype=np.int8)
        if flags.size != scan_t.size:
            raise ValueError("the cached obstacle flags do not fit the scans")
        samples.flags[p] = flags.copy()
    start = np.asarray(z["start"], dtype=np.int64)
    return TrialRecord((int(start[0]), int(start[1])), int(z["trial"]), str(z["weights_hash"]),
                       np.asarray(z["spike_times"], dtype=np.int64), int(z["goal_time"]), cells,
                       t0.astype(np.float64), t1.astype(np.float64), failed, samples)


def _save_npz(path: Path, arrays: dict[str, NDArray[Any]]) -> None:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    atomic_write_bytes(path, buf.getvalue())


def _load_npz(path: Path, meta: dict[str, Any]) -> dict[str, NDArray[Any]] | None:
    """A cache file's arrays if it exists, loads whole (zip CRCs checked) and was written for
    ``meta``; None otherwise (the caller rebuilds it)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        return None
    except Exception:  # truncated, damaged, not a zip: rebuilt, never trusted
        return None
    try:
        if json.loads(str(arrays["meta"])) != meta:
            return None
    except (KeyError, ValueError):
        return None
    return arrays


# ------------------------------------------------------------------------ the session's cache
@dataclass(frozen=True)
class CacheSpot:
    """Where one session's cache lives and what its samples are made from (picklable, for the
    workers that build it)."""

    root: Path
    source: str  # "logged", or "raw-<digest of the recorded devices>"
    writable: bool = True

    def samples_path(self, sha: str) -> Path:
        return self.root / "samples" / f"{sha}.{self.source}.npz"

    def samples_meta(self, sha: str) -> dict[str, Any]:
        return {"format": FORMAT, "code": code_digest(), "source": self.source, "log_sha256": sha}

    def has_samples(self, sha: str) -> bool:
        """A samples file for this log, made by this code (its arrays are checked on load)."""
        try:
            with np.load(self.samples_path(sha), allow_pickle=False) as z:
                return bool(json.loads(str(z["meta"])) == self.samples_meta(sha))
        except Exception:  # absent, damaged, foreign: not cached
            return False


@dataclass
class CacheUse:
    """What a retrain took from the cache (for results and the benchmark, not its output)."""

    observations: str = "none"  # "hit", "built" or "none" (uncached)
    logs: str = ""  # digest of the logs learnt from (see :func:`logs_key`)
    samples_hit: int = 0
    samples_built: int = 0
    hashed: int = 0  # logs hashed (new or changed since the index saw them)

    def as_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _source(chain: Chain, from_raw: bool) -> str:
    if not from_raw:
        return "logged"
    meta = chain.session.meta
    recorded = {"devices": meta.get("devices"), "datum": meta.get("datum"),
                "heading_offset_deg": meta.get("heading_offset_deg")}
    return "raw-" + hashlib.sha256(_canonical(recorded).encode()).hexdigest()[:16]


@dataclass
class LearnCache:
    chain: Chain
    from_raw: bool
    use: CacheUse = field(default_factory=CacheUse)

    def __post_init__(self) -> None:
        root = self.chain.session.path / CACHE_DIR
        self.spot = CacheSpot(root, _source(self.chain, self.from_raw))
        self._index = self._read_index()
        self._dirty = False

    # -------------------------------------------------------------- log hashes
    def _read_index(self) -> dict[str, Any]:
        try:
            data = json.loads((self.spot.root / "index.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        logs = data.get("logs") if isinstance(data, dict) and data.get("format") == FORMAT else None
        return logs if isinstance(logs, dict) else {}

    def digest(self, path: Path) -> str:
        """The log's SHA-256, hashed again only if its size, mtime, ctime or inode changed."""
        st = path.stat()
        sig = [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]
        entry = self._index.get(path.name)
        if (isinstance(entry, dict) and entry.get("stat") == sig
                and isinstance(entry.get("sha256"), str) and len(entry["sha256"]) == 64):
            return str(entry["sha256"])
        sha = file_sha256(path)
        self.use.hashed += 1
        self._index[path.name] = {"stat": sig, "sha256": sha}
        self._dirty = True
        return sha

    def _write(self, write: Any) -> None:
        """Write a cache file; a directory that cannot be written leaves the session uncached."""
        if not self.spot.writable:
            return
        try:
            write()
        except FieldnavError:
            self.spot = dataclasses.replace(self.spot, writable=False)

    # -------------------------------------------------------------- observations
    def observations(self, params: Parameters, jobs: list[tuple[int, Path]],
                     workers: int | None = None, starts: Mapping[int, str | None] | None = None,
                     ) -> list[tuple[TrialObservation, NDArray[np.float64]]]:
        """Each trial's observation and eligibility under ``params``, from the cache where it
        can, from the logs (filling the cache) where it cannot; ``starts``: the content hash
        each trial's start weights must have (:func:`check_learnt_log`)."""
        shas = [self.digest(p) for _, p in jobs]
        logs_digest = logs_key([n for n, _ in jobs], shas)
        self.use.logs = logs_digest
        g = self.chain.grid
        meta = {"format": FORMAT, "code": code_digest(), "source": self.spot.source,
                "logs": [[n, s] for (n, _), s in zip(jobs, shas, strict=True)],
                "grid": [g.rows, g.cols], "costs": _plain(dataclasses.asdict(params.costs)),
                "learn_failed": bool(params.learning.learn_failed)}
        cost_key = hashlib.sha256(_canonical(meta).encode()).hexdigest()[:16]
        path = self.spot.root / "observations" / f"{logs_digest}-{cost_key}.npz"
        arrays = _load_npz(path, meta)
        found = _observations_from_arrays(arrays, params, len(jobs)) if arrays is not None else None
        if found is not None:
            self.use.observations = "hit"
            self.flush_index()
            return found
        self.use.observations = "built"
        work = [_Job(self.chain, params, n, p, s, self.spot, self.from_raw,
                     (starts or {}).get(n)) for (n, p), s in zip(jobs, shas, strict=True)]
        # logs to read go to worker processes (0.5 s each), cached samples are loaded here
        # (10-30 ms each: less than starting a pool)
        count = workers if workers is not None else min(os.cpu_count() or 1, 4)
        to_read = [k for k, j in enumerate(work) if not j.spot.has_samples(j.sha)]
        results: dict[int, tuple[TrialObservation, NDArray[np.int64], int, bool]] = {}
        if count > 1 and len(to_read) >= 8:
            from fieldnav.core.procs import worker_pool

            with worker_pool(count) as pool:  # its workers die with this process
                for k, res in zip(to_read, pool.map(_run_job, [work[k] for k in to_read],
                                                    chunksize=4), strict=True):
                    results[k] = res
        done = [results[k] if k in results else _run_job(j) for k, j in enumerate(work)]
        for _, _, _, hit in done:
            if hit:
                self.use.samples_hit += 1
            else:
                self.use.samples_built += 1
        self._write(lambda: _save_npz(path, _observation_arrays(done, meta)))
        self.flush_index()
        self._prune(set(shas), logs_digest)
        tau = params.learning.tau
        return [(obs, eligibility_at(spikes, goal, tau)) for obs, spikes, goal, _ in done]

    def flush_index(self) -> None:
        if not self._dirty:
            return
        present = {p.name for p in self.chain.session.path.iterdir()}
        logs = {k: v for k, v in self._index.items() if k in present}
        self._write(lambda: atomic_write_text(
            self.spot.root / "index.json", _canonical({"format": FORMAT, "logs": logs}) + "\n"))
        self._dirty = False

    def _prune(self, shas: set[str], logs_key: str) -> None:
        """Drop what no current log keys: samples of changed or removed logs, observations of
        another set of logs (the session changed since)."""
        if not self.spot.writable:
            return
        for p in _files(self.spot.root / "samples"):
            sha, _, rest = p.name.partition(".")
            if rest == f"{self.spot.source}.npz" and sha not in shas:
                p.unlink(missing_ok=True)
        for p in _files(self.spot.root / "observations"):
            if p.name.endswith(".npz") and not p.name.startswith(logs_key + "-"):
                p.unlink(missing_ok=True)


def logs_key(numbers: list[int], shas: list[str]) -> str:
    """One digest of the trial logs a retrain learns from (their numbers and contents)."""
    pairs = [[n, s] for n, s in zip(numbers, shas, strict=True)]
    return hashlib.sha256(_canonical(pairs).encode()).hexdigest()[:16]


def _files(directory: Path) -> list[Path]:
    try:
        return [p for p in directory.iterdir() if p.is_file()]
    except OSError:
        return []


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return repr(v)
    return v


@dataclass(frozen=True)
class _Job:
    chain: Chain
    params: Parameters
    n: int
    path: Path
    sha: str
    spot: CacheSpot
    from_raw: bool
    start_hash: str | None = None  # checkpoint n - 1's content hash (None: unchecked)


def _run_job(job: _Job) -> tuple[TrialObservation, NDArray[np.int64], int, bool]:
    """One trial: its record from the cache (or from its log, then cached), then its
    observation under the job's parameters.  Returns whether the record was a cache hit."""
    meta = job.spot.samples_meta(job.sha)
    target = job.spot.samples_path(job.sha)
    arrays = _load_npz(target, meta)
    rec: TrialRecord | None = None
    if arrays is not None:
        try:
            rec = _record_from_arrays(arrays)
        except (KeyError, ValueError, TypeError, IndexError):
            rec = None
    hit = rec is not None
    if rec is None:
        td = read_completed_trial(job.path, job.n, keep_raw=job.from_raw)  # as uncached
        raw = session_raw_tools(job.chain) if job.from_raw else None
        rec = make_record(td, trial_samples(td, raw))
    check_learnt_log(job.chain, job.n, job.path, rec.trial, rec.weights_hash, job.start_hash)
    obs = rec.observe(job.chain, job.params)
    if not hit and job.spot.writable:
        # a session directory that cannot be written: uncached, not failed
        with contextlib.suppress(FieldnavError):
            _save_npz(target, _record_arrays(rec, meta))
    return obs, rec.spike_times, rec.goal_time, hit


def _observation_arrays(done: list[tuple[TrialObservation, NDArray[np.int64], int, bool]],
                        meta: dict[str, Any]) -> dict[str, NDArray[Any]]:
    maps = list(done[0][0].maps) if done else []
    reached = [np.asarray(o.reached, dtype=np.int64) for o, _, _, _ in done]
    observed = [np.array([[np.nan if v is None else v for v in o.observed[m]] for m in maps],
                         dtype=np.float64).reshape(len(maps), -1) for o, _, _, _ in done]
    spikes = [s for _, s, _, _ in done]
    return {
        "meta": np.array(_canonical(meta)),
        "reached": np.concatenate(reached) if reached else np.zeros(0, dtype=np.int64),
        "reached_sizes": np.array([r.size for r in reached], dtype=np.int64),
        "observed": (np.concatenate(observed, axis=1) if observed
                     else np.zeros((len(maps), 0), dtype=np.float64)),
        "observed_sizes": np.array([o.shape[1] for o in observed], dtype=np.int64),
        "spikes": np.concatenate(spikes) if spikes else np.zeros(0, dtype=np.int64),
        "spike_sizes": np.array([s.size for s in spikes], dtype=np.int64),
        "goal_times": np.array([g for _, _, g, _ in done], dtype=np.int64),
    }


def _observations_from_arrays(arrays: dict[str, NDArray[Any]], params: Parameters,
                              trials: int) -> list[tuple[TrialObservation, NDArray[np.float64]]] | None:
    """The cached observations, or None if the file's arrays do not fit together."""
    try:
        maps = list(params.costs.maps)
        reached, r_sizes = arrays["reached"], arrays["reached_sizes"]
        observed, o_sizes = arrays["observed"], arrays["observed_sizes"]
        spikes, s_sizes = arrays["spikes"], arrays["spike_sizes"]
        goals = arrays["goal_times"]
        if not (r_sizes.size == o_sizes.size == s_sizes.size == goals.size == trials
                and int(r_sizes.sum()) == reached.size and int(s_sizes.sum()) == spikes.size
                and observed.shape == (len(maps), int(o_sizes.sum()))
                and np.array_equal(r_sizes, o_sizes + 1)):
            return None
    except (KeyError, ValueError, AttributeError):
        return None
    tau = params.learning.tau
    out = []
    r0 = o0 = s0 = 0
    for k in range(trials):
        r1, o1, s1 = r0 + int(r_sizes[k]), o0 + int(o_sizes[k]), s0 + int(s_sizes[k])
        cells = reached[r0:r1].tolist()
        seen = {m: [None if v != v else v for v in observed[i, o0:o1].tolist()]
                for i, m in enumerate(maps)}
        obs = TrialObservation.restore(cells[0], maps, cells, seen)
        out.append((obs, eligibility_at(spikes[s0:s1], int(goals[k]), tau)))
        r0, o0, s0 = r1, o1, s1
    return out


# ------------------------------------------------------------------------ for the sweep engine
def cache_state(chain: Chain, from_raw: bool = False) -> tuple[str, list[tuple[int, Path, str]]]:
    """The digest of the completed trials' logs (:func:`logs_key`) and those of them whose
    samples are not cached yet, as (number, log, its SHA-256).  Hashes what it must and
    records the hashes, so the retrains that follow need not."""
    lc = LearnCache(chain, from_raw)
    numbers, shas, todo = [], [], []
    for n, path in chain.logs:
        if not chain.session.checkpoint(n).exists():
            continue
        sha = lc.digest(path)
        numbers.append(n)
        shas.append(sha)
        if not lc.spot.has_samples(sha):
            todo.append((n, path, sha))
    lc.flush_index()
    return logs_key(numbers, shas), todo


def cache_log(session: str, n: int, log: str, sha: str, from_raw: bool = False) -> bool:
    """Read one trial log into the session's cache (one task per log, so a cluster reads a
    session's logs in parallel before its retrains start); True if it was cached already.  The
    obstacle flags are computed for the session's own parameters, which most retrains keep."""
    chain = open_chain(Path(session))
    spot = CacheSpot(chain.session.path / CACHE_DIR, _source(chain, from_raw))
    return _run_job(_Job(chain, chain.params, n, Path(log), sha, spot, from_raw))[3]
