"""Waypoint following (SPEC 8): a pure state machine stepped by the caller's control ticks.

No threads, no clock: ``step(state, now)`` returns the drive command for this tick, the events it
caused and the status for the display. Sign conventions are those of ``fieldnav.devices.samples``: compass
heading (clockwise), REP-103 ``omega`` (counter-clockwise), so a heading error > 0 (waypoint to the
right) is corrected with ``omega < 0``.

Decisions where SPEC 8 is silent:

- The segment of waypoint i starts when its in-place rotation ends (``SegmentStarted``), in
  keeping with SPEC 6. If the robot is already within ``arrival_radius`` before the rotation ends,
  ``SegmentStarted`` and ``Arrived`` are emitted on the same tick (an empty segment), so every
  ``Arrived`` has its ``SegmentStarted``.
- Arrival is tested before the timeout on the same tick (arrival wins).
- ``waypoint_timeout`` counts from the tick waypoint i became the target (rotation included), and
  only counts *active* time: intervals the navigator spends paused (stale inputs or the user's
  pause) are excluded, because then the robot is held still on purpose rather than stuck. An
  interval between two ticks is attributed to the state of the earlier tick. Avoidance time
  counts. The timeout fires on the first tick where active time >= ``waypoint_timeout``.
- Stale inputs (``RobotState.stale``, plus a non-finite position or heading) give a zero command
  on the same tick and ``Stale(inputs)`` (again whenever the set of stale inputs changes);
  ``Resumed`` when all are fresh again, and the robot carries on in the phase it was in.
- Avoidance acts only while driving (in-place rotation has no forward motion to stop), on the
  latest scan if it is no older than ``stale_after`` (an old scan says nothing about now; the
  LiDAR is not one of SPEC 8's safety inputs). The turn direction is chosen when an episode
  starts, away from the side of the reported run's middle beam, and kept until a scan shows no
  obstacle (``ObstacleCleared``): a wide obstacle whose middle beam crosses 0 while turning does
  not make the robot dither. An obstacle exactly ahead (middle beam angle 0) is turned away from
  towards the waypoint's side (left if the heading error is 0).
- ``pause()``/``resume()``/``abort()`` take effect at the next ``step`` (which stamps the events).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import ClassVar

from fieldnav.core.params import NavigationParams, ObstacleCostParams
from fieldnav.devices.samples import DriveCommand, RobotState, ScanSample, wrap_pi
from fieldnav.trial.costs import ObstacleHit, obstacle_in_scan


class Mode(StrEnum):
    ROTATE = "rotate"
    DRIVE = "drive"
    AVOID = "avoid"
    STALE = "stale"
    PAUSED = "paused"
    FINISHED = "finished"
    TIMED_OUT = "timed_out"
    ABORTED = "aborted"


TERMINAL = (Mode.FINISHED, Mode.TIMED_OUT, Mode.ABORTED)


# ----------------------------------------------------------------------------------------------
# Events


@dataclass(frozen=True, slots=True)
class SegmentStarted:
    kind: ClassVar[str] = "segment_started"
    index: int
    t: float


@dataclass(frozen=True, slots=True)
class Arrived:
    kind: ClassVar[str] = "arrived"
    index: int
    t: float
    distance: float


@dataclass(frozen=True, slots=True)
class WaypointTimeout:
    kind: ClassVar[str] = "waypoint_timeout"
    index: int
    t: float
    distance: float


@dataclass(frozen=True, slots=True)
class Stale:
    kind: ClassVar[str] = "stale"
    inputs: tuple[str, ...]
    t: float


@dataclass(frozen=True, slots=True)
class Resumed:
    kind: ClassVar[str] = "resumed"
    t: float


@dataclass(frozen=True, slots=True)
class UserPaused:
    kind: ClassVar[str] = "user_paused"
    t: float


@dataclass(frozen=True, slots=True)
class UserResumed:
    kind: ClassVar[str] = "user_resumed"
    t: float


@dataclass(frozen=True, slots=True)
class ObstacleAvoiding:
    kind: ClassVar[str] = "obstacle_avoiding"
    t: float
    side: str  # where the obstacle's middle beam lies: left, right or ahead
    angle: float  # that beam's angle, robot frame, CCW positive
    omega: float  # the avoidance turn rate commanded, CCW positive


@dataclass(frozen=True, slots=True)
class ObstacleCleared:
    kind: ClassVar[str] = "obstacle_cleared"
    t: float


@dataclass(frozen=True, slots=True)
class Finished:
    kind: ClassVar[str] = "finished"
    t: float


@dataclass(frozen=True, slots=True)
class Aborted:
    kind: ClassVar[str] = "aborted"
    t: float


NavEvent = (SegmentStarted | Arrived | WaypointTimeout | Stale | Resumed | UserPaused
            | UserResumed | ObstacleAvoiding | ObstacleCleared | Finished | Aborted)


@dataclass(frozen=True, slots=True)
class NavStatus:
    """What the live display shows. ``index`` is 0-based (display ``index + 1``/``count``)."""

    mode: Mode
    index: int
    count: int
    distance: float | None  # m to the target, None without a fresh position
    heading_error: float | None  # rad, > 0: target to the right
    obstacle: bool  # the latest fresh scan shows an obstacle
    waypoint_elapsed: float  # active seconds spent on the current target
    stale: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class NavOutput:
    command: DriveCommand
    status: NavStatus
    events: list[NavEvent] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------


class Navigator:
    """Drives ``waypoints`` (east, north of each path cell after the start) in order."""

    def __init__(
        self,
        params: NavigationParams,
        obstacle: ObstacleCostParams,
        waypoints: Sequence[tuple[float, float]],
        t0: float,
    ) -> None:
        self.params = params
        self.obstacle_params = obstacle
        self.waypoints = [(float(e), float(n)) for e, n in waypoints]
        self.index = 0
        self._phase = Mode.ROTATE  # ROTATE or DRIVE while working on a target
        self._terminal: Mode | None = None
        self._target_since = t0  # when the current target became the target
        self._paused_total = 0.0  # inactive time since then
        self._elapsed = 0.0  # active time on the current target
        self._last_tick = t0
        self._last_active = True  # the state of the previous tick, for the elapsed accounting
        self._stale: tuple[str, ...] = ()
        self._pause_requested = False
        self._user_paused = False
        self._abort_requested = False
        self._avoid_omega: float | None = None  # set during an avoidance episode
        self._scan_cache: tuple[ScanSample | None, ObstacleHit | None] = (None, None)

    # user controls -------------------------------------------------------------------------

    def pause(self) -> None:
        self._pause_requested = True

    def resume(self) -> None:
        self._pause_requested = False

    def abort(self) -> None:
        self._abort_requested = True

    @property
    def done(self) -> bool:
        return self._terminal is not None

    @property
    def mode(self) -> Mode:
        """The terminal mode, else the phase (rotate/drive); ``NavStatus.mode`` has the rest."""
        return self._terminal if self._terminal is not None else self._phase

    # the control tick ----------------------------------------------------------------------

    def step(self, state: RobotState, now: float) -> NavOutput:
        """One control tick: the command to send now, the events of this tick and the status."""
        p = self.params
        events: list[NavEvent] = []
        if not self._last_active:
            self._paused_total += max(0.0, now - self._last_tick)
        self._last_tick = now
        if self._terminal is None:
            # a difference, not a running sum: no drift from adding up tick intervals
            self._elapsed = now - self._target_since - self._paused_total

        if self._terminal is None and self._abort_requested:
            self._terminal = Mode.ABORTED
            events.append(Aborted(now))
        if self._terminal is not None:
            self._last_active = False
            return self._out(now, 0.0, 0.0, events, self._terminal, None, None, False)

        # safety first: stale inputs stop the robot on this very tick
        stale = tuple(self._stale_inputs(state, now))
        if stale != self._stale:
            events.append(Stale(stale, now) if stale else Resumed(now))
            self._stale = stale
        if self._pause_requested != self._user_paused:
            self._user_paused = self._pause_requested
            events.append(UserPaused(now) if self._user_paused else UserResumed(now))
        hit = self._fresh_hit(state, now)
        if stale or self._user_paused:
            self._last_active = False
            if self._avoid_omega is not None:
                self._avoid_omega = None
                events.append(ObstacleCleared(now))
            mode = Mode.STALE if stale else Mode.PAUSED
            return self._out(now, 0.0, 0.0, events, mode, None, None, hit is not None)
        self._last_active = True
        assert state.position is not None and state.heading is not None

        east, north = state.position.east, state.position.north
        heading = state.heading.heading
        while True:
            if self.index >= len(self.waypoints):
                self._terminal = Mode.FINISHED
                events.append(Finished(now))
                self._last_active = False
                return self._out(now, 0.0, 0.0, events, Mode.FINISHED, None, None,
                                 hit is not None)
            te, tn = self.waypoints[self.index]
            de, dn = te - east, tn - north
            dist = math.hypot(de, dn)
            error = wrap_pi(math.atan2(de, dn) - heading)
            if dist >= p.arrival_radius:
                break
            if self._phase is Mode.ROTATE:
                events.append(SegmentStarted(self.index, now))
            events.append(Arrived(self.index, now, dist))
            if self._avoid_omega is not None:
                self._avoid_omega = None
                events.append(ObstacleCleared(now))
            self.index += 1
            self._phase = Mode.ROTATE
            self._target_since, self._paused_total, self._elapsed = now, 0.0, 0.0

        if self._elapsed >= p.waypoint_timeout:
            self._terminal = Mode.TIMED_OUT
            self._last_active = False
            events.append(WaypointTimeout(self.index, now, dist))
            return self._out(now, 0.0, 0.0, events, Mode.TIMED_OUT, dist, error, hit is not None)

        if self._phase is Mode.ROTATE:
            if abs(error) < p.aligned_rad:
                self._phase = Mode.DRIVE
                events.append(SegmentStarted(self.index, now))
            else:
                omega = -math.copysign(p.turn_rate, error)
                return self._out(now, 0.0, omega, events, Mode.ROTATE, dist, error,
                                 hit is not None)

        # DRIVE
        if p.obstacle_avoidance and hit is not None:
            if self._avoid_omega is None:
                if hit.angle > 0.0:
                    self._avoid_omega = -p.avoid_turn_rate  # obstacle left: turn right
                elif hit.angle < 0.0:
                    self._avoid_omega = p.avoid_turn_rate
                else:
                    self._avoid_omega = -p.avoid_turn_rate if error > 0.0 else p.avoid_turn_rate
                events.append(ObstacleAvoiding(now, hit.side, hit.angle, self._avoid_omega))
            return self._out(now, 0.0, self._avoid_omega, events, Mode.AVOID, dist, error, True)
        if self._avoid_omega is not None:
            self._avoid_omega = None
            events.append(ObstacleCleared(now))
        omega = -math.copysign(p.steer_rate, error) if abs(error) > p.steer_threshold_rad else 0.0
        return self._out(now, p.speed, omega, events, Mode.DRIVE, dist, error, hit is not None)

    # helpers -------------------------------------------------------------------------------

    def _stale_inputs(self, state: RobotState, now: float) -> list[str]:
        """``RobotState.stale``, plus a non-finite position or heading (a broken sample)."""
        out = state.stale(now, self.params.stale_after, self.params.require_lidar)
        pos, head = state.position, state.heading
        if ("position" not in out and pos is not None
                and not (math.isfinite(pos.east) and math.isfinite(pos.north))):
            out.insert(0, "position")
        if "heading" not in out and head is not None and not math.isfinite(head.heading):
            out.insert(1 if "position" in out else 0, "heading")
        return out

    def _fresh_hit(self, state: RobotState, now: float) -> ObstacleHit | None:
        """Obstacle test on the latest scan if it is fresh (cached per scan object)."""
        scan = state.scan
        if scan is None or now - scan.t > self.params.stale_after:
            return None
        if self._scan_cache[0] is not scan:
            self._scan_cache = (scan, obstacle_in_scan(scan, self.obstacle_params))
        return self._scan_cache[1]

    def _out(
        self, now: float, v: float, omega: float, events: list[NavEvent], mode: Mode,
        dist: float | None, error: float | None, obstacle: bool,
    ) -> NavOutput:
        status = NavStatus(
            mode=mode, index=min(self.index, len(self.waypoints)), count=len(self.waypoints),
            distance=dist, heading_error=error, obstacle=obstacle,
            waypoint_elapsed=self._elapsed, stale=self._stale,
        )
        return NavOutput(DriveCommand(now, v, omega), status, events)
