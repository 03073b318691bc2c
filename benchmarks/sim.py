"""Simulator benchmark: a scripted drive with all four devices streaming through the real drivers.

LiDAR 50 Hz (CoLa B, or A with --cola a), IMU 100 Hz (two MIP streams), GNSS 10 Hz (GGA + RMC),
motors polled at 50 Hz by the driver, drive commands at 10 Hz, on Aldrich Park (or --site
university-hills, or --site jackal-stock: the stock Jackal's MCU as the drive). Prints one JSON
object: simulated seconds per wall second and CPU milliseconds per simulated second (target
>= 40x on 2 cores), messages per device as the drivers decoded them, over the in-process lines
(the default transport, see fieldnav.sim.emulators.inprocess). Baselines in the same run: the
same drive over the OS transports (pseudo-terminals, loopback TCP: ``os_transports``, and the
in-process bytes must equal theirs), the same drive with the simulation's threads spread over
all CPUs (``comparison_all_cpus``; the simulator pins them to one, see fieldnav.sim.affinity),
and the physics and sensor models alone (no bytes, no drivers), the ceiling the lockstep
machinery is measured against.

This machine's speed drifts by up to 2x within minutes (a shared host), so ``--repeats N`` runs
the in-process drive and the OS-transport drive N times each, alternately, and reports the
median, best and worst of each (``repeats``); the headline figures are the medians.

    python benchmarks/sim.py [--seconds 600] [--repeats 1] [--cola b] [--seed 1] [--site ...]
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import math
import os
import platform
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.site import Site, load_site
from fieldnav.devices.registry import NAMES
from fieldnav.sim.emulators.base import WorldSnapshot
from fieldnav.sim.physics import JackalModel
from fieldnav.sim.runtime import SimRuntime, rng_for, world_of
from fieldnav.sim.sensors import Datum, GnssErrorModel, ImuModel, LidarModel
from fieldnav.sim.world import World

ROOT = Path(__file__).resolve().parent.parent


def control(t: float) -> tuple[float, float]:
    """Wobbly circles of about 5 m radius round the start, among the park's trees."""
    return 0.5, 0.1 + 0.05 * math.sin(0.3 * t)


def models_only(site: Site, world: World, seconds: float, dt: float = 0.01) -> float:
    """Wall seconds for the world models alone over the same simulated span."""
    physics = JackalModel()
    snap = WorldSnapshot(0.0, physics.initial_state(world, 10.0, 10.0, 0.0))
    lidar, imu, gnss = LidarModel(world), ImuModel(), GnssErrorModel()
    rng = rng_for(0, "baseline")
    datum = Datum(*site.grid.datum)
    steps = round(seconds / dt)
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * dt
        v, w = control(t)
        half = w * 0.376 / 2
        snap.state, snap.currents = physics.step(snap.state, (v + half) / 0.098,
                                                 (v - half) / 0.098, dt, world, rng)
        imu.sample(snap.state, t, rng)
        if k % 2 == 0:
            lidar.scan(snap.state, t, rng)
        if k % 10 == 0:
            gnss.fix(snap.state, t, 0.1, datum, rng)
    return time.perf_counter() - t0


def drive(site: Site, world: World, seed: int, seconds: float, one_cpu: bool,
          in_process: bool = False) -> dict[str, Any]:
    """The scripted drive through the real drivers; what it cost and what came through."""
    counts: collections.Counter[str] = collections.Counter()
    lock = threading.Lock()

    def on_message(name: str, t: float, msg: Any, raw: bytes) -> None:
        with lock:
            counts[f"{name}.{msg.kind}"] += 1

    with SimRuntime(site, seed, world=world, start=(10.0, 10.0, 0.0), one_cpu=one_cpu,
                    in_process=in_process, record=True) as rt:
        drivers = rt.make_drivers(on_message)
        w0 = time.perf_counter()
        with drivers:
            s0 = rt.now()
            w1 = time.perf_counter()
            c1 = time.process_time()
            rt.run_for(seconds, lambda t: drivers.drive.command(*control(t)))
            w2 = time.perf_counter()
            c2 = time.process_time()
            s1 = rt.now()
            health = {d.name: {"messages": d.health.messages, "rate_hz": round(d.health.rate_hz, 2),
                               "errors": d.health.errors}
                      for d in (drivers[name] for name in NAMES)}
        w3 = time.perf_counter()
        wire = hashlib.sha256(b"".join(bytes(d.emulator.record or b"")
                                       for d in rt.devices.values())).hexdigest()
        emitted = rt.counts()
        final = rt.state
        cpu = rt.cpu
    sim_s = s1 - s0
    wall_s = w2 - w1
    return {
        "pinned_cpu": cpu,  # None: spread over all CPUs
        "simulated_s": round(sim_s, 3),
        "wall_s": round(wall_s, 3),
        "sim_per_wall": round(sim_s / wall_s, 2),
        "cpu_s": round(c2 - c1, 3),  # all threads: ~wall means bound by the GIL, not by waits
        "cpu_ms_per_sim_s": round(1e3 * (c2 - c1) / sim_s, 2),
        "connect_wall_s": round(w1 - w0, 3),
        "close_wall_s": round(w3 - w2, 3),
        "messages": dict(sorted(counts.items())),
        "messages_per_sim_s": {k: round(v / sim_s, 2) for k, v in sorted(counts.items())},
        "emitted": emitted,
        "health": health,
        "final_pose": {"x": round(final.x, 2), "y": round(final.y, 2)},
        "wire_sha256": wire,  # every byte every emulator sent
    }


def median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median speed (the lower middle one of an even number)."""
    ordered = sorted(runs, key=lambda r: r["sim_per_wall"])
    return ordered[(len(ordered) - 1) // 2]


def spread_of(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for key in ("sim_per_wall", "cpu_ms_per_sim_s"):
        values = sorted(r[key] for r in runs)
        best, worst = (values[-1], values[0]) if key == "sim_per_wall" else (values[0], values[-1])
        out[key] = {"median": values[(len(values) - 1) // 2], "best": best, "worst": worst}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of each transport, alternately (the medians are reported)")
    ap.add_argument("--cola", choices=("a", "b"), default="b")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", choices=("aldrich-park", "university-hills", "jackal-stock"),
                    default="aldrich-park")
    ap.add_argument("--site-file", type=Path, default=None,
                    help="another site file (e.g. an older world) instead of --site")
    args = ap.parse_args()

    site = load_site(args.site_file or ROOT / "sites" / f"{args.site}.yaml")
    site = type(site)(**{**site.__dict__,
                         "devices": {**site.devices,
                                     "lidar": {**site.devices.get("lidar", {}),
                                               "cola": args.cola}}})
    world = world_of(site)
    world.raster  # noqa: B018 - build once, outside the timing

    load0 = os.getloadavg()[0]
    runs: list[dict[str, Any]] = []
    over_oses: list[dict[str, Any]] = []
    for _ in range(max(1, args.repeats)):  # alternately, so a drift of the host hits both
        runs.append(drive(site, world, args.seed, args.seconds, one_cpu=True, in_process=True))
        over_oses.append(drive(site, world, args.seed, args.seconds, one_cpu=True,
                               in_process=False))
    run, over_os = median_run(runs), median_run(over_oses)
    same = all(r["wire_sha256"] == runs[0]["wire_sha256"] for r in runs + over_oses)
    spread = drive(site, world, args.seed, min(args.seconds, 60.0), one_cpu=False,
                   in_process=True)
    baseline_s = models_only(site, world, min(args.seconds, 60.0))
    baseline_factor = min(args.seconds, 60.0) / baseline_s
    keys = ("simulated_s", "wall_s", "cpu_s", "cpu_ms_per_sim_s", "sim_per_wall")
    print(json.dumps({
        "benchmark": "sim",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)]},
        "site": site.name, "cola": args.cola, "seed": args.seed, "transport": "in-process",
        **run,
        "target_sim_per_wall": 40.0,
        "os_transports": {**{k: over_os[k] for k in keys},
                          "same_bytes": over_os["wire_sha256"] == run["wire_sha256"],
                          "same_messages": over_os["messages"] == run["messages"]},
        "repeats": {"n": len(runs), "same_bytes_every_run": same,
                    "in_process": spread_of(runs), "os_transports": spread_of(over_oses)},
        "in_process_speedup_cpu": round(over_os["cpu_s"] / run["cpu_s"], 2),
        "baseline_models_only_sim_per_wall": round(baseline_factor, 1),
        "comparison_all_cpus": {k: spread[k] for k in keys},
    }, indent=2))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
