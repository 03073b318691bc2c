"""The simulator as a *rig* for ``explore --sim`` and ``doctor --sim``: a :class:`SimRuntime`
whose emulated endpoints replace the site's devices.

Every trial gets a fresh runtime (world, emulators, clock), seeded from the session seed and the
trial number and started with the robot at rest where the previous trial left it, on the next
whole simulated second.  A trial therefore depends only on (seed, trial, where it starts), which
is exactly what a checkpoint records: a resumed session continues as an uninterrupted one would.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from fieldnav.clock import Clock
from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import Site
from fieldnav.devices.transport import TransportObserver
from fieldnav.log.timebase import SIM_EPOCH_NS, TimeBase
from fieldnav.rig.robot import DevicesConfig, parse_devices
from fieldnav.sim.runtime import SimRuntime, world_of

SETTLE_S = 1.0  # simulated seconds between trials: every trial starts on a whole second
TRANSPORTS = ("in-process", "os")
"""How the emulators' bytes reach the drivers: in-process lines into the drivers' receive paths
(the default: fast), or the OS transports (pseudo-terminals, a loopback TCP socket); the same
seed gives the same bytes, logs and checkpoints over either (tested). CAN is python-can's
virtual bus over the OS transports and the simulator's own python-can bus in-process
(:mod:`fieldnav.sim.emulators.can_inprocess`)."""


def check_transport(transport: str | None) -> str:
    """The transport ``--sim-transport`` names (default: in-process); a clear error for a name
    that is not one."""
    if transport is None:
        return TRANSPORTS[0]
    if transport not in TRANSPORTS:
        raise FieldnavError(f"--sim-transport must be one of {', '.join(TRANSPORTS)}, "
                            f"got {transport!r}")
    return transport


def check_sim_site(site: Site) -> None:
    """A clear error now, before any file is written, if the site has no simulated world."""
    world_of(site)


def start_pose(site: Site) -> tuple[float, float, float]:
    """Where the simulated robot starts a session: the first active cell, facing north."""
    g = site.grid
    first = int(next(i for i in range(g.n) if g.active[i]))
    return float(g.xy[first, 0]), float(g.xy[first, 1]), 0.0


def trial_seed(seed: int, trial: int) -> int:
    """The simulator's seed for one trial of a session."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


class SimRig:
    def __init__(self, site: Site, seed: int, epoch_ns: int = SIM_EPOCH_NS,
                 transport: str = "in-process") -> None:
        self.site = site
        self.seed = seed
        self.in_process = check_transport(transport) == "in-process"
        self.timebase = TimeBase.simulated(epoch_ns)  # deterministic: same seed, same bytes
        self._world = world_of(site)
        self._last: dict[str, Any] | None = None
        self.runtime: SimRuntime | None = None
        self._open(0, None)

    def _open(self, trial: int, snap: dict[str, Any] | None) -> None:
        if self.runtime is not None:
            self.runtime.close()
        if snap is None:
            x, y, heading_deg = start_pose(self.site)
            t = 0.0
        else:
            x, y, heading_deg = snap["x"], snap["y"], math.degrees(snap["yaw"])
            t = float(math.floor(snap["t"]) + SETTLE_S)
        rt = SimRuntime(self.site, trial_seed(self.seed, trial), world=self._world,
                        start=(x, y, heading_deg), in_process=self.in_process)
        rt.skip_to(t)  # nothing happens before: this (busy) thread holds time still
        self.runtime = rt
        self.clock: Clock = rt.clock
        self.devices: DevicesConfig = parse_devices(rt.device_settings(),
                                                    f"{self.site.source} (simulated)")

    def observer(self, device: str) -> TransportObserver | None:
        assert self.runtime is not None
        return self.runtime.observer(device)

    def snapshot(self) -> dict[str, Any]:
        """The simulated robot at the end of a trial (stored in the checkpoint)."""
        assert self.runtime is not None
        self.runtime.check()
        s = self.runtime.state
        snap = {"t": float(self.runtime.clock.now()), "x": s.x, "y": s.y, "yaw": s.yaw}
        self._last = snap
        return snap

    def check(self) -> None:
        """Raise what stopped the simulator (e.g. :class:`SimStallError`), if anything did."""
        if self.runtime is not None:
            self.runtime.check()

    def begin_trial(self, trial: int, restore: dict[str, Any] | None) -> None:
        """A fresh world for this trial, the robot at rest where the last one left it."""
        self._open(trial, restore if restore is not None else self._last)

    def close(self) -> None:
        if self.runtime is not None:
            self.runtime.close()
            self.runtime = None


@contextlib.contextmanager
def simulated_rig(site: Site, seed: int = 0,
                  transport: str = "in-process") -> Iterator[SimRig]:
    """A simulated rig that is closed on exit (``doctor --sim``)."""
    rig = SimRig(site, seed, transport=transport)
    try:
        yield rig
    finally:
        rig.close()
