"""Physical sensor models: LiDAR ray casting, GNSS error statistics, IMU consistency."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.core.config import load_yaml_mapping
from fieldnav.sim.physics import JackalModel, JackalState
from fieldnav.sim.sensors import (
    HIT_FOLIAGE,
    HIT_GROUND,
    HIT_SOLID,
    Datum,
    GnssErrorModel,
    GnssParams,
    ImuModel,
    ImuParams,
    LidarModel,
    LidarParams,
    lidar_scan,
    wrap_pi,
)
from fieldnav.sim.world import World, world_from_mapping

SITES = Path(__file__).resolve().parent.parent / "sites"
EXACT = LidarParams(range_noise_m=0.0, foliage_depth_m=0.0)
AHEAD, RIGHT, LEFT = 270, 90, 450  # beam indices of 90, 0 and 180 degrees
G = 9.80665


def world(**extra: Any) -> World:
    data: dict[str, Any] = {
        "surfaces": {
            "grass": {"current_a": 0.12, "lidar_height_m": 0.08},
            "road": {"current_a": 0.1},
            "tall": {"current_a": 0.13, "traversability": "slow", "speed_factor": 0.8,
                     "lidar_height_m": 0.7},
        },
        "default_surface": "grass",
        "extent": [-30, -30, 30, 30],
    }
    data.update(extra)
    return world_from_mapping(data, "t.yaml")


def pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0, **kw: float) -> JackalState:
    return JackalState(x=x, y=y, yaw=yaw, **kw)  # type: ignore[arg-type]


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ---- LiDAR ----------------------------------------------------------------------------------


def test_beam_layout() -> None:
    a = np.degrees(LidarParams().angles_rad())
    assert len(a) == 541 and a[0] == -45.0 and a[-1] == 225.0
    assert (a[RIGHT], a[AHEAD], a[LEFT]) == (0.0, 90.0, 180.0)


def test_tree_straight_ahead_gives_the_exact_range() -> None:
    w = world(obstacles={"trees": [{"x": 0, "y": 5, "radius": 0.3, "height": 8}]})
    r, kind = LidarModel(w, EXACT).scan(pose(), 0.0, rng(), with_kind=True)
    assert r[AHEAD] == pytest.approx(4.7, abs=1e-9)
    assert kind[AHEAD] == HIT_SOLID
    half = math.degrees(math.asin(0.3 / 5.0))  # the trunk subtends +-3.44 deg
    a = np.degrees(EXACT.angles_rad())
    seen = np.abs(a - 90.0) < half - 0.01
    missed = np.abs(a - 90.0) > half + 0.01
    assert np.all(r[seen] > 4.69) and np.all(r[seen] < 5.0)
    assert np.all(r[missed] == 0.0)  # nothing else to see on short grass: no return
    # an off-axis beam: the exact chord of the circle
    k = AHEAD + 4  # 92 deg
    th = math.radians(2.0)
    d = 5.0 * math.cos(th) - math.sqrt(0.3**2 - (5.0 * math.sin(th)) ** 2)
    assert r[k] == pytest.approx(d, abs=1e-9)


def test_heading_and_mounting_rotate_the_scan() -> None:
    w = world(obstacles={"trees": [{"x": 3, "y": 0, "radius": 0.2}]})  # east of the robot
    r = LidarModel(w, EXACT).scan(pose(yaw=0.0), 0.0, rng())
    assert r[RIGHT] == pytest.approx(2.8, abs=1e-9)  # facing north, east is on the right
    r = LidarModel(w, EXACT).scan(pose(yaw=math.pi / 2), 0.0, rng())
    assert r[AHEAD] == pytest.approx(2.8, abs=1e-9)
    fwd = replace(EXACT, mount_forward_m=0.2)
    r = LidarModel(w, fwd).scan(pose(yaw=math.pi / 2), 0.0, rng())
    assert r[AHEAD] == pytest.approx(2.6, abs=1e-9)
    assert lidar_scan(w, pose(yaw=math.pi), 0.0, rng(), EXACT)[LEFT] == pytest.approx(2.8)


def test_range_limits() -> None:
    w = world(obstacles={"trees": [{"x": 0, "y": 25, "radius": 0.5},
                                   {"x": 0, "y": -19, "radius": 0.5}]})
    r = LidarModel(w).scan(pose(), 0.0, rng())
    assert r[AHEAD] == 0.0  # beyond 20 m
    assert np.all((r == 0.0) | ((r >= 0.05) & (r <= 20.0)))
    r = LidarModel(w, EXACT).scan(pose(yaw=math.pi), 0.0, rng())
    assert r[AHEAD] == pytest.approx(18.5)


def test_tall_grass_is_seen_and_the_road_is_not() -> None:
    w = world(regions=[
        {"type": "polygon", "surface": "tall", "points": [[-2, 3], [2, 3], [2, 6], [-2, 6]]},
        {"type": "road", "surface": "road", "width": 3, "points": [[-10, -5], [10, -5]]},
    ])
    r, kind = LidarModel(w, EXACT).scan(pose(), 0.0, rng(), with_kind=True)
    assert r[AHEAD] == pytest.approx(3.0, abs=0.1)
    assert kind[AHEAD] == HIT_FOLIAGE
    r, kind = LidarModel(w, EXACT).scan(pose(yaw=math.pi), 0.0, rng(), with_kind=True)
    assert r[AHEAD] == 0.0 and kind[AHEAD] == 0  # the road behind is flat: no return
    # inside tall grass everything is close: an obstacle in the sense of SPEC 6
    r = LidarModel(w).scan(pose(0, 4.5), 0.0, rng())
    front = r[AHEAD - 100:AHEAD + 101]
    assert np.sum((front > 0.05) & (front < 0.9)) >= 150


def test_a_steep_pitch_puts_the_ground_in_the_scan() -> None:
    w = world()
    lm = LidarModel(w, EXACT)
    r, kind = lm.scan(pose(pitch=-0.4), 0.0, rng(), with_kind=True)
    assert kind[AHEAD] == HIT_GROUND
    expected = 0.3 / math.tan(0.4)  # the mount (0.3 m up the body axis) tilts too
    assert r[AHEAD] == pytest.approx(expected, abs=0.02)
    assert r[RIGHT] == 0.0  # sideways beams stay level
    assert np.all(lm.scan(pose(pitch=0.0), 0.0, rng()) == 0.0)
    r = lm.scan(pose(roll=0.3), 0.0, rng())  # right side down: the ground on the right
    assert r[RIGHT] == pytest.approx(0.3 / math.tan(0.3), abs=0.02)
    assert r[LEFT] == 0.0


def test_a_hill_ahead_is_seen_where_it_rises_above_the_scan_plane() -> None:
    w = world(relief={"hills": [{"x": 0, "y": 15, "sigma": 3, "height": 2.0}]})
    m = JackalModel()
    s = m.initial_state(w, 0.0, 0.0, 0.0)
    r = LidarModel(w, EXACT).scan(s, 0.0, rng())
    # the beam at 0.3 m meets the ground where the hill reaches 0.3 m
    y = 15 - 3 * math.sqrt(2 * math.log(2.0 / 0.3))
    assert r[AHEAD] == pytest.approx(y, abs=0.1)


def test_pedestrians_come_and_go() -> None:
    w = world(pedestrians=[{"path": [[-5, 4], [5, 4]], "speed_mps": 1.0, "every_s": 100,
                            "visible_s": 10}])
    lm = LidarModel(w, EXACT)
    r = lm.scan(pose(), 5.0, rng())  # at (0, 4)
    assert r[AHEAD] == pytest.approx(3.75, abs=1e-9)
    assert np.all(lm.scan(pose(), 50.0, rng()) == 0.0)  # away


def test_lidar_noise_is_seeded() -> None:
    w = world(obstacles={"trees": [{"x": 0, "y": 5, "radius": 0.3}]},
              regions=[{"type": "circle", "surface": "tall", "x": -4, "y": 0, "radius": 1}])
    lm = LidarModel(w)
    a, b, c = (lm.scan(pose(), 0.0, rng(s)) for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a[AHEAD] == pytest.approx(4.7, abs=0.06)  # 12 mm sigma


def test_crevasses_give_brief_ground_returns_on_the_aldrich_dirt_road() -> None:
    w = world_from_mapping(load_yaml_mapping(SITES / "aldrich-park.sim.yaml"), "a")
    m, lm = JackalModel(), LidarModel(w)

    def obstacle_fraction(x: float, y0: float, y1: float) -> float:
        g = rng(3)
        s = m.initial_state(w, x, y0, 0.0)
        hits = []
        n = 0
        while s.y < y1:
            s, _ = m.step(s, 0.5 / 0.098, 0.5 / 0.098, 0.01, w, g)
            n += 1
            if n % 2 == 0:
                r = lm.scan(s, n * 0.01, g)[AHEAD - 100:AHEAD + 101]
                close = (r > 0.05) & (r < 0.9)
                run, best = 0, 0
                for v in close:
                    run = run + 1 if v else 0
                    best = max(best, run)
                hits.append(best >= 15)
        return float(np.mean(hits))

    road = obstacle_fraction(18.8, 0.5, 9.4)
    lawn = obstacle_fraction(32.0, 8.0, 16.0)
    assert 0.02 < road < 0.4  # brief
    assert lawn == 0.0


# ---- GNSS -----------------------------------------------------------------------------------


def test_gnss_error_rms_and_correlation() -> None:
    model = GnssErrorModel()
    g = rng(11)
    dt, n = 0.1, 150_000  # 4 h at 10 Hz
    err = np.array([model.advance(dt, g) for _ in range(n)])
    horiz = np.hypot(err[:, 0], err[:, 1])
    rms = float(np.sqrt(np.mean(horiz**2)))
    assert rms == pytest.approx(1.2, rel=0.12)
    e = err[:, 0] - err[:, 0].mean()

    def corr(lag: int) -> float:
        return float(np.dot(e[:-lag], e[lag:]) / np.dot(e, e))

    assert corr(10) > 0.9  # 1 s apart: nearly the same error
    assert corr(3000) < 0.3  # 5 min apart: mostly independent
    step = np.diff(err[:, 0])
    assert float(np.std(step)) < 0.1 * float(np.std(err[:, 0]))  # no jumps between fixes


def test_gnss_fix_positions_in_geodetic_coordinates() -> None:
    datum = Datum(33.6459, -117.8427, 20.0)
    model = GnssErrorModel(GnssParams(sigma_m=1.2))
    s = pose(10.0, -4.0, yaw=math.radians(30), v=0.5)
    fix = model.fix(s, 1.0, 0.1, datum, rng(5))
    e, n, _ = pymap3d.geodetic2enu(fix.lat_deg, fix.lon_deg, fix.alt_m, datum.lat_deg,
                                   datum.lon_deg, datum.alt_m)
    assert (e, n) == pytest.approx((10.0 + fix.error_east_m, -4.0 + fix.error_north_m),
                                   abs=1e-6)
    assert (fix.east_m, fix.north_m) == pytest.approx((e, n), abs=1e-6)
    assert fix.course_deg == pytest.approx(30.0) and fix.quality == 1
    assert fix.speed_mps == pytest.approx(0.5, abs=0.15)
    again = GnssErrorModel(GnssParams(sigma_m=1.2)).fix(s, 1.0, 0.1, datum, rng(5))
    assert again == fix


# ---- IMU ------------------------------------------------------------------------------------


QUIET = ImuParams(heading_noise_deg=0, heading_bias_deg=0, heading_bias_sigma_deg=0,
                  attitude_noise_deg=0, gyro_noise_radps=0, gyro_bias_sigma_radps=0,
                  accel_noise_mps2=0)


def test_imu_yaw_plus_heading_offset_is_the_true_heading() -> None:
    imu = ImuModel(QUIET, heading_offset_deg=11.6)
    s = imu.sample(pose(yaw=math.radians(5.0)), 0.0, rng())
    assert math.degrees(s.yaw) == pytest.approx(5.0 - 11.6)
    assert math.degrees(wrap_pi(s.yaw + math.radians(11.6))) == pytest.approx(5.0)
    s = imu.sample(pose(yaw=math.radians(-175.0)), 0.01, rng())
    assert math.degrees(s.yaw) == pytest.approx(-175.0 - 11.6 + 360.0)  # wrapped to (-pi, pi]


def test_imu_at_rest_and_tilted() -> None:
    imu = ImuModel(QUIET)
    s = imu.sample(pose(), 0.0, rng())
    assert s.accel_mps2 == pytest.approx((0.0, 0.0, -G))
    assert s.gyro_radps == pytest.approx((0.0, 0.0, 0.0))
    s = ImuModel(QUIET).sample(pose(pitch=0.2, roll=0.1), 0.0, rng())
    assert s.accel_mps2[0] == pytest.approx(G * math.sin(0.2))
    assert s.accel_mps2[1] == pytest.approx(-G * math.cos(0.2) * math.sin(0.1))
    assert (s.pitch, s.roll) == pytest.approx((0.2, 0.1))
    w, x, y, z = s.quaternion()
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    # the magnetometer's horizontal part points to the IMU's north
    s = ImuModel(QUIET).sample(pose(yaw=math.pi / 2), 0.0, rng())
    assert s.mag_gauss[0] == pytest.approx(0.0, abs=1e-9) and s.mag_gauss[1] < 0


def test_imu_follows_the_motion() -> None:
    w = world(relief={"crevasses": [{"points": [[-5, 1.6], [5, 1.6]], "depth": 0.15,
                                     "width": 1.0}]})
    m, imu = JackalModel(), ImuModel(QUIET)
    g = rng(2)
    s = m.initial_state(w, 0, 0, 0.0)
    acc_x, gz, vert = [], [], []
    for k in range(600):
        left, right = (5.2, 4.8) if k < 200 else (5.0, 5.0)
        s, _ = m.step(s, left, right, 0.01, w, g)
        smp = imu.sample(s, (k + 1) * 0.01, g)
        acc_x.append(smp.accel_mps2[0] - G * math.sin(s.pitch))
        gz.append((smp.gyro_radps[2], s.omega))
        vert.append(smp.accel_mps2[2])
    gz_a = np.array(gz)
    assert np.allclose(gz_a[:, 0], gz_a[:, 1])
    assert gz_a[150, 0] > 0  # the left wheel leads: turning clockwise
    assert max(acc_x[:20]) == pytest.approx(2.0, abs=0.05)  # the start: 2 m/s^2
    assert np.std(vert[:100]) < 1e-6 and np.std(vert[200:]) > 0.5  # bumps in the rut


def test_imu_is_seeded() -> None:
    s = pose(yaw=1.0, v=0.5, omega=0.2)
    a = ImuModel().sample(s, 0.0, rng(4))
    b = ImuModel().sample(s, 0.0, rng(4))
    c = ImuModel().sample(s, 0.0, rng(5))
    assert a == b and a != c


def _circles_brute_force(ox: float, oy: float, ux: Any, uy: Any, cx: Any, cy: Any, cr: Any,
                         rmax: float, out: Any, kind: Any) -> None:
    """Every beam against every circle, as the ray-cast did before it culled (the oracle)."""
    for b in range(ux.shape[0]):
        hz = math.sqrt(ux[b] * ux[b] + uy[b] * uy[b])
        if hz <= 1e-9:
            continue
        ex, ey = ux[b] / hz, uy[b] / hz
        best = out[b] if kind[b] != 0 else rmax + 1.0
        hitc = False
        for q in range(cx.shape[0]):
            wx, wy = ox - cx[q], oy - cy[q]
            bq = wx * ex + wy * ey
            cq = wx * wx + wy * wy - cr[q] * cr[q]
            disc = bq * bq - cq
            if disc < 0.0 or bq > 0.0:
                continue
            th = -bq - math.sqrt(disc)
            if th < 0.0:
                continue
            if th / hz < best:
                best, hitc = th / hz, True
        if hitc and best <= rmax:
            out[b], kind[b] = best, 1


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 40), st.floats(0.0, 0.3))
def test_the_circle_test_leaves_out_only_circles_no_beam_could_hit(
        seed: int, n_circles: int, tilt: float) -> None:
    """The compiled kernel culls circles out of reach and hoists their terms; every range and
    kind equals the every-beam-every-circle oracle's, bit for bit, with circles near, far and
    straddling the range, the origin inside one, and tilted beams (horizontal part < 1)."""
    from fieldnav.sim.sensors import _circles

    rng = np.random.default_rng(seed)
    rmax = 20.0
    a = np.radians(-45 + 0.5 * np.arange(541))
    ux, uy = np.cos(a) * math.cos(tilt), np.sin(a) * math.cos(tilt)
    ox, oy = rng.uniform(-5, 5, 2)
    d = rng.uniform(0, 30, n_circles)  # circle centres up to 30 m away: beyond reach too
    phi = rng.uniform(-math.pi, math.pi, n_circles)
    cx, cy = ox + d * np.cos(phi), oy + d * np.sin(phi)
    cr = rng.uniform(0.05, 1.5, n_circles)
    terrain = rng.uniform(0.1, 20.0, 541)
    terrain_kind = rng.integers(0, 4, 541)
    got_r, got_k = terrain.copy(), terrain_kind.copy()
    want_r, want_k = terrain.copy(), terrain_kind.copy()
    _circles(ox, oy, ux, uy, cx, cy, cr, rmax, got_r, got_k)
    _circles_brute_force(ox, oy, ux, uy, cx, cy, cr, rmax, want_r, want_k)
    assert got_r.tobytes() == want_r.tobytes() and np.array_equal(got_k, want_k)
