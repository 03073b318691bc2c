"""Run a sweep's points as tasks on Dask distributed, skipping the ones already finished.

A ``LocalCluster`` by default: one single-threaded worker *process* per CPU, since a simulated
session is one process's worth of threads pinned to one CPU (``fieldnav.sim.affinity``) and the
GIL would serialise two sessions in one process anyway.  With ``scheduler`` the tasks go to an
existing cluster instead; its workers must have the same fieldnav installed, and should see the
sweep directory at the same absolute path (shared storage).  What travels with each task is the
point's parsed site (grid, parameters, simulated world: no site file is read on a worker) and
its definition; what comes back is the point's small JSON result, which the client also writes
into the sweep directory, so the summary works even without shared storage (the sessions then
stay on the workers' disks, and only shared storage lets a half-run point resume elsewhere).
Call :func:`run_sweep` from a script only under ``if __name__ == "__main__":``: the local
cluster's worker processes are spawned and import the main module again.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_text
from fieldnav.sweep.point import (
    ERROR,
    RESULT,
    merge_definitions,
    read_result,
    run_point,
    stored_definition,
)
from fieldnav.sweep.spec import Point, SweepSpec

SWEEP_FILE = "sweep.json"


@dataclass
class Progress:
    """What the progress bar shows; updated by :func:`run_sweep` as points finish."""

    total: int = 0
    skipped: int = 0  # finished by an earlier run
    done: int = 0
    failed: int = 0
    running: int = 0
    started: float = field(default_factory=time.monotonic)
    failures: list[tuple[str, str]] = field(default_factory=list)  # (point, error)

    @property
    def queued(self) -> int:
        return self.total - self.skipped - self.done - self.failed

    def eta_seconds(self) -> float | None:
        """Remaining points at this run's rate of finishing them (None before the first)."""
        finished = self.done + self.failed
        if finished == 0:
            return None
        return (time.monotonic() - self.started) / finished * self.queued


@dataclass
class SweepOutcome:
    out: Path
    points: int
    completed: int  # finished now or earlier
    failed: int
    skipped: int
    failures: list[tuple[str, str]]
    seconds: float
    dashboard: str | None


def _check_sweep_file(spec: SweepSpec, out: Path, points: list[Point]) -> None:
    """A sweep directory reused with edited site files would mix two worlds: refuse."""
    path = out / SWEEP_FILE
    old: dict[str, Any] = {}
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            raise FieldnavError(f"{path}: is not valid JSON; is {out} a sweep directory?") from None
        sites = old.get("sites") if isinstance(old, dict) else None
        if not (isinstance(old, dict) and isinstance(sites, dict | None)
                and all(isinstance(v, dict) for v in (sites or {}).values())
                and isinstance(old.get("points", []), list)):
            raise FieldnavError(f"{path}: is not a fieldnav sweep record (sites and points); is "
                                f"{out} a sweep directory?")
        for name, info in (sites or {}).items():
            new = spec.site_digests.get(name)
            if new is not None and info.get("sha256") not in (None, new):
                raise FieldnavError(f"site {name!r} changed since {out} was swept (its file or sim "
                                    "file differs); sweep into a new --out directory")
    data = spec.as_json()
    merged = merge_definitions(old.get("points", []), [pt.definition() for pt in points])
    data["sites"] = {**(old.get("sites") or {}), **data["sites"]}
    data["points"] = merged
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")


def _check_point_dir(out: Path, pt: Point) -> None:
    old = stored_definition(out / pt.relpath)
    if old is not None and old != json.loads(json.dumps(pt.definition())):
        was = old.get("trials")
        what = (f"{was} {'trial' if was == 1 else 'trials'}, not {pt.trials}"
                if was != pt.trials else "another definition")
        raise FieldnavError(f"{out / pt.relpath}: was run with {what}; sweep into a new --out "
                            "directory")


def cpu_count() -> int:
    """CPUs this process may run on (a container's or taskset's limit, not the machine's)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _running(client: Any, pending: dict[Any, Any]) -> int:
    """Pending points being run now: those assigned to a worker, at most one per worker
    thread (the scheduler hands a worker a little more than it can run, to keep it busy)."""
    try:
        processing = client.processing()
        nthreads = client.nthreads()
    except Exception:  # a scheduler busy or going away: not worth failing the sweep for
        return 0
    keys = {f.key for f in pending}
    return sum(min(sum(1 for k in tasks if k in keys), int(nthreads.get(w, 1)))
               for w, tasks in processing.items())


def run_sweep(
    spec: SweepSpec,
    out: Path,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Progress | None = None,
    on_update: Callable[[Progress], None] | None = None,
    on_dashboard: Callable[[str | None], None] | None = None,
    dashboard_address: str = "127.0.0.1:8787",
) -> SweepOutcome:
    """Run every unfinished point; a failed point is recorded and the others go on."""
    began = time.monotonic()
    points = spec.points()
    for pt in points:
        _check_point_dir(out, pt)
    new_out, new_record = not out.exists(), not (out / SWEEP_FILE).exists()
    _check_sweep_file(spec, out, points)
    prog = progress or Progress()
    prog.total = len(points)
    todo = [pt for pt in points if read_result(out / pt.relpath) is None]
    prog.skipped = len(points) - len(todo)
    update = on_update or (lambda p: None)
    dashboard: str | None = None
    if todo:
        try:
            dashboard = _run_points(spec, out, todo, workers, scheduler, prog, update,
                                    on_dashboard, dashboard_address)
        except FieldnavError:  # e.g. no scheduler: a sweep that never ran locks no directory
            if new_record and prog.done == 0 and prog.failed == 0:
                (out / SWEEP_FILE).unlink(missing_ok=True)
                if new_out:
                    with contextlib.suppress(OSError):
                        out.rmdir()  # only if nothing else is in it
            raise
    completed = sum(1 for pt in points if read_result(out / pt.relpath) is not None)
    return SweepOutcome(out, len(points), completed, prog.failed, prog.skipped, prog.failures,
                        time.monotonic() - began, dashboard)


def _run_points(
    spec: SweepSpec, out: Path, todo: list[Point], workers: int | None, scheduler: str | None,
    prog: Progress, update: Callable[[Progress], None],
    on_dashboard: Callable[[str | None], None] | None, dashboard_address: str,
) -> str | None:
    absolute = out.resolve()
    tasks = [Task(pt.relpath, pt.definition(), run_point,
                  (spec.site_for(pt), pt.definition(), str(absolute / pt.relpath)))
             for pt in todo]
    return run_tasks(tasks, out, workers, scheduler, prog, update, on_dashboard,
                     dashboard_address)


@dataclass(frozen=True)
class Task:
    """One point as the cluster runs it: ``fn(*args)`` returns the point's JSON result (and
    never raises: a failure comes back as ``status: failed``).  With ``after``, the results of
    those preparatory tasks (see :func:`run_tasks`) are passed as one more argument, a list, so
    the point starts only once they have finished."""

    relpath: Path
    definition: dict[str, Any]
    fn: Callable[..., dict[str, Any]]
    args: tuple[Any, ...]
    after: str | None = None


def run_tasks(
    tasks: list[Task], out: Path, workers: int | None, scheduler: str | None,
    prog: Progress, update: Callable[[Progress], None],
    on_dashboard: Callable[[str | None], None] | None, dashboard_address: str = "127.0.0.1:8787",
    prepare: dict[str, list[tuple[Callable[..., Any], tuple[Any, ...]]]] | None = None,
) -> str | None:
    """Run ``tasks`` on a local cluster (``workers`` processes) or the one at ``scheduler``,
    collecting each point's result under ``out`` as it finishes; returns the dashboard's
    address.  ``prepare`` maps a name to calls that points naming it in ``after`` wait for
    (e.g. one per trial log to cache before a session's retrains); they run first, spread over
    the workers."""
    import logging

    dd: Any = importlib.import_module("distributed")  # untyped: keep it out of mypy's way
    Client, LocalCluster, wait = dd.Client, dd.LocalCluster, dd.wait
    cluster: Any = None
    try:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise FieldnavError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        else:
            n = workers or cpu_count()
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=dashboard_address,
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
    except FieldnavError:
        raise
    except Exception as exc:
        raise FieldnavError(f"cannot start the local Dask cluster ({exc})") from None
    try:
        link: str | None = client.dashboard_link
    except Exception:  # no bokeh: a cluster without a dashboard
        link = None
    if on_dashboard is not None:
        on_dashboard(link)
    try:
        _check_stop()  # one that came while the cluster started
        stamp = time.time_ns()
        prepared: dict[str, list[Any]] = {}
        for name, calls in (prepare or {}).items():
            prepared[name] = [client.submit(fn, *args, key=f"fieldnav-prepare-{name}-{k}-{stamp}",
                                            pure=False, retries=0)
                              for k, (fn, args) in enumerate(calls)]
        pending: dict[Any, Task] = {}
        for task in tasks:
            extra = (prepared.get(task.after, []),) if task.after is not None else ()
            fut = client.submit(task.fn, *task.args, *extra,
                                key=f"fieldnav-{task.relpath}-{time.time_ns()}",
                                pure=False, retries=0)
            pending[fut] = task
        prog.started = time.monotonic()
        update(prog)
        while pending:
            _check_stop()  # a Ctrl-C or SIGTERM, at most the wait below (0.5 s) after it came
            try:
                finished = wait(list(pending), timeout=0.5, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                prog.running = _running(client, pending)
                update(prog)
                continue
            for fut in finished:
                task = pending.pop(fut)
                _collect(fut, task, out, prog)
            prog.running = _running(client, pending)
            update(prog)
    finally:
        if cluster is not None:  # our own workers only: a shared cluster's logs are not ours
            with contextlib.suppress(Exception):
                client.run(quiet_shutdown)
                client.run(quiet_shutdown, nanny=True)
            quiet_shutdown()  # and this process's scheduler: a sweep stopped by Ctrl-C or
            # SIGTERM closes workers mid-task, which it logged as a CommClosedError at ERROR
        client.close()
        if cluster is not None:
            cluster.close()
    return link


_STOP: list[BaseException] = []  # a Ctrl-C or SIGTERM the command's handler took, not raised yet


def request_stop(exc: BaseException) -> None:
    """From a signal handler: the sweep stops with ``exc`` at its next check, between two calls
    into Dask (an interrupt raised inside ``distributed``'s ``sync`` made it log a NameError
    traceback of its own as it cancelled); a second signal before that check raises at once."""
    if _STOP:
        raise exc
    _STOP.append(exc)


def clear_stop() -> None:
    """Forget a stop not acted on (the command's handlers are installed from here on)."""
    _STOP.clear()


def _check_stop() -> None:
    if _STOP:
        raise _STOP.pop()


def quiet_shutdown() -> None:
    """Run on a local cluster's workers and nannies once the sweep is over: Dask logs the race
    of a heartbeat in flight with the closing scheduler ("Failed to communicate with scheduler
    during heartbeat", a CommClosedError) with a whole traceback at ERROR, which reached the
    user's terminal after every point had finished and been reported."""
    import logging

    logging.getLogger("distributed").setLevel(logging.CRITICAL)


def _collect(fut: Any, pt: Task, out: Path, prog: Progress) -> None:
    try:
        result = fut.result()
    except Exception as exc:  # the worker died (KilledWorker) or the task could not be sent
        result = {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                  "point": pt.definition}
        with contextlib.suppress(OSError, FieldnavError):
            atomic_write_text(out / pt.relpath / ERROR, json.dumps(result, indent=1) + "\n")
    if result.get("status") == "done":
        prog.done += 1
        mine = out / pt.relpath / RESULT
        if not mine.is_file():  # a worker without the sweep directory on shared storage
            atomic_write_text(mine, json.dumps(result, indent=1) + "\n")
    else:
        prog.failed += 1
        prog.failures.append((str(pt.relpath), str(result.get("error"))))
