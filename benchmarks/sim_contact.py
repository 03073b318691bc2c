"""Cost of the contact model in `JackalModel.step`, printed as JSON (CPU and wall time per step).

Three cases, each a step repeated from the same state so every call does the same work: a free
step on the Aldrich Park world (the hot path), a step that scrapes round a trunk met 60 degrees
off its normal (the slide), and a step pushing a trunk head-on (the stall). The slide is only
computed on contact, so the free step is the baseline it must not slow down. Runs against a
checkout from before the contact model too (copy it into that checkout's benchmarks/), where
the slide case stalls.

    python benchmarks/sim_contact.py [--steps 30000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fieldnav.core.config import load_yaml_mapping  # noqa: E402
from fieldnav.sim.physics import JackalModel, JackalState  # noqa: E402
from fieldnav.sim.world import World, world_from_mapping  # noqa: E402

R = 0.098  # wheel radius, m
DT = 0.01


def per_step(model: JackalModel, world: World, state: JackalState, wl: float, wr: float,
             steps: int) -> tuple[float, float, JackalState]:
    """(CPU us, wall us) per step from the same state, and the state one step produces."""
    rng = np.random.default_rng(0)
    out, _ = model.step(state, wl, wr, DT, world, rng)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        model.step(state, wl, wr, DT, world, rng)
    return ((time.process_time() - c0) / steps * 1e6, (time.perf_counter() - t0) / steps * 1e6,
            out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    aldrich = world_from_mapping(
        load_yaml_mapping(ROOT / "sites" / "aldrich-park.sim.yaml"), "aldrich-park.sim.yaml")
    trunk = world_from_mapping({
        "surfaces": {"grass": {"current_a": 0.12}}, "default_surface": "grass",
        "extent": [-20, -20, 20, 20], "obstacles": {"trees": [{"x": 0, "y": 3, "radius": 0.4}]},
    }, "trunk")
    m = JackalModel()
    w = 0.5 / R
    touch = 0.7005  # trunk radius + robot radius + 0.5 mm
    cases = {
        "free": (aldrich, m.initial_state(aldrich, 0.0, 0.0, 0.3), 5.0, 5.2),
        # heading north, the trunk's centre 60 degrees to the right of the heading
        "slide": (trunk, replace(m.initial_state(trunk, -touch * math.sin(math.pi / 3),
                                                 3 - touch * math.cos(math.pi / 3), 0.0),
                                 wheel_left=w, wheel_right=w), w, w),
        "stall": (trunk, replace(m.initial_state(trunk, 0.0, 3 - touch, 0.0),
                                 wheel_left=w, wheel_right=w), w, w),
    }
    results: dict[str, dict[str, object]] = {}
    for name, (world, state, wl, wr) in cases.items():
        per_step(m, world, state, wl, wr, 100)  # compile and build the raster
        runs = [per_step(m, world, state, wl, wr, args.steps) for _ in range(args.repeats)]
        cpu = sorted(r[0] for r in runs)
        wall = sorted(r[1] for r in runs)
        out = runs[0][2]
        results[name] = {"cpu_us_median": round(cpu[len(cpu) // 2], 2),
                         "cpu_us_range": [round(cpu[0], 2), round(cpu[-1], 2)],
                         "wall_us_median": round(wall[len(wall) // 2], 2),
                         "stalled": out.stalled, "blocked": getattr(out, "blocked", None)}
    print(json.dumps({"benchmark": "sim_contact", "steps": args.steps, "repeats": args.repeats,
                      "load_average": [round(x, 2) for x in os.getloadavg()],
                      "baseline": "free", "cases": results}, indent=1))


if __name__ == "__main__":
    main()
