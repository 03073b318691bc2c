"""One sweep point, as a task on a worker: a simulated ``explore`` session, its analysis and its
learning curve, written under the point's directory.

The session runs through :func:`fieldnav.trial.explore.explore` with the simulator's rig, exactly
as ``fieldnav explore --sim`` runs it, so a point's checkpoints are those of the same command
run by hand.  The point is *finished* when ``result.json`` exists (written atomically, last); a
point cut short by a crash left a session directory, which the next run resumes from its last
checkpoint (a resumed simulated session ends with the weights of an uninterrupted one).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path
from typing import Any

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_text
from fieldnav.core.site import Site

RESULT = "result.json"
ERROR = "error.json"
DEFINITION = "point.json"
# what a result's analysis holds per map, as the sweep's tables read it (sweep/aggregate.py)
PLANNERS = ("learned", "naive")
MEASURES = ("cost", "length")
PERCENTILES = (25, 50, 75)

_cpu: int | None = None


def claim_cpu() -> int | None:
    """Put this worker process on a CPU of its own, chosen by its ``LocalCluster`` number.

    The simulator pins its threads to one CPU picked by pid, and two workers' pids can pick the
    same one; a worker numbered 0, 1, ... takes CPU 0, 1, ... instead, for every thread it has
    (the event loop's too: they are mostly idle).  Workers with other names (an external
    cluster) keep the simulator's own choice.
    """
    global _cpu
    if _cpu is not None or not hasattr(os, "sched_setaffinity"):
        return _cpu
    try:
        from distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):  # not on a dask worker
        return None
    if not isinstance(name, int) and not (isinstance(name, str) and name.isdigit()):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    cpu = cpus[int(name) % len(cpus)]
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.sched_setaffinity(int(tid), {cpu})
    _cpu = cpu
    return cpu


def write_json(path: Path, data: dict[str, Any]) -> None:
    """A point's file (definition, result, error), written atomically."""
    atomic_write_text(path, json.dumps(data, indent=1, allow_nan=True) + "\n")


def record_failure(exc: Exception, definition: dict[str, Any], pd: Path,
                   began: float) -> dict[str, Any]:
    """A point's failure as it is reported (and written to its ``error.json`` if it can be):
    the other points go on."""
    text = str(exc) if isinstance(exc, FieldnavError) else f"{type(exc).__name__}: {exc}"
    failed = {"status": "failed", "error": text, "point": definition,
              "seconds": time.monotonic() - began}
    with contextlib.suppress(Exception):  # the directory itself may be the problem
        write_json(pd / ERROR, failed)
    return failed


def stored_definition(point_dir: Path) -> dict[str, Any] | None:
    """The definition a point directory was run with, or None (none yet, or a torn file that
    the point rewrites)."""
    path = point_dir / DEFINITION
    if not path.is_file():
        return None
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        return None
    return old if isinstance(old, dict) else None


def merge_definitions(old: list[Any], definitions: list[dict[str, Any]]) -> list[Any]:
    """The points a sweep directory has held, then the new ones not among them, in order."""
    known = {json.dumps(p, sort_keys=True) for p in old}
    merged = list(old)
    for d in definitions:
        key = json.dumps(d, sort_keys=True)
        if key not in known:
            merged.append(d)
            known.add(key)
    return merged


def earlier_points(record: Path, definitions: list[dict[str, Any]]) -> int:
    """How many points the directory's record (sweep.json, retrain.json) holds from earlier
    commands that are not among ``definitions``: they stay on disk, outside this summary."""
    try:
        held = json.loads(record.read_text(encoding="utf-8")).get("points", [])
    except (OSError, ValueError, AttributeError):
        return 0
    now = {json.dumps(d, sort_keys=True) for d in json.loads(json.dumps(definitions))}
    return sum(1 for p in held if json.dumps(p, sort_keys=True) not in now)


_TOPICS = ("/trial/start", "/trial/segment_cost", "/trial/end")


def _trial_messages(path: Path) -> list[tuple[str, dict[str, Any]]]:
    """The trial's start, segment-cost and end records.

    A finished trial's log has a summary with chunk indexes, so mcap's indexed reader decodes
    only these few messages (about 10 ms a trial); ``fieldnav.log``'s reader, which checks and
    decodes every message (0.2-0.4 s a trial, a tenth of the trial itself), is the fallback for
    a log without a usable index.
    """
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            return [(ch.topic, json.loads(msg.data))
                    for _, ch, msg in make_reader(f).iter_messages(topics=list(_TOPICS))]
    except Exception:
        from fieldnav.log import read_trial_log

        return [(m.topic, m.message) for m in read_trial_log(path).messages(topics=_TOPICS)]


def trial_costs(session: Path, trials: int) -> list[dict[str, Any]]:
    """Per trial, from its log: the map it planned on, its outcome and the measured cost of the
    driven route under every map (the sum of its segments' costs)."""
    out: list[dict[str, Any]] = []
    for n in range(1, trials + 1):
        path = session / f"trial-{n:04d}.mcap"
        if not path.exists():
            break
        entry: dict[str, Any] = {"trial": n, "cost_map": None, "status": None, "segments": 0,
                                 "cost": {}}
        for topic, msg in _trial_messages(path):
            if topic == "/trial/start":
                entry["cost_map"] = msg.get("cost_map")
            elif topic == "/trial/end":
                entry["status"] = msg.get("status")
            else:
                entry["segments"] += 1
                for name, value in (msg.get("costs") or {}).items():
                    if value is not None:
                        entry["cost"][name] = entry["cost"].get(name, 0.0) + float(value)
        out.append(entry)
    return out


def _session_of(runs: Path, site: str) -> Path | None:
    """The point's session, if an earlier run started one."""
    base = runs / site
    if not base.is_dir():
        return None
    sessions = sorted(p for p in base.iterdir() if (p / "session.yaml").is_file())
    if len(sessions) > 1:
        raise FieldnavError(f"{base}: holds {len(sessions)} sessions, expected at most one; "
                            "remove the stray ones")
    return sessions[0] if sessions else None


def run_point(site: Site, definition: dict[str, Any], point_dir: str) -> dict[str, Any]:
    """Run (or finish) one point; never raises: a failure comes back as ``status: failed``."""
    began = time.monotonic()
    pd = Path(point_dir)
    try:
        cpu = claim_cpu()
        return _run(site, definition, pd, began, cpu)
    except Exception as exc:  # reported with the point, the other points go on
        return record_failure(exc, definition, pd, began)


def _run(site: Site, definition: dict[str, Any], pd: Path, began: float,
         cpu: int | None) -> dict[str, Any]:
    from fieldnav.core.analysis import analyze
    from fieldnav.core.weights import load_weights
    from fieldnav.sim.harness import SimRig
    from fieldnav.trial.explore import explore

    pd.mkdir(parents=True, exist_ok=True)
    (pd / ERROR).unlink(missing_ok=True)
    write_json(pd / DEFINITION, definition)
    runs = pd / "runs"
    trials, seed = int(definition["trials"]), int(definition["seed"])
    resume = _session_of(runs, site.name)

    def rig_factory(s: int) -> SimRig:
        return SimRig(site, s)

    t_explore = time.monotonic()
    result = explore(site, rig_factory, trials, seed, runs, resume, sim=True)
    explore_seconds = time.monotonic() - t_explore
    if result.interrupted:
        raise FieldnavError(f"session {result.session} was interrupted")
    if result.weights is None:
        raise FieldnavError(f"session {result.session} completed no trial")
    weights = load_weights(result.weights)
    p = site.params
    maps = list(p.costs.maps)
    min_sep = int(p.analysis.min_separation)
    analysis = {"min_separation": min_sep,
                "maps": {m: r.summary() for m, r in analyze(weights, maps, min_sep).items()}}
    out = {
        "status": "done", "point": definition,
        "session": str(result.session.relative_to(pd)),
        "weights": str(result.weights.relative_to(pd)),
        "trials": result.trials, "completed": result.completed, "ended_early": result.ended_early,
        "resumed": resume is not None, "cpu": cpu,
        "explore_seconds": explore_seconds, "seconds": time.monotonic() - began,
        "analysis": analysis, "curve": trial_costs(result.session, trials),
    }
    write_json(pd / RESULT, out)  # the point is finished from here on
    return out


def read_result(point_dir: Path, counts: tuple[str, ...] = ("ended_early",)
                ) -> dict[str, Any] | None:
    """A finished point's result, or None (not run, or cut short before it finished).
    ``counts``: the whole numbers its summary reads besides the analysis (a campaign point's
    ``ended_early``, a retrain point's ``trials``)."""
    path = point_dir / RESULT
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # written atomically, so only a foreign file gets here: run the point again
    if not (isinstance(data, dict) and data.get("status") == "done" and _readable(data, counts)):
        return None  # a foreign or edited file: run the point again rather than fail the table
    return data


def _readable(data: dict[str, Any], counts: tuple[str, ...]) -> bool:
    """Whether a result holds what the sweep's tables read (``fieldnav.sweep.aggregate``)."""
    try:
        for s in data["analysis"]["maps"].values():
            int(s["pairs"])
            for planner in PLANNERS:
                for meas in MEASURES:
                    for i in range(len(PERCENTILES)):
                        float(s[planner][meas][i])
            for meas in MEASURES:
                if s["ks_p"][meas] is not None:
                    float(s["ks_p"][meas])
        for key in counts:
            int(data[key])
        for entry in data.get("curve") or []:
            for value in entry["cost"].values():
                float(value)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError):
        return False
    return True
