"""World-model cost of the simulator at real sensor rates, printed as JSON.

Drives the robot over each shipped world (a serpentine through the waypoint grid, with a simple
pursuit controller on the true pose) and calls the world part of the simulator at the rates of
the real devices: physics 100 Hz, LiDAR 50 Hz, GNSS 10 Hz, IMU 100 Hz. Reports simulated seconds
per wall second for the world part alone, and the cost of each call, against the named baselines:
the whole simulator (with device emulators) must run at >= 20x real time, so the world part
should stay far above that (target >= 200x).

    python benchmarks/sim_world.py [--seconds 120] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fieldnav.core.config import load_yaml_mapping  # noqa: E402
from fieldnav.sim.physics import JackalModel, teleport  # noqa: E402
from fieldnav.sim.sensors import Datum, GnssErrorModel, ImuModel, LidarModel  # noqa: E402
from fieldnav.sim.world import world_from_mapping  # noqa: E402

SITES = {"aldrich-park": (7, 4.7), "university-hills": (6, 8.3)}
BASELINES = {"world_realtime_target": 200.0, "simulator_realtime_target": 20.0}


def serpentine(n: int, spacing: float) -> list[tuple[float, float]]:
    pts = []
    for r in range(n):
        cols = range(n) if r % 2 == 0 else range(n - 1, -1, -1)
        pts += [(c * spacing, r * spacing) for c in cols]
    return pts


def run_site(name: str, seconds: float, seed: int) -> dict[str, object]:
    n, spacing = SITES[name]
    world = world_from_mapping(load_yaml_mapping(ROOT / "sites" / f"{name}.sim.yaml"), name)
    t0 = time.perf_counter()
    _ = world.raster
    build_s = time.perf_counter() - t0
    model = JackalModel()
    lidar = LidarModel(world)
    gnss = GnssErrorModel()
    imu = ImuModel(heading_offset_deg=11.6)
    datum = Datum(33.6459, -117.8427, 20.0)
    rng = np.random.default_rng(seed)
    path = serpentine(n, spacing)
    state = model.initial_state(world, *path[0], 0.0)
    # warm up the JIT-compiled kernels outside the timing
    model.step(state, 0.0, 0.0, 0.01, world, rng)
    lidar.scan(state, 0.0, rng)
    spent = {"physics": 0.0, "lidar": 0.0, "gnss": 0.0, "imu": 0.0}
    calls = dict.fromkeys(spent, 0)
    r, track = model.params.wheel_radius_m, model.params.track_m
    goal, stuck_since, teleports = 1, None, 0
    dt = 0.01
    steps = round(seconds / dt)
    wall0 = time.perf_counter()
    for k in range(steps):
        t = (k + 1) * dt
        gx, gy = path[goal]
        bearing = math.atan2(gx - state.x, gy - state.y)
        err = math.atan2(math.sin(bearing - state.yaw), math.cos(bearing - state.yaw))
        v = 0.5 if abs(err) < 0.4 else 0.0
        om = max(-0.75, min(0.75, 2.0 * err))
        wl, wr = (v + om * track / 2) / r, (v - om * track / 2) / r
        a = time.perf_counter()
        state, _cur = model.step(state, wl, wr, dt, world, rng)
        b = time.perf_counter()
        spent["physics"] += b - a
        calls["physics"] += 1
        a = time.perf_counter()
        imu.sample(state, t, rng)
        b = time.perf_counter()
        spent["imu"] += b - a
        calls["imu"] += 1
        if k % 2 == 1:
            a = time.perf_counter()
            lidar.scan(state, t, rng)
            b = time.perf_counter()
            spent["lidar"] += b - a
            calls["lidar"] += 1
        if k % 10 == 9:
            a = time.perf_counter()
            gnss.fix(state, t, 0.1, datum, rng)
            b = time.perf_counter()
            spent["gnss"] += b - a
            calls["gnss"] += 1
        if math.hypot(gx - state.x, gy - state.y) < 1.0:
            goal = (goal + 1) % len(path)
        if state.stalled:
            stuck_since = t if stuck_since is None else stuck_since
            if t - stuck_since > 5.0:  # the field crew lifts it to the next waypoint
                state = teleport(state, model, world, gx, gy)
                goal = (goal + 1) % len(path)
                stuck_since, teleports = None, teleports + 1
        else:
            stuck_since = None
    wall = time.perf_counter() - wall0
    world_part = sum(spent.values())
    return {
        "sim_seconds": seconds,
        "raster_build_s": round(build_s, 3),
        "wall_s_total": round(wall, 3),
        "wall_s_world": round(world_part, 3),
        "realtime_factor_world": round(seconds / world_part, 1),
        "realtime_factor_loop": round(seconds / wall, 1),
        "ms_per_sim_second": {k: round(1e3 * v / seconds, 3) for k, v in spent.items()},
        "us_per_call": {k: round(1e6 * spent[k] / max(1, calls[k]), 1) for k in spent},
        "calls": calls,
        "waypoints_reached": goal,
        "teleports": teleports,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    sites = {name: run_site(name, args.seconds, args.seed) for name in SITES}
    worst = min(float(s["realtime_factor_world"]) for s in sites.values())  # type: ignore[arg-type]
    print(json.dumps({
        "benchmark": "sim_world",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "rates_hz": {"physics": 100, "lidar": 50, "gnss": 10, "imu": 100},
        "baselines": BASELINES,
        "worst_realtime_factor_world": worst,
        "meets_world_target": worst >= BASELINES["world_realtime_target"],
        "meets_simulator_target_with_room": worst >= 5 * BASELINES["simulator_realtime_target"],
        "sites": sites,
    }, indent=2))


if __name__ == "__main__":
    main()
