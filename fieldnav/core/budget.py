"""Memory estimates for planning and analysis, so a grid that cannot fit is refused up front
with the estimate, in one sentence, instead of dying later in a MemoryError traceback.

The per-cell and per-pair figures were measured (peak RSS) on grids of 64² to 1024² cells
(plan) and 16² to 64² cells (analyze with two maps) and rounded up; see README, Hardening.
"""

from __future__ import annotations

import os
import resource
from pathlib import Path

import numpy as np

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid

BASE_BYTES = 250 * 1024**2  # the interpreter, numpy, numba and their caches
PLAN_BYTES_PER_CELL = 600  # grid, edge lists, kernel delays, wave state
PLAN_BYTES_PER_CELL_PER_MAP = 64  # one float64 per directed edge (8 per cell)
ANALYSIS_BYTES_PER_PAIR_PER_MAP = 96  # costs, lengths, pair indices, sorted copies
ENV_BUDGET = "FIELDNAV_MEMORY_BUDGET"  # bytes; caps the budget on a shared machine


def _meminfo_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_available() -> int | None:
    """What the cgroup (v2) still allows this process tree, if it sets a limit."""
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit == "max":
            return None
        current = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        return max(0, int(limit) - current)
    except (OSError, ValueError):
        return None


def _address_space_available() -> int | None:
    """What ``ulimit -v`` (RLIMIT_AS) still allows this process, if it sets a limit: numpy
    fails against it with free RAM to spare."""
    soft, _hard = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return max(0, soft - int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    return None


def available_bytes() -> int | None:
    """The memory this process can still use: the least of free RAM, the cgroup's allowance,
    the address space ``ulimit -v`` leaves and ``FIELDNAV_MEMORY_BUDGET``; None when none of
    them is known."""
    known = [v for v in (_meminfo_available(), _cgroup_available(), _address_space_available())
             if v is not None]
    env = os.environ.get(ENV_BUDGET)
    if env:
        try:
            known.append(int(float(env)))
        except ValueError:
            raise FieldnavError(f"{ENV_BUDGET} must be a number of bytes, got {env[:40]!r}") from None
    return min(known) if known else None


def plan_bytes(cells: int, maps: int) -> int:
    return BASE_BYTES + cells * (PLAN_BYTES_PER_CELL + PLAN_BYTES_PER_CELL_PER_MAP * maps)


def count_pairs(grid: Grid, min_separation: int) -> int:
    """Ordered pairs of active cells at Chebyshev distance >= ``min_separation``, counted with
    a 2-D prefix sum (no pair list is built)."""
    a = grid.active.reshape(grid.rows, grid.cols).astype(np.int64)
    n_active = int(a.sum())
    k = min_separation - 1  # cells within Chebyshev distance k of a start are too near
    s = np.zeros((grid.rows + 1, grid.cols + 1), dtype=np.int64)
    s[1:, 1:] = a.cumsum(0).cumsum(1)
    r, c = np.nonzero(a)
    r0, r1 = np.maximum(r - k, 0), np.minimum(r + k, grid.rows - 1) + 1
    c0, c1 = np.maximum(c - k, 0), np.minimum(c + k, grid.cols - 1) + 1
    near = s[r1, c1] - s[r0, c1] - s[r1, c0] + s[r0, c0]
    return int(n_active * n_active - near.sum())


def analysis_bytes(grid: Grid, min_separation: int, maps: int) -> int:
    pairs = count_pairs(grid, min_separation)
    threads = os.cpu_count() or 1
    per_start = 32 * grid.n * threads  # each worker's wave arrays
    return plan_bytes(grid.n, maps) + per_start + pairs * ANALYSIS_BYTES_PER_PAIR_PER_MAP * maps


def _gb(n: int) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e8 else f"{n / 1e6:.0f} MB"


def require(needed: int, what: str, culprit: str) -> None:
    """Refuse, in one sentence naming ``culprit``, work estimated to need more memory than is
    available."""
    have = available_bytes()
    if have is not None and needed > have:
        raise FieldnavError(
            f"{culprit}: {what} needs about {_gb(needed)} of memory, only {_gb(have)} is "
            "available; use a smaller grid (or fewer maps)"
        )
