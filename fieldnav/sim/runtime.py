"""The simulator runtime: world + Jackal + four device emulators, in lockstep with a SimClock.

Lockstep: a runtime thread owns simulated time. It moves it to the next event (the next physics
tick, every ``physics_dt``, or the earliest wake time of a thread sleeping on the clock). At a
tick it steps the physics and writes every byte due at that time (IMU each tick, LiDAR every
other, GNSS on its log periods), then waits until each attached driver has read, decoded and
delivered all of it, then wakes the sleepers due, then waits until every participant thread is
asleep again (or blocked in ``join``) and every byte the drivers wrote to a serial device has
been handled by its emulator. Only then does time move on. Nothing depends on how fast threads
run, so a seed gives the same bytes and the same timestamps every run.

The thread that creates the runtime is a participant from the start (``participant=True``):
time stands still while it builds and connects drivers, and moves while it sleeps on the clock
(e.g. in :meth:`run_for`). If another thread drives the simulation, pass ``participant=False``
or call ``runtime.clock.release()`` from the creating thread.
"""

from __future__ import annotations

import copy
import math
import threading
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

from fieldnav.core.config import Section
from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import Site, sim_world_mapping
from fieldnav.devices.kind import Drive, Driver, DriverContext
from fieldnav.devices.registry import KINDS
from fieldnav.devices.transport import NO_OBSERVER
from fieldnav.rig.robot import parse_devices
from fieldnav.sim import affinity
from fieldnav.sim.clock import SimClock, SimStallError
from fieldnav.sim.emulators.base import Link, SerialEmulator, WorldSnapshot
from fieldnav.sim.emulators.kind import EmulatorContext, SimDevice, Wheels
from fieldnav.sim.emulators.registry import EMULATORS
from fieldnav.sim.physics import JackalModel, JackalState, teleport
from fieldnav.sim.sensors import Datum
from fieldnav.sim.world import World, parse_world

OnMessage = Callable[[str, float, Any, bytes], None]
RUNTIME_STREAMS = ("physics", "faults")  # the runtime's own random streams (devices: by name)


def rng_for(seed: int, name: str) -> np.random.Generator:
    """An independent stream per named consumer: adding a consumer never shifts the others."""
    ss = np.random.SeedSequence(entropy=seed, spawn_key=(zlib.crc32(name.encode()),))
    return np.random.default_rng(ss)


# the simulator's rasters (terrain, vegetation, their pyramids) keep about 31 B a cell (Aldrich
# Park: 19.8 MB for 638,001 cells), more while they are built: this is a 400 m x 400 m world at
# 0.1 m, about 0.5 GB kept (the sites here: 0.6-0.8 M cells)
MAX_RASTER_CELLS = 16_000_000


def world_of(site: Site) -> World:
    """The site's ``sim:`` world, or the ``<name>.sim.yaml`` next to the site file; refused in
    one sentence if its raster would not fit (a grid of 100 km spacing is a valid site)."""
    found = sim_world_mapping(site)
    if found is None:
        raise FieldnavError(f"{site.source}: no sim: section (the simulated world); add one to "
                            f"simulate this site")
    mapping, source = found  # source: the file the world is in
    world = parse_world(Section(mapping, source, "sim."))
    check_raster_size(world, source)
    return world


def check_raster_size(world: World, source: str) -> None:
    """One sentence, before anything is built, if the world's raster would not fit."""
    xmin, ymin, xmax, ymax = world.bounds()
    res = world.raster_res_m
    # Python floats: inf, not a numpy warning, when a coordinate near 1e308 overflows them
    wide, high = float(xmax) - float(xmin), float(ymax) - float(ymin)
    estimate = (wide / res + 1) * (high / res + 1)
    cells = (math.ceil(wide / res) + 1) * (math.ceil(high / res) + 1) if estimate < 1e15 \
        else estimate  # exact, unless too large for the sentence to print it
    if cells > MAX_RASTER_CELLS:
        raise FieldnavError(
            f"{source}: the simulated world spans {_metres(wide)} x {_metres(high)}, "
            f"{_count(cells)} raster cells of {res:g} m, more than the simulator holds "
            f"({MAX_RASTER_CELLS:,}); simulate a smaller grid, or set sim.raster_res_m coarser")


def _metres(v: float) -> str:
    """``1,234 m``; ``1.2e+12 m`` where the digits would run on; a span that overflowed."""
    if not math.isfinite(v):
        return "more than 1e308 m"
    return f"{v:,.0f} m" if v < 1e9 else f"{v:.2g} m"


def _count(cells: float) -> str:
    if not math.isfinite(cells):
        return "countless"
    return f"{cells:,.0f}" if cells < 1e12 else f"about {cells:.2g}"


class SimDrivers:
    """The real drivers built from :meth:`SimRuntime.device_settings`, attached to the
    emulators: ``drivers["lidar"]``, ``drivers.drive`` (the one that moves the robot)."""

    def __init__(self, drivers: dict[str, Driver], drive: str) -> None:
        self._drivers = drivers
        # the drive first (as the robot does not, but safe: it takes commands before moving)
        self._order = [drive] + [n for n in drivers if n != drive]
        self.drive = cast(Drive, drivers[drive])

    def __getitem__(self, name: str) -> Any:
        return self._drivers[name]

    def connect(self) -> None:
        for name in self._order:
            self._drivers[name].start()

    def close(self) -> None:
        for name in reversed(self._order):
            self._drivers[name].close()

    def __enter__(self) -> SimDrivers:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimRuntime:
    """``with SimRuntime(site, seed) as sim: drivers = sim.make_drivers(cb); ...``

    The emulators come from :mod:`fieldnav.sim.emulators.registry`, one per device kind, built
    behind the site's own device settings (endpoints replaced); ``emulator_options`` passes
    emulator-specific options by device (e.g. ``{"gnss": {"bestpos": True}}``). With
    ``in_process`` the serial devices and the LiDAR reach their drivers through in-process lines
    (:mod:`fieldnav.sim.emulators.inprocess`) instead of pseudo-terminals and a loopback socket:
    the same bytes at the same instants, without a reader thread waking for each burst.
    """

    def __init__(self, site: Site, seed: int = 0, *, world: World | None = None,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 physics_dt: float = 0.01, record: bool = False,
                 emulator_options: dict[str, dict[str, Any]] | None = None,
                 stall_timeout_s: float = 30.0, participant: bool = True,
                 one_cpu: bool = True, in_process: bool = False) -> None:
        self.site = site
        self.seed = seed
        self.world = world if world is not None else world_of(site)
        self.dt = physics_dt
        self.stall_timeout_s = stall_timeout_s
        self.in_process = in_process
        self.clock = SimClock()
        if participant:  # time stands still until this thread sleeps (or releases the clock)
            self.clock.register()
        self.rng = {name: rng_for(seed, name) for name in RUNTIME_STREAMS}
        self.physics = JackalModel()
        x, y, heading_deg = start
        state = self.physics.initial_state(self.world, x, y, math.radians(heading_deg))
        self.snapshot = WorldSnapshot(0.0, state)
        self._source = f"{site.source} (simulated)"
        self.devices: dict[str, SimDevice] = {}
        self._settings: dict[str, Any] = {}
        try:
            self._build_emulators(record, emulator_options or {})
        except BaseException:
            self._close_emulators()
            raise
        self.serial: list[SerialEmulator] = [d.serial for d in self.devices.values()
                                             if d.serial is not None]
        self._links: list[Link] = [lk for d in self.devices.values() for lk in d.links()]
        self._ticks = [d.tick for d in self.devices.values() if d.tick is not None]
        wheels = [d.wheels for d in self.devices.values() if d.wheels is not None]
        if len(wheels) != 1:
            raise FieldnavError(f"{site.source}: the simulator needs exactly one device that "
                                f"drives the wheels, not {len(wheels)}")
        self.wheels: Wheels = wheels[0]
        self._k = 0  # index of the next physics tick
        self._closing = False
        self.error: BaseException | None = None
        # every thread of the process (the emulators' too) onto one CPU, and the threads started
        # from here on with it; last, so a failure above leaves nothing to undo (see affinity)
        self.cpu = affinity.pin() if one_cpu else None
        self._pinned = one_cpu
        self._thread = threading.Thread(target=self._run, name="fieldnav-sim-runtime",
                                        daemon=True)
        self._thread.start()

    # -- emulators and settings -------------------------------------------------------------------
    def _build_emulators(self, record: bool, options: dict[str, dict[str, Any]]) -> None:
        """Point every device's settings at an emulator and build the emulators behind them;
        a device another one's link carries gets none (its carrier is told)."""
        site = self.site
        site_dir = Path(site.source).parent if site.path is None else site.path.parent
        devs = copy.deepcopy(site.devices) if site.devices else {}
        for em in EMULATORS:
            d = devs.get(em.name)
            self._settings[em.name] = dict(d) if isinstance(d, dict) else {}
            em.prepare(self._settings[em.name], site_dir)
        configs = parse_devices(self._settings, self._source)
        carries: dict[str, list[str]] = {}
        for k in KINDS:
            relay = k.relayed_by(configs.of(k.name))
            if relay is not None:
                carries.setdefault(relay, []).append(k.name)
        relayed = {name for names in carries.values() for name in names}
        lat, lon = site.grid.datum
        for em in EMULATORS:
            if em.name in relayed:
                continue
            ctx = EmulatorContext(
                clock=self.clock, world=self.world, snapshot=self.snapshot,
                rng=rng_for(self.seed, em.name), datum=Datum(lat, lon),
                heading_offset_deg=site.heading_offset_deg, physics=self.physics.params,
                tick_s=self.dt, record=record, site_dir=site_dir, source=self._source,
                carries=tuple(carries.get(em.name, ())), options=options.get(em.name, {}),
                in_process=self.in_process)
            self.devices[em.name] = em.build(ctx, self._settings[em.name])

    def emulator(self, device: str) -> Any:
        """The emulator standing in for ``device`` (its faults and counters are its own)."""
        d = self.devices.get(device)
        if d is None:
            raise FieldnavError(f"no emulator stands in for {device!r} "
                                f"(emulated: {', '.join(self.devices)})")
        return d.emulator

    def device_settings(self) -> dict[str, Any]:
        """The ``devices:`` mapping for the real drivers, endpoints pointing at the emulators."""
        return copy.deepcopy(self._settings)

    # -- drivers ----------------------------------------------------------------------------------
    def observer(self, device: str) -> Link | None:
        """The transport observer for the driver of ``device`` about to be built (the barrier
        waits for what it reports); None for a device whose emulator answers in the sender's
        thread (CAN), which needs no accounting."""
        d = self.devices.get(device)
        link = d.link if d is not None else None
        return link.attach() if link is not None else None

    def make_drivers(self, on_message: OnMessage) -> SimDrivers:
        """Every device kind's real driver on the simulated clock, built from
        :meth:`device_settings` as the robot builds them."""
        configs = parse_devices(self.device_settings(), self._source)
        drivers = {k.name: k.driver(configs.of(k.name), DriverContext(
            on_message, self.clock, self.observer(k.name) or NO_OBSERVER)) for k in KINDS}
        return SimDrivers(drivers, next(k.name for k in KINDS if k.drives))

    # -- the world --------------------------------------------------------------------------------
    @property
    def state(self) -> JackalState:
        return self.snapshot.state

    def now(self) -> float:
        return self.clock.now()

    def teleport(self, x: float, y: float, yaw_rad: float | None = None) -> None:
        """Put the robot at rest somewhere else (call while time stands still, i.e. from a
        participant thread between sleeps); the wheels' set-points are cleared too."""
        self.snapshot.state = teleport(self.snapshot.state, self.physics, self.world, x, y,
                                       yaw_rad)
        self.wheels.clear()

    def skip_to(self, t: float) -> None:
        """Jump simulated time forward to ``t`` with nothing emitted in between (e.g. between
        trials); call from a participant while time stands still. Sleepers due are woken."""
        with self.clock.cond:
            if t <= self.clock.now():
                return
            self.clock.set_time(round(t, 9))
            self._k = math.ceil(round(t / self.dt, 9))
            self.snapshot.t = t
            self.clock.cond.notify_all()

    # -- lockstep ---------------------------------------------------------------------------------
    def _stuck(self) -> str:
        with self.clock.cond:
            busy = [lk.describe() for lk in self._links if not lk.idle()]
        return f"; devices: {'; '.join(busy)}" if busy else ""

    def _settle(self) -> None:
        """Wait until all participants and links are idle and host bytes are handled."""
        while True:
            self.clock.wait_idle(self._links_idle_or_host, self.stall_timeout_s, self._stuck)
            if self._closing or self.clock.closed:
                return
            now = self.clock.now()
            got = False
            for em in self.serial:
                if em.host_pending():
                    got = em.poll_host(now) or got
            if not got:
                return

    def _links_idle_or_host(self) -> bool:
        # serial host bytes not yet read end the wait too: _settle handles them (plain loops:
        # this runs a few hundred times a simulated second)
        for lk in self._links:
            if not lk.idle():
                break
        else:
            return True
        return any(em.host_read < em.link.host_sent for em in self.serial)

    def _tick(self, k: int, t: float) -> None:
        snap = self.snapshot
        if k > 0:
            left, right = self.wheels.wheel_targets(t)
            state, currents = self.physics.step(snap.state, left, right, self.dt, self.world,
                                                self.rng["physics"])
            snap.state, snap.currents = state, currents
            self.wheels.advance(self.dt)
        snap.t = t
        # the serial devices' bytes go out first: their drivers decode them while the LiDAR
        # ray-casts (a numba kernel that releases the GIL), on the other core if not one_cpu
        for em in self.serial:
            em.hold = True
        for em in self.serial:
            em.step(t, snap)
        for em in self.serial:
            em.flush()
        for tick in self._ticks:
            tick(k, t, snap)

    def _run(self) -> None:
        clock = self.clock
        try:
            while not self._closing:
                self._settle()
                if self._closing or clock.closed:
                    break
                wake = clock.next_wake()
                if wake is None:
                    clock.wait_sleeper(0.1)
                    continue
                t_tick = round(self._k * self.dt, 9)
                if wake < t_tick:
                    clock.advance_to(wake)
                    continue
                clock.set_time(t_tick)
                self._tick(self._k, t_tick)
                self._k += 1
                self._settle()
                clock.advance_to(t_tick)
        except SimStallError as exc:
            self.error = exc
        except BaseException as exc:
            self.error = exc
        finally:
            clock.close()

    def check(self) -> None:
        """Raise what stopped the runtime thread, if anything did; a runtime whose time stopped
        without an error (closed under a running trial) is an error too."""
        if self.error is not None:
            raise self.error
        if self.clock.closed and not self._closing:
            raise FieldnavError("the simulator stopped: its runtime thread is gone")

    # -- helpers for tests and the benchmark ------------------------------------------------------
    def run_for(self, seconds: float, command_fn: Callable[[float], None] | None = None,
                hz: float = 10.0) -> None:
        """Let ``seconds`` of simulated time pass; ``command_fn(t)`` is called at ``hz``.

        The calling thread is the control thread: it sleeps on the clock between calls, so
        e.g. ``command_fn = lambda t: motors.command(0.5, 0.0)`` drives at 10 Hz.
        """
        clock = self.clock
        end = round(clock.now() + seconds, 9)
        period = 1.0 / hz
        next_t = clock.now()
        while True:
            self.check()
            if clock.closed:
                raise FieldnavError("the simulator is closed")
            now = clock.now()
            if now >= end:
                return
            if command_fn is not None and now >= next_t - 1e-9:
                command_fn(now)
                next_t = round(next_t + period, 9)
            target = min(next_t, end) if command_fn is not None else end
            clock.sleep(max(target - now, 1e-9))

    # -- faults ---------------------------------------------------------------------------------
    def garbage(self, device: str, nbytes: int = 64) -> bytes:
        """Write ``nbytes`` of noise on ``device``'s serial line now (other faults are the
        emulators' own: ``runtime.emulator("gnss").silence(runtime.now(), 2.0)``)."""
        d = self.devices.get(device)
        if d is None or d.serial is None:
            serial = ", ".join(n for n, x in self.devices.items() if x.serial is not None)
            raise ValueError(f"garbage goes on a serial line ({serial}), not {device!r}")
        noise = self.rng["faults"].integers(0, 256, nbytes, dtype=np.uint8).tobytes()
        d.serial.send(noise)
        return noise

    # -- life cycle -------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop time, the runtime thread and every emulator; quick and leaves no threads."""
        if self._closing:
            return
        self._closing = True
        try:
            self.clock.close()
            self._thread.join(timeout=5.0)
            self._close_emulators()
        finally:
            if self._pinned:
                self._pinned = False
                affinity.unpin()

    def __enter__(self) -> SimRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _close_emulators(self) -> None:
        for d in reversed(list(self.devices.values())):
            d.close()

    def counts(self) -> dict[str, int]:
        """What each emulator has emitted (messages on the wire)."""
        out: dict[str, int] = {}
        for d in self.devices.values():
            out.update(d.counts())
        return out
