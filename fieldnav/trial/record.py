"""What a trial writes to its MCAP log: sensor messages with their raw bytes, the plan, segment
costs, the E-Prop changes and trial events, in Foxglove's schemas where one fits."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from fieldnav.core.grid import Grid
from fieldnav.core.learning import EdgeChange
from fieldnav.core.planner import Plan
from fieldnav.core.weights import Weights
from fieldnav.devices.registry import kind
from fieldnav.log import TrialLogWriter
from fieldnav.log.schemas import Topic
from fieldnav.log.writer import line_string_geojson, points_geojson, quaternion_from_yaw
from fieldnav.rig.robot import Record


def quantize(t: float) -> float:
    """A clock time as the log stores it (integer nanoseconds past the time base's epoch), back
    as clock seconds: what replay reads back, so explore uses exactly these floats too."""
    return round(t * 1e9) / 1e9


def cell_list(grid: Grid, nodes: list[int]) -> list[list[int]]:
    return [list(grid.cell(n)) for n in nodes]


def write_record(log: TrialLogWriter, rec: Record, grid: Grid) -> None:
    """One decoded device message: its raw bytes, then the device's own view of it."""
    t = log.ns(rec.t)
    log.raw_bytes(rec.device, rec.raw, log_time_ns=t)
    kind(rec.device).log(log, t, rec.message, rec.samples)


def write_pose(log: TrialLogWriter, t: float, east: float, north: float, heading: float) -> None:
    """The robot in the site frame (ENU: yaw counter-clockwise from east)."""
    q = quaternion_from_yaw(math.pi / 2 - heading)
    t_ns = log.ns(t)
    log.pose_in_frame("site", (east, north, 0.0), q, log_time_ns=t_ns, timestamp_ns=t_ns)
    log.frame_transform("site", "base_link", (east, north, 0.0), q, log_time_ns=t_ns,
                        timestamp_ns=t_ns)


def write_plan(log: TrialLogWriter, trial: int, grid: Grid, plan: Plan, cost_map: str,
               tau: float, t: float) -> None:
    wave = plan.wave
    times = [int(v) if v >= 0 else None for v in wave.times]  # null: did not fire
    log.write(Topic.WAVE, "fieldnav.Wave", {
        "trial": trial, "cost_map": cost_map, "rows": grid.rows, "cols": grid.cols,
        "start": list(grid.cell(wave.start)), "goal": list(grid.cell(wave.goal)),
        "goal_time": plan.goal_time, "tau": tau, "spike_times": times,
        "eligibility": [float(e) for e in wave.eligibility(tau)],
        "path": cell_list(grid, plan.path),
    }, log.ns(t))
    latlon = [tuple(grid.latlon[n]) for n in plan.path]
    log.geojson(line_string_geojson(latlon, {"trial": trial, "cost_map": cost_map}),
                topic=Topic.PATH, log_time_ns=log.ns(t))
    log.geojson(points_geojson(latlon, [{"cell": f"{r},{c}", "index": k}
                                        for k, (r, c) in enumerate(cell_list(grid, plan.path))]),
                topic=Topic.WAYPOINTS, log_time_ns=log.ns(t))


def write_weights(log: TrialLogWriter, trial: int, weights: Weights, t: float) -> None:
    g = weights.grid
    log.write(Topic.WEIGHTS, "fieldnav.Weights", {
        "trial": trial, "hash": weights.content_hash(), "rows": g.rows, "cols": g.cols,
        "edges": [[int(a), int(b)] for a, b in zip(g.edge_src, g.edge_dst, strict=True)],
        "maps": [{"name": m, "values": [float(v) for v in weights.of(m)]} for m in weights.maps],
    }, log.ns(t))
    for m in weights.maps:
        write_costmap(log, weights, m, t)


def write_costmap(log: TrialLogWriter, weights: Weights, name: str, t: float) -> None:
    """foxglove.Grid of the mean incoming weight per cell (NaN for excluded cells)."""
    g = weights.grid
    means = weights.incoming_means(name).reshape(g.rows, g.cols)
    theta = math.radians(g.rotation_deg)
    half = g.spacing_m / 2
    # the pose is the corner of cell (0, 0): half a cell south-west of it, rotated with the grid
    ox = -half * math.cos(theta) + half * math.sin(theta)
    oy = -half * math.sin(theta) - half * math.cos(theta)
    log.grid(means, cell_size=(g.spacing_m, g.spacing_m), name=name, frame_id="site",
             position=(ox, oy, 0.0), orientation=quaternion_from_yaw(theta),
             topic=Topic.costmap(name), log_time_ns=log.ns(t), timestamp_ns=log.ns(t))


def write_eprop(log: TrialLogWriter, trial: int, grid: Grid, changes: list[EdgeChange],
                mode: str, delta: float, t: float) -> None:
    by_map: dict[str, list[dict[str, Any]]] = {}
    src, dst = grid.edge_src, grid.edge_dst
    for ch in changes:
        by_map.setdefault(ch.map, []).append({
            "source": int(src[ch.edge]), "target": int(dst[ch.edge]), "before": ch.before,
            "after": ch.after, "eligibility": ch.trace, "cost": ch.cost,
        })
    for m, items in by_map.items():
        log.write(Topic.EPROP, "fieldnav.EProp", {
            "trial": trial, "cost_map": m, "delta": delta, "eligibility_mode": mode,
            "changes": items,
        }, log.ns(t))


@dataclass(frozen=True)
class TrialStart:
    """``/trial/start``: what a trial started from. Written by explore, read by replay; this
    class owns the field names."""

    trial: int
    session: str
    parameters: dict[str, Any]
    weights_hash: str
    previous_checkpoint: str | None
    start: tuple[int, int]
    goal: tuple[int, int]
    cost_map: str
    rng_state: dict[str, Any]
    seed: int
    software_version: str

    def message(self) -> dict[str, Any]:
        return {
            "trial": self.trial, "session": self.session, "parameters": self.parameters,
            "weights_hash": self.weights_hash, "previous_checkpoint": self.previous_checkpoint,
            "start": list(self.start), "goal": list(self.goal), "cost_map": self.cost_map,
            "rng_state": self.rng_state, "seed": self.seed,
            "software_version": self.software_version,
        }

    @classmethod
    def from_message(cls, msg: dict[str, Any]) -> TrialStart:
        return cls(int(msg["trial"]), str(msg["session"]), dict(msg["parameters"]),
                   str(msg["weights_hash"]), msg.get("previous_checkpoint"),
                   (int(msg["start"][0]), int(msg["start"][1])),
                   (int(msg["goal"][0]), int(msg["goal"][1])), str(msg["cost_map"]),
                   dict(msg.get("rng_state") or {}), int(msg.get("seed", 0)),
                   str(msg.get("software_version", "")))


@dataclass(frozen=True)
class TrialEnd:
    """``/trial/end``: how a trial ended (``status`` "completed" is the only full success)."""

    trial: int
    status: str
    reason: str
    reached: list[list[int]]
    end_cell: list[int] | None = None

    def message(self) -> dict[str, Any]:
        out: dict[str, Any] = {"trial": self.trial, "status": self.status, "reason": self.reason,
                               "reached": self.reached}
        if self.end_cell is not None:
            out["end_cell"] = self.end_cell
        return out

    @classmethod
    def from_message(cls, msg: dict[str, Any]) -> TrialEnd:
        end = msg.get("end_cell")
        return cls(int(msg["trial"]), str(msg["status"]), str(msg.get("reason", "")),
                   [list(c) for c in msg.get("reached", [])], list(end) if end else None)


def write_start(log: TrialLogWriter, start: TrialStart, t: float) -> None:
    log.write(Topic.TRIAL_START, "fieldnav.TrialStart", start.message(), log.ns(t))


def write_end(log: TrialLogWriter, end: TrialEnd, t_ns: int) -> None:
    log.write(Topic.TRIAL_END, "fieldnav.TrialEnd", end.message(), t_ns)
