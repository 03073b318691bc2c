"""``fieldnav explore``: field trials end to end (SPEC 7).

Each trial: a Lévy-flight destination, a cost map chosen at random, a plan on that map, the
path driven waypoint by waypoint, every map's cost measured per segment, E-Prop on all maps
with the planning wave's eligibility, a checkpoint, the closed log.  The next trial starts where
the robot stands.  The loop runs the same on the robot and in the simulator: the only
difference is the *rig* that provides the devices' endpoints and the clock.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fieldnav import __version__
from fieldnav.clock import Clock
from fieldnav.core.config import Section, quote
from fieldnav.core.errors import FieldnavError, Terminated, is_interrupt, was_terminated
from fieldnav.core.jsonable import jsonable
from fieldnav.core.levy import levy_destination
from fieldnav.core.params import differences, first_difference, parse_parameters
from fieldnav.core.planner import Plan, plan
from fieldnav.core.site import Site
from fieldnav.core.weights import (
    Weights,
    check_matches_grid,
    file_sha256,
    load_weights,
    save_weights,
)
from fieldnav.devices.base import DeviceHealth
from fieldnav.devices.registry import NAMES
from fieldnav.devices.samples import (
    HeadingSample,
    MotorSample,
    PositionSample,
    RobotState,
    ScanSample,
)
from fieldnav.devices.transport import TransportObserver
from fieldnav.log import TrialLogWriter
from fieldnav.log.schemas import Topic
from fieldnav.log.timebase import TimeBase
from fieldnav.log.writer import LogSink, to_time
from fieldnav.rig.robot import DevicesConfig, Record, Robot
from fieldnav.trial.costs import SegmentCosts
from fieldnav.trial.interrupts import hold_interrupts, interrupts_deferred, release_interrupts
from fieldnav.trial.navigator import (
    Arrived,
    Navigator,
    NavStatus,
    SegmentStarted,
    WaypointTimeout,
)
from fieldnav.trial.observe import Samples, TrialObservation
from fieldnav.trial.record import (
    TrialEnd,
    TrialStart,
    cell_list,
    quantize,
    write_end,
    write_eprop,
    write_plan,
    write_pose,
    write_record,
    write_start,
    write_weights,
)
from fieldnav.trial.session import (
    SessionDir,
    create_session,
    fail_session,
    finish_meta,
    mark_running,
    open_session,
    versions,
)

log = logging.getLogger("fieldnav.trial.explore")
DEVICE_ORDER = {name: i for i, name in enumerate(NAMES)}  # ties at one instant: stable order


class Rig(Protocol):
    """Where the devices are: the robot's hardware, or the simulator's emulators."""

    clock: Clock
    devices: DevicesConfig
    timebase: TimeBase  # clock seconds -> the logs' Unix-epoch nanoseconds

    def begin_trial(self, trial: int, restore: dict[str, Any] | None) -> None:
        """Called before each trial (the simulator re-seeds and, on resume, restores its world)."""

    def snapshot(self) -> dict[str, Any] | None:
        """State to put in the checkpoint so a resumed session continues identically."""

    def observer(self, device: str) -> TransportObserver | None:
        """Who watches the transport of ``device``'s driver (the simulator's barrier)."""

    def check(self) -> None:
        """Raise what stopped the rig, if anything did (a simulator whose time stopped: its
        clock would stand still and the trial never end)."""

    def close(self) -> None: ...


class HardwareRig:
    """The robot itself: the site's device endpoints and the monotonic wall clock."""

    def __init__(self, devices: DevicesConfig) -> None:
        from fieldnav.clock import MonotonicClock

        self.devices = devices
        self.clock: Clock = MonotonicClock()
        self.timebase = TimeBase.of_wall_clock(self.clock)  # the real-time clock, read once

    def begin_trial(self, trial: int, restore: dict[str, Any] | None) -> None:
        return None

    def snapshot(self) -> dict[str, Any] | None:
        return None

    def observer(self, device: str) -> TransportObserver | None:
        return None

    def check(self) -> None:
        return None  # the devices' own failures reach the navigator as stale data

    def close(self) -> None:
        return None


@dataclass
class Controls:
    """What the user asked for, set from the key reader thread."""

    paused: bool = False
    finish_after_trial: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class LiveStatus:
    """Everything the live display shows; updated every control tick."""

    trial: int = 0
    trials: int = 0
    cost_map: str = ""
    start: tuple[int, int] = (0, 0)
    goal: tuple[int, int] = (0, 0)
    nav: NavStatus | None = None
    current_a: float | None = None
    obstacle: bool = False
    sim_time: float = 0.0
    started_wall: float = field(default_factory=time.monotonic)
    completed: int = 0
    ended_early: int = 0
    health: dict[str, DeviceHealth] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    paused: bool = False
    # told of every finished trial: the CLI prints one line per trial when there is no live display
    on_trial_end: Callable[[TrialOutcome, LiveStatus], None] | None = None

    def event(self, text: str) -> None:
        self.events = [*self.events[-5:], text]


@dataclass
class TrialOutcome:
    trial: int
    status: str  # completed | waypoint_timeout | interrupted
    reached: list[int]
    checkpoint: Path | None
    waypoints: int = 0  # of the planned route, after its start cell
    reason: str = ""


class Interrupted(Exception):
    """Ctrl-C or SIGTERM: stop the robot now, keep every completed trial (its message: why)."""


STOPPED_BY_CTRL_C = "stopped by the user (Ctrl-C)"
STOPPED_BY_SIGTERM = "stopped by SIGTERM"


def interrupt_reason(exc: BaseException) -> str:
    """Why a session or trial stopped, as its log and record say it."""
    return STOPPED_BY_SIGTERM if was_terminated(exc) else STOPPED_BY_CTRL_C


class SessionRunner:
    def __init__(
        self,
        site: Site,
        session: SessionDir,
        rig: Rig,
        status: LiveStatus | None = None,
        controls: Controls | None = None,
        log_sinks: Sequence[LogSink] = (),
    ) -> None:
        self.site = site
        self.log_sinks = tuple(log_sinks)  # e.g. the live view: every trial log message too
        self.params = site.params
        self.session = session
        self.rig = rig
        self.status = status or LiveStatus()
        self.controls = controls or Controls()
        self._inbox: list[Record] = []
        self._inbox_lock = threading.Lock()
        self._latest: dict[type, Any] = {}  # the latest drained sample of each type
        self.robot = self._new_robot()

    def _new_robot(self) -> Robot:
        return Robot(self.rig.devices, self.site.grid.datum, self.site.heading_offset_deg,
                     self.rig.clock, self._on_record, self.rig.observer, self.rig.timebase)

    @property
    def clock(self) -> Clock:
        """The rig's clock (the simulator gives every trial a fresh one)."""
        return self.rig.clock

    # ------------------------------------------------------------------ intake
    def _on_record(self, rec: Record) -> None:
        with self._inbox_lock:
            self._inbox.append(rec)

    def _drain(self, before: float) -> list[Record]:
        """Records stamped before ``before`` (the current tick), in a thread-independent order,
        their times quantised to the log's integer nanoseconds so replay sees the same floats.

        Records stamped at the tick itself wait for the next tick: threads woken at the same
        instant run in any order, so whether they are in yet is chance.  Only what is drained
        reaches the navigator, the meters and the log, so all three see the same samples.
        """
        take: list[tuple[float, int, Record]] = []
        keep: list[Record] = []
        order, last = DEVICE_ORDER, len(DEVICE_ORDER)
        with self._inbox_lock:
            for r in self._inbox:
                t = quantize(r.t)
                if t < before:
                    take.append((t, order.get(r.device, last), r))
                else:
                    keep.append(r)
            self._inbox = keep
        take.sort(key=lambda x: (x[0], x[1]))  # stable: a device's records keep their order
        out: list[Record] = []
        for t, _, r in take:
            if r.t == t and all(s.t == t for s in r.samples):
                out.append(r)  # already in the log's nanoseconds (most are): nothing to redo
                continue
            out.append(Record(r.device, t, r.message, r.raw, tuple(
                s if s.t == (q := quantize(s.t)) else dataclasses.replace(s, t=q)
                for s in r.samples)))
        for r in out:
            for s in r.samples:
                self._latest[type(s)] = s
        return out

    def _state(self, now: float) -> RobotState:
        """The navigator's view: the latest drained sample of each kind."""
        L = self._latest
        return RobotState(now, L.get(PositionSample), L.get(HeadingSample), L.get(MotorSample),
                          L.get(ScanSample))

    # ------------------------------------------------------------------ the session
    def run(self, trials: int, rng: np.random.Generator, weights: Weights, first_trial: int,
            start_cell: int | None, restore: dict[str, Any] | None) -> tuple[Weights, int]:
        """Run trials first_trial..trials; returns the final weights and the last trial done.

        The devices are started afresh for every trial, so a trial depends only on where it
        starts (cell, rig snapshot, generator state): a resumed session continues exactly as an
        uninterrupted one, and every trial's log holds its devices' start-up exchange.
        """
        last = first_trial - 1
        cell = start_cell
        for n in range(first_trial, trials + 1):
            try:  # an interrupt between trials (devices starting, the robot located, a plan)
                weights, cell, stop = self._trial(n, trials, rng, weights, cell,
                                                  restore if n == first_trial else None)
            except BaseException as exc:
                if is_interrupt(exc):  # stops the session as one in a trial does
                    raise Interrupted(interrupt_reason(exc)) from exc
                raise
            last = n
            if stop is not None and n < trials:  # Ctrl-C while the trial was written down
                raise Interrupted(interrupt_reason(stop)) from stop
            with self.controls.lock:
                if self.controls.finish_after_trial:
                    break
        return weights, last

    def _trial(self, n: int, trials: int, rng: np.random.Generator, weights: Weights,
               cell: int | None, restore: dict[str, Any] | None
               ) -> tuple[Weights, int, BaseException | None]:
        """Start the devices, run trial ``n``, stop them, count and say the trial: the new
        weights, the cell it ended at, and an interrupt that waited for it (None: none)."""
        self.rig.begin_trial(n, restore)
        self.robot = self._new_robot()
        with self._inbox_lock:
            self._inbox = []
        self._latest = {}
        try:
            self.robot.start()
            if cell is None:
                cell = self._locate()
            outcome, weights, cell = self.run_trial(n, trials, rng, weights, cell)
        except BaseException:
            self.robot.close()
            raise
        # still held (run_trial leaves it so): a trial on disk is also counted and said
        try:
            self.robot.close()
            if outcome.status == "completed":
                self.status.completed += 1
            else:
                self.status.ended_early += 1
            if self.status.on_trial_end is not None:
                self.status.on_trial_end(outcome, self.status)
        except BaseException:
            release_interrupts()  # the error goes on (it fails the session), a waiting stop too
            raise
        return weights, cell, release_interrupts()

    def _locate(self, timeout: float = 30.0) -> int:
        """The active cell nearest to the robot's first valid GNSS position."""
        deadline = self.clock.now() + timeout
        while self.clock.now() < deadline:
            # look, do not take: every record goes to the trial's log (a device's start-up
            # exchange among them, which replay --from-raw needs to decode the rest)
            with self._inbox_lock:
                fixes = [s for r in self._inbox for s in r.samples
                         if isinstance(s, PositionSample) and s.valid]
            pos = max(fixes, key=lambda s: s.t) if fixes else None
            if pos is not None:
                g = self.site.grid
                d = np.hypot(g.xy[:, 0] - pos.east, g.xy[:, 1] - pos.north)
                d[~g.active] = np.inf
                return int(np.argmin(d))
            self.clock.sleep(0.1)
        raise FieldnavError("gnss: no valid position fix within 30 s; check the receiver's sky view")

    # ------------------------------------------------------------------ one trial
    def run_trial(self, n: int, trials: int, rng: np.random.Generator, weights: Weights,
                  start: int) -> tuple[TrialOutcome, Weights, int]:
        """Plan, drive, learn and write down trial ``n``: its outcome, the new weights and the
        cell it ended at. It returns with interrupts held (a Ctrl-C or SIGTERM that came while
        the trial was written down waits): the caller releases them once the trial is said."""
        p = self.params
        g = self.site.grid
        goal = levy_destination(g, start, rng, p.exploration)
        cost_map = p.costs.maps[int(rng.integers(len(p.costs.maps)))]
        route: Plan = plan(g, weights.of(cost_map), start, goal)
        prev = self.session.checkpoint(n - 1) if n > 1 else None
        st = self.status
        st.trial, st.trials, st.cost_map = n, trials, cost_map
        st.start, st.goal = g.cell(start), g.cell(goal)
        st.event(f"trial {n}: {g.cell(start)} -> {g.cell(goal)} on the {cost_map} map, "
                 f"{len(route.path) - 1} waypoint{'' if len(route.path) == 2 else 's'}")

        path_log = self.session.log(n)
        obs = TrialObservation(start, p.costs.maps)
        writer: TrialLogWriter | None = None  # once it exists, an interrupt ends the log
        try:
            # an interrupt waits while the log is opened and begun, so it never leaves a
            # .partial that has no end (it is raised at the block's end, and ends the log)
            with interrupts_deferred():
                writer = TrialLogWriter(path_log, self.clock, metadata={
                    "site": self.site.name, "trial": str(n), "fieldnav": __version__},
                    overwrite=True, timebase=self.rig.timebase, sinks=self.log_sinks)
                t0 = quantize(self.clock.now())
                rng_state = rng.bit_generator.state
                write_start(writer, TrialStart(
                    trial=n, session=self.session.path.name, parameters=p.as_dict(),
                    weights_hash=weights.content_hash(),
                    previous_checkpoint=prev.name if prev is not None else None,
                    start=g.cell(start), goal=g.cell(goal), cost_map=cost_map,
                    rng_state={"bit_generator": str(rng_state["bit_generator"]),
                               "state": jsonable(rng_state)},
                    seed=int(self.session.meta["seed"]), software_version=__version__), t0)
                write_weights(writer, n, weights, t0)
                write_plan(writer, n, g, route, cost_map, p.learning.tau, t0)
            end_cell, status, reason = self._follow(writer, n, route, obs, t0)
            # the trial has ended: from here its end, log and checkpoint are written down whole
            # (an interrupt before this line ends the trial as interrupted, in this `try`)
            hold_interrupts()
        except BaseException as exc:
            with interrupts_deferred():  # a second Ctrl-C waits for the end (a third: now)
                self.robot.stop()
                if writer is None:
                    raise
                if is_interrupt(exc):
                    why = interrupt_reason(exc)
                    write_end(writer, TrialEnd(n, "interrupted", why, cell_list(g, obs.reached)),
                              writer.now_ns())
                    writer.abort()  # keeps the .partial: this trial did not complete
                    raise Interrupted(why) from None
                writer.abort()
                raise
        try:
            self.robot.stop()
            outcome, new = self._finish(writer, n, rng, weights, route, obs, cost_map, start,
                                        goal, prev, end_cell, status, reason)
        except BaseException:
            writer.abort()  # what was written stays a .partial (a no-op once it was closed)
            release_interrupts()  # the error goes on (it fails the session), a waiting stop too
            raise
        return outcome, new, end_cell  # held: the caller says the trial, then releases

    def _follow(self, writer: TrialLogWriter, n: int, route: Plan, obs: TrialObservation,
                t0: float) -> tuple[int, str, str]:
        """Drive the planned route waypoint by waypoint, logging and measuring each segment;
        back to the last waypoint reached if one is not. The cell the robot ends at, the
        trial's status and why."""
        p = self.params
        g = self.site.grid
        waypoints = [(float(g.xy[c, 0]), float(g.xy[c, 1])) for c in route.path[1:]]
        nav = Navigator(p.navigation, p.costs.obstacle, waypoints, t0)
        samples = Samples()
        seg_start: float | None = None
        status = "completed"
        reason = "reached the goal"
        failed_from: int | None = None  # the waypoint the robot left when it got stuck

        def on_event(ev: Any) -> None:
            nonlocal seg_start, status, reason, failed_from
            if isinstance(ev, SegmentStarted):
                seg_start = ev.t
            elif isinstance(ev, Arrived):
                t_seg = seg_start if seg_start is not None else ev.t
                cell = route.path[ev.index + 1]
                costs = obs.segment(cell, samples, t_seg, ev.t, p.costs)
                self._log_segment(writer, n, ev.index, g, route.path[ev.index], cell, costs)
                samples.drop_before(ev.t)
                seg_start = None
                writer.flush()
            elif isinstance(ev, WaypointTimeout):
                status = "waypoint_timeout"
                reason = (f"waypoint {ev.index + 1} {g.cell(route.path[ev.index + 1])} "
                          f"not reached within {p.navigation.waypoint_timeout:g} s")
                # SPEC 5 (amended): the failed attempt teaches the cell it was trying to reach
                t_seg = seg_start if seg_start is not None else ev.t
                cell = route.path[ev.index + 1]
                costs = obs.attempt(cell, samples, t_seg, ev.t, p.costs,
                                    learn=p.learning.learn_failed)
                self._log_segment(writer, n, ev.index, g, route.path[ev.index], cell, costs,
                                  failed=True)
                failed_from = route.path[ev.index]
                writer.flush()

        self._drive(writer, nav, t0, samples, on_event)
        end_cell = obs.reached[-1]
        if failed_from is not None:
            # SPEC 8 (amended): drive back to the last waypoint reached, so the next trial
            # starts from a waypoint, not from inside the obstacle
            end_cell = self._drive_back(writer, failed_from, samples)
        return end_cell, status, reason

    def _finish(self, writer: TrialLogWriter, n: int, rng: np.random.Generator,
                weights: Weights, route: Plan, obs: TrialObservation, cost_map: str,
                start: int, goal: int, prev: Path | None, end_cell: int, status: str,
                reason: str) -> tuple[TrialOutcome, Weights]:
        """Learn from the trial's reached part and write it down: its learning and end, its log
        closed, then its checkpoint, which makes it complete."""
        p = self.params
        g = self.site.grid
        reached = obs.reached

        # learn from the reached part, with the wave that planned the trial
        t_end = quantize(self.clock.now())
        eligibility = route.wave.eligibility(p.learning.tau)
        new, changes = obs.learn(weights, eligibility, p.learning)
        write_eprop(writer, n, g, changes, p.learning.eligibility, p.learning.rate, t_end)
        snapshot = self.rig.snapshot()
        new.site = self.site.name
        new.provenance = {
            "trial": n, "session": self.session.path.name, "status": status,
            "cost_map": cost_map, "start": list(g.cell(start)), "goal": list(g.cell(goal)),
            "reached": cell_list(g, reached), "end_cell": list(g.cell(end_cell)),
            "parent": prev.name if prev is not None else None,
            "parent_sha256": file_sha256(prev) if prev is not None and prev.exists() else None,
            "started_from_hash": weights.content_hash(),
            "rng_state": jsonable(rng.bit_generator.state),
            "seed": int(self.session.meta["seed"]), "parameters": p.flat(),
            "sim": snapshot, "versions": versions(),
        }
        write_end(writer, TrialEnd(n, status, reason, cell_list(g, reached),
                                   list(g.cell(end_cell))), writer.ns(t_end))
        # the log is finished (renamed from .partial) before the checkpoint makes the trial
        # complete: a crash in between leaves a trial that resume runs again, never a
        # completed trial whose log is unfinished
        writer.close()
        ckpt = self.session.checkpoint(n)
        save_weights(new, ckpt)  # the trial is complete from here on
        self.session.write_meta(completed=n)
        return TrialOutcome(n, status, reached, ckpt, len(route.path) - 1, reason), new

    def _drive(self, writer: TrialLogWriter, nav: Navigator, t0: float, samples: Samples,
               on_event: Callable[[Any], None]) -> None:
        """Follow ``nav`` to its end at the control rate: drain and log the devices' records,
        command the robot, log its commands, pose and the navigator's events (each also handed
        to ``on_event``)."""
        p = self.params
        g = self.site.grid
        st = self.status
        dt = 1.0 / p.navigation.control_hz
        tick = 0
        while not nav.done:
            tick += 1
            self.clock.sleep(max(0.0, t0 + tick * dt - self.clock.now()))
            self.rig.check()
            now = quantize(self.clock.now())
            for rec in self._drain(now):
                write_record(writer, rec, g)
                for s in rec.samples:
                    samples.add(s)
            with self.controls.lock:
                paused = self.controls.paused
            if paused != st.paused:
                st.paused = paused
                (nav.pause if paused else nav.resume)()
            state = self._state(now)
            out = nav.step(state, now)
            self.robot.command(out.command.v, out.command.omega)
            writer.write(Topic.DRIVE_COMMAND, "fieldnav.DriveCommand", {
                "timestamp": to_time(writer.ns(now)),
                "linear_m_s": out.command.v, "angular_rad_s": out.command.omega,
                "source": "navigator"}, writer.ns(now))
            if state.position is not None and state.position.valid and state.heading:
                write_pose(writer, now, state.position.east, state.position.north,
                           state.heading.heading)
            st.nav, st.sim_time = out.status, now
            st.obstacle = out.status.obstacle
            st.current_a = (min(state.wheels.current_left, state.wheels.current_right)
                            if state.wheels else None)
            for ev in out.events:
                text = _describe(ev)
                writer.log("INFO" if ev.kind not in ("stale", "waypoint_timeout") else "WARNING",
                           text, log_time_ns=writer.ns(now))
                if ev.kind in ("stale", "resumed", "waypoint_timeout", "obstacle_avoiding"):
                    st.event(f"t={now:.1f}s {text}")
                on_event(ev)
            st.health = self.robot.health()

    def _drive_back(self, writer: TrialLogWriter, cell: int, samples: Samples) -> int:
        """Back to ``cell`` (same controller, one more timeout); returns where the next trial
        starts: ``cell``, or the active cell nearest the robot if it could not get back."""
        g = self.site.grid
        self.robot.stop()
        t0 = quantize(self.clock.now())
        writer.log("INFO", f"drive_back: to the last waypoint reached {g.cell(cell)}",
                   log_time_ns=writer.ns(t0))
        back = Navigator(self.params.navigation, self.params.costs.obstacle,
                         [(float(g.xy[cell, 0]), float(g.xy[cell, 1]))], t0)
        outcome: list[str] = []
        self._drive(writer, back, t0, samples,
                    lambda ev: outcome.append(ev.kind) if isinstance(
                        ev, Arrived | WaypointTimeout) else None)
        samples.drop_before(quantize(self.clock.now()))
        if outcome == ["arrived"]:
            return cell
        pos = self._latest.get(PositionSample)
        if pos is None or not pos.valid:
            return cell
        d = np.hypot(g.xy[:, 0] - pos.east, g.xy[:, 1] - pos.north)
        d[~g.active] = np.inf
        nearest = int(np.argmin(d))
        writer.log("WARNING", f"drive_back: could not get back; the next trial starts from the "
                   f"nearest active cell {g.cell(nearest)}", log_time_ns=writer.now_ns())
        return nearest

    def _log_segment(self, writer: TrialLogWriter, n: int, index: int, g: Any, src: int, dst: int,
                     costs: SegmentCosts, failed: bool = False) -> None:
        writer.write(Topic.SEGMENT_COST, "fieldnav.SegmentCost", {
            "trial": n, "index": index,
            "from_cell": list(g.cell(src)), "cell": list(g.cell(dst)),
            "start_time_ns": writer.ns(costs.t_start), "end_time_ns": writer.ns(costs.t_end),
            **({"failed": True} if failed else {}),
            **costs.log_fields()}, writer.ns(costs.t_end))


def _describe(ev: Any) -> str:
    """``kind: field=value, ...``, or the kind alone (not "finished: ")."""
    fields = {k: getattr(ev, k) for k in getattr(ev, "__slots__", ()) if k != "t"}
    said = ", ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}"
                     for k, v in fields.items())
    return f"{ev.kind}: {said}" if said else str(ev.kind)


def restore_rng(state: dict[str, Any]) -> np.random.Generator:
    """The session generator exactly as it was after a checkpointed trial."""
    name = str(state.get("bit_generator", ""))
    if name not in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64"):
        raise FieldnavError(f"checkpoint has an unknown random generator {name!r}")
    bg = getattr(np.random, name)()
    bg.state = state
    return np.random.Generator(bg)


@dataclass
class ExploreResult:
    session: Path
    trials: int
    completed: int
    ended_early: int
    weights: Path | None
    stopped_by: str | None = None  # why it was interrupted (interrupt_reason); None: it was not
    ran: int = 0  # trials run by this invocation (0: a resumed session that was already done)
    set_aside: list[Path] = field(default_factory=list)  # logs of unfinished trials kept aside

    @property
    def interrupted(self) -> bool:
        return self.stopped_by is not None

    @property
    def status(self) -> str:
        """The session's status as its record has it: completed, interrupted, or stopped."""
        if self.interrupted:
            return "interrupted"
        return "completed" if self.completed + self.ended_early >= self.trials else "stopped"

    def as_json(self) -> dict[str, Any]:
        return {"session": str(self.session), "status": self.status,
                "stopped_by": self.stopped_by, "trials": self.trials, "ran": self.ran,
                "completed": self.completed, "ended_early": self.ended_early,
                "weights": str(self.weights) if self.weights else None,
                "set_aside": [str(p) for p in self.set_aside]}


DEFAULT_TRIALS = 20
DEFAULT_SEED = 0


def _require_recorded_parameters(flat: dict[str, Any], prov: dict[str, Any], resume: Path,
                                 n_done: int) -> None:
    """A session's parameters never change: a record edited after trial ``n_done`` would run
    the next trials with other parameters, silently (its logs would each say what they ran)."""
    ran = prov.get("parameters")
    if not isinstance(ran, dict):
        return  # a checkpoint of an older fieldnav: nothing to compare with
    differ = first_difference(ran, flat)
    if differ is not None:
        key, was, now = differ
        raise FieldnavError(
            f"{resume}/session.yaml: records {key}={now!r}, but trial {n_done} ran with "
            f"{was!r} (its checkpoint says so); a session's parameters do not change: restore "
            f"the record, or learn other parameters with `fieldnav retrain --set`")


def _edited_parameters_warning(edited: list[tuple[str, Any, Any]], source: str, resume: Path) -> str:
    """The sentence for a resumed session whose site file now says other parameters."""
    shown = ", ".join(f"{key} is {quote(now)} there but {quote(was)} in the session"
                      for key, now, was in edited[:3])
    more = f" (and {len(edited) - 3} more)" if len(edited) > 3 else ""
    return (f"{source}: its parameters changed since {resume} began: {shown}{more}; the session "
            f"goes on with its own (start a new session for the new ones, or learn them from "
            f"this session's logs with `fieldnav retrain --set`)")


def _outcomes(session: SessionDir) -> tuple[int, int]:
    """(completed, ended early) over every checkpointed trial of the session."""
    statuses = [load_weights(session.checkpoint(n)).provenance.get("status")
                for n in session.completed()]
    completed = sum(1 for s in statuses if s == "completed")
    return completed, len(statuses) - completed


def explore(
    site: Site,
    rig_factory: Callable[[int], Rig],
    trials: int | None,
    seed: int | None,
    runs_dir: Path,
    resume: Path | None = None,
    status: LiveStatus | None = None,
    controls: Controls | None = None,
    sim: bool = False,
    log_sinks: Sequence[LogSink] = (),
    warn: Callable[[str], None] | None = None,
) -> ExploreResult:
    """Create (or resume) a session and run its trials; Ctrl-C keeps every completed trial.

    ``trials`` is the session's total; None means the resumed session's own total (or
    DEFAULT_TRIALS for a new one), so a plain ``--resume`` finishes what was planned. The
    session is locked while its trials run (a second explore of it is refused). ``warn`` is
    told, before a trial runs, what the user may not expect (a site file whose parameters
    changed since the resumed session recorded its own).
    """
    with contextlib.ExitStack() as locks:
        return _explore(site, rig_factory, trials, seed, runs_dir, resume, status, controls,
                        sim, log_sinks, locks, warn or (lambda _text: None))


def _explore(
    site: Site,
    rig_factory: Callable[[int], Rig],
    trials: int | None,
    seed: int | None,
    runs_dir: Path,
    resume: Path | None,
    status: LiveStatus | None,
    controls: Controls | None,
    sim: bool,
    log_sinks: Sequence[LogSink],
    locks: contextlib.ExitStack,
    warn: Callable[[str], None],
) -> ExploreResult:
    set_aside: list[Path] = []
    if resume is not None:
        session = open_session(resume)
        locks.enter_context(session.locked())
        session.clean_temporaries()  # what a killed run left half-written
        if session.meta["site"] != site.name:
            raise FieldnavError(f"{resume}: belongs to site {session.meta['site']!r}, "
                                f"not {site.name!r}")
        if bool(session.meta.get("sim", False)) != sim:
            kind = "simulated" if session.meta.get("sim") else "robot"
            raise FieldnavError(f"{resume}: is a {kind} session; resume it "
                                f"{'with' if kind == 'simulated' else 'without'} --sim")
        # a session goes on with the parameters it recorded, whatever the site file says now
        recorded_params = parse_parameters(Section(
            session.meta["parameters"], str(resume / "session.yaml"), "parameters."))
        edited = differences(site.params.flat(), recorded_params.flat())
        site = dataclasses.replace(site, params=recorded_params)
        recorded = int(session.meta["seed"])
        if seed is not None and seed != recorded:
            raise FieldnavError(f"{resume}: was started with --seed {recorded}, and a session "
                                f"keeps its seed; leave --seed out to resume it, or start a new "
                                f"session for seed {seed}")
        seed = recorded
        total = trials if trials is not None else int(session.meta["trials"])
        last = session.last_checkpoint()
        if last is not None:  # refused before the session is touched: nothing is driven
            check_matches_grid(last[1], site.grid, str(session.checkpoint(last[0])), site.source)
            _outcomes(session)  # every checkpoint loads (the session's counts read each one)
        if last is not None and total < last[0]:
            raise FieldnavError(f"{resume}: already has {last[0]} completed trials; --trials is the "
                                f"session's new total and cannot be {total}")
        set_aside = session.set_aside_incomplete(last[0] if last else 0)
        if last is None:
            weights = Weights.uniform(site.grid, site.params.costs.maps,
                                      site.params.learning.initial_weight, site.name)
            rng, first, start_cell, restore = np.random.default_rng(seed), 1, None, None
        else:
            n_done, weights = last
            prov = weights.provenance
            _require_recorded_parameters(site.params.flat(), prov, resume, n_done)
            rng = restore_rng(prov["rng_state"])
            r, c = prov["end_cell"]
            first, start_cell, restore = n_done + 1, site.grid.index(r, c), prov.get("sim")
        if edited and first <= total:  # after every refusal: said only when trials run
            warn(_edited_parameters_warning(edited, site.source, resume))
        if first <= total:
            hold_interrupts()  # from "running" on, an interrupt waits for the `try` below
            try:
                mark_running(session, total)
            except BaseException:
                release_interrupts()
                raise
    else:
        total = trials if trials is not None else DEFAULT_TRIALS
        if total < 1:
            raise FieldnavError(f"a new session needs at least 1 trial, not {total}")
        seed = DEFAULT_SEED if seed is None else seed
        weights = Weights.uniform(site.grid, site.params.costs.maps,
                                  site.params.learning.initial_weight, site.name)
        rng, first, start_cell, restore = np.random.default_rng(seed), 1, None, None
        # an interrupt from here on waits for the `try` below, which removes the new session
        # (one here used to leave it "running" with no process: listed as died)
        hold_interrupts()
        try:
            session = create_session(site, seed, total, sim, runs_dir)
        except BaseException:
            release_interrupts()  # the error goes on (an interrupt that waited goes with it)
            raise
    st = status or LiveStatus()
    st.trials = total
    if first > total:  # nothing left to run (a resumed session): it stays as it is
        completed, early = _outcomes(session)
        return ExploreResult(session.path, total, completed, early, session.checkpoint(first - 1),
                             set_aside=set_aside)
    stopped_by: str | None = None  # why the session was interrupted
    try:
        waited = release_interrupts()  # held since the session was marked running
        if waited is not None:
            raise waited
        if resume is None:  # a resumed one was locked before it was read
            locks.enter_context(session.locked())
        rig = rig_factory(seed)
        try:
            if resume is None:  # the devices as used (the simulator's endpoints and protocols)
                session.write_meta(devices=copy.deepcopy(dict(rig.devices.settings)))
            session.write_meta(time_base=rig.timebase.record())  # this run's clock origin
            runner = SessionRunner(site, session, rig, st, controls, log_sinks)
            runner.run(total, rng, weights, first, start_cell, restore)
        except Interrupted as stop:
            stopped_by = str(stop) or STOPPED_BY_CTRL_C
        finally:
            rig.close()
    except BaseException as exc:
        if not is_interrupt(exc):  # no hardware, a device gone for good, a bug: not "running"
            removed = fail_session(session, str(exc) or type(exc).__name__,
                                   created=resume is None)
            if removed and isinstance(exc, FieldnavError):  # said, as an interrupt's is
                raise FieldnavError(f"{exc}; no trial began, so no session was kept",
                                    exc.exit_code) from None
            raise
        stopped_by = interrupt_reason(exc)  # as the devices were made or closed
    if stopped_by is not None and resume is None and not session.completed() \
            and not session.logs():  # no trial began: nothing to keep, nothing to resume
        fail_session(session, stopped_by, created=True, status="interrupted")
        said = "before the first trial began; no session was kept"
        raise Terminated(said) if stopped_by == STOPPED_BY_SIGTERM else KeyboardInterrupt(said)
    done = max(session.completed(), default=0)
    if stopped_by is not None:
        finish_meta(session, "interrupted", done, stopped_by)
    else:
        finish_meta(session, "completed" if done >= total else "stopped", done)
    final = session.checkpoint(done) if done else None
    completed, early = _outcomes(session)
    return ExploreResult(session.path, total, completed, early, final, stopped_by=stopped_by,
                         ran=max(0, done - first + 1), set_aside=set_aside)
