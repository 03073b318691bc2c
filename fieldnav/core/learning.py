"""E-Prop (SPEC 5, eq. 5): move the weights of edges entering each driven cell towards its cost."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid
from fieldnav.core.params import LearningParams
from fieldnav.core.weights import MAX_WEIGHT, Weights

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EdgeChange:
    map: str
    edge: int
    before: float
    after: float
    trace: float  # the eligibility used
    cost: float  # the observed cost the weight moved towards


def eprop_update(
    weights: Weights,
    path: Sequence[int],
    costs: Mapping[str, Sequence[float | None]],
    eligibility: FloatArray,
    params: LearningParams,
) -> tuple[Weights, list[EdgeChange]]:
    """Apply eq. 5 for every cell on the driven path except the start, in path order.

    A cost above :data:`MAX_WEIGHT` moves a weight towards MAX_WEIGHT (eq. 5 never overshoots its
    target, so weights stay within it): the planner's memory grows with the largest delay, and
    a checkpoint holding more is refused. Only extreme scales reach it (the current cost is
    ``(scale x amps) ** 2``: 1.5 A at scale 1000 is 2.25e6; the default 10 gives 225).

    ``costs[m][s]`` is the observed cost of map m for ``path[s + 1]`` (None or NaN: no
    observation, that map is not updated for that cell).  ``path`` is the reached part of the
    trial.  Every map uses the same eligibility trace, the one of the wave that planned it.
    Returns the new weights and every edge change, in the order applied.
    """
    grid: Grid = weights.grid
    out = weights.copy()
    in_ptr, in_ids = grid.in_edges
    src = grid.edge_src
    changes: list[EdgeChange] = []
    delta = params.rate
    for m_name, observed in costs.items():
        m = out.map_index(m_name)
        if len(observed) > len(path) - 1:
            raise FieldnavError(
                f"map {m_name!r} has {len(observed)} segment costs for a {len(path)}-cell path"
            )
    for s, cell in enumerate(path[1:]):
        for m_name, observed in costs.items():
            if s >= len(observed):
                continue
            c = observed[s]
            if c is None or math.isnan(c):
                continue
            c = min(float(c), MAX_WEIGHT)  # a delay the planner (and a checkpoint) can hold
            m = out.map_index(m_name)
            row = out.values[m]
            for k in range(int(in_ptr[cell]), int(in_ptr[cell + 1])):
                e = int(in_ids[k])
                trace = eligibility[cell] if params.eligibility == "target" else eligibility[src[e]]
                if trace == 0.0:
                    continue
                before = float(row[e])
                after = before + delta * float(trace) * (float(c) - before)
                row[e] = after
                if after != before:
                    changes.append(EdgeChange(m_name, e, before, after, float(trace), float(c)))
    return out, changes
