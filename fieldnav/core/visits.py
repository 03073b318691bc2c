"""What a weight set says about where the robot has been, for figures that must not show an
edge nobody learned as a cheap one.

A checkpoint stores weights, not visit counts. Two facts are recorded, and nothing else is
invented:

- an edge whose weight is still bit-equal to the initial weight in every cost map was never
  updated (SPEC 5 moves every incoming edge of an entered cell, on every map, towards a measured
  cost; a measured current cost lands on exactly 1.0 practically never);
- which cells were entered: a legacy import carries the original code's per-cell visit counts
  (provenance ``visits``), and a session checkpoint's chain of checkpoints records each trial's
  ``reached`` cells. Any other weights file (a retrain, a file copied out of its session) does
  not say, and then the answer is ``None``.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.weights import Weights

BoolArray = NDArray[np.bool_]


def initial_weight(weights: Weights) -> float:
    """The weight every edge started from (the session's parameter; 1.0 in the legacy code)."""
    params = weights.provenance.get("parameters")
    if isinstance(params, dict):
        v = params.get("learning.initial_weight")
        if isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
    return 1.0


def never_updated(weights: Weights) -> BoolArray:
    """Per directed edge: still bit-equal to the initial weight in every cost map."""
    out: BoolArray = np.all(weights.values == initial_weight(weights), axis=0)
    return out


def _provenance(path: Path) -> dict[str, object] | None:
    """Only the provenance member of a checkpoint (the values are not needed)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "provenance" not in z.files:
                return None
            prov = json.loads(str(z["provenance"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError):
        return None
    return prov if isinstance(prov, dict) else None


def _cells(value: object) -> list[tuple[int, int]] | None:
    if not isinstance(value, list):
        return None
    out = []
    for rc in value:
        if not (isinstance(rc, list) and len(rc) == 2 and all(isinstance(v, int) for v in rc)):
            return None
        out.append((int(rc[0]), int(rc[1])))
    return out


def entered_cells(weights: Weights, path: Path | None) -> BoolArray | None:
    """Per cell: entered by the robot at least once (its incoming edges learned), or ``None``
    when the weights file does not record it."""
    g = weights.grid
    prov = weights.provenance
    visits = prov.get("visits")
    if isinstance(visits, list) and len(visits) == g.n and all(
            isinstance(v, int) and not isinstance(v, bool) for v in visits):
        legacy: BoolArray = np.asarray(visits, dtype=np.int64) > 0
        return legacy
    trial = prov.get("trial")
    if (path is None or prov.get("source") is not None or not isinstance(trial, int)
            or trial < 1 or "reached" not in prov):
        return None
    entered: BoolArray = np.zeros(g.n, dtype=np.bool_)
    for n in range(1, trial + 1):
        p = prov if n == trial else _provenance(path.with_name(f"trial-{n:04d}.weights.npz"))
        if p is None or p.get("trial") != n or p.get("session") != prov.get("session"):
            return None  # a checkpoint of the chain is missing or foreign: the record is broken
        cells = _cells(p.get("reached"))
        if cells is None:
            return None
        for r, c in cells[1:]:  # the start is not updated by its own trial (SPEC 5)
            if 0 <= r < g.rows and 0 <= c < g.cols:
                entered[g.index(r, c)] = True
    return entered
