"""An emulator kind: how the simulator stands in for one device kind, behind one object.

The simulator's counterpart of :class:`fieldnav.devices.kind.DeviceKind`: each emulator module
exposes one :class:`EmulatorKind` for the device kind of the same name, and
:mod:`fieldnav.sim.emulators.registry` lists them. The runtime loops over the registry: it asks
each kind to point the device's settings at a simulated endpoint (:meth:`EmulatorKind.prepare`),
then to build the emulator behind it (:meth:`EmulatorKind.build`), and drives what comes back
(:class:`SimDevice`) without knowing which device it is. A device whose data another device's
link carries (a stock Jackal's GNSS through its MCU) gets no emulator of its own; its carrier's
build is told (``EmulatorContext.carries``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import Link, SerialEmulator, WorldSnapshot
from fieldnav.sim.physics import JackalParams
from fieldnav.sim.sensors import Datum
from fieldnav.sim.world import World


class Wheels(Protocol):
    """The emulated device that turns the wheels (the motor controllers, or the MCU)."""

    def wheel_targets(self, t: float) -> tuple[float, float]: ...

    def advance(self, dt: float) -> None: ...

    def clear(self) -> None: ...


@dataclass(frozen=True)
class EmulatorContext:
    """What an emulator is built with besides its device's settings."""

    clock: SimClock
    world: World
    snapshot: WorldSnapshot  # the robot as of the last physics step
    rng: np.random.Generator  # this device's own random stream
    datum: Datum  # lat/lon of cell (0, 0)
    heading_offset_deg: float
    physics: JackalParams
    tick_s: float  # the physics step
    record: bool  # keep every byte written to the host (tests)
    site_dir: Path  # relative files in the settings (a DBC) are relative to this
    source: str  # the site file, for messages about the settings
    carries: tuple[str, ...] = ()  # other devices whose data this device's link carries
    in_process: bool = False  # in-process lines instead of the OS transports (see inprocess)
    options: Mapping[str, Any] = field(default_factory=dict)  # emulator-specific (tests)


@dataclass
class SimDevice:
    """One emulated device as the runtime drives it."""

    name: str  # the device (the site's devices.<name>)
    emulator: Any  # the emulator object itself (its faults and counters are its own)
    close: Callable[[], None]
    counts: Callable[[], dict[str, int]]  # what it has emitted, for the benchmark
    link: Link | None = None
    """The observer handed to the device's driver (the barrier waits for what it reports), or
    None: the emulator answers in the sender's thread (CAN) and needs no accounting."""
    serial: SerialEmulator | None = None
    """A serial line: its bytes go out first in each tick, before the other devices' work, and
    the bytes the driver writes to it are handled before time moves on."""
    tick: Callable[[int, float, WorldSnapshot], None] | None = None
    """Per-tick work besides a serial line's (``tick(k, t, snapshot)``): a scan every other
    tick, a CAN broadcast at the controllers' rate."""
    wheels: Wheels | None = None  # set for the one device that drives

    def links(self) -> tuple[Link, ...]:
        return (self.link,) if self.link is not None else ()


@dataclass(frozen=True)
class EmulatorKind:
    """How the simulator emulates one device kind (see the module docstring)."""

    name: str  # the device kind's name (fieldnav.devices.registry)
    prepare: Callable[[dict[str, Any], Path], None]
    """``prepare(settings, site_dir)``: point the device's settings (a copy of the site's, or
    {} if the site has none) at simulated endpoints, with placeholders where the real endpoint
    is only known once the emulator exists; the result must parse as the device's config."""
    build: Callable[[EmulatorContext, dict[str, Any]], SimDevice]
    """``build(context, settings)``: the emulator behind the prepared settings; writes its real
    endpoint (pty path, TCP port, CAN channel) into ``settings``."""


def every_ticks(hz: float, tick_s: float) -> int:
    """Ticks between two outputs of a device at ``hz`` (at least 1)."""
    return max(1, round(1.0 / (hz * tick_s)))
