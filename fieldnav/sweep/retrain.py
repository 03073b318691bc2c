"""Retrain sweeps: existing sessions x parameter sets, each point one ``retrain`` on the sweep
engine (:func:`fieldnav.sweep.engine.run_tasks`).

A point is ``DIR/points/<site>/<session>/<parameter set>/`` with ``point.json`` (its
definition), ``weights.npz`` (the retrained weights, exactly what ``fieldnav retrain SESSION
--set ...`` writes) and ``result.json`` (their Table I/II analysis, as a sweep point's, and what
came from the cache), or ``error.json``.  Before a session's points start, its trial logs that
are not cached yet are read into its cache (:mod:`fieldnav.trial.learncache`), one task per log
spread over the workers; each point then retrains from the cache, so a change of ``learning.*``
only is the E-Prop loop and a change of ``costs.*`` recomputes costs from cached samples.  A
point whose ``result.json`` was made from the same logs is skipped when the sweep runs again; a
session whose logs changed since (a resumed session with more trials) is retrained again.
Workers read the sessions, so on a cluster they must see them at the same absolute paths.
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_text
from fieldnav.sweep.engine import Progress, SweepOutcome, Task, run_tasks
from fieldnav.sweep.point import (
    DEFINITION,
    ERROR,
    RESULT,
    merge_definitions,
    read_result,
    record_failure,
    stored_definition,
    write_json,
)
from fieldnav.sweep.spec import set_label
from fieldnav.trial.learncache import cache_log, cache_state
from fieldnav.trial.replay import RETRAIN_KEYS, Chain, check_measurable, open_chain, retrain

RETRAIN_FILE = "retrain.json"
WEIGHTS = "weights.npz"


@dataclass(frozen=True)
class RetrainPoint:
    """One session retrained with one parameter set."""

    session: Path  # absolute
    site: str
    overrides: tuple[tuple[str, Any], ...]  # sorted (key, value)

    @property
    def set_label(self) -> str:
        return set_label(dict(self.overrides))

    @property
    def relpath(self) -> Path:
        return Path("points") / self.site / self.session.name / self.set_label

    def definition(self) -> dict[str, Any]:
        return {"kind": "retrain", "session": str(self.session), "overrides": dict(self.overrides)}


@dataclass
class RetrainGrid:
    chains: dict[Path, Chain]  # absolute session path -> its chain
    sets: dict[str, list[Any]]

    def parameter_sets(self) -> list[dict[str, Any]]:
        keys = sorted(self.sets)
        return [dict(zip(keys, combo, strict=True))
                for combo in itertools.product(*(self.sets[k] for k in keys))]

    def points(self) -> list[RetrainPoint]:
        return [RetrainPoint(path, chain.site, tuple(sorted(ov.items())))
                for path, chain in self.chains.items() for ov in self.parameter_sets()]


def build_retrain_grid(sessions: list[Path], sets: dict[str, list[Any]]) -> RetrainGrid:
    """Every session readable and every parameter set valid on every session, before any work."""
    for key, values in sets.items():
        if not values:
            raise FieldnavError(f"set {key}: no values")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise FieldnavError(f"set {key}: a value is listed twice")
        if key not in RETRAIN_KEYS:
            raise FieldnavError(f"--set: {key!r} cannot be changed by retrain "
                                f"(choose from {', '.join(RETRAIN_KEYS)})")
    if "costs.maps" in sets:
        for maps in sets["costs.maps"]:
            check_measurable(maps)
    chains: dict[Path, Chain] = {}
    names: dict[tuple[str, str], Path] = {}
    for s in sessions:
        if not s.is_dir():
            raise FieldnavError(f"{s}: is not a session directory")
        path = s.resolve()
        if path in chains:
            raise FieldnavError(f"{s}: is listed twice")
        chain = open_chain(path)
        other = names.get((chain.site, path.name))
        if other is not None:
            raise FieldnavError(f"{s} and {other}: two sessions of site {chain.site} with the "
                                "same name; their points would share a directory")
        names[(chain.site, path.name)] = path
        chains[path] = chain
    grid = RetrainGrid(chains, sets)
    for chain in chains.values():
        for ov in grid.parameter_sets():
            chain.params.with_overrides(ov, f"--set ({set_label(ov)})")
    return grid


def _write_grid_file(grid: RetrainGrid, out: Path, points: list[RetrainPoint]) -> None:
    path = out / RETRAIN_FILE
    old: dict[str, Any] = {}
    if (out / "sweep.json").is_file():
        raise FieldnavError(f"{out}: holds a campaign sweep (sweep.json); retrain into another "
                            "--out directory")
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            raise FieldnavError(f"{path}: is not valid JSON; is {out} a retrain sweep "
                                "directory?") from None
        if not isinstance(old, dict) or not isinstance(old.get("points", []), list):
            raise FieldnavError(f"{path}: is not a fieldnav retrain sweep record (points); is "
                                f"{out} a retrain sweep directory?")
    merged = merge_definitions(old.get("points", []), [pt.definition() for pt in points])
    data = {"kind": "retrain", "sessions": sorted({str(p) for p in grid.chains}
                                                  | set(old.get("sessions", []))),
            "sets": grid.sets, "points": merged}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")


def _check_point_dir(out: Path, pt: RetrainPoint) -> None:
    old = stored_definition(out / pt.relpath)
    if old is not None and old != json.loads(json.dumps(pt.definition())):
        raise FieldnavError(f"{out / pt.relpath}: was a retrain of {old.get('session')!r}, not "
                            f"{str(pt.session)!r}; retrain into a new --out directory")


def run_retrain_grid(
    grid: RetrainGrid, out: Path, workers: int | None = None, scheduler: str | None = None,
    progress: Progress | None = None, on_update: Callable[[Progress], None] | None = None,
    on_dashboard: Callable[[str | None], None] | None = None, dashboard_address: str = "127.0.0.1:8787",
) -> SweepOutcome:
    """Run every point not finished from the session's present logs; failures are recorded."""
    began = time.monotonic()
    points = grid.points()
    for pt in points:
        _check_point_dir(out, pt)
    _write_grid_file(grid, out, points)
    prog = progress or Progress()
    prog.total = len(points)
    state = {path: cache_state(chain) for path, chain in grid.chains.items()}

    def finished(pt: RetrainPoint) -> bool:
        res = read_result(out / pt.relpath, RETRAIN_COUNTS)
        return res is not None and res.get("logs") == state[pt.session][0]

    todo = [pt for pt in points if not finished(pt)]
    prog.skipped = len(points) - len(todo)
    update = on_update or (lambda p: None)
    dashboard: str | None = None
    if todo:
        absolute = out.resolve()
        needed = {pt.session for pt in todo}
        prepare = {str(path): [(cache_log, (str(path), n, str(log), sha))
                               for n, log, sha in state[path][1]]
                   for path in needed if state[path][1]}
        tasks = [Task(pt.relpath, pt.definition(), run_retrain_point,
                      (str(pt.session), dict(pt.overrides), str(absolute / pt.relpath)),
                      after=str(pt.session) if str(pt.session) in prepare else None)
                 for pt in todo]
        dashboard = run_tasks(tasks, out, workers, scheduler, prog, update, on_dashboard,
                              dashboard_address, prepare)
    completed = sum(1 for pt in points if finished(pt))
    return SweepOutcome(out, len(points), completed, prog.failed, prog.skipped, prog.failures,
                        time.monotonic() - began, dashboard)


def run_retrain_point(session: str, overrides: dict[str, Any], point_dir: str,
                      prepared: list[Any] | None = None) -> dict[str, Any]:
    """Retrain one session with one parameter set and analyse the weights; never raises.
    ``prepared`` is what the session's caching tasks returned (only waited for)."""
    began = time.monotonic()
    pd = Path(point_dir)
    definition = {"kind": "retrain", "session": session, "overrides": overrides}
    try:
        return _run(Path(session), overrides, definition, pd, began)
    except Exception as exc:  # reported with the point, the other points go on
        return record_failure(exc, definition, pd, began)


def _run(session: Path, overrides: dict[str, Any], definition: dict[str, Any], pd: Path,
         began: float) -> dict[str, Any]:
    from fieldnav.core.analysis import analyze
    from fieldnav.core.weights import save_weights

    pd.mkdir(parents=True, exist_ok=True)
    (pd / ERROR).unlink(missing_ok=True)
    write_json(pd / DEFINITION, definition)
    t0, c0 = time.monotonic(), time.process_time()
    result = retrain(session, overrides, workers=1)  # one process per point: the cluster's
    retrain_seconds, retrain_cpu = time.monotonic() - t0, time.process_time() - c0
    save_weights(result.weights, pd / WEIGHTS)
    min_sep = int(result.weights.provenance["parameters"]["analysis.min_separation"])
    maps = list(result.weights.maps)
    analysis = {"min_separation": min_sep,
                "maps": {m: r.summary() for m, r in analyze(result.weights, maps, min_sep).items()}}
    out = {"status": "done", "point": definition, "session": str(session), "weights": WEIGHTS,
           "trials": result.trials, "changed": result.changed, "logs": result.cache.get("logs"),
           "cache": result.cache, "retrain_seconds": retrain_seconds,
           "retrain_cpu_seconds": retrain_cpu,
           "seconds": time.monotonic() - began, "analysis": analysis}
    write_json(pd / RESULT, out)  # the point is finished from here on
    return out


RETRAIN_COUNTS = ("trials",)  # what its summary reads; a retrain point has no ended_early


def write_retrain_summary(points: list[RetrainPoint], out: Path) -> tuple[Path, dict[str, Any]]:
    """``summary.json`` and ``summary.md``: per point, each map's median learned and naive
    route cost and the KS p-value of their costs."""
    rows = []
    for pt in points:
        res = read_result(out / pt.relpath, RETRAIN_COUNTS)
        row: dict[str, Any] = {"site": pt.site, "session": str(pt.session),
                               "set": dict(pt.overrides), "label": pt.set_label,
                               "path": str(pt.relpath), "finished": res is not None}
        if res is not None:
            row["trials"] = res["trials"]
            row["maps"] = {m: {"learned_cost": a["learned"]["cost"][1],
                               "naive_cost": a["naive"]["cost"][1], "ks_p_cost": a["ks_p"]["cost"]}
                           for m, a in res["analysis"]["maps"].items()}
        rows.append(row)
    summary = {"out": str(out), "points": len(points),
               "completed": sum(1 for r in rows if r["finished"]), "rows": rows}
    lines = [f"# Retrain sweep {out}", "",
             f"{summary['completed']} of {len(points)} points finished. Median route cost over "
             "the analysis' start-goal pairs, learned vs naive, and the KS p-value.", "",
             "| site | session | parameter set | map | learned | naive | KS p |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        for m, c in (r.get("maps") or {"-": None}).items():
            if c is None:
                lines.append(f"| {r['site']} | {Path(r['session']).name} | {r['label']} | - | "
                             "not finished | | |")
                continue
            p = c["ks_p_cost"]
            lines.append(f"| {r['site']} | {Path(r['session']).name} | {r['label']} | {m} | "
                         f"{c['learned_cost']:.3f} | {c['naive_cost']:.3f} | "
                         f"{'-' if p is None else format(p, '.3g')} |")
    path = out / "summary.json"
    atomic_write_text(path, json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out / "summary.md", "\n".join(lines) + "\n")
    return path, summary
