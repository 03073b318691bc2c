"""Where the simulator's time goes: the profile in the README's "The simulator, profiled".

Prints one JSON object with, all as CPU time:

- ``handoffs``: one round trip between two threads through a pseudo-terminal (what a reader
  woken by a pty costs) against one through a condition variable, and one sleep-and-wake cycle
  of a participant on the simulated clock (what the motor poll and the control loop pay);
- ``threads``: CPU milliseconds per simulated second of each thread during the scripted drive of
  ``benchmarks/sim.py``, over both transports (the baseline: the OS transports);
- ``tick``: inside the runtime's tick, per device, over the in-process lines;
- ``pieces``: each piece timed alone in a loop (hot caches, so about half of what it costs
  between the others), in ms per simulated second at its device's rate, the robot's sample
  converters (decoded message -> samples) among them;
- ``world``: CPU seconds to build each shipped world's raster (every session pays it once, at
  its start), the least of five builds;
- ``explore``: CPU seconds per thread of a short ``explore --sim`` session, and the share of the
  explore thread's drive loop spent writing the trial log (a second run under ``cProfile`` with
  a per-thread CPU timer, so that share is of profiled time).

    python benchmarks/sim_profile.py [--seconds 60] [--trials 3] [--sections pieces ...]
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import cProfile
import io
import json
import os
import pstats
import select
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from sim import ROOT, control  # benchmarks/sim.py beside this file: its scripted drive

from fieldnav.core.params import ObstacleCostParams
from fieldnav.core.site import Site, load_site
from fieldnav.devices.imu.mip import MipDecoder
from fieldnav.devices.kind import SiteFrame
from fieldnav.devices.lidar.cola import ColaDecoder
from fieldnav.devices.samples import ScanSample
from fieldnav.rig.robot import SampleConverter, parse_devices
from fieldnav.sim import affinity
from fieldnav.sim.clock import SimClock
from fieldnav.sim.runtime import SimRuntime, world_of
from fieldnav.sim.world import World
from fieldnav.trial.costs import obstacle_in_scan

TICK = os.sysconf("SC_CLK_TCK")


def best_cpu_s(fn: Callable[[], object], n: int, repeats: int = 5) -> float:
    """Least CPU seconds per call of ``fn`` over ``repeats`` loops of ``n`` calls."""
    best = float("inf")
    for _ in range(repeats):
        c0 = time.thread_time()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time() - c0) / n)
    return best


# -- hand-offs ------------------------------------------------------------------------------------
def handoffs(n: int = 5000) -> dict[str, float]:
    """Both threads on one CPU, as the simulator runs them (fieldnav.sim.affinity)."""
    affinity.pin()
    try:
        return _handoffs(n)
    finally:
        affinity.unpin()


def _handoffs(n: int) -> dict[str, float]:
    state = [0]
    cond = threading.Condition()

    def echo() -> None:
        with cond:
            for _ in range(n):
                while state[0] != 1:
                    cond.wait()
                state[0] = 0
                cond.notify_all()

    th = threading.Thread(target=echo)
    th.start()
    w0, c0 = time.perf_counter(), time.process_time()
    with cond:
        for _ in range(n):
            state[0] = 1
            cond.notify_all()
            while state[0] != 0:
                cond.wait()
    th.join()
    cond_wall, cond_cpu = (time.perf_counter() - w0) / n, (time.process_time() - c0) / n

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)

    def reader() -> None:
        for _ in range(n):
            select.select([slave], [], [])
            os.read(slave, 4096)
            with cond:
                state[0] = 2
                cond.notify_all()

    th = threading.Thread(target=reader)
    th.start()
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        with cond:
            state[0] = 0
            os.write(master, b"x" * 100)
            while state[0] != 2:
                cond.wait()
    th.join()
    pty_wall, pty_cpu = (time.perf_counter() - w0) / n, (time.process_time() - c0) / n
    os.close(master)
    os.close(slave)

    clock = SimClock()

    def participant() -> None:
        ev = clock.event()
        for _ in range(n):
            ev.wait(0.02)

    th = threading.Thread(target=participant)
    th.start()
    while clock.sleeping == 0:
        time.sleep(0.001)
    c0 = time.process_time()
    while th.is_alive():
        clock.wait_idle(None, 30.0)
        wake = clock.next_wake()
        if wake is None:
            clock.wait_sleeper(0.05)
            continue
        clock.advance_to(wake)
    sleep_wake_cpu = (time.process_time() - c0) / n
    th.join()
    us = 1e6
    return {"pty_round_trip_wall_us": round(pty_wall * us, 1),
            "pty_round_trip_cpu_us": round(pty_cpu * us, 1),
            "condition_round_trip_wall_us": round(cond_wall * us, 1),
            "condition_round_trip_cpu_us": round(cond_cpu * us, 1),
            "sim_clock_sleep_wake_cpu_us": round(sleep_wake_cpu * us, 1)}


# -- threads of the drive -----------------------------------------------------------------------
def thread_cpu() -> dict[str, float]:
    """CPU seconds so far of every live thread, by name."""
    out: dict[str, float] = {}
    for th in threading.enumerate():
        try:
            with open(f"/proc/self/task/{th.native_id}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        out[th.name] = (int(fields[11]) + int(fields[12])) / TICK
    return out


@contextlib.contextmanager
def drive(site: Site, world: World, in_process: bool) -> Iterator[tuple[SimRuntime, Any]]:
    with SimRuntime(site, 1, world=world, start=(10.0, 10.0, 0.0),
                    in_process=in_process) as rt:
        drivers = rt.make_drivers(lambda *a: None)
        with drivers:
            rt.run_for(1.0, lambda t: drivers.drive.command(*control(t)))  # started, warm
            yield rt, drivers


def threads(site: Site, world: World, seconds: float, in_process: bool) -> dict[str, float]:
    with drive(site, world, in_process) as (rt, drivers):
        a = thread_cpu()
        rt.run_for(seconds, lambda t: drivers.drive.command(*control(t)))
        b = thread_cpu()
    per = {name: round(1e3 * (b[name] - a[name]) / seconds, 1) for name in b if name in a}
    return {"total": round(sum(per.values()), 1), **dict(sorted(per.items()))}


def tick_parts(site: Site, world: World, seconds: float) -> dict[str, float]:
    """CPU inside the runtime's tick by part, timed around the pieces the tick calls."""
    acc: collections.Counter[str] = collections.Counter()
    with drive(site, world, in_process=True) as (rt, drivers):
        def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
            def run(*args: Any) -> Any:
                c0 = time.thread_time()
                try:
                    return fn(*args)
                finally:
                    acc[name] += time.thread_time() - c0
            return run

        rt.physics.step = timed("physics", rt.physics.step)  # type: ignore[method-assign]
        for em in rt.serial:
            em.step = timed(f"{em.name} emulate", em.step)  # type: ignore[method-assign]
            em.flush = timed(f"{em.name} decode + deliver", em.flush)  # type: ignore[method-assign]
        rt._ticks = [timed("lidar scan + encode + decode + deliver", t) for t in rt._ticks]
        rt._tick = timed("whole tick", rt._tick)  # type: ignore[method-assign]
        rt.run_for(seconds, lambda t: drivers.drive.command(*control(t)))
    return {k: round(1e3 * v / seconds, 2) for k, v in acc.most_common()}


def pieces(site: Site, world: World) -> dict[str, float]:
    """Each piece alone, hot: ms of CPU per simulated second at the device's rate."""
    out: dict[str, float] = {}

    def put(name: str, fn: Callable[[], object], hz: float, n: int = 500) -> None:
        out[name] = round(best_cpu_s(fn, n) * hz * 1e3, 2)

    with drive(site, world, in_process=True) as (rt, drivers):
        snap, rng = rt.snapshot, np.random.default_rng(0)
        imu, gnss, lidar = rt.emulator("imu"), rt.emulator("gnss"), rt.emulator("lidar")
        bursts: dict[str, bytes] = {}
        for em, hz in ((imu, 100.0), (gnss, 100.0)):  # emulate every tick, keep the last burst
            sent: list[bytes] = []
            real_write, em.port.write = em.port.write, lambda d, s=sent: s.append(d) or len(d)
            clock = [rt.now()]

            def step(em: Any = em, clock: list[float] = clock) -> None:
                clock[0] += 0.01
                em.step(round(clock[0], 9), snap)
                em.flush()

            put(f"{em.name} emulate", step, hz)
            em.port.write = real_write
            burst = next(b for b in reversed(sent) if b)
            put(f"{em.name} decode + deliver", lambda b=burst, r=drivers[em.name].reader:
                r.receive(b), 100.0 if em is imu else 10.0)
            bursts[em.name] = burst
        state = snap.state
        put("lidar ray-cast", lambda: lidar.model.scan(state, 1.0, rng), 50.0)
        ranges = lidar.model.scan(state, 1.0, rng)
        put("lidar scan telegram (cola.encode_scan_b)",
            lambda: lidar._scan_telegram(ranges, 1.0), 50.0)
        data = lidar._scan_telegram(ranges, 1.0)
        put("lidar decode + deliver", lambda: drivers["lidar"].receive(data), 50.0)
        # what the robot makes of each message for the navigator, the meters and the log
        convert = SampleConverter(parse_devices(rt.device_settings(), "sim_profile"),
                                  SiteFrame(site.grid.datum, site.heading_offset_deg)).samples
        scan = ColaDecoder("b").feed(data)[0]
        put("lidar scan -> sample (the robot's converter)",
            lambda: convert("lidar", 1.0, scan), 50.0)
        # explore's obstacle meter tests every scan: as it comes, and with a tree ahead
        sample = next(x for x in convert("lidar", 1.0, scan) if isinstance(x, ScanSample))
        near = sample.ranges_m.copy()
        near[np.abs(sample.angles_rad) < 0.15] = 0.5
        blocked = ScanSample(sample.t, near, sample.angles_rad)
        obstacle = ObstacleCostParams()
        put("obstacle test, this scan (explore's meter)",
            lambda: obstacle_in_scan(sample, obstacle), 50.0)
        put("obstacle test, the scan with an obstacle ahead",
            lambda: obstacle_in_scan(blocked, obstacle), 50.0)
        imu_msgs = MipDecoder().feed(bursts["imu"])
        put("imu packets -> samples (the robot's converter)",
            lambda: [convert("imu", 1.0, m) for m in imu_msgs], 100.0)
        prng, s0 = np.random.default_rng(1), snap.state
        put("physics step", lambda: rt.physics.step(s0, 5.0, 5.2, 0.01, world, prng), 100.0)
        motors = drivers["motors"]
        put("motor poll (four requests, four replies)", motors._tick, 50.0, 200)
    return out


# -- explore --------------------------------------------------------------------------------------
def explore(site_file: Path, trials: int, profile: bool) -> dict[str, Any]:
    from fieldnav.app.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        argv = ["fieldnav", "explore", str(site_file), "--sim", "--trials", str(trials),
                "--seed", "1", "--runs", tmp, "--json"]
        acc: collections.Counter[str] = collections.Counter()
        seen: dict[tuple[int, str], float] = {}
        done = threading.Event()

        def sample() -> None:  # threads come and go with every trial: add up what each used
            for name, c in ((th.name, th.native_id) for th in threading.enumerate()):
                with contextlib.suppress(OSError, IndexError):
                    with open(f"/proc/self/task/{c}/stat") as f:
                        fields = f.read().rsplit(")", 1)[1].split()
                    cpu = (int(fields[11]) + int(fields[12])) / TICK
                    acc[name] += cpu - seen.get((c, name), 0.0)
                    seen[(c, name)] = cpu

        def sampler() -> None:
            while not done.wait(0.02):
                sample()

        prof = cProfile.Profile(time.thread_time) if profile else None
        sample()
        acc.clear()  # from here on: what the session costs
        sampler_thread = None if profile else threading.Thread(target=sampler, name="sampler")
        if sampler_thread is not None:
            sampler_thread.start()
        saved, sys.argv = sys.argv, argv
        out = io.StringIO()
        w0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()), \
                    contextlib.suppress(SystemExit):
                if prof is not None:
                    prof.enable()
                main()
        finally:
            if prof is not None:
                prof.disable()
            sys.argv = saved
            done.set()
            if sampler_thread is not None:
                sampler_thread.join()
                sample()
        wall = time.perf_counter() - w0
    if prof is not None:
        stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
        cum = {f"{Path(k[0]).name}:{k[2]}": v[3] for k, v in stats.items()}
        drive_s, log_s = cum.get("explore.py:_drive", 0.0), cum.get("record.py:write_record", 0.0)
        return {"profiled_drive_loop_s": round(drive_s, 2),
                "profiled_log_writing_s": round(log_s, 2),
                "log_share_of_drive_loop": round(log_s / drive_s, 2) if drive_s else None}
    names = {k: round(v, 2) for k, v in acc.most_common() if k != "sampler" and v > 0.005}
    return {"wall_s": round(wall, 1), "cpu_s_by_thread": names}


SECTIONS = ("handoffs", "threads", "tick", "pieces", "world", "explore")


def world_builds() -> dict[str, float]:
    """CPU seconds of one raster build per shipped world (least of five)."""
    out: dict[str, float] = {}
    for name in ("aldrich-park", "university-hills"):
        w = world_of(load_site(ROOT / "sites" / f"{name}.yaml"))
        out[name] = round(best_cpu_s(w._build_raster, 1), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per drive")
    ap.add_argument("--trials", type=int, default=3, help="trials of the explore session")
    ap.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS),
                    help="only these sections (default: all)")
    args = ap.parse_args()
    want = set(args.sections)
    site_file = ROOT / "sites" / "aldrich-park.yaml"
    site = load_site(site_file)
    world = world_of(site)
    world.raster  # noqa: B018 - build once, outside the timing
    load0 = os.getloadavg()[0]
    result: dict[str, Any] = {"benchmark": "sim_profile", "site": site.name,
                              "simulated_s": args.seconds}
    if "handoffs" in want:
        result["handoffs"] = handoffs()
    if "threads" in want:
        result["threads_ms_per_sim_s"] = {
            "in_process": threads(site, world, args.seconds, in_process=True),
            "os_transports": threads(site, world, args.seconds, in_process=False)}
    if "tick" in want:
        result["tick_ms_per_sim_s"] = tick_parts(site, world, args.seconds)
    if "pieces" in want:
        result["pieces_alone_ms_per_sim_s"] = pieces(site, world)
    if "world" in want:
        result["world_raster_build_cpu_s"] = world_builds()
    if "explore" in want:
        result["explore"] = {"trials": args.trials,
                             **explore(site_file, args.trials, profile=False),
                             **explore(site_file, args.trials, profile=True)}
    result["load_average"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
