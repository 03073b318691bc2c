"""A session's files: ``runs/<site>/<session>/session.yaml`` plus, per trial, an MCAP log and a
weights checkpoint, all written atomically so a crash at any instant leaves completed trials
intact.  A trial is *completed* exactly when its checkpoint exists."""

from __future__ import annotations

import datetime as dt
import os
import platform
import re
import shutil
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fieldnav import __version__
from fieldnav.core.config import load_yaml_mapping
from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_text
from fieldnav.core.site import Site
from fieldnav.core.weights import Weights, load_weights

_CKPT = re.compile(r"^trial-(\d{4,})\.weights\.npz$")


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
        """Trial numbers with a checkpoint, ascending."""
        found = []
        for p in self.path.iterdir():
            m = _CKPT.match(p.name)
            if m:
                found.append(int(m.group(1)))
        return sorted(found)

    def last_checkpoint(self) -> tuple[int, Weights] | None:
        done = self.completed()
        if not done:
            return None
        n = done[-1]
        if done != list(range(1, n + 1)):
            missing = sorted(set(range(1, n + 1)) - set(done))
            raise FieldnavError(f"{self.path}: trial {missing[0]} is missing from the chain")
        return n, load_weights(self.checkpoint(n))

    def discard_incomplete(self, after: int) -> list[Path]:
        """Remove logs of trials after ``after`` (they have no checkpoint: they did not finish)."""
        removed = []
        for p in sorted(self.path.glob("trial-*.mcap*")):
            m = re.match(r"^trial-(\d+)\.mcap(\.partial)?$", p.name)
            if m and int(m.group(1)) > after:
                p.unlink()
                removed.append(p)
        return removed

    # ------------------------------------------------------------------ metadata
    def write_meta(self, **updates: Any) -> None:
        self.meta.update(updates)
        atomic_write_text(self.path / "session.yaml", yaml.safe_dump(self.meta, sort_keys=False))


def _now() -> str:
    return dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def versions() -> dict[str, str]:
    return {"fieldnav": __version__, "python": platform.python_version(), "numpy": np.__version__}


def create_session(site: Site, seed: int, trials: int, sim: bool, runs_dir: Path) -> SessionDir:
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = runs_dir / site.name / f"{stamp}-seed{seed}"
    path = base
    k = 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    if runs_dir.exists() and not runs_dir.is_dir():
        raise FieldnavError(f"{runs_dir}: is a file; --runs must name a directory for sessions")
    try:
        path.mkdir(parents=True)
    except OSError as exc:
        raise FieldnavError(f"{path}: cannot create the session directory "
                            f"({exc.strerror or exc})") from None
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
    meta = load_yaml_mapping(meta_path)
    for key in ("site", "seed", "trials", "parameters"):
        if key not in meta:
            raise FieldnavError(f"{meta_path}: missing field {key}")
    return SessionDir(path, meta)


def finish_meta(session: SessionDir, status: str, completed: int, error: str | None = None) -> None:
    extra = {"error": error} if error is not None else {}
    session.write_meta(status=status, completed=completed, ended=_now(), **extra)


def mark_running(session: SessionDir, total: int) -> None:
    """A resumed session is running again, in this process."""
    session.write_meta(trials=total, status="running", ended=None, **_owner())


def fail_session(session: SessionDir, error: str, created: bool, status: str = "failed") -> None:
    """A session that could not go on: a new one without a single trial is removed (it would
    only look like the newest run); any other is marked ``failed`` with the reason."""
    if created and not session.completed():
        shutil.rmtree(session.path, ignore_errors=True)
        return
    finish_meta(session, status, max(session.completed(), default=0), error)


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
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def session_info(path: Path) -> SessionInfo | None:
    """A session directory's summary, or None if ``path`` holds no readable session.yaml."""
    try:
        session = open_session(path)
    except FieldnavError:
        return None
    meta = session.meta
    done = session.completed()
    status = str(meta.get("status", "unknown"))
    if status == "running" and not _alive(meta):
        status = "died"  # killed (SIGKILL, power loss): resume it
    seed = meta.get("seed")
    return SessionInfo(path, str(meta.get("site", "?")), status, len(done),
                       int(meta.get("trials", 0)), int(seed) if isinstance(seed, int) else None,
                       bool(meta.get("sim", False)), meta.get("started"),
                       session.checkpoint(done[-1]) if done else None, meta.get("error"))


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
    found.sort(key=lambda i: (i.started or "", i.path.name))
    return found
