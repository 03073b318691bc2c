"""A session's files: ``runs/<site>/<session>/session.yaml`` plus, per trial, an MCAP log and a
weights checkpoint, all written atomically so a crash at any instant leaves completed trials
intact.  A trial is *completed* exactly when its checkpoint exists."""

from __future__ import annotations

import datetime as dt
import platform
import re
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
    path.mkdir(parents=True)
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
    )
    return session


def open_session(path: Path) -> SessionDir:
    meta_path = path / "session.yaml"
    if not path.is_dir():
        raise FieldnavError(f"{path}: is not a session directory")
    meta = load_yaml_mapping(meta_path)
    for key in ("site", "seed", "trials", "parameters"):
        if key not in meta:
            raise FieldnavError(f"{meta_path}: missing field {key}")
    return SessionDir(path, meta)


def finish_meta(session: SessionDir, status: str, completed: int) -> None:
    session.write_meta(status=status, completed=completed, ended=_now())
