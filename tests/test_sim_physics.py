"""Jackal kinematics and the motor current model, against the calibration of SPEC eq. 7."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.core.config import load_yaml_mapping
from fieldnav.sim.physics import JackalModel, JackalState, teleport
from fieldnav.sim.world import World, world_from_mapping

SITES = Path(__file__).resolve().parent.parent / "sites"
R = 0.098
TRACK = 0.376
DT = 0.01


def flat(**extra: Any) -> World:
    data: dict[str, Any] = {
        "surfaces": {
            "grass": {"current_a": 0.12, "current_noise_a": 0.0},
            "mud": {"current_a": 0.3, "traversability": "slow", "speed_factor": 0.5},
            "rock": {"current_a": 0.5, "traversability": "impassable"},
        },
        "default_surface": "grass",
        "extent": [-20, -20, 20, 20],
    }
    data.update(extra)
    return world_from_mapping(data, "t.yaml")


@pytest.fixture(scope="module")
def aldrich() -> World:
    return world_from_mapping(load_yaml_mapping(SITES / "aldrich-park.sim.yaml"), "a")


@pytest.fixture(scope="module")
def hills() -> World:
    return world_from_mapping(load_yaml_mapping(SITES / "university-hills.sim.yaml"), "u")


def run(model: JackalModel, world: World, state: JackalState, wl: float, wr: float,
        seconds: float, seed: int = 0) -> tuple[JackalState, np.ndarray]:
    rng = np.random.default_rng(seed)
    cur = []
    for _ in range(round(seconds / DT)):
        state, c = model.step(state, wl, wr, DT, world, rng)
        cur.append((c.left, c.right))
    return state, np.array(cur)


def drive_segment(model: JackalModel, world: World, a: tuple[float, float],
                  b: tuple[float, float], speed: float = 0.5, seed: int = 1,
                  timeout: float = 45.0) -> tuple[float, JackalState]:
    """Drive straight from a to b at `speed` like the navigator; mean of min(I_l, I_r)."""
    rng = np.random.default_rng(seed)
    yaw = math.atan2(b[0] - a[0], b[1] - a[1])
    s = model.initial_state(world, a[0], a[1], yaw)
    w = speed / R
    mins = []
    dist = math.hypot(b[0] - a[0], b[1] - a[1])
    t = 0.0
    while math.hypot(s.x - a[0], s.y - a[1]) < dist and t < timeout:
        s, c = model.step(s, w, w, DT, world, rng)
        mins.append(min(c.left, c.right))
        t += DT
    return float(np.mean(mins)), s


def cost(c_avg: float) -> float:
    return (c_avg * 10) ** 2


# ---- kinematics -------------------------------------------------------------------------------


def test_straight_line_north_and_east() -> None:
    w, m = flat(), JackalModel()
    s, _ = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 4.0)
    # 0.25 s ramp at 2 m/s^2 loses 0.0625 m against 2.0 m at full speed
    assert s.y == pytest.approx(2.0 - 0.0625, abs=0.01)
    assert s.x == pytest.approx(0.0, abs=1e-9) and s.yaw == pytest.approx(0.0, abs=1e-12)
    assert s.v == pytest.approx(0.5)
    s, _ = run(m, w, m.initial_state(w, 0, 0, math.pi / 2), 0.5 / R, 0.5 / R, 4.0)
    assert s.x == pytest.approx(1.9375, abs=0.01) and abs(s.y) < 1e-9  # compass 90 = east


def test_turn_in_place_is_clockwise_when_the_left_wheel_leads() -> None:
    w, m = flat(), JackalModel()
    s, _ = run(m, w, m.initial_state(w, 1, 2, 0.0), 2.0, -2.0, 1.0)
    assert (s.x, s.y) == pytest.approx((1.0, 2.0), abs=1e-9)
    assert s.omega == pytest.approx(R * 4.0 / TRACK)
    # 0.1 s of ramp at 20.4 rad/s^2 reaches 2 rad/s; yaw = omega * (1 - 0.05)
    assert s.yaw == pytest.approx(R * 4.0 / TRACK * 0.95, abs=0.01)
    assert s.yaw > 0  # clockwise: heading increases


def test_speed_and_acceleration_limits() -> None:
    w, m = flat(), JackalModel()
    s0 = m.initial_state(w, 0, -15, 0.0)
    s1, _ = run(m, w, s0, 100.0, 100.0, DT)
    assert s1.v == pytest.approx(2.0 * DT)  # one step of 2 m/s^2
    s2, _ = run(m, w, s0, 100.0, 100.0, 3.0)
    assert s2.v == pytest.approx(2.0)  # capped at 2 m/s
    assert s2.wheel_left == pytest.approx(2.0 / R)


def test_slow_surface_cuts_ground_speed() -> None:
    w = flat(regions=[{"type": "circle", "surface": "mud", "x": 0, "y": 0, "radius": 10}])
    m = JackalModel()
    s, _ = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 2.0)
    assert s.v == pytest.approx(0.25)
    assert s.wheel_left == pytest.approx(0.5 / R)  # the wheels still turn: slip


def test_stall_against_a_tree_then_back_out() -> None:
    w = flat(obstacles={"trees": [{"x": 0, "y": 3, "radius": 0.4}]})
    m = JackalModel()
    s, cur = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 10.0)
    assert s.stalled and s.v == 0.0
    assert s.y == pytest.approx(3 - 0.4 - 0.3, abs=0.02)  # touching, not inside
    assert float(w.clearance_at(s.x, s.y)) >= 0.3 - 1e-9
    assert cur[-100:].min() > 0.6  # pushing: the stall current
    assert cur[:300, :].mean() < 0.3
    # turn away in place, then drive off
    s, _ = run(m, w, s, 2.0, -2.0, math.pi / 2 / (R * 4.0 / TRACK) + 0.1)
    assert not s.stalled
    s, _ = run(m, w, s, 0.5 / R, 0.5 / R, 2.0)
    assert not s.stalled and s.x > 0.5


def test_head_on_push_stalls_with_the_full_stall_current() -> None:
    # 10 degrees off the contact normal: within the friction cone (27 degrees), no sliding
    tree_x = 0.7 * math.sin(math.radians(10))
    w = flat(obstacles={"trees": [{"x": tree_x, "y": 3, "radius": 0.4}]})
    m = JackalModel()
    s, cur = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 10.0)
    assert s.stalled and s.blocked == 1.0 and s.v == 0.0 and s.x == 0.0
    # held wheels: idle + grass rolling floor + the whole stall term, 1.4 A/(m/s) * 0.5 m/s
    assert cur[-100:].mean() == pytest.approx(0.01 + 0.7, abs=0.01)


def test_a_trunk_at_the_side_is_scraped_round_not_a_trap() -> None:
    # the disc meets the trunk 52 degrees off its normal: it slides round it and drives on
    w = flat(obstacles={"trees": [{"x": 0.55, "y": 3, "radius": 0.4}]})
    m = JackalModel()
    rng = np.random.default_rng(0)
    s = m.initial_state(w, 0, 0, 0.0)
    states, cur = [], []
    for _ in range(round(12.0 / DT)):
        s, c = m.step(s, 0.5 / R, 0.5 / R, DT, w, rng)
        states.append(s)
        cur.append(min(c.left, c.right))
    assert s.y > 4.0 and not s.stalled  # past the trunk
    assert -0.4 < s.x < -0.1  # pushed aside by its contact, heading unchanged
    assert s.yaw == 0.0
    sliding = [k for k, st_ in enumerate(states) if 0.0 < st_.blocked < 1.0]
    assert len(sliding) > 50 and not any(st_.stalled for st_ in states)
    clear = w.clearance_at([st_.x for st_ in states], [st_.y for st_ in states])
    assert clear.min() >= 0.3 - 1e-9  # touching, never inside
    # scraping: the motors push against the blocked part, more than rolling, less than a stall
    free = float(np.mean(cur[100:200]))
    scrape = float(np.mean([cur[k] for k in sliding]))
    assert free + 0.1 < scrape < 0.01 + 0.7


def test_a_slanted_edge_of_impassable_ground_still_stalls() -> None:
    # the raster knows ground to a 0.1 m node: contact with it stays a stall, at any angle
    w = flat(regions=[{"type": "polygon", "surface": "rock",
                       "points": [[-10, 12], [10, -8], [10, 12]]}])
    m = JackalModel()
    s, cur = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 8.0)
    assert s.stalled and s.blocked == 1.0 and s.x == 0.0
    assert float(w.clearance_at(s.x, s.y)) >= 0.3 - 1e-9
    assert cur[-50:].mean() > 0.6


@settings(max_examples=40, deadline=None)
@given(offset=st.floats(-0.69, 0.69), radius=st.floats(0.1, 1.0),
       turn=st.floats(-3.0, 3.0), speed=st.floats(0.2, 2.0), heading=st.floats(-0.5, 0.5))
def test_the_sliding_robot_never_penetrates_a_trunk(
        offset: float, radius: float, turn: float, speed: float, heading: float) -> None:
    w = flat(obstacles={"trees": [{"x": offset, "y": 2.0, "radius": radius},
                                  {"x": offset + radius + 0.5, "y": 2.4, "radius": 0.2}]})
    m = JackalModel()
    s, _ = m.initial_state(w, 0, 0, heading), None
    rng = np.random.default_rng(0)
    xs, ys = [], []
    for _ in range(300):
        s, _c = m.step(s, speed / R + turn, speed / R - turn, DT, w, rng)
        xs.append(s.x)
        ys.append(s.y)
        assert 0.0 <= s.blocked <= 1.0 and (s.blocked == 1.0) == s.stalled
    assert float(w.clearance_at(xs, ys).min()) >= 0.3 - 1e-6


def test_impassable_ground_stops_the_robot() -> None:
    w = flat(regions=[{"type": "polygon", "surface": "rock",
                       "points": [[-5, 2], [5, 2], [5, 6], [-5, 6]]}])
    m = JackalModel()
    s, cur = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 8.0)
    assert s.stalled and s.y == pytest.approx(2 - 0.3, abs=0.1)
    assert cur[-50:].mean() > 0.6


def test_pitch_and_roll_follow_the_relief() -> None:
    # a plane-like flank of a very wide hill: grade ~ h/sigma * x/sigma * exp(...)
    w = flat(relief={"hills": [{"x": 0, "y": 100, "sigma": 60, "height": 30}]},
             extent=[-10, 60, 10, 80])
    m = JackalModel()
    _gx, gy = w.gradient_at(0.0, 70.0)
    s = m.initial_state(w, 0.0, 70.0, 0.0)  # facing north, uphill
    assert s.pitch == pytest.approx(math.atan(float(gy)), abs=2e-3)
    assert abs(s.roll) < 1e-3
    s = m.initial_state(w, 0.0, 70.0, math.pi / 2)  # facing east: uphill on the left
    assert s.roll == pytest.approx(math.atan(float(gy)), abs=2e-3)
    assert abs(s.pitch) < 1e-3
    assert s.z == pytest.approx(float(w.height_at(0.0, 70.0)), abs=0.01)


def test_teleport_puts_the_robot_down_at_rest() -> None:
    w, m = flat(), JackalModel()
    s, _ = run(m, w, m.initial_state(w, 0, 0, 0.0), 5.0, 5.0, 1.0)
    t = teleport(s, m, w, 3.0, 4.0, 1.0)
    assert (t.x, t.y, t.yaw, t.v, t.wheel_left) == (3.0, 4.0, 1.0, 0.0, 0.0)
    # out of a contact: not stalled, nothing blocked
    w = flat(obstacles={"trees": [{"x": 0, "y": 3, "radius": 0.4}]})
    s, _ = run(m, w, m.initial_state(w, 0, 0, 0.0), 0.5 / R, 0.5 / R, 10.0)
    assert s.stalled and s.blocked == 1.0
    t = teleport(s, m, w, 3.0, 0.0)
    assert not t.stalled and t.blocked == 0.0


def test_same_seed_same_trajectory_and_currents(aldrich: World) -> None:
    m = JackalModel()
    s0 = m.initial_state(aldrich, 18.8, 0.0, 0.1)
    a = run(m, aldrich, s0, 5.0, 4.5, 5.0, seed=7)
    b = run(m, aldrich, s0, 5.0, 4.5, 5.0, seed=7)
    c = run(m, aldrich, s0, 5.0, 4.5, 5.0, seed=8)
    assert a[0] == b[0] and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])


# ---- current model ------------------------------------------------------------------------


def test_current_ordering_of_surfaces() -> None:
    m = JackalModel()
    w = flat(regions=[
        {"type": "polygon", "surface": "mud", "points": [[5, -20], [15, -20], [15, 20], [5, 20]]},
        {"type": "polygon", "surface": "rock", "points": [[-15, 10], [-5, 10], [-5, 20],
                                                          [-15, 20]]},
    ])
    grass, _ = drive_segment(m, w, (-10, -15), (-10, -10))
    mud, _ = drive_segment(m, w, (10, -15), (10, -10))
    stall, s = drive_segment(m, w, (-10, 8.5), (-10, 12), timeout=20)
    assert s.stalled
    assert grass < mud < stall
    assert 1.0 <= cost(grass) <= 2.0 and cost(stall) > 20


def test_calibration_on_the_aldrich_park_world(aldrich: World) -> None:
    m = JackalModel()
    grass, _ = drive_segment(m, aldrich, (4.7, 0.0), (9.4, 0.0))  # (0,1) -> (0,2)
    pave, _ = drive_segment(m, aldrich, (-2.0, 21.5), (7.0, 23.2))  # along the road
    dirt, _ = drive_segment(m, aldrich, (18.8, 4.7), (18.8, 9.4))  # (1,4) -> (2,4)
    across, _ = drive_segment(m, aldrich, (14.1, 9.4), (23.5, 9.4))  # across the dirt road
    lawn, _ = drive_segment(m, aldrich, (28.2, 23.5), (28.2, 28.2))  # (5,6) -> (6,6)
    for c in (grass, pave):
        # a straight drive on the flat; steering and GNSS noise bring a navigated segment to
        # about 0.11 A (cost 1.2), Table I's learned median per segment (5.90 / 5)
        assert 0.5 <= cost(c) <= 1.5
        assert 0.07 <= c <= 0.12
    assert abs(grass - pave) < 0.02  # "similar current"
    assert cost(dirt) > 3 * cost(grass)  # several times: the rutted road
    assert across > grass and dirt > lawn


def test_uphill_costs_more_than_downhill(aldrich: World) -> None:
    m = JackalModel()
    up, _ = drive_segment(m, aldrich, (4.7, 0.0), (4.7, 9.4))
    down, _ = drive_segment(m, aldrich, (4.7, 9.4), (4.7, 0.0))
    assert up > 1.5 * down


def test_entering_a_crevasse_costs_more_than_leaving_it() -> None:
    w = world_from_mapping({
        "surfaces": {"dirt": {"current_a": 0.2, "current_noise_a": 0.0}},
        "default_surface": "dirt",
        "relief": {"crevasses": [{"points": [[-3, 5], [3, 5]], "depth": 0.17, "width": 1.1}]},
    }, "c.yaml")
    m = JackalModel()
    w_ = 0.5 / R

    def segment(y0: float, y1: float) -> tuple[float, float]:
        rng = np.random.default_rng(0)
        s = replace(m.initial_state(w, 0, y0, 0.0), v=0.5, wheel_left=w_, wheel_right=w_)
        mins, pitch = [], []
        while s.y < y1:
            s, c = m.step(s, w_, w_, DT, w, rng)
            mins.append(min(c.left, c.right))
            pitch.append(s.pitch)
        return float(np.mean(mins)), float(np.min(pitch))

    enter, pitch_in = segment(3.0, 5.0)  # pitch down into it...
    leave, _ = segment(5.0, 7.0)  # ...climb out of it
    flat_, _ = segment(8.0, 10.0)
    assert pitch_in < -0.3
    assert enter > 1.3 * leave > 1.3 * flat_ * 0.9
    assert leave > flat_


def test_university_hills_calibration(hills: World) -> None:
    m = JackalModel()
    road, _ = drive_segment(m, hills, (0.0, 41.5), (8.3, 41.5))  # (5,0) -> (5,1)
    tall, _ = drive_segment(m, hills, (0.0, 33.2), (8.3, 33.2))  # through tall grass
    brush, _ = drive_segment(m, hills, (38.0, 4.5), (38.0, 10.5))  # in the brush, east side
    stuck, s = drive_segment(m, hills, (24.9, 0.0), (33.2, 8.3))  # into a scrub clump
    onto, c = drive_segment(m, hills, (33.2, 0.0), (33.2, 8.3))  # (0,4) -> (1,4), in scrub
    assert s.stalled and c.stalled
    assert cost(road) < 2.0 and cost(tall) < 2.5  # tall grass is easy to drive through
    assert cost(brush) > 5 * cost(road)
    assert cost(stuck) > 20 and cost(onto) > 15  # tens: the robot pushes against the scrub
    assert math.hypot(c.x - 33.2, c.y - 8.3) > 2.0  # 2.3 m short: it never arrives


def navigate(model: JackalModel, world: World, a: tuple[float, float],
             b: tuple[float, float], seed: int = 1) -> float:
    """A segment as SPEC 8 measures it: from where the robot stopped (0.8 m short of a,
    coming from the far side), turned towards b, until 1 m from b; mean min current."""
    d = math.hypot(b[0] - a[0], b[1] - a[1])
    ux, uy = (b[0] - a[0]) / d, (b[1] - a[1]) / d
    rng = np.random.default_rng(seed)
    s = model.initial_state(world, a[0] - 0.8 * ux, a[1] - 0.8 * uy, math.atan2(ux, uy))
    w = 0.5 / R
    mins = []
    while math.hypot(b[0] - s.x, b[1] - s.y) > 1.0 and len(mins) < 4500:  # 45 s timeout
        s, c = model.step(s, w, w, DT, world, rng)
        mins.append(min(c.left, c.right))
    return float(np.mean(mins))


def test_aldrich_crevasse_cells_cost_more_to_enter_than_to_leave(aldrich: World) -> None:
    """Paper, Aldrich Park: incoming current weights above outgoing ones at the crevasses."""
    m = JackalModel()
    for r in (1, 2, 3):
        cell = (18.8, r * 4.7)
        grass = [(18.8 + dc * 4.7, (r + dr) * 4.7) for dr in (-1, 0, 1) for dc in (-1, 1)
                 if (r + dr, 4 + dc) != (4, 5)]  # (4,5) -> (3,4) brushes a trunk
        enter = np.mean([cost(navigate(m, aldrich, g, cell)) for g in grass])
        leave = np.mean([cost(navigate(m, aldrich, cell, g)) for g in grass])
        assert enter > 1.3 * leave, r
        flat_ = cost(navigate(m, aldrich, (4.7, 0.0), (9.4, 0.0)))
        assert leave > 1.5 * flat_  # still rough: the climb out of the hole


# -- the step kernel against its Python source ----------------------------------------------------

@settings(max_examples=150, deadline=None)
@given(st.floats(0.0, 2 * math.pi), st.floats(0.0005, 0.03), st.floats(-math.pi, math.pi),
       st.floats(-25.0, 25.0), st.floats(-25.0, 25.0), st.floats(-25.0, 25.0),
       st.floats(-25.0, 25.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0),
       st.sampled_from([0.005, 0.01, 0.02]))
def test_the_step_kernel_equals_its_python_source(
        around: float, gap: float, yaw: float, wl0: float, wr0: float, cmd_l: float,
        cmd_r: float, n0: float, n1: float, dt: float) -> None:
    """numba's compilation of ``_step_py`` gives CPython's floats bit for bit (min/max,
    the trigonometry, the slide and stall branches): poses next to a trunk, any wheel speeds.
    (Against the pure-Python step it replaced: ``benchmarks/physics_ab.py d9767e4``.)"""
    from fieldnav.sim.physics import _step, _step_py

    w = flat(obstacles={"trees": [{"x": 0.0, "y": 0.0, "radius": 0.4}]},
             regions=[{"type": "polygon", "surface": "mud",
                       "points": [[0, -5], [5, -5], [5, 5], [0, 5]]}])
    m = JackalModel()
    d = 0.4 + 0.3 + gap  # the trunk, the bumper, then the gap to close
    s = m.initial_state(w, d * math.sin(around), d * math.cos(around), yaw)
    args = (*m._kernel_arrays(w), s.x, s.y, s.yaw, 0.3, wl0, wr0, s.pitch, s.roll, cmd_l, cmd_r,
            dt, n0, n1)
    assert _step(*args) == _step_py(*args)


def test_the_kernel_step_slides_and_stalls_as_the_model_says() -> None:
    """Both contact branches reached by the kernel, with the same results as its source."""
    from fieldnav.sim.physics import _step, _step_py

    w = flat(obstacles={"trees": [{"x": 0.0, "y": 1.0, "radius": 0.4}]})
    m = JackalModel()
    seen = set()
    d = 0.4 + 0.3 + 0.002  # 2 mm from touching; a step at 0.5 m/s is 5 mm
    for off in (0.0, 50.0):  # degrees off the contact normal: head-on stalls, 50 slides
        a = math.radians(off)
        s = m.initial_state(w, -d * math.sin(a), 1.0 - d * math.cos(a), 0.0)
        args = (*m._kernel_arrays(w), s.x, s.y, s.yaw, 0.5, 5.0, 5.0, s.pitch, s.roll, 5.0,
                5.0, 0.01, 0.0, 0.0)
        out = _step(*args)
        assert out == _step_py(*args)
        stalled, blocked = out[13], out[14]
        seen.add("stall" if stalled else "slide" if blocked > 0.0 else "free")
    assert seen == {"stall", "slide"}
