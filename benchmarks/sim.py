"""Simulator benchmark: a scripted drive with all four devices streaming through the real drivers.

LiDAR 50 Hz (CoLa B, or A with --cola a), IMU 100 Hz (two MIP streams), GNSS 10 Hz (GGA + RMC),
motors polled at 50 Hz by the driver, drive commands at 10 Hz, on Aldrich Park (or --site
university-hills). Prints one JSON object: simulated seconds per wall second (target >= 20 on 2
cores) and messages per device, as the drivers decoded them. Baselines in the same run: the
same drive with the simulation's threads spread over all CPUs (``comparison_all_cpus``; the
simulator pins them to one, see fieldnav.sim.affinity), and the physics and sensor models alone
(no bytes, no drivers), the ceiling the lockstep machinery is measured against.

    python benchmarks/sim.py [--seconds 600] [--cola b] [--seed 1] [--site aldrich-park]
"""

from __future__ import annotations

import argparse
import collections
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
                    in_process=in_process) as rt:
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
        "connect_wall_s": round(w1 - w0, 3),
        "close_wall_s": round(w3 - w2, 3),
        "messages": dict(sorted(counts.items())),
        "messages_per_sim_s": {k: round(v / sim_s, 2) for k, v in sorted(counts.items())},
        "emitted": emitted,
        "health": health,
        "final_pose": {"x": round(final.x, 2), "y": round(final.y, 2)},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--cola", choices=("a", "b"), default="b")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", choices=("aldrich-park", "university-hills"), default="aldrich-park")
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

    run = drive(site, world, args.seed, args.seconds, one_cpu=True)
    spread = drive(site, world, args.seed, min(args.seconds, 60.0), one_cpu=False)
    baseline_s = models_only(site, world, min(args.seconds, 60.0))
    baseline_factor = min(args.seconds, 60.0) / baseline_s
    print(json.dumps({
        "benchmark": "sim",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "site": site.name, "cola": args.cola, "seed": args.seed,
        **run,
        "target_sim_per_wall": 20.0,
        "baseline_models_only_sim_per_wall": round(baseline_factor, 1),
        "comparison_all_cpus": {k: spread[k] for k in ("simulated_s", "wall_s", "cpu_s",
                                                       "sim_per_wall")},
    }, indent=2))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
