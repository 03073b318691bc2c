"""Per-edge segment costs of a simulated world, without the device emulators (a calibration probe).

For every directed edge j -> i of a site's grid, drives the robot from near waypoint j to
waypoint i with the real waypoint follower (`fieldnav.trial.navigator`: rotate, drive, obstacle
avoidance as the site sets it, the 45 s timeout) on the world models alone (physics 100 Hz,
LiDAR and motor status 50 Hz, GNSS with its correlated error 10 Hz, control 10 Hz), and meters
the segment with `fieldnav.trial.costs` (eqs 7 and 8). Then predicts what a long campaign
converges to: every incoming edge of cell i carries the mean cost of entering i (the E-Prop
rule updates all of them with the same observation), and runs the exhaustive analysis (Tables
I/II) on those weights. A prediction, not a campaign: no Lévy flight, no partial convergence,
no drive-back after a timeout; use it to see what each surface and feature costs, then check
with `fieldnav sweep`.

    python benchmarks/sim_edge_costs.py sites/aldrich-park.yaml [--repeats 1] [--seed 1] [--json]
        [--campaigns 5 --trials 100] [--save FILE | --load FILE]
    python benchmarks/sim_edge_costs.py sites/aldrich-park.yaml --obstacle-ceiling
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fieldnav.core.analysis import analyze_map  # noqa: E402
from fieldnav.core.site import load_site  # noqa: E402
from fieldnav.core.weights import Weights  # noqa: E402
from fieldnav.devices.samples import (  # noqa: E402
    HeadingSample,
    MotorSample,
    PositionSample,
    RobotState,
    ScanSample,
)
from fieldnav.sim.physics import JackalModel  # noqa: E402
from fieldnav.sim.runtime import world_of  # noqa: E402
from fieldnav.sim.sensors import GnssErrorModel, LidarModel  # noqa: E402
from fieldnav.trial.costs import segment_costs  # noqa: E402
from fieldnav.trial.navigator import Arrived, Navigator, SegmentStarted, WaypointTimeout  # noqa: E402


def drive_segment(site: Any, world: Any, model: JackalModel, lidar: LidarModel,
                  start: tuple[float, float], goal: tuple[float, float], t0: float,
                  rng: np.random.Generator) -> dict[str, Any]:
    """One segment from `start` towards `goal`; its costs, time and outcome."""
    p = site.params
    nav = Navigator(p.navigation, p.costs.obstacle, [goal], t0)
    yaw = float(rng.uniform(-math.pi, math.pi))
    state = model.initial_state(world, start[0], start[1], yaw)
    gnss = GnssErrorModel()
    angles = lidar.params.angles_rad() - math.pi / 2 + math.radians(lidar.params.mount_yaw_deg)
    dt = 0.01
    r, track = model.params.wheel_radius_m, model.params.track_m
    v_cmd = om_cmd = 0.0
    motors: list[MotorSample] = []
    scans: list[ScanSample] = []
    pos = head = mot = scan = None
    t_seg: float | None = None
    outcome = "timeout"
    stalled = 0
    for k in range(1, 200_000):
        t = t0 + k * dt
        wl = (v_cmd - om_cmd * track / 2) / r
        wr = (v_cmd + om_cmd * track / 2) / r
        state, cur = model.step(state, wl, wr, dt, world, rng)
        stalled += state.stalled
        if k % 2 == 0:
            mot = MotorSample(t, cur.left, cur.right)
            motors.append(mot)
            scan = ScanSample(t, lidar.scan(state, t, rng), angles)
            scans.append(scan)
        if k % 10 == 0:
            e = gnss.advance(0.1, rng)
            pos = PositionSample(t, state.x + float(e[0]), state.y + float(e[1]), True)
            head = HeadingSample(t, state.yaw % (2 * math.pi))
            out = nav.step(RobotState(t, pos, head, mot, scan), t)
            v_cmd, om_cmd = out.command.v, out.command.omega
            for ev in out.events:
                if isinstance(ev, SegmentStarted):
                    t_seg = ev.t
                elif isinstance(ev, Arrived):
                    outcome = "arrived"
                elif isinstance(ev, WaypointTimeout):
                    outcome = "timeout"
            if nav.done:
                break
    assert t_seg is not None or outcome == "timeout"
    ts = t0 if t_seg is None else t_seg
    costs = segment_costs(motors, scans, [], ts, t, ["current", "obstacle"], p.costs)
    return {"outcome": outcome, "seconds": t - ts, "current": costs.cost("current"),
            "obstacle": costs.cost("obstacle"), "stalled_s": stalled * dt,
            "amps": None if costs.current is None else costs.current.c_avg,
            "frac": None if costs.obstacle is None else costs.obstacle.frac}


def run(site_path: str, repeats: int, seed: int, load: str | None = None) -> dict[str, Any]:
    site = load_site(Path(site_path))
    world = world_of(site)
    grid = site.grid
    model = JackalModel()
    lidar = LidarModel(world)
    rng = np.random.default_rng(seed)
    xy = grid.xy
    src, dst = grid.edge_src, grid.edge_dst
    per_edge: dict[tuple[int, int], list[dict[str, Any]]] = defaultdict(list)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    t0 = 0.0
    if load:
        for row in json.loads(Path(load).read_text()):
            per_edge[(row["j"], row["i"])] = row["segments"]
        repeats = 0
    for _ in range(repeats):
        for j, i in zip(src.tolist(), dst.tolist(), strict=True):
            # the robot arrived somewhere within the arrival radius of j
            a = rng.uniform(0, 2 * math.pi)
            rr = 0.8 * math.sqrt(rng.uniform())
            start = (float(xy[j, 0]) + rr * math.cos(a), float(xy[j, 1]) + rr * math.sin(a))
            if world.blocked(start[0], start[1]):
                start = (float(xy[j, 0]), float(xy[j, 1]))
            res = drive_segment(site, world, model, lidar, start,
                                (float(xy[i, 0]), float(xy[i, 1])), t0, rng)
            t0 += 1000.0
            per_edge[(j, i)].append(res)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    # the converged weights: every incoming edge of i = mean cost of entering i
    weights = Weights.uniform(grid, ("current", "obstacle"), site=site.name)
    cells: dict[int, dict[str, float]] = {}
    for i in range(grid.n):
        obs = [r for (jj, ii), rs in per_edge.items() if ii == i for r in rs]
        if not obs:
            continue
        c = {m: float(np.mean([r[m] for r in obs if r[m] is not None])) for m in
             ("current", "obstacle")}
        c["timeouts"] = float(np.mean([r["outcome"] == "timeout" for r in obs]))
        c["amps"] = float(np.mean([r["amps"] for r in obs if r["amps"] is not None]))
        cells[i] = c
    for m in ("current", "obstacle"):
        w = weights.of(m)
        for e in range(len(src)):
            i = int(dst[e])
            if i in cells:
                w[e] = max(1.0, cells[i][m])
    tables = {}
    for m in ("current", "obstacle"):
        a = analyze_map(weights, m, site.params.analysis.min_separation)
        tables[m] = {"learned": [round(v, 2) for v in a.quartiles("learned", "cost")],
                     "naive": [round(v, 2) for v in a.quartiles("naive", "cost")],
                     "learned_len": a.quartiles("learned", "length"),
                     "naive_len": a.quartiles("naive", "length"),
                     "p": a.ks_p("cost")}
    segs = [r for rs in per_edge.values() for r in rs]
    return {
        "site": site.name, "edges": len(per_edge), "segments": len(segs),
        "timeouts": sum(r["outcome"] == "timeout" for r in segs),
        "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
        "cell_cost": {f"{divmod(i, grid.cols)}": {k: round(v, 3) for k, v in c.items()}
                      for i, c in sorted(cells.items())},
        "predicted": tables,
        "_per_edge": per_edge, "_site": site,
    }


def emulate(site: Any, per_edge: dict[tuple[int, int], list[dict[str, Any]]], trials: int,
            seed: int) -> dict[str, Any]:
    """A campaign on the probed costs: Lévy destinations, plans on the learned weights, each
    driven segment's costs drawn from that edge's probed segments, E-Prop (SPEC 5, failed
    attempts learnt), a timeout ends the trial and the robot is back at its last waypoint."""
    from fieldnav.core.learning import eprop_update
    from fieldnav.core.levy import levy_destination
    from fieldnav.core.planner import plan

    p = site.params
    grid = site.grid
    rng = np.random.default_rng(seed)
    maps = ("current", "obstacle")
    weights = Weights.uniform(grid, maps, site=site.name)
    cell = 0
    timeouts = 0
    for _ in range(trials):
        goal = levy_destination(grid, cell, rng, p.exploration)
        m = maps[int(rng.integers(len(maps)))]
        pl = plan(grid, weights.of(m), cell, goal)
        reached = [pl.path[0]]
        observed: dict[str, list[float | None]] = {k: [] for k in maps}
        r: dict[str, Any] = {"outcome": "arrived"}
        for a, b in zip(pl.path, pl.path[1:], strict=False):
            obs = per_edge[(a, b)]
            r = obs[int(rng.integers(len(obs)))]
            for k in maps:
                observed[k].append(r[k])
            reached.append(b)
            if r["outcome"] == "timeout":
                timeouts += 1
                break
        weights, _ = eprop_update(weights, reached, observed, pl.wave.eligibility(p.learning.tau),
                                  p.learning)
        timed_out = r["outcome"] == "timeout"
        cell = reached[-2] if timed_out else reached[-1]
    out: dict[str, Any] = {"timeouts": timeouts}
    for k in maps:
        a = analyze_map(weights, k, p.analysis.min_separation)
        out[k] = {"learned": a.quartiles("learned", "cost"), "naive": a.quartiles("naive", "cost"),
                  "learned_len": a.quartiles("learned", "length"),
                  "naive_len": a.quartiles("naive", "length"), "p": a.ks_p("cost")}
    return out


CEILING_CASES: dict[str, list[tuple[float, float, float]]] = {
    "open grass": [],
    "a trunk at the goal waypoint": [(4.9, 0.3, 0.35)],
    "a trunk 1.5 m before the goal": [(3.2, 0.2, 0.35)],
    "a trunk squarely mid-segment": [(2.35, 0.0, 0.35)],
    "two trunks in line": [(1.6, 0.0, 0.35), (3.3, 0.3, 0.35)],
    "a grove of five trunks": [(1.8, 0.9, 0.3), (1.8, -0.9, 0.3), (3.2, 0.0, 0.3),
                               (3.4, 1.6, 0.3), (3.4, -1.6, 0.3)],
}


def obstacle_ceiling(site_path: str, repeats: int, seed: int) -> dict[str, dict[str, float]]:
    """What trunks can do to one 4.7 m Aldrich segment with obstacle avoidance on: the
    obstacle cost (eq. 8) and current cost (eq. 7) of driving past them, mean of `repeats`."""
    from fieldnav.sim.world import world_from_mapping

    site = load_site(Path(site_path))
    out = {}
    for label, trunks in CEILING_CASES.items():
        world = world_from_mapping({
            "surfaces": {"grass": {"current_a": 0.08, "current_noise_a": 0.02}},
            "default_surface": "grass", "extent": [-10, -10, 15, 10],
            "obstacles": {"trees": [{"x": x, "y": y, "radius": r, "height": 8.0}
                                    for x, y, r in trunks]}}, "ceiling")
        model, lidar = JackalModel(), LidarModel(world)
        rng = np.random.default_rng(seed)
        runs = [drive_segment(site, world, model, lidar,
                              (float(rng.normal(0, 0.3)), float(rng.normal(0, 0.3))),
                              (4.7, 0.0), 1000.0 * k, rng) for k in range(repeats)]
        out[label] = {"obstacle": round(float(np.mean([r["obstacle"] for r in runs])), 2),
                      "obstacle_max": round(float(np.max([r["obstacle"] for r in runs])), 2),
                      "current": round(float(np.mean([r["current"] for r in runs])), 2),
                      "seconds": round(float(np.mean([r["seconds"] for r in runs])), 1)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--campaigns", type=int, default=0,
                    help="also emulate this many campaigns (seeds 1..N) on the probed costs")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--save", help="write the probed segments to this JSON file")
    ap.add_argument("--load", help="reuse probed segments from --save instead of driving")
    ap.add_argument("--obstacle-ceiling", action="store_true",
                    help="instead: the obstacle cost trunks can give one 4.7 m segment")
    args = ap.parse_args()
    if args.obstacle_ceiling:
        print(json.dumps(obstacle_ceiling(args.site, max(args.repeats, 8), args.seed), indent=1))
        return
    out = run(args.site, args.repeats, args.seed, args.load)
    per_edge, site = out.pop("_per_edge"), out.pop("_site")
    if args.save:
        Path(args.save).write_text(json.dumps(
            [{"j": j, "i": i, "segments": v} for (j, i), v in per_edge.items()]))
    if args.campaigns:
        runs = [emulate(site, per_edge, args.trials, s) for s in range(1, args.campaigns + 1)]
        med: dict[str, Any] = {"timeouts": float(np.median([r["timeouts"] for r in runs]))}
        for k in ("current", "obstacle"):
            med[k] = {f: [round(float(v), 2) for v in np.median([r[k][f] for r in runs], axis=0)]
                      for f in ("learned", "naive", "learned_len", "naive_len")}
            med[k]["p<1e-3"] = sum(r[k]["p"] < 1e-3 and r[k]["learned"][1] < r[k]["naive"][1]
                                   for r in runs)
        out["campaigns"] = med
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(f"{out['site']}: {out['segments']} segments, {out['timeouts']} timeouts, "
          f"{out['wall_s']} s wall, {out['cpu_s']} s CPU")
    for cell, c in out["cell_cost"].items():
        print(f"  {cell:8s} current {c['current']:6.2f} ({c['amps']:.3f} A)  obstacle "
              f"{c['obstacle']:5.2f}  timeouts {c['timeouts']:.2f}")
    for m, t in out["predicted"].items():
        print(f"{m:9s} learned {t['learned']} naive {t['naive']} p {t['p']:.2g} "
              f"len {t['learned_len']} vs {t['naive_len']}")
    if "campaigns" in out:
        print(f"emulated campaigns ({args.campaigns} seeds, {args.trials} trials), medians:",
              json.dumps(out["campaigns"]))


if __name__ == "__main__":
    main()
