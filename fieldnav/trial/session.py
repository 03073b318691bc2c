"""A session's files: ``runs/<site>/<session>/session.yaml`` plus, per trial, an MCAP log and a
weights checkpoint, all written atomically so a crash at any instant leaves completed trials
intact.  A trial is *completed* exactly when its checkpoint exists."""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import logging
import math
import os
import platform
import re
import shutil
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav import __version__
from fieldnav.core.config import Section, dump_yaml, load_yaml_mapping, quote
from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_text, output_error
from fieldnav.core.procs import pid_alive
from fieldnav.core.site import Site
from fieldnav.core.weights import Weights, load_weights

_log = logging.getLogger("fieldnav.trial.session")

# a trial's number as trial_stem writes it: four digits, or more without a leading zero (so
# ``trial-00001`` is not a second name for trial 1)
_NUMBER = r"(\d{4}|[1-9]\d{4,})"
_CKPT = re.compile(rf"^trial-{_NUMBER}\.weights\.npz$")
_LOG = re.compile(rf"^trial-{_NUMBER}\.mcap(\.partial)?$")
_warned: set[Path] = set()  # stray files already reported by this process
ABORTED_DIR = "aborted"  # a session's logs of trials that ran again on --resume
# temporaries of the files only the session's lock holder writes (atomic_write_bytes names them)
_SESSION_TMP = re.compile(r"^\.(trial-\d{4,}\.weights\.npz|session\.yaml)\..+\.tmp$")


def trial_stem(n: int) -> str:
    return f"trial-{n:04d}"


@dataclass
class SessionDir:
    path: Path
    meta: dict[str, Any]

    # ------------------------------------------------------------------ files
    def checkpoint(self, n: int) -> Path:
        return self.path / f"{trial_stem(n)}.weights.npz"

    def log(self, n: int) -> Path:
        return self.path / f"{trial_stem(n)}.mcap"

    def completed(self) -> list[int]:
        """Trial numbers with a checkpoint, ascending (only ``trial-NNNN.weights.npz``)."""
        found = []
        for p in self.path.iterdir():
            m = _CKPT.match(p.name)
            if m and int(m.group(1)) >= 1:
                found.append(int(m.group(1)))
        return sorted(found)

    def logs(self) -> list[tuple[int, Path]]:
        """The trials' logs, ascending: ``trial-NNNN.mcap``, else its ``.mcap.partial``.

        Only those exact names count; any other file that looks like a log
        (``trial-abcd.mcap``, ``trial-0002 (copy).mcap``) is not the session's and is ignored,
        with a warning naming it."""
        found: dict[int, Path] = {}
        for p in sorted(self.path.iterdir()):
            m = _LOG.match(p.name)
            if m and int(m.group(1)) >= 1 and p.is_file():
                n = int(m.group(1))
                if n not in found or m.group(2) is None:
                    found[n] = p
            elif p.name.startswith("trial-") and ".mcap" in p.name and p not in _warned:
                _warned.add(p)
                _log.warning("%s: is not a trial log (those are named trial-0001.mcap, "
                             "trial-0002.mcap, ...); ignored", p)
        return sorted(found.items())

    def last_checkpoint(self) -> tuple[int, Weights] | None:
        done = self.completed()
        if not done:
            return None
        n = done[-1]
        if done != list(range(1, n + 1)):
            missing = sorted(set(range(1, n + 1)) - set(done))
            raise FieldnavError(f"{self.path}: trial {missing[0]} is missing from the chain")
        return n, load_weights(self.checkpoint(n))

    def set_aside_incomplete(self, after: int) -> list[Path]:
        """Move the logs of trials after ``after`` (no checkpoint: they did not finish) into
        ``aborted/`` and return where they went. The trials run again under their numbers;
        the logs are still the only record of what the robot did (replay and retrain leave
        ``aborted/`` alone). A name already taken there gets ``-2``, ``-3``, ..."""
        moved = []
        for p in sorted(self.path.glob("trial-*.mcap*")):
            m = _LOG.match(p.name)  # never a file of another name (a user's copy)
            if not m or int(m.group(1)) <= after or p.is_dir():
                continue
            aside = self.path / ABORTED_DIR
            try:
                aside.mkdir(exist_ok=True)
                target = aside / p.name
                stem, dot, rest = p.name.partition(".")
                k = 2
                while target.exists():
                    target = aside / f"{stem}-{k}{dot}{rest}"
                    k += 1
                os.replace(p, target)
            except OSError as exc:
                raise output_error(aside, exc, "cannot hold the logs of unfinished trials") \
                    from None
            moved.append(target)
        return moved

    # ------------------------------------------------------------------ lock
    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Hold the session's lock (``flock`` on its directory) while trials are written, so
        two ``--resume`` of one session cannot both run; the kernel releases it when the holder
        exits or is killed, so a crash never leaves it stuck, and no lock file is left."""
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as exc:
            raise output_error(self.path, exc, "cannot be opened to lock the session") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise output_error(self.path, exc, "cannot be locked") from None
                raise FieldnavError(
                    f"{self.path}: is in use by another fieldnav process (an explore of it is "
                    "running); wait for it to finish or stop it first"
                ) from None
            yield
        finally:
            os.close(fd)  # releases the lock

    def in_use(self) -> bool:
        """True while another process holds the session's lock (e.g. a running explore)."""
        return directory_in_use(self.path)

    def clean_temporaries(self) -> list[Path]:
        """Remove temporaries a killed run left (``.trial-NNNN.weights.npz.*.tmp``,
        ``.session.yaml.*.tmp``); call only while holding the lock, as nobody else writes
        them."""
        removed = []
        for p in sorted(self.path.iterdir()):
            if _SESSION_TMP.match(p.name):
                p.unlink(missing_ok=True)
                removed.append(p)
        return removed

    # ------------------------------------------------------------------ metadata
    def write_meta(self, **updates: Any) -> None:
        self.meta.update(updates)
        atomic_write_text(self.path / "session.yaml", dump_yaml(self.meta))


_STAMP = "%Y-%m-%dT%H:%M:%SZ"
STATUSES = ("running", "completed", "stopped", "interrupted", "failed")
"""What ``session.yaml`` may record as ``status`` (``died`` is only ever derived)."""


def _now() -> str:
    return dt.datetime.now(dt.UTC).strftime(_STAMP)


def versions() -> dict[str, str]:
    return {"fieldnav": __version__, "python": platform.python_version(), "numpy": np.__version__}


def _reserve_session_dir(site_dir: Path, seed: int) -> Path:
    """A new, empty session directory: ``mkdir`` is the atomic test, so two explores started in
    the same second get ``...-seedN`` and ``...-seedN-2`` instead of one crashing."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = f"{stamp}-seed{seed}"
    try:
        site_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(site_dir, exc, "cannot hold sessions") from None
    for k in range(1, 10_000):
        path = site_dir / (base if k == 1 else f"{base}-{k}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
        except OSError as exc:
            raise output_error(path, exc, "cannot be created") from None
    raise FieldnavError(f"{site_dir}: holds 10,000 sessions named {base}; start again")


def create_session(site: Site, seed: int, trials: int, sim: bool, runs_dir: Path) -> SessionDir:
    if runs_dir.exists() and not runs_dir.is_dir():
        raise FieldnavError(f"{runs_dir}: is a file; --runs must name a directory for sessions")
    path = _reserve_session_dir(runs_dir / site.name, seed)
    session = SessionDir(path, {})
    session.write_meta(
        site=site.name,
        site_file=str(site.path) if site.path else None,
        seed=int(seed),
        trials=int(trials),
        sim=bool(sim),
        parameters=site.params.as_dict(),
        datum=[float(site.grid.datum[0]), float(site.grid.datum[1])],
        heading_offset_deg=float(site.heading_offset_deg),
        devices=site.devices,
        versions=versions(),
        started=_now(),
        ended=None,
        status="running",
        completed=0,
        **_owner(),
    )
    return session


def _owner() -> dict[str, Any]:
    """Who runs the session now, so ``fieldnav sessions`` can tell a live run from a dead one."""
    return {"pid": os.getpid(), "host": socket.gethostname()}


def open_session(path: Path) -> SessionDir:
    meta_path = path / "session.yaml"
    if not path.is_dir():
        raise FieldnavError(f"{path}: is not a session directory")
    if not meta_path.exists():
        trials = sorted(p.name for p in path.glob("trial-*"))
        if not trials:
            raise FieldnavError(_not_a_session(path))
        raise FieldnavError(f"{meta_path}: is missing, so the session's parameters are unknown "
                            f"(it holds {len(trials)} trial files)")
    meta = load_yaml_mapping(meta_path)
    check_meta(meta, str(meta_path))
    return SessionDir(path, meta)


_SESSION_NAME = re.compile(r"^\d{8}-\d{6}-seed\d+(-\d+)?$")  # as _reserve_session_dir names


def _not_a_session(path: Path) -> str:
    """Why a directory without session.yaml or trials is not a session, and what to do. Only a
    directory named as explore names sessions, and holding nothing but explore's temporary
    files, is one stopped while being created: advice to delete anything else (a site's or
    the runs directory, given by mistake) would cost every session in it."""
    inside = sorted(path.glob("*/session.yaml")) + sorted(path.glob("*/*/session.yaml"))
    if inside:
        names = ", ".join(str(p.parent) for p in inside[:3]) + (", ..." if len(inside) > 3 else "")
        return (f"{path}: is not a session but holds {len(inside)} (e.g. {names}); give one of "
                "them (`fieldnav sessions` lists them)")
    leftovers = [p.name for p in path.iterdir()]
    if _SESSION_NAME.match(path.name) and all(_SESSION_TMP.match(n) for n in leftovers):
        return (f"{path}: has no session.yaml and no trials: it was stopped while being created, "
                "before any trial ran; delete it and start a new session")
    return f"{path}: is not a session directory (it has no session.yaml and no trials)"


def _timestamp(rec: Section, key: str) -> None:
    value = rec.raw(key, None)
    if value is None:
        return
    example = "a quoted UTC time such as '2026-12-24T06:24:52Z'"
    if isinstance(value, dt.date):  # written unquoted, YAML reads a date or a datetime
        raise rec.fail(key, f"must be {example}, got the unquoted {value.isoformat()}, which "
                            "YAML reads as a date; quote it")
    if not isinstance(value, str):
        raise rec.fail(key, f"must be {example}, got {quote(value)}")
    try:
        dt.datetime.strptime(value, _STAMP)
    except ValueError:
        raise rec.fail(key, f"must be {example}, got {quote(value)}") from None


def check_meta(meta: dict[str, Any], source: str) -> None:
    """Check the fields of a session record (what :func:`create_session` and the run write), so
    a hand-edited or damaged ``session.yaml`` is one sentence naming the file and the field
    when it is read, before anything uses it or writes it again. Fields it does not know are
    left alone; ``parameters`` and ``devices`` are checked in full where they are used."""
    rec = Section(meta, source)
    name = rec.string("site")
    if not name.strip():
        raise rec.fail("site", "must name the session's site, got an empty string")
    if rec.has("site_file"):
        rec.string("site_file")
    rec.integer("seed", minimum=0)
    rec.integer("trials", minimum=1)
    if rec.has("sim"):
        rec.boolean("sim")
    rec.section("parameters", required=True)
    for key in ("devices", "versions", "time_base"):
        rec.section(key)
    if rec.has("datum"):
        datum = rec.raw("datum")
        if not (isinstance(datum, list) and len(datum) == 2
                and all((isinstance(v, int) and not isinstance(v, bool))
                        or (isinstance(v, float) and math.isfinite(v)) for v in datum)
                and -90 <= datum[0] <= 90 and -180 <= datum[1] <= 180):
            raise rec.fail("datum", f"must be [latitude, longitude] in degrees, got {quote(datum)}")
    if rec.has("heading_offset_deg"):
        rec.number("heading_offset_deg", minimum=-360, maximum=360)
    _timestamp(rec, "started")
    _timestamp(rec, "ended")
    if rec.has("status"):
        rec.string("status", choices=STATUSES)
    if rec.has("completed"):
        rec.integer("completed", minimum=0)
    if rec.has("pid"):
        rec.integer("pid", minimum=1)
    for key in ("host", "error"):
        if rec.has(key):
            rec.string(key)


def finish_meta(session: SessionDir, status: str, completed: int, error: str | None = None) -> None:
    extra = {"error": error} if error is not None else {}
    session.write_meta(status=status, completed=completed, ended=_now(), **extra)


def mark_running(session: SessionDir, total: int) -> None:
    """A resumed session is running again, in this process."""
    session.write_meta(trials=total, status="running", ended=None, **_owner())


def fail_session(session: SessionDir, error: str, created: bool, status: str = "failed") -> bool:
    """A session that could not go on: a new one in which no trial began (no hardware, a device
    that never answered) is removed, as it would only look like the newest run (True); any
    other is marked ``failed`` with the reason, its first trial's unfinished log kept (the
    record of what the robot did before a device died, or the disk filled)."""
    if created and not session.completed() and not session.logs():
        shutil.rmtree(session.path, ignore_errors=True)
        return True
    try:
        finish_meta(session, status, max(session.completed(), default=0), error)
    except (FieldnavError, OSError) as exc:  # a full disk: the error that stopped the session,
        # not this one, is what the user must see (the record still says running: died)
        _log.warning("%s: the session could not be marked %s (%s)", session.path, status, exc)
    return False


@dataclass
class SessionInfo:
    """One line of ``fieldnav sessions``."""

    path: Path
    site: str
    status: str
    done: int
    planned: int
    seed: int | None
    sim: bool
    started: str | None
    last_checkpoint: Path | None
    error: str | None = None

    def as_json(self) -> dict[str, Any]:
        return {"session": str(self.path), "site": self.site, "status": self.status,
                "done": self.done, "planned": self.planned, "seed": self.seed, "sim": self.sim,
                "started": self.started,
                "last_checkpoint": str(self.last_checkpoint) if self.last_checkpoint else None,
                "error": self.error}


def _alive(meta: dict[str, Any]) -> bool:
    """Whether the process that marked a session ``running`` still exists (same host only)."""
    pid, host = meta.get("pid"), meta.get("host")
    if not isinstance(pid, int) or host != socket.gethostname():
        return True  # cannot tell from here: believe the file
    return pid_alive(pid)


UNREADABLE = "unreadable"
"""The status ``fieldnav sessions`` gives a session whose ``session.yaml`` cannot be used; its
``error`` says why."""


def session_info(path: Path) -> SessionInfo | None:
    """A session directory's summary; None if ``path`` is no session (a directory without a
    session.yaml or a trial, such as one stopped while being created). A session whose record
    cannot be read or used is summarised as ``unreadable`` with the reason as its error, so
    one bad session is reported in a listing instead of ending it."""
    try:
        session = open_session(path)
    except FieldnavError as exc:
        try:
            if not path.is_dir() or (not (path / "session.yaml").exists() and not any(
                    p.name.startswith("trial-") for p in path.iterdir())):
                return None
            done = SessionDir(path, {}).completed()
        except OSError:
            done = []
        return SessionInfo(path, path.parent.name, UNREADABLE, len(done), 0, None, False, None,
                           None, str(exc))
    meta = session.meta
    done = session.completed()
    status = str(meta.get("status", "unknown"))
    if status == "running" and not _alive(meta):
        status = "died"  # killed (SIGKILL, power loss): resume it
    error = meta.get("error")
    recorded = meta.get("completed")
    if isinstance(recorded, int) and recorded > len(done):  # checkpoints removed since
        missing = sorted(set(range(1, recorded + 1)) - set(done))
        lost = (f"session.yaml records {recorded} completed trials, but the checkpoint of "
                f"trial {', '.join(map(str, missing))} is missing")
        if missing[0] > max(done, default=0):  # the last ones: resume runs them again
            lost += f" (explore --resume runs {'it' if len(missing) == 1 else 'them'} again)"
        error = f"{error}; {lost}" if error else lost
    return SessionInfo(path, meta["site"], status, len(done), meta["trials"], meta["seed"],
                       bool(meta.get("sim", False)), meta.get("started"),
                       session.checkpoint(done[-1]) if done else None, error)


def directory_in_use(path: Path) -> bool:
    """True while another process holds the lock of the session directory ``path``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def refuse_running(path: Path, what: str) -> None:
    """``what`` of a session an explore is still writing races its files (a log renamed from
    ``.partial`` under the reader read as a mismatch): refused, in one sentence."""
    if path.is_dir() and directory_in_use(path):
        raise FieldnavError(
            f"{path}: is in use by another fieldnav process (an explore of it is running); "
            f"{what} it once that has finished or been stopped")


def list_sessions(runs_dir: Path, site: str | None = None) -> list[SessionInfo]:
    """Every session under ``runs_dir`` (of one site, if given), oldest first."""
    if runs_dir.exists() and not runs_dir.is_dir():
        raise FieldnavError(f"{runs_dir}: is a file, not a directory of sessions")
    if site is not None and not (runs_dir / site).is_dir():
        return []
    sites = [runs_dir / site] if site is not None else sorted(
        p for p in runs_dir.iterdir() if p.is_dir()) if runs_dir.is_dir() else []
    found = [info for d in sites for p in sorted(d.iterdir()) if p.is_dir()
             if (info := session_info(p)) is not None]
    # unreadable sessions (no start time) sort first, so --latest names a usable one if any
    found.sort(key=lambda i: (i.started or "", i.path.name))
    return found
