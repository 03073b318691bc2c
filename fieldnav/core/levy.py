"""Lévy-flight destinations (SPEC 7.1, Mantegna's algorithm)."""

from __future__ import annotations

import math

import numpy as np

from fieldnav.core.grid import Grid
from fieldnav.core.params import ExplorationParams


def mantegna_sigma(beta: float) -> float:
    num = math.gamma(1 + beta) * math.sin(math.pi * beta / 2)
    den = math.gamma((1 + beta) / 2) * beta * 2 ** ((beta - 1) / 2)
    return float((num / den) ** (1 / beta))


def levy_destination(
    grid: Grid, current: int, rng: np.random.Generator, params: ExplorationParams
) -> int:
    """Next destination: current cell + a rounded Lévy step per axis (row, col).

    Draw order per attempt: u (row, col) ~ N(0, sigma_u), then v (row, col) ~ N(0, 1).  Steps are
    rounded half away from zero.  Resample until the cell is active and more than one cell away
    (Euclidean, in cells); after ``max_draws`` attempts take a uniformly random such cell.
    """
    sigma = mantegna_sigma(params.beta)
    r0, c0 = grid.cell(current)
    for _ in range(params.max_draws):
        u = rng.normal(0.0, sigma, size=2)
        v = rng.normal(0.0, 1.0, size=2)
        step = params.step_scale * u / np.abs(v) ** (1.0 / params.beta)
        if not np.all(np.isfinite(step)):
            continue
        dr, dc = (int(math.copysign(math.floor(abs(x) + 0.5), x)) for x in step)
        r, c = r0 + dr, c0 + dc
        if grid.is_active(r, c) and math.hypot(dr, dc) > 1.0:
            return grid.index(r, c)
    rows, cols = np.divmod(np.arange(grid.n), grid.cols)
    far = grid.active & (np.hypot(rows - r0, cols - c0) > 1.0)
    choices = np.nonzero(far)[0]
    if choices.size == 0:
        choices = np.nonzero(grid.active & (np.arange(grid.n) != current))[0]
    return int(rng.choice(choices))
