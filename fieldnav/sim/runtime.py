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
import itertools
import math
import os
import threading
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.config import Section, load_yaml_mapping
from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import Site
from fieldnav.devices.gnss.driver import GnssConfig, GnssDriver
from fieldnav.devices.imu.driver import ImuConfig, ImuDriver
from fieldnav.devices.jackal_mcu.driver import PROTOCOL as JACKAL_MCU
from fieldnav.devices.lidar.driver import LidarConfig, LidarDriver
from fieldnav.devices.motors.driver import MotorsConfig, MotorsDriver
from fieldnav.devices.transport import NO_OBSERVER
from fieldnav.sim import affinity
from fieldnav.sim.clock import SimClock, SimStallError
from fieldnav.sim.emulators.base import Link, SerialEmulator, WorldSnapshot
from fieldnav.sim.emulators.gnss import GnssEmulator
from fieldnav.sim.emulators.imu import ImuEmulator
from fieldnav.sim.emulators.jackal_mcu import JackalMcuEmulator
from fieldnav.sim.emulators.lidar import LidarEmulator
from fieldnav.sim.emulators.motors import MotorsEmulator
from fieldnav.sim.physics import JackalModel, JackalState, teleport
from fieldnav.sim.sensors import Datum, LidarParams
from fieldnav.sim.world import World, parse_world

OnMessage = Callable[[str, float, Any, bytes], None]
_CHANNELS = itertools.count(1)
STREAMS = ("physics", "gnss", "imu", "lidar", "motors", "faults")


def rng_for(seed: int, name: str) -> np.random.Generator:
    """An independent stream per named consumer: adding a consumer never shifts the others."""
    ss = np.random.SeedSequence(entropy=seed, spawn_key=(zlib.crc32(name.encode()),))
    return np.random.default_rng(ss)


def world_of(site: Site) -> World:
    """The site's ``sim:`` world, or the ``<name>.sim.yaml`` next to the site file."""
    if site.sim is not None:
        source = site.sim_source or site.source  # the file the world is in
        return parse_world(Section(site.sim, source, "sim."))
    if site.path is not None:
        side = Path(site.path).with_name(f"{site.path.stem}.sim.yaml")
        if side.exists():
            return parse_world(Section(load_yaml_mapping(side), str(side), "sim."))
    raise FieldnavError(f"{site.source}: no sim: section (the simulated world); add one to "
                        f"simulate this site")


@dataclass
class SimDrivers:
    """The four real drivers built from :meth:`SimRuntime.device_settings`, attached."""

    gnss: GnssDriver
    imu: ImuDriver
    lidar: LidarDriver
    motors: MotorsDriver

    def connect(self) -> None:
        self.motors.start()
        self.gnss.start()
        self.imu.start()
        self.lidar.start()

    def close(self) -> None:
        for close in (self.lidar.close, self.imu.close, self.gnss.close, self.motors.close):
            close()

    def __enter__(self) -> SimDrivers:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimRuntime:
    """``with SimRuntime(site, seed) as sim: drivers = sim.make_drivers(cb); ...``"""

    def __init__(self, site: Site, seed: int = 0, *, world: World | None = None,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 physics_dt: float = 0.01, gnss_bestpos: bool = False, record: bool = False,
                 stall_timeout_s: float = 30.0, participant: bool = True,
                 one_cpu: bool = True) -> None:
        self.site = site
        self.seed = seed
        self.world = world if world is not None else world_of(site)
        self.dt = physics_dt
        self.stall_timeout_s = stall_timeout_s
        self.clock = SimClock()
        if participant:  # time stands still until this thread sleeps (or releases the clock)
            self.clock.register()
        self.rng = {name: rng_for(seed, name) for name in STREAMS}
        self.physics = JackalModel()
        x, y, heading_deg = start
        state = self.physics.initial_state(self.world, x, y, math.radians(heading_deg))
        self.snapshot = WorldSnapshot(0.0, state)
        self._settings = self._base_settings()
        lat, lon = site.grid.datum
        self.gnss = GnssEmulator(self.clock, Datum(lat, lon), self.rng["gnss"],
                                 bestpos=gnss_bestpos, tick_s=physics_dt, record=record)
        imu_cfg = self._config("imu")
        self.imu = ImuEmulator(self.clock, self.rng["imu"],
                               heading_offset_deg=site.heading_offset_deg,
                               imu_base_hz=imu_cfg.imu_base_rate_hz,
                               filter_base_hz=imu_cfg.filter_base_rate_hz,
                               tick_s=physics_dt, record=record)
        lid_cfg: LidarConfig = self._config("lidar_partial")
        self.lidar = LidarEmulator(self.clock, self.world, self.rng["lidar"],
                                   framing=lid_cfg.framing,
                                   params=LidarParams(mount_yaw_deg=lid_cfg.mount_yaw_deg),
                                   record=record)
        self.lidar_every = max(1, round(1.0 / (50.0 * physics_dt)))
        mot = self._settings["motors"]
        self.channel = f"fieldnav-sim-{os.getpid()}-{next(_CHANNELS)}"
        max_wheel = self.physics.params.max_speed_mps / self.physics.params.wheel_radius_m
        # a GNSS the MCU relays (devices.gnss.source: jackal-mcu) has no port of its own
        self.gnss_relayed = self._settings["gnss"].get("source", "port") != "port"
        self.mcu: JackalMcuEmulator | None = None
        self.motors: MotorsEmulator | JackalMcuEmulator
        if mot.get("protocol") == JACKAL_MCU:
            self.mcu = JackalMcuEmulator(
                self.clock, self.snapshot, self.rng["motors"],
                datum=Datum(lat, lon) if self.gnss_relayed else None,
                max_wheel_rad_s=max_wheel, tick_s=physics_dt, record=record)
            self.motors = self.mcu
            mot["port"] = self.mcu.path
            self.motors_every = 1
        else:
            mot["channel"] = self.channel
            mcfg: MotorsConfig = self._config("motors")
            self.motors = MotorsEmulator(
                self.clock, self.snapshot, self.channel, left_device=mcfg.left_device,
                right_device=mcfg.right_device, left_invert=mcfg.left_invert,
                right_invert=mcfg.right_invert, gear_ratio=mcfg.gear_ratio,
                wheel_radius_m=self.physics.params.wheel_radius_m, max_wheel_rad_s=max_wheel,
                command_timeout_s=mcfg.command_timeout_s, record=record,
                dbc=mcfg if mcfg.protocol == "dbc" else None)
            self.motors_every = max(1, round(1.0 / (mcfg.expected_hz * physics_dt)))
        # the serial lines in use, in the order their bytes go out each tick
        self.serial: list[SerialEmulator] = [self.imu]
        if not self.gnss_relayed:
            self.serial.append(self.gnss)
            self._settings["gnss"]["port"] = self.gnss.path
        if self.mcu is not None:
            self.serial.append(self.mcu)
        self._settings["imu"]["port"] = self.imu.path
        self._settings["lidar"]["host"] = "127.0.0.1"
        self._settings["lidar"]["port"] = self.lidar.port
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

    # -- settings ---------------------------------------------------------------------------------
    def _base_settings(self) -> dict[str, Any]:
        devs = copy.deepcopy(self.site.devices) if self.site.devices else {}
        out: dict[str, Any] = {}
        for name in ("gnss", "imu", "lidar", "motors"):
            d = devs.get(name)
            out[name] = dict(d) if isinstance(d, dict) else {}
        out["gnss"]["port"] = "<pty>"
        out["imu"]["port"] = "<pty>"
        out["lidar"].setdefault("cola", "b")
        out["lidar"]["host"] = "127.0.0.1"
        m = out["motors"]
        if m.get("protocol") == JACKAL_MCU:  # a stock Jackal's MCU on a pty
            m["port"] = "<pty>"
            if out["gnss"].get("source", "port") != "port":
                out["gnss"].pop("port", None)
            return out
        m["interface"] = "virtual"
        m["channel"] = "<virtual>"
        m.pop("bitrate", None)
        dbc = m.get("dbc")
        if isinstance(dbc, dict) and isinstance(dbc.get("file"), str):
            # absolute, so the settings recorded in a session parse wherever they are read
            base = Path(self.site.source).parent if self.site.path is None else self.site.path.parent
            dbc["file"] = str((base / dbc["file"]).resolve())
        return out

    def _section(self, name: str) -> Section:
        return Section(self._settings[name], f"{self.site.source} (simulated)", f"devices.{name}.")

    def _config(self, name: str) -> Any:
        if name == "imu":
            return ImuConfig.from_section(self._section("imu"))
        if name == "lidar_partial":
            return LidarConfig.from_section(self._section("lidar"))
        return MotorsConfig.from_section(self._section("motors"))

    def device_settings(self) -> dict[str, Any]:
        """The ``devices:`` mapping for the real drivers, endpoints pointing at the emulators."""
        return copy.deepcopy(self._settings)

    # -- drivers ----------------------------------------------------------------------------------
    def observer(self, device: str) -> Link | None:
        """The transport observer for the driver of ``device`` about to be built (the barrier
        waits for what it reports); None for a device whose emulator answers in the sender's
        thread (CAN), which needs no accounting."""
        links = {"gnss": self.gnss.link, "imu": self.imu.link, "lidar": self.lidar.link}
        if self.mcu is not None:
            links["motors"] = self.mcu.link
        link = links.get(device)
        return link.attach() if link is not None else None

    def make_drivers(self, on_message: OnMessage) -> SimDrivers:
        """The four real drivers on the simulated clock, built from :meth:`device_settings`."""
        s = {name: self._section_of(name) for name in ("gnss", "imu", "lidar", "motors")}
        obs = {name: self.observer(name) or NO_OBSERVER for name in s}
        return SimDrivers(
            gnss=GnssDriver(GnssConfig.from_section(s["gnss"]), on_message, clock=self.clock,
                            observer=obs["gnss"]),
            imu=ImuDriver(ImuConfig.from_section(s["imu"]), on_message, clock=self.clock,
                          observer=obs["imu"]),
            lidar=LidarDriver(LidarConfig.from_section(s["lidar"]), on_message, self.clock,
                              observer=obs["lidar"]),
            motors=MotorsDriver(MotorsConfig.from_section(s["motors"]), on_message, self.clock),
        )

    def _section_of(self, name: str) -> Section:
        return Section(self.device_settings()[name], f"{self.site.source} (simulated)",
                       f"devices.{name}.")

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
        self.motors.clear()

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
        links = [em.link for em in self.serial] + [self.lidar.link]
        with self.clock.cond:
            busy = [lk.describe() for lk in links if not lk.idle()]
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
        # serial host bytes not yet read end the wait too: _settle handles them
        return (all(em.link.idle() for em in self.serial) and self.lidar.link.idle()) \
            or any(em.host_read < em.link.host_sent for em in self.serial)

    def _tick(self, k: int, t: float) -> None:
        snap = self.snapshot
        if k > 0:
            left, right = self.motors.wheel_targets(t)
            state, currents = self.physics.step(snap.state, left, right, self.dt, self.world,
                                                self.rng["physics"])
            snap.state, snap.currents = state, currents
            self.motors.advance(self.dt)
        snap.t = t
        # the serial devices' bytes go out first: their drivers decode them while the LiDAR
        # ray-casts (a numba kernel that releases the GIL), on the other core if not one_cpu
        for em in self.serial:
            em.hold = True
        for em in self.serial:
            em.step(t, snap)
        for em in self.serial:
            em.flush()
        if k % self.motors_every == 0 and isinstance(self.motors, MotorsEmulator):
            self.motors.broadcast()  # DBC controllers send their status unasked
        if k % self.lidar_every == 0:
            self.lidar.step(t, snap)
            self.lidar.flush()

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
        """Raise what stopped the runtime thread, if anything did."""
        if self.error is not None:
            raise self.error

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

    # -- faults -----------------------------------------------------------------------------------
    def drop_lidar(self) -> bool:
        """Cut the LiDAR's TCP connection (the driver must reconnect)."""
        return self.lidar.drop_connection()

    def gnss_silence(self, seconds: float) -> None:
        """No GNSS output at all for ``seconds``."""
        self.gnss.silence(self.clock.now(), seconds)

    def gnss_lose_fix(self, seconds: float) -> None:
        """GGA quality 0 and RMC 'V' for ``seconds``."""
        self.gnss.lose_fix(self.clock.now(), seconds)

    def garbage(self, device: str, nbytes: int = 64) -> bytes:
        """Write ``nbytes`` of noise on a serial line (``gnss`` or ``imu``) now."""
        em = {"gnss": self.gnss, "imu": self.imu, "motors": self.mcu}.get(device)
        if em is None:
            raise ValueError(f"garbage goes on a serial line (gnss or imu), not {device!r}")
        noise = self.rng["faults"].integers(0, 256, nbytes, dtype=np.uint8).tobytes()
        em.send(noise)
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
            self.lidar.close()
            self.gnss.close()
            self.imu.close()
            self.motors.close()
        finally:
            if self._pinned:
                self._pinned = False
                affinity.unpin()

    def __enter__(self) -> SimRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def counts(self) -> dict[str, int]:
        """What each emulator has emitted (messages on the wire)."""
        return {"gnss_epochs": self.gnss.epochs, "imu_packets": self.imu.packets,
                "lidar_scans": self.lidar.scans,
                "motors_requests": self.motors.requests if isinstance(self.motors, MotorsEmulator)
                else 0,
                "motors_commands": self.motors.commands if isinstance(self.motors, MotorsEmulator)
                else len(self.motors.drives)}
