"""Re-derive a session from its logs (``replay``) and learn again with other parameters
(``retrain``).

Per trial, from its MCAP log alone: the weights the trial started from, the planning wave and
its eligibility (SPEC 3-4), every segment's costs from the logged sensor samples (SPEC 6) -- or,
with ``from_raw``, from the raw device bytes decoded again -- and the E-Prop update (SPEC 5).
Replay compares each with what the session logged and checkpointed; retrain runs the same
chain with changed parameters.  The session writes every time as integer nanoseconds and every
sample as an exact float, so the comparison is exact (``==``), not approximate.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid
from fieldnav.core.params import Parameters, first_difference, parse_parameters
from fieldnav.core.planner import NOT_FIRED, eligibility_at, plan
from fieldnav.core.text import plural
from fieldnav.core.weights import Weights, load_weights
from fieldnav.devices.kind import SiteFrame
from fieldnav.devices.registry import KINDS, kind
from fieldnav.devices.samples import ImuSample, MotorSample, ScanSample
from fieldnav.log import read_trial_log
from fieldnav.log.reader import scan_fields
from fieldnav.log.schemas import Topic
from fieldnav.log.timebase import TimeBase
from fieldnav.rig.robot import DevicesConfig, parse_devices
from fieldnav.trial.costs import SegmentCosts, unmeasured_maps
from fieldnav.trial.observe import CostInputs, Samples, TrialObservation
from fieldnav.trial.record import TrialEnd, TrialStart
from fieldnav.trial.session import SessionDir, open_session

# what replay reads (the rest of a log -- poses, fixes, commands, maps -- it does not need)
_REPLAY_TOPICS = frozenset({
    Topic.MOTOR_STATUS, Topic.LIDAR_SCAN, Topic.IMU, Topic.SEGMENT_COST, Topic.TRIAL_START,
    Topic.WEIGHTS, Topic.WAVE, Topic.EPROP, Topic.TRIAL_END, Topic.LOG,
})
_SENSOR_TOPICS = frozenset({Topic.MOTOR_STATUS, Topic.LIDAR_SCAN, Topic.IMU})
_COST_DEVICES = tuple(k.name for k in KINDS if k.costs_from)  # what segment costs come from


@dataclass
class Segment:
    index: int
    cell: tuple[int, int]
    t_start: float
    t_end: float
    costs: dict[str, float]
    missing: dict[str, str]
    failed: bool = False  # the attempt that timed out (SPEC 5: learnt when learn_failed)

    def observe(self, obs: TrialObservation, grid: Grid, samples: CostInputs,
                params: Parameters) -> SegmentCosts:
        """Feed this logged segment to the learning chain, as explore fed it."""
        cell = grid.index(*self.cell)
        if self.failed:
            return obs.attempt(cell, samples, self.t_start, self.t_end, params.costs,
                               learn=params.learning.learn_failed)
        return obs.segment(cell, samples, self.t_start, self.t_end, params.costs)


@dataclass
class TrialData:
    """Everything replay needs from one trial's log."""

    number: int
    path: Path
    complete: bool
    recovered: str  # one sentence on how much of a truncated log was read
    start: TrialStart | None = None
    weights_msg: dict[str, Any] | None = None
    wave_msg: dict[str, Any] | None = None
    end: TrialEnd | None = None
    segments: list[Segment] = field(default_factory=list)
    eprop: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    motors: list[MotorSample] = field(default_factory=list)
    scans: list[ScanSample] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)
    raw: list[tuple[str, float, bytes]] = field(default_factory=list)  # device, clock s, bytes
    events: list[tuple[int, str]] = field(default_factory=list)

    @property
    def ended_early(self) -> bool:
        return self.end is None or self.end.status != "completed"


def _stamp(msg: dict[str, Any]) -> int:
    ts = msg["timestamp"]
    return int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"])


def read_trial(path: Path, number: int, keep_raw: bool = False) -> TrialData:
    """Read one trial log (salvaging a truncated one) into :class:`TrialData`.

    With ``keep_raw`` the raw bytes of the devices the costs come from are read instead of their
    decoded messages (which the raw bytes, decoded again, replace).
    """
    import base64

    log = read_trial_log(path)
    if keep_raw:
        raw_topics = {Topic.raw(d) for d in _COST_DEVICES}
        wanted = [t for t in log.topics
                  if (t in _REPLAY_TOPICS and t not in _SENSOR_TOPICS) or t in raw_topics]
    else:
        wanted = [t for t in log.topics if t in _REPLAY_TOPICS]
    recovered = ""
    if not log.complete:
        # the reader's sentence, which says where the log ends and what it recovered, with the
        # log's whole path
        recovered = f"{path}{log.reason.removeprefix(path.name).rstrip('.')}"
    td = TrialData(number, path, log.complete, recovered)
    _t = TimeBase.from_metadata(log.metadata).seconds  # log ns -> clock seconds, exactly
    for m in log.messages(topics=wanted):
        topic, msg, t_ns = m.topic, m.message, m.log_time_ns
        if topic == Topic.MOTOR_STATUS:
            td.motors.append(MotorSample(_t(_stamp(msg)), msg["left_current_a"],
                                         msg["right_current_a"]))
        elif topic == Topic.LIDAR_SCAN:
            stamp, raw_ranges, a0, a1 = scan_fields(msg)
            ranges = np.asarray([np.nan if r is None else r for r in raw_ranges], dtype=float)
            n = ranges.size
            angles = np.linspace(a0, a1, n) if n > 1 else np.array([a0])
            td.scans.append(ScanSample(_t(stamp), ranges, angles))
        elif topic == Topic.IMU:
            a, g = msg["linear_acceleration_g"], msg["angular_velocity_rad_s"]
            td.imu.append(ImuSample(_t(_stamp(msg)), (a["x"], a["y"], a["z"]),
                                    (g["x"], g["y"], g["z"])))
        elif topic.startswith("/raw/") and keep_raw:
            td.raw.append((msg["device"], _t(t_ns), base64.b64decode(msg["data"])))
        elif topic == Topic.SEGMENT_COST:
            td.segments.append(Segment(int(msg["index"]), (msg["cell"][0], msg["cell"][1]),
                                       _t(msg["start_time_ns"]), _t(msg["end_time_ns"]),
                                       dict(msg["costs"]), dict(msg["missing"]),
                                       bool(msg.get("failed", False))))
        elif topic == Topic.TRIAL_START:
            try:
                td.start = TrialStart.from_message(msg)
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise FieldnavError(f"{path}: its /trial/start is malformed ({exc!r} missing or "
                                    "wrong): not a trial log fieldnav can replay") from None
        elif topic == Topic.WEIGHTS:
            td.weights_msg = msg
        elif topic == Topic.WAVE:
            td.wave_msg = msg
        elif topic == Topic.EPROP:
            td.eprop[msg["cost_map"]] = msg["changes"]
        elif topic == Topic.TRIAL_END:
            try:
                td.end = TrialEnd.from_message(msg)
            except (KeyError, TypeError, ValueError, IndexError):
                td.end = None  # an unreadable end: the trial counts as ended early
        elif topic == Topic.LOG:
            td.events.append((t_ns, msg["message"]))
    if td.start is None or td.weights_msg is None or td.wave_msg is None:
        raise FieldnavError(f"{path}: holds no trial start (too little of it survived to replay)")
    return td


def samples_from_raw(td: TrialData, devices: DevicesConfig, frame: SiteFrame) -> Samples:
    """Decode the logged raw device bytes again, with fresh decoders of the protocols the
    session recorded, into samples (each device kind's own decoding, as its driver does it)."""
    decoders = {name: kind(name).raw_samples(devices.of(name), frame) for name in _COST_DEVICES}
    out = Samples()
    for device, t, data in td.raw:
        for s in decoders[device](t, data):
            if isinstance(s, MotorSample):  # as the log's motor status holds it: no speeds
                s = MotorSample(s.t, s.current_left, s.current_right)
            out.add(s)
    return out


def trial_samples(td: TrialData, raw_tools: tuple[DevicesConfig, SiteFrame] | None) -> Samples:
    """The cost meters' inputs: the logged samples, or the raw bytes decoded again."""
    if raw_tools is not None:
        return samples_from_raw(td, *raw_tools)
    return Samples(td.motors, td.scans, td.imu)


def weights_from_msg(msg: dict[str, Any], grid: Grid, site: str) -> Weights:
    edges = np.asarray(msg["edges"], dtype=np.int64).reshape(-1, 2)
    if (msg["rows"], msg["cols"]) != (grid.rows, grid.cols) or not (
        np.array_equal(edges[:, 0], grid.edge_src) and np.array_equal(edges[:, 1], grid.edge_dst)
    ):
        raise FieldnavError(f"the logged weights are for a {msg['rows']} x {msg['cols']} grid "
                            f"that does not match the session's grid")
    names = tuple(m["name"] for m in msg["maps"])
    values = np.array([m["values"] for m in msg["maps"]], dtype=np.float64)
    return Weights(grid, names, values, site)


Part = Literal["start", "wave", "costs", "weights"]
CHECKED_PARTS: tuple[Part, ...] = ("start", "wave", "costs", "weights")
"""What replay compares of a trial, in its order: start (its number, its session, its start
weights and their chain), the wave, the segments' costs, the checkpoint's weights."""


@dataclass
class TrialCheck:
    """One trial's replay. Each part is True (recomputed and equal), False (recomputed and
    different) or None (not checked: an unreadable log, no checkpoint, a damaged log's
    checkpoint), so a table never shows "match" for what was not compared."""

    trial: int
    parts: dict[str, bool | None] = field(default_factory=lambda: dict.fromkeys(CHECKED_PARTS))
    notes: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)
    ended_early: bool = False
    path: list[tuple[int, int]] = field(default_factory=list)
    segment_costs: list[dict[str, float]] = field(default_factory=list)
    events: list[str] = field(default_factory=list)

    @property
    def verified(self) -> bool:
        """Only a trial whose checkpoint was recomputed from its log and found equal."""
        return self.parts["weights"] is not None and not self.mismatches

    def checking(self, *parts: Part) -> None:
        """These parts are being compared: equal until a mismatch says otherwise."""
        self.parts.update(dict.fromkeys(parts, True))

    def mismatch(self, text: str, part: Part | None = None) -> None:
        self.mismatches.append(text)
        if part is not None:
            self.parts[part] = False

    def to_json(self) -> dict[str, Any]:
        return {"trial": self.trial, **self.parts, "verified": self.verified,
                "ended_early": self.ended_early, "mismatches": list(self.mismatches)}


def _first_diff(a: list[Any], b: list[Any]) -> str:
    for k, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return f"index {k}: logged {x!r}, recomputed {y!r}"
    return f"lengths differ: logged {len(a)}, recomputed {len(b)}"


def session_logs(session: SessionDir) -> list[tuple[int, Path]]:
    """The session's trial logs by number: ``trial-NNNN.mcap`` (else its ``.mcap.partial``)
    only; a stray file such as ``trial-abcd.mcap`` or ``trial-0002 (copy).mcap`` is ignored,
    with a warning naming it."""
    return session.logs()


@dataclass
class Chain:
    """A session's trials as replay and retrain walk them."""

    session: SessionDir
    grid: Grid
    site: str
    params: Parameters
    logs: list[tuple[int, Path]]


def open_chain(source: Path, logs: list[Path] | None = None) -> Chain:
    """A session directory (every trial) or explicit logs (their session is their directory)."""
    if not source.exists():  # a mistyped session is not a log in its parent directory
        raise FieldnavError(f"{source}: no such session directory or trial log")
    session_dir = source if source.is_dir() else source.parent
    if logs and not (session_dir / "session.yaml").exists():  # not "<its directory>: ..."
        raise FieldnavError(f"{source}: is not a trial log (no session.yaml beside it)")
    session = open_session(session_dir)
    chain_logs = session_logs(session)
    if logs:
        # every log named is checked or refused: one of another session (or not a trial log)
        # was left out, and the rest reported verified
        ours = {p.resolve() for _, p in chain_logs}
        for log in logs:
            if not log.exists():
                raise FieldnavError(f"{log}: no such trial log")
            if log.resolve() in ours:
                continue
            if log.resolve().parent == session_dir.resolve():  # e.g. a .partial, a copy
                raise FieldnavError(f"{log}: is not one of the session's trial logs "
                                    f"(trial-NNNN.mcap)")
            raise FieldnavError(f"{log}: is not a trial log of {session_dir} (the session of "
                                f"the first log given); replay one session at a time")
        wanted = {p.resolve() for p in logs}
        chain_logs = [(n, p) for n, p in chain_logs if p.resolve() in wanted]
    if not chain_logs:
        raise FieldnavError(f"{session_dir}: holds no trial logs")
    numbers = [n for n, _ in chain_logs]
    if not logs and numbers != list(range(1, len(numbers) + 1)):
        missing = sorted(set(range(1, max(numbers) + 1)) - set(numbers))
        raise FieldnavError(f"{session_dir}: the log of trial {missing[0]} is missing from the chain")
    ckpts = session.completed()
    if not ckpts:
        raise FieldnavError(f"{session_dir}: holds no checkpoint, so its grid is unknown")
    grid = _chain_grid(session, ckpts)
    params = parse_parameters(Section(session.meta["parameters"], str(session_dir / "session.yaml"),
                                      "parameters."))
    return Chain(session, grid, str(session.meta["site"]), params, chain_logs)


def _chain_grid(session: SessionDir, ckpts: list[int]) -> Grid:
    """The session's grid from its first checkpoint that loads: one damaged checkpoint is that
    trial's finding, not the end of the replay (if none loads, the first one's error)."""
    first: FieldnavError | None = None
    for n in ckpts:
        try:
            return load_weights(session.checkpoint(n)).grid
        except FieldnavError as exc:
            first = first or exc
    assert first is not None
    raise first


def _trial_params(td: TrialData, source: str) -> Parameters:
    assert td.start is not None
    return parse_parameters(Section(td.start.parameters, source, "parameters."))


def replay(source: Path, logs: list[Path] | None = None, from_raw: bool = False,
           workers: int | None = None) -> Iterator[TrialCheck]:
    """Verify each trial of a session; yields one :class:`TrialCheck` per trial, in order.

    Trials are independent given the files (each one's start weights are checked against the
    previous checkpoint), so long sessions are checked on every core.
    """
    import os

    chain = open_chain(source, logs)
    jobs = [(chain, n, path, from_raw) for n, path in chain.logs]
    count = workers if workers is not None else min(os.cpu_count() or 1, 4)
    if count <= 1 or len(jobs) < 8:
        for job in jobs:
            yield check_trial(*job)
    else:
        from fieldnav.core.procs import worker_pool

        with worker_pool(count) as pool:  # its workers die with this process
            yield from pool.map(_check_job, jobs, chunksize=4)
    if not logs:  # the chain's logs run from trial 1 without a gap: any such trial is later
        yield from _unlogged_checks(chain)


def _unlogged_checks(chain: Chain) -> Iterator[TrialCheck]:
    """A mismatch for each completed trial whose log is gone (deleted, or a non-file in its
    place): its checkpoint cannot be verified, and the session is not whole."""
    logged = {n for n, _ in chain.logs}
    for n in chain.session.completed():
        if n not in logged:
            chk = TrialCheck(n)
            chk.mismatch(f"trial {n}: completed (it has a checkpoint, "
                         f"{chain.session.checkpoint(n).name}) but its log is missing, so "
                         f"nothing of it can be verified")
            yield chk


def check_learnt_log(chain: Chain, n: int, path: Path, trial: int, weights_hash: str,
                     start_hash: str | None) -> None:
    """Refuse a completed trial's log that is not that trial's (a copied or swapped file):
    retrain would learn another drive in its place without a word. ``start_hash`` is
    checkpoint ``n - 1``'s content hash, which its start weights must have (None: trial 1, or
    a checkpoint that does not load, retrain's note already)."""
    damage = f"retrain learns each completed trial from its own log " \
             f"(`fieldnav replay {chain.session.path}` shows the damage)"
    if trial != n:
        raise FieldnavError(f"{path}: its log says it is trial {trial}, not trial {n}; {damage}")
    if start_hash is not None and start_hash != weights_hash:
        raise FieldnavError(f"{path}: trial {n} did not start from checkpoint {n - 1} (its "
                            f"logged start weights differ), so it is not this session's "
                            f"trial {n}; {damage}")


def _check_job(job: tuple[Chain, int, Path, bool]) -> TrialCheck:
    return check_trial(*job)


def check_trial(chain: Chain, n: int, path: Path, from_raw: bool) -> TrialCheck:
    """Re-derive one trial from its log and compare it with what the session recorded."""
    g = chain.grid
    session = chain.session
    raw_tools = session_raw_tools(chain) if from_raw else None
    try:
        td = read_trial(path, n, keep_raw=from_raw)
    except FieldnavError as exc:  # one unreadable log: say so, and go on with the others
        chk = TrialCheck(n)  # nothing of it was checked: every part stays None
        if path.name.endswith(".partial") and not session.checkpoint(n).exists():
            # killed (or out of disk) before enough of it was written: it did not complete,
            # resume runs it again; like a salvaged partial log, there is nothing to verify
            chk.ended_early = True
            chk.notes.append(f"trial {n}: {exc}; it has no checkpoint (it did not complete): "
                             "not verified, nothing to verify")
            return chk
        chk.mismatch(f"trial {n}: {exc}")
        return chk
    assert td.start is not None and td.weights_msg is not None and td.wave_msg is not None
    chk = TrialCheck(n, ended_early=td.ended_early)
    chk.checking("start", "wave", "costs")
    if td.recovered:
        chk.notes.append(td.recovered + "; treated as ended early")
        chk.ended_early = True
    if td.start.trial != n:
        chk.mismatch(f"trial {n}: its log says it is trial {td.start.trial}", "start")
    if td.start.session != session.path.name:
        chk.mismatch(f"trial {n}: {path.name} was logged by session "
                     f"{td.start.session!r}, not {session.path.name!r}", "start")
    params = _trial_params(td, str(path))
    differ = first_difference(params.flat(), chain.params.flat())
    if differ is not None:  # a record edited after the fact: the log says what really ran
        key, ran, recorded = differ
        chk.mismatch(f"trial {n}: ran with {key}={ran!r}, but session.yaml records "
                     f"{recorded!r}", "start")
    start_w = weights_from_msg(td.weights_msg, g, chain.site)
    if start_w.content_hash() != td.start.weights_hash:
        chk.mismatch(f"trial {n}: the logged start weights do not match their hash", "start")
    # the chain: the start weights are the previous checkpoint (or the initial weights)
    if n > 1 and session.checkpoint(n - 1).exists():
        try:
            prev: Weights | None = load_weights(session.checkpoint(n - 1))
        except FieldnavError as exc:  # one damaged file: say so, check the rest of the trial
            prev = None
            chk.mismatch(f"trial {n}: checkpoint {n - 1}, which it started from, cannot be "
                         f"read: {exc}", "start")
        if prev is not None and not np.array_equal(prev.values, start_w.values):
            chk.mismatch(f"trial {n}: started from weights that differ from checkpoint {n - 1}",
                         "start")
    elif n > 1:  # explore writes a checkpoint before the next trial starts: it was lost
        chk.mismatch(f"trial {n}: checkpoint {n - 1}, which it started from, is missing", "start")
    elif not np.all(start_w.values == params.learning.initial_weight):
        chk.mismatch("trial 1: did not start from the initial weights", "start")
    # the wave
    cost_map = td.start.cost_map
    start = g.index(*td.start.start)
    goal = g.index(*td.start.goal)
    route = plan(g, start_w.of(cost_map), start, goal)
    wave = td.wave_msg
    times = [int(v) if v >= 0 else None for v in route.wave.times]
    elig = [float(v) for v in route.wave.eligibility(params.learning.tau)]
    if wave["spike_times"] != times:
        chk.mismatch(f"trial {n}: spike times differ at "
                     f"{_first_diff(wave['spike_times'], times)}", "wave")
    if wave["eligibility"] != elig:
        chk.mismatch(f"trial {n}: eligibility differs at "
                     f"{_first_diff(wave['eligibility'], elig)}", "wave")
    cells = [list(g.cell(c)) for c in route.path]
    if wave["path"] != cells:
        chk.mismatch(f"trial {n}: planned path differs at {_first_diff(wave['path'], cells)}",
                     "wave")
    # the segments
    samples = trial_samples(td, raw_tools)
    obs = TrialObservation(start, params.costs.maps)
    for seg in td.segments:
        c = seg.observe(obs, g, samples, params)
        chk.segment_costs.append(dict(c.costs))
        for m in params.costs.maps:
            logged = seg.costs.get(m)
            if logged != c.cost(m):
                chk.mismatch(f"trial {n} segment {seg.index + 1} {seg.cell}: {m} cost "
                             f"logged {logged!r}, recomputed {c.cost(m)!r}", "costs")
    chk.path = [g.cell(c) for c in obs.reached]
    chk.events = [text for _, text in td.events]
    # E-Prop and the checkpoint
    new, _changes = obs.learn(start_w, route.wave.eligibility(params.learning.tau),
                              params.learning)
    ckpt = session.checkpoint(n)
    if ckpt.exists() and td.recovered:
        chk.mismatch(f"trial {n}: completed (it has a checkpoint) but its log is damaged or "
                     f"unfinished, so the checkpoint cannot be verified: {td.recovered}")
    elif ckpt.exists():
        chk.checking("weights")
        try:
            saved: Weights | None = load_weights(ckpt)
        except FieldnavError as exc:
            saved = None
            chk.mismatch(f"trial {n}: its checkpoint cannot be read: {exc}", "weights")
        if saved is not None and (
                saved.maps != new.maps or not np.array_equal(saved.values, new.values)):
            diff = np.argwhere(saved.values != new.values)
            where = ""
            if diff.size:
                m_i, e = diff[0]
                where = (f": {saved.maps[m_i]} edge {g.cell(int(g.edge_src[e]))}->"
                         f"{g.cell(int(g.edge_dst[e]))} checkpoint {float(saved.values[m_i, e])!r}, "
                         f"recomputed {float(new.values[m_i, e])!r}")
            chk.mismatch(f"trial {n}: checkpoint weights differ{where}", "weights")
    elif not td.recovered and isinstance(done := session.meta.get("completed"), int) \
            and done >= n:
        # its log finished, and session.yaml counts a trial only once its checkpoint is on
        # disk: this one was removed or lost since, so the learning cannot be verified
        chk.checking("weights")
        chk.mismatch(f"trial {n}: its checkpoint {ckpt.name} is missing, though session.yaml "
                     f"records {plural(done, 'completed trial')}: removed or lost after the "
                     f"trial", "weights")
    else:
        chk.notes.append(f"trial {n}: has no checkpoint (it did not complete): not verified, "
                         "nothing to verify")
    return chk




def session_raw_tools(chain: Chain) -> tuple[DevicesConfig, SiteFrame]:
    """The devices as the session used them (its recorded settings) and the site frame."""
    meta = chain.session.meta
    devices_raw = meta.get("devices")
    if not isinstance(devices_raw, dict):
        raise FieldnavError(f"{chain.session.path}/session.yaml: records no devices section, "
                            "so raw bytes cannot be decoded again")
    devices = parse_devices(devices_raw, str(chain.session.path / "session.yaml"))
    site_meta = meta.get("datum") or [chain.grid.datum[0], chain.grid.datum[1]]
    frame = SiteFrame((float(site_meta[0]), float(site_meta[1])),
                      float(meta.get("heading_offset_deg", 0.0)))
    return devices, frame


# ------------------------------------------------------------------------------------ retrain
RETRAIN_KEYS = (
    "learning.rate", "learning.tau", "learning.eligibility", "learning.initial_weight",
    "learning.learn_failed",
    "costs.current.scale", "costs.obstacle.max_range", "costs.obstacle.min_range",
    "costs.obstacle.fov_deg", "costs.obstacle.min_consecutive", "costs.roughness.scale",
    "costs.maps",
)


def check_measurable(maps: Any) -> None:
    """A map no meter measures from a log (wifi, slope, ...) would be learned as all 1.0 in
    silence; refuse it and say which maps retrain can learn."""
    if not isinstance(maps, list) or not all(isinstance(m, str) for m in maps):
        return  # the parameter parser names the problem
    unmeasured, known = unmeasured_maps(maps)
    if unmeasured:
        raise FieldnavError(f"--set costs.maps: nothing in a trial log measures "
                            f"{unmeasured[0]!r}, so retrain cannot learn it (it can learn "
                            f"{', '.join(known)})")


@dataclass
class RetrainResult:
    weights: Weights
    trials: int
    changed: dict[str, Any]
    cache: dict[str, Any] = field(default_factory=dict)  # what came from the cache
    notes: list[str] = field(default_factory=list)  # trials left out, damaged records: why


def retrain(source: Path, overrides: dict[str, Any], from_raw: bool = False, cache: bool = True,
            workers: int | None = None) -> RetrainResult:
    """Learn the session again with changed parameters.

    The driven paths and segment boundaries are what they were.  Each trial's eligibility is
    recomputed from its *logged* spike times with the new ``tau`` (read at the logged goal time:
    ``e_i = (1 - 1/tau) ** (t_goal - t_i)``), each segment's costs from the logged samples with
    the new cost parameters (maps may be added, e.g. ``roughness`` from the IMU), and E-Prop
    runs over all trials in order from the new initial weights.  With ``cache`` (the default)
    what each trial observed comes from the session's cache of what learning needs
    (:mod:`fieldnav.trial.learncache`), built from the logs the first time: the same floats.
    ``workers`` caps the processes that read logs (1: none besides this one).
    """
    for key in overrides:
        if key not in RETRAIN_KEYS:
            raise FieldnavError(f"--set: {key!r} cannot be changed by retrain "
                                f"(choose from {', '.join(RETRAIN_KEYS)})")
    import os

    chain = open_chain(source)
    g = chain.grid
    params = chain.params.with_overrides(overrides)
    # only completed trials: an unfinished one (killed, not yet resumed) taught nothing yet
    done_logs = [(n, path) for n, path in chain.logs if chain.session.checkpoint(n).exists()]
    left_out = [n for n, _ in chain.logs if not chain.session.checkpoint(n).exists()]
    lost = [n for n in left_out if done_logs and n < done_logs[-1][0]]
    if lost:  # a later trial went on from it: it finished, its checkpoint is gone
        raise FieldnavError(
            f"{chain.session.path}: trial {lost[0]}'s checkpoint is missing although the "
            f"session went on past it (trial {done_logs[-1][0]} has one); retrain will not "
            f"learn the session without it "
            f"(`fieldnav replay {chain.session.path}` shows the damage)")
    logged = {n for n, _ in chain.logs}
    unlogged = [n for n in chain.session.completed() if n not in logged]
    if unlogged:  # e.g. trial-0002.mcap deleted, its checkpoint kept: learning would skip it
        raise FieldnavError(
            f"{chain.session.path}: trial {unlogged[0]} completed (it has a checkpoint) but its "
            "log is missing; retrain learns from every completed trial's log or not at all")
    notes = [f"trial {n}: its log has no checkpoint (the session stopped before the trial "
             "completed, or the checkpoint was removed): not learnt" for n in left_out]
    hashes: dict[int, str] = {}  # each checkpoint's, the next trial's start weights
    for n, _ in done_logs:  # learning needs only the logs, but a damaged record is said
        try:
            hashes[n] = load_weights(chain.session.checkpoint(n)).content_hash()
        except FieldnavError as exc:
            notes.append(f"trial {n}: learnt from its log, but its checkpoint does not load "
                         f"({exc}); `fieldnav replay {chain.session.path}` shows the damage")
    starts = {n: hashes.get(n - 1) for n, _ in done_logs}
    used: dict[str, Any] = {}
    if cache:
        from fieldnav.trial.learncache import LearnCache

        lc = LearnCache(chain, from_raw)
        observations = lc.observations(params, done_logs, workers, starts)
        used = lc.use.as_json()
    else:
        jobs = [(chain, params, n, path, from_raw, starts[n]) for n, path in done_logs]
        # what each trial observed does not depend on the weights: derive it on every core,
        # then learn in trial order
        count = workers if workers is not None else min(os.cpu_count() or 1, 4)
        if len(jobs) >= 8 and count > 1:
            from fieldnav.core.procs import worker_pool

            with worker_pool(count) as pool:  # workers die with us
                observations = list(pool.map(_observe_job, jobs, chunksize=4))
        else:
            observations = [_observe_job(job) for job in jobs]
    weights = Weights.uniform(g, params.costs.maps, params.learning.initial_weight, chain.site)
    done = 0
    for obs, eligibility in observations:
        weights, _ = obs.learn(weights, eligibility, params.learning)
        done += 1
    weights.provenance = {"source": "retrain", "session": chain.session.path.name,
                          "trial": done, "overrides": {k: _plain(v) for k, v in overrides.items()},
                          "parameters": params.flat()}
    return RetrainResult(weights, done, {k: _plain(v) for k, v in overrides.items()}, used,
                         notes)


def read_completed_trial(path: Path, number: int, keep_raw: bool = False) -> TrialData:
    """:func:`read_trial` for learning: a completed trial (it has a checkpoint) is learnt from
    its whole log or not at all. Part of a log would teach other weights without a word."""
    td = read_trial(path, number, keep_raw)
    if td.recovered:
        raise FieldnavError(f"{td.recovered}; trial {number} completed (it has a checkpoint), so "
                            "it is not learnt from part of its log (`fieldnav replay` shows the "
                            "damage)")
    return td


def _observe_job(job: tuple[Chain, Parameters, int, Path, bool, str | None]) -> tuple[
        TrialObservation, np.ndarray]:
    """One trial as retrain sees it: the reached cells, each map's segment costs recomputed
    with the new parameters, and the eligibility from the logged spike times with the new tau."""
    chain, params, n, path, from_raw, start_hash = job
    g = chain.grid
    td = read_completed_trial(path, n, keep_raw=from_raw)
    assert td.wave_msg is not None and td.start is not None
    check_learnt_log(chain, n, path, td.start.trial, td.start.weights_hash, start_hash)
    times = np.asarray([NOT_FIRED if v is None else v for v in td.wave_msg["spike_times"]],
                       dtype=np.int64)
    eligibility = eligibility_at(times, int(td.wave_msg["goal_time"]), params.learning.tau)
    samples = trial_samples(td, session_raw_tools(chain) if from_raw else None)
    obs = TrialObservation(g.index(*td.start.start), params.costs.maps)
    for seg in td.segments:
        seg.observe(obs, g, samples, params)
    return obs, eligibility


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v

