"""Waypoint following (SPEC 8) on synthetic state streams and a kinematic toy loop."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.core.params import NavigationParams, ObstacleCostParams
from fieldnav.devices.samples import (
    HeadingSample,
    MotorSample,
    PositionSample,
    RobotState,
    ScanSample,
    wrap_pi,
)
from fieldnav.trial.navigator import (
    Aborted,
    Arrived,
    Finished,
    Mode,
    Navigator,
    NavOutput,
    ObstacleAvoiding,
    ObstacleCleared,
    Resumed,
    SegmentStarted,
    Stale,
    UserPaused,
    UserResumed,
    WaypointTimeout,
)

NAV = NavigationParams()
OBS = ObstacleCostParams()
DT = 1.0 / NAV.control_hz
ANGLES = np.deg2rad(np.arange(-135.0, 135.0 + 0.25, 0.5))


def scan(t: float, span_deg: tuple[float, float] | None = None) -> ScanSample:
    ranges = np.full(ANGLES.shape, 5.0)
    if span_deg is not None:
        deg = np.rad2deg(ANGLES)
        ranges[(deg >= span_deg[0] - 1e-9) & (deg <= span_deg[1] + 1e-9)] = 0.5
    return ScanSample(t, ranges, ANGLES.copy())


def robot(t: float, east: float, north: float, heading: float,
          sc: ScanSample | None = None) -> RobotState:
    """Every input fresh at t."""
    return RobotState(
        t, PositionSample(t, east, north, True), HeadingSample(t, heading % (2 * math.pi)),
        MotorSample(t, 0.2, 0.2), sc,
    )


def tick(k: int) -> float:
    return k * DT


class Toy:
    """Unicycle integrated from the navigator's commands at 10 Hz (compass heading, REP-103)."""

    def __init__(self, nav: Navigator, east: float = 0.0, north: float = 0.0,
                 heading: float = 0.0) -> None:
        self.nav, self.e, self.n, self.h = nav, east, north, heading
        self.k = 0
        self.log: list[tuple[float, NavOutput]] = []

    def run(self, max_s: float = 600.0) -> list[tuple[float, NavOutput]]:
        while self.k * DT <= max_s:
            now = tick(self.k)
            out = self.nav.step(robot(now, self.e, self.n, self.h), now)
            self.log.append((now, out))
            if self.nav.done:
                break
            v, om = out.command.v, out.command.omega
            self.h -= om * DT  # CCW omega decreases the compass heading
            self.e += v * math.sin(self.h) * DT
            self.n += v * math.cos(self.h) * DT
            self.k += 1
        return self.log


# ----------------------------------------------------------------------------------------------
# the toy loop drives a path


@pytest.mark.parametrize("start_heading", [0.0, 2.0, 4.5])
def test_toy_loop_arrives_at_every_waypoint_in_order(start_heading: float) -> None:
    wps = [(5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (-4.0, -3.0), (0.0, 0.0)]
    nav = Navigator(NAV, OBS, wps, 0.0)
    toy = Toy(nav, heading=start_heading)
    log = toy.run()
    events = [e for _, o in log for e in o.events]
    kinds = [(type(e).__name__, getattr(e, "index", None)) for e in events]
    expected = []
    for i in range(len(wps)):
        expected += [("SegmentStarted", i), ("Arrived", i)]
    assert kinds == [*expected, ("Finished", None)]
    assert nav.mode is Mode.FINISHED and log[-1][1].command.v == 0.0
    # every Arrived is within the radius; no forward motion before each segment started
    started_at: dict[int, float] = {}
    for now, out in log:
        for e in out.events:
            if isinstance(e, SegmentStarted):
                started_at[e.index] = now
                assert out.status.heading_error is not None
                assert abs(out.status.heading_error) < NAV.aligned_rad
            if isinstance(e, Arrived):
                assert e.distance < NAV.arrival_radius
        if out.command.v > 0.0:
            assert out.status.index in started_at
        if out.status.mode is Mode.ROTATE:
            assert out.command.v == 0.0 and abs(out.command.omega) == NAV.turn_rate
    # the robot really is near the last waypoint
    assert math.hypot(toy.e, toy.n) < NAV.arrival_radius


def test_segment_starts_after_the_rotation() -> None:
    nav = Navigator(NAV, OBS, [(0.0, -10.0)], 0.0)  # straight behind: a half turn first
    log = Toy(nav).run()
    first = next(now for now, o in log for e in o.events if isinstance(e, SegmentStarted))
    # pi - 0.1 rad at 0.75 rad/s takes at least 4.0 s
    assert first >= (math.pi - NAV.aligned_rad) / NAV.turn_rate - 1e-9
    assert all(o.command.v == 0.0 for now, o in log if now < first)


def test_already_within_the_radius_gives_an_empty_segment() -> None:
    nav = Navigator(NAV, OBS, [(0.5, 0.0), (0.0, 10.0)], 0.0)
    out = nav.step(robot(0.0, 0.0, 0.0, math.pi), 0.0)
    assert [type(e) for e in out.events] == [SegmentStarted, Arrived]
    assert out.events[0].t == out.events[1].t == 0.0
    assert out.status.index == 1 and out.command.v == 0.0  # now rotating towards (0, 10)
    assert out.command.omega != 0.0


def test_no_waypoints_finishes_at_once() -> None:
    nav = Navigator(NAV, OBS, [], 0.0)
    out = nav.step(robot(0.0, 0.0, 0.0, 0.0), 0.0)
    assert [type(e) for e in out.events] == [Finished] and nav.done
    assert (out.command.v, out.command.omega) == (0.0, 0.0)


# ----------------------------------------------------------------------------------------------
# steering signs


@pytest.mark.parametrize("east, north, turn", [
    (5.0, 5.0, "right"),  # NE: clockwise of north
    (-5.0, 5.0, "left"),  # NW
    (5.0, -5.0, "right"),  # SE
    (-5.0, -5.0, "left"),  # SW
])
def test_rotation_sign_in_all_four_quadrants(east: float, north: float, turn: str) -> None:
    nav = Navigator(NAV, OBS, [(east, north)], 0.0)
    out = nav.step(robot(0.0, 0.0, 0.0, 0.0), 0.0)
    assert out.command.v == 0.0
    assert out.command.omega == (-NAV.turn_rate if turn == "right" else NAV.turn_rate)


@pytest.mark.parametrize("heading_deg, bearing_deg, turn", [
    (350.0, 10.0, "right"),  # error +20 deg across north
    (10.0, 350.0, "left"),  # error -20 deg across north
    (170.0, 190.0, "right"),  # across south: atan2 gives -170 deg for 190
    (190.0, 170.0, "left"),
])
def test_rotation_sign_across_the_wrap(heading_deg: float, bearing_deg: float, turn: str) -> None:
    b = math.radians(bearing_deg)
    nav = Navigator(NAV, OBS, [(10 * math.sin(b), 10 * math.cos(b))], 0.0)
    out = nav.step(robot(0.0, 0.0, 0.0, math.radians(heading_deg)), 0.0)
    assert out.status.heading_error == pytest.approx(
        math.radians(20.0 if turn == "right" else -20.0))
    assert out.command.omega == (-NAV.turn_rate if turn == "right" else NAV.turn_rate)


def _driving(bearing: float) -> Navigator:
    """A navigator already aligned with a far waypoint at `bearing` and driving."""
    nav = Navigator(NAV, OBS, [(100 * math.sin(bearing), 100 * math.cos(bearing))], 0.0)
    out = nav.step(robot(0.0, 0.0, 0.0, bearing), 0.0)
    assert isinstance(out.events[0], SegmentStarted) and out.command.v == NAV.speed
    return nav


@pytest.mark.parametrize("bearing_deg", [45.0, 135.0, 225.0, 315.0, 0.0, 180.0])
@pytest.mark.parametrize("offset_deg, omega", [
    (30.0, NAV.steer_rate),  # heading clockwise of the bearing: error < 0, turn left
    (-30.0, -NAV.steer_rate),
    (16.0, NAV.steer_rate),  # just outside pi/12 = 15 deg
    (-16.0, -NAV.steer_rate),
    (14.0, 0.0),  # inside pi/12: straight
    (-14.0, 0.0),
])
def test_drive_steering_sign(bearing_deg: float, offset_deg: float, omega: float) -> None:
    b = math.radians(bearing_deg)
    nav = _driving(b)
    out = nav.step(robot(DT, 0.0, 0.0, b + math.radians(offset_deg)), DT)
    assert out.command.v == NAV.speed and out.command.omega == omega
    assert out.status.mode is Mode.DRIVE  # no return to in-place rotation


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 2 * math.pi, exclude_max=True), st.floats(-math.pi, math.pi))
def test_rotation_always_turns_the_short_way(heading: float, bearing: float) -> None:
    nav = Navigator(NAV, OBS, [(10 * math.sin(bearing), 10 * math.cos(bearing))], 0.0)
    out = nav.step(robot(0.0, 0.0, 0.0, heading), 0.0)
    error = wrap_pi(bearing - heading)
    if abs(error) < NAV.aligned_rad - 1e-9:
        assert out.command.omega == 0.0 and out.command.v == NAV.speed
    elif abs(error) > NAV.aligned_rad + 1e-9:
        assert out.command.v == 0.0
        assert out.command.omega == (-NAV.turn_rate if error > 0 else NAV.turn_rate)
        # one tick of that turn reduces the error
        new_error = wrap_pi(bearing - (heading - out.command.omega * DT))
        assert abs(new_error) < abs(error) or abs(error) > math.pi - 0.1


# ----------------------------------------------------------------------------------------------
# timeout


def test_timeout_fires_at_45_s_and_stops() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    outs = [(tick(k), nav.step(robot(tick(k), 0.0, 0.0, 0.0), tick(k))) for k in range(600)]
    fired = [(now, e) for now, o in outs for e in o.events if isinstance(e, WaypointTimeout)]
    assert len(fired) == 1
    now, ev = fired[0]
    assert now == 45.0 and ev.index == 0 and ev.distance == 10.0
    for t, o in outs:
        if t < 45.0:
            assert o.command.v == NAV.speed
        else:
            assert (o.command.v, o.command.omega) == (0.0, 0.0)
            assert o.status.mode is Mode.TIMED_OUT
    assert nav.done


def test_timeout_counts_from_when_the_waypoint_became_the_target() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 2.0), (0.0, 100.0)], 0.0)
    assert any(isinstance(e, Arrived) for e in nav.step(robot(10.0, 0.0, 1.5, 0.0), 10.0).events)
    assert not nav.step(robot(54.9, 0.0, 1.5, 0.0), 54.9).events
    out = nav.step(robot(55.0, 0.0, 1.5, 0.0), 55.0)
    assert out.events == [WaypointTimeout(1, 55.0, 98.5)]


def test_paused_time_does_not_count_towards_the_timeout() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    nav.step(robot(0.0, 0.0, 0.0, 0.0), 0.0)
    nav.pause()
    assert [type(e) for e in nav.step(robot(20.0, 0.0, 0.0, 0.0), 20.0).events] == [UserPaused]
    nav.resume()
    assert [type(e) for e in nav.step(robot(30.0, 0.0, 0.0, 0.0), 30.0).events] == [UserResumed]
    # active: 0..20 and 30..; stale: 40..50
    stale = RobotState(40.0, None, HeadingSample(40.0, 0.0), MotorSample(40.0, 0, 0), None)
    nav.step(stale, 40.0)
    nav.step(robot(50.0, 0.0, 0.0, 0.0), 50.0)
    assert not nav.done
    out = nav.step(robot(64.9, 0.0, 0.0, 0.0), 64.9)
    assert not nav.done and out.status.waypoint_elapsed == pytest.approx(44.9)
    out = nav.step(robot(65.0, 0.0, 0.0, 0.0), 65.0)
    assert [type(e) for e in out.events] == [WaypointTimeout]


def test_arrival_beats_timeout_on_the_same_tick() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    nav.step(robot(0.0, 0.0, 0.0, 0.0), 0.0)
    out = nav.step(robot(45.0, 0.0, 9.5, 0.0), 45.0)
    assert [type(e) for e in out.events] == [Arrived, Finished]


# ----------------------------------------------------------------------------------------------
# stale inputs


def _stale_variants(t: float) -> dict[str, RobotState]:
    fresh = robot(t, 0.0, 0.0, 0.0)
    old = t - NAV.stale_after - 0.01
    return {
        "position-missing": replace(fresh, position=None),
        "position-invalid": replace(fresh, position=PositionSample(t, 0.0, 0.0, False)),
        "position-old": replace(fresh, position=PositionSample(old, 0.0, 0.0, True)),
        "heading-missing": replace(fresh, heading=None),
        "heading-old": replace(fresh, heading=HeadingSample(old, 0.0)),
        "wheels-missing": replace(fresh, wheels=None),
        "wheels-old": replace(fresh, wheels=MotorSample(old, 0.2, 0.2)),
        "position-nan": replace(fresh, position=PositionSample(t, math.nan, 0.0, True)),
        "heading-nan": replace(fresh, heading=HeadingSample(t, math.nan)),
    }


@pytest.mark.parametrize("case", list(_stale_variants(0.0)))
@pytest.mark.parametrize("phase", ["rotate", "drive"])
def test_stale_input_stops_on_the_same_tick_and_resumes(case: str, phase: str) -> None:
    target = (10.0, 0.0) if phase == "rotate" else (0.0, 10.0)
    nav = Navigator(NAV, OBS, [target], 0.0)
    first = nav.step(robot(0.0, 0.0, 0.0, 0.0), 0.0)
    assert first.command.v != 0.0 or first.command.omega != 0.0
    out = nav.step(_stale_variants(DT)[case], DT)
    assert (out.command.v, out.command.omega) == (0.0, 0.0)
    assert out.events == [Stale((case.split("-")[0],), DT)]
    assert out.status.mode is Mode.STALE
    # still stale: no new event, still zero
    out = nav.step(_stale_variants(2 * DT)[case], 2 * DT)
    assert not out.events and (out.command.v, out.command.omega) == (0.0, 0.0)
    out = nav.step(robot(3 * DT, 0.0, 0.0, 0.0), 3 * DT)
    assert [type(e) for e in out.events] == [Resumed]
    assert (out.command.v, out.command.omega) == (first.command.v, first.command.omega)


def test_stale_set_change_is_reported() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    s1 = replace(robot(0.0, 0, 0, 0), heading=None)
    s2 = replace(s1, wheels=None)
    assert nav.step(s1, 0.0).events == [Stale(("heading",), 0.0)]
    assert nav.step(s2, DT).events == [Stale(("heading", "wheels"), DT)]


def test_exactly_stale_after_is_still_fresh() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    s = replace(robot(1.0, 0, 0, 0), position=PositionSample(0.5, 0.0, 0.0, True))
    assert nav.step(s, 1.0).command.v == NAV.speed


# ----------------------------------------------------------------------------------------------
# obstacle avoidance


@pytest.mark.parametrize("span, omega, side", [
    ((10.0, 20.0), -NAV.avoid_turn_rate, "left"),  # obstacle left: turn right (CW)
    ((-30.0, -20.0), NAV.avoid_turn_rate, "right"),
])
def test_avoidance_stops_and_turns_away(span: tuple[float, float], omega: float,
                                        side: str) -> None:
    nav = _driving(0.0)
    out = nav.step(robot(DT, 0, 0, 0, scan(DT, span)), DT)
    assert (out.command.v, out.command.omega) == (0.0, omega)
    assert [type(e) for e in out.events] == [ObstacleAvoiding]
    ev = out.events[0]
    assert isinstance(ev, ObstacleAvoiding) and ev.side == side and ev.omega == omega
    assert out.status.mode is Mode.AVOID and out.status.obstacle
    # still there, now seen on the other side while turning: keep turning the same way
    other = (-span[1], -span[0])
    out = nav.step(robot(2 * DT, 0, 0, 0, scan(2 * DT, other)), 2 * DT)
    assert (out.command.v, out.command.omega) == (0.0, omega) and not out.events
    # clear: resume driving
    out = nav.step(robot(3 * DT, 0, 0, 0, scan(3 * DT)), 3 * DT)
    assert [type(e) for e in out.events] == [ObstacleCleared]
    assert out.command.v == NAV.speed and out.status.mode is Mode.DRIVE


def test_obstacle_dead_ahead_turns_towards_the_waypoint_side() -> None:
    nav = _driving(0.0)
    # 17 beams centred on 0 deg; heading slightly left of the bearing: error > 0 (right)
    out = nav.step(robot(DT, 0, 0, -0.05, scan(DT, (-4.0, 4.0))), DT)
    assert out.command.omega == -NAV.avoid_turn_rate
    assert out.events[0] == ObstacleAvoiding(DT, "ahead", 0.0, -NAV.avoid_turn_rate)


def test_avoidance_off_drives_on() -> None:
    nav = Navigator(replace(NAV, obstacle_avoidance=False), OBS, [(0.0, 100.0)], 0.0)
    for k in range(5):
        out = nav.step(robot(tick(k), 0, 0, 0, scan(tick(k), (10.0, 20.0))), tick(k))
        assert out.command.v == NAV.speed and out.command.omega == 0.0
        assert out.status.obstacle and out.status.mode is Mode.DRIVE
        assert not any(isinstance(e, ObstacleAvoiding) for e in out.events)


def test_old_scan_and_rotation_do_not_avoid() -> None:
    nav = _driving(0.0)
    old = scan(DT - NAV.stale_after - 0.01, (10.0, 20.0))
    out = nav.step(robot(DT, 0, 0, 0, old), DT)
    assert out.command.v == NAV.speed and not out.status.obstacle
    # while rotating in place there is no forward motion to stop
    nav = Navigator(NAV, OBS, [(10.0, 0.0)], 0.0)
    out = nav.step(robot(0.0, 0, 0, 0, scan(0.0, (-10.0, 0.0))), 0.0)
    assert (out.command.v, out.command.omega) == (0.0, -NAV.turn_rate)


def test_toy_loop_with_avoidance_turns_away_then_reaches_the_waypoint() -> None:
    """A wall of 'obstacle' seen for 1 s on the left: the robot veers right, then recovers."""
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    toy = Toy(nav)
    headings = []
    while not nav.done and toy.k < 1000:
        now = tick(toy.k)
        sc = scan(now, (5.0, 15.0)) if 2.0 <= now < 3.0 else scan(now)
        out = nav.step(robot(now, toy.e, toy.n, toy.h, sc), now)
        if 2.0 <= now < 3.0:
            assert out.command.v == 0.0 and out.command.omega == -NAV.avoid_turn_rate
        toy.h -= out.command.omega * DT
        toy.e += out.command.v * math.sin(toy.h) * DT
        toy.n += out.command.v * math.cos(toy.h) * DT
        headings.append(toy.h)
        toy.k += 1
    assert nav.mode is Mode.FINISHED
    assert max(headings) == pytest.approx(0.5, abs=0.06)  # turned clockwise by ~0.5 rad


# ----------------------------------------------------------------------------------------------
# user controls


def test_pause_resume_abort() -> None:
    nav = Navigator(NAV, OBS, [(0.0, 10.0)], 0.0)
    assert nav.step(robot(0.0, 0, 0, 0), 0.0).command.v == NAV.speed
    nav.pause()
    out = nav.step(robot(DT, 0, 0, 0), DT)
    assert (out.command.v, out.command.omega) == (0.0, 0.0) and out.status.mode is Mode.PAUSED
    assert [type(e) for e in out.events] == [UserPaused]
    nav.resume()
    out = nav.step(robot(2 * DT, 0, 0, 0), 2 * DT)
    assert out.command.v == NAV.speed and [type(e) for e in out.events] == [UserResumed]
    nav.abort()
    out = nav.step(robot(3 * DT, 0, 0, 0), 3 * DT)
    assert (out.command.v, out.command.omega) == (0.0, 0.0)
    assert [type(e) for e in out.events] == [Aborted] and nav.mode is Mode.ABORTED
    out = nav.step(robot(4 * DT, 0, 0, 0), 4 * DT)
    assert not out.events and out.command.v == 0.0 and nav.done


# ----------------------------------------------------------------------------------------------
# properties


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0)), min_size=1,
                max_size=4),
       st.floats(0.0, 2 * math.pi, exclude_max=True))
def test_toy_loop_finishes_any_short_path(steps: list[tuple[float, float]], h0: float) -> None:
    """Legs of at most 14.1 m: 28 s of driving plus at most 4.2 s of rotation, within 45 s."""
    wps = [(sum(e for e, _ in steps[:k + 1]), sum(n for _, n in steps[:k + 1]))
           for k in range(len(steps))]
    nav = Navigator(NAV, OBS, wps, 0.0)
    log = Toy(nav, heading=h0).run(max_s=400.0)
    assert nav.mode is Mode.FINISHED
    arrived = [e.index for _, o in log for e in o.events if isinstance(e, Arrived)]
    assert arrived == list(range(len(wps)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans()),
                min_size=1, max_size=40))
def test_zero_command_exactly_when_stale_or_paused(
    ticks: list[tuple[bool, bool, bool, bool]],
) -> None:
    nav = Navigator(NAV, OBS, [(0.0, 1000.0)], 0.0)
    was_stale = False
    prev_stale: tuple[str, ...] = ()
    for k, (pos_ok, head_ok, mot_ok, paused) in enumerate(ticks):
        now = tick(k)
        s = robot(now, 0.0, 0.0, 0.0)
        s = replace(s, position=s.position if pos_ok else None,
                    heading=s.heading if head_ok else None,
                    wheels=s.wheels if mot_ok else None)
        if paused:
            nav.pause()
        else:
            nav.resume()
        out = nav.step(s, now)
        stale = not (pos_ok and head_ok and mot_ok)
        held = stale or paused
        assert (out.command.v == 0.0) is held
        assert out.command.omega == 0.0
        assert any(isinstance(e, Stale) for e in out.events) is (
            stale and out.status.stale != prev_stale)
        assert any(isinstance(e, Resumed) for e in out.events) is (was_stale and not stale)
        was_stale, prev_stale = stale, out.status.stale
