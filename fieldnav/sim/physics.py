"""Jackal kinematics on the simulated terrain, and the per-side motor current it draws.

Differential drive with wheel-speed and wheel-acceleration limits. Slow ground (tall grass,
brush) cuts the ground speed through slip. The robot's footprint is a disc bumper: pushed into a
trunk at an angle it scrapes round it (the push along the contact normal is blocked, the
tangential part remains less Coulomb friction, the motors push against the blocked part); pushed
head-on, or into impassable ground, it stalls (the robot does not move, the current climbs).
The current model is what eq. 7 measures, calibrated so that `(mean(min(I_l, I_r)) * 10) ** 2`
is about 1-2 on grass or pavement, several times that on the rutted dirt road and tens against
scrub.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numba
import numpy as np

from fieldnav.sim.world import World


@dataclass(frozen=True, slots=True)
class JackalState:
    """Pose and motion. `yaw` is a compass heading (0 north, clockwise, radians: SPEC 8).

    `omega` is the yaw rate in the same sense (clockwise positive); `pitch` is nose-up positive,
    `roll` right-side-down positive; wheel speeds are measured wheel angular speeds (rad/s).
    """

    x: float
    y: float
    yaw: float
    v: float = 0.0
    omega: float = 0.0
    wheel_left: float = 0.0
    wheel_right: float = 0.0
    z: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    pitch_rate: float = 0.0
    roll_rate: float = 0.0
    accel: float = 0.0  # forward ground acceleration, m/s^2
    stalled: bool = False  # in contact and not moving: the whole push is blocked
    blocked: float = 0.0  # fraction of the push a contact blocked this step (1 when stalled)


@dataclass(frozen=True, slots=True)
class MotorCurrents:
    left: float
    right: float


@dataclass(frozen=True, slots=True)
class JackalParams:
    """Geometry, limits and current-model coefficients (amperes per side)."""

    track_m: float = 0.376
    wheel_radius_m: float = 0.098
    max_speed_mps: float = 2.0
    max_accel_mps2: float = 2.0  # per wheel, linear
    robot_radius_m: float = 0.3  # footprint for collisions
    half_wheelbase_m: float = 0.131  # contact points for pitch
    half_track_m: float = 0.188  # contact points for roll
    idle_a: float = 0.01  # electronics draw with the wheels still
    speed_ref_mps: float = 0.5  # speed at which a surface's current_a is measured
    slope_a: float = 0.6  # per unit grade climbed (negative downhill)
    min_fraction: float = 0.3  # downhill floor, as a fraction of the rolling current
    accel_a: float = 0.08  # per m/s^2 of wheel acceleration
    turn_outer_a: float = 0.30  # per rad/s of yaw rate (skid steering), outer side
    turn_inner_a: float = 0.12  # inner side
    dive_a: float = 2.5  # per rad/s of nose-down pitch rate: dropping into a rut
    plough_a: float = 2.0  # per rad of nose-down pitch beyond plough_rad: the front bumper
    plough_rad: float = 0.2  # digs into the far wall of a rut (the rear one only slides)
    rough_a: float = 0.15  # per rad/s of |pitch rate| + |roll rate|
    stall_a_per_mps: float = 1.4  # pushing against an obstacle, per m/s commanded
    stall_max_a: float = 1.5
    # Sliding friction of the bumper (plastic and aluminium) on bark or rock: dry plastics and
    # metals on wood measure 0.3-0.5, rough bark catches, so the upper end. A push more than
    # atan(0.5) = 27 degrees off the contact normal slides; closer to head-on it stalls.
    contact_friction: float = 0.5


def _probe_py(
    height: Any, clearance: Any, surface: Any, x0: float, y0: float, res: float,
    tx: Any, ty: Any, tr: Any, x: float, y: float, yaw: float, hl: float, hw: float,
) -> tuple[float, float, float, int, float]:
    """Ground height, pitch, roll, surface index and clearance of a robot at (x, y, yaw)."""
    ny, nx = height.shape
    s, c = math.sin(yaw), math.cos(yaw)
    # contacts: front, rear, left, right
    px = (x + hl * s, x - hl * s, x - hw * c, x + hw * c)
    py = (y + hl * c, y - hl * c, y + hw * s, y - hw * s)
    hs = [0.0, 0.0, 0.0, 0.0]
    for k in range(4):
        fx = (px[k] - x0) / res
        fy = (py[k] - y0) / res
        fx = min(max(fx, 0.0), nx - 1.000001)
        fy = min(max(fy, 0.0), ny - 1.000001)
        j = int(fx)
        i = int(fy)
        ax = fx - j
        ay = fy - i
        hs[k] = (height[i, j] * (1 - ax) * (1 - ay) + height[i, j + 1] * ax * (1 - ay)
                 + height[i + 1, j] * (1 - ax) * ay + height[i + 1, j + 1] * ax * ay)
    z = 0.25 * (hs[0] + hs[1] + hs[2] + hs[3])
    pitch = math.atan2(hs[0] - hs[1], 2 * hl)
    roll = math.atan2(hs[2] - hs[3], 2 * hw)
    j = int(min(max(round((x - x0) / res), 0), nx - 1))
    i = int(min(max(round((y - y0) / res), 0), ny - 1))
    clear = clearance[i, j]
    for k in range(len(tx)):
        d = math.hypot(x - tx[k], y - ty[k]) - tr[k]
        clear = min(clear, d)
    return z, pitch, roll, int(surface[i, j]), clear


_probe = numba.njit(cache=True)(_probe_py)


def _contact_normal_py(
    clearance: Any, x0: float, y0: float, res: float, tx: Any, ty: Any, tr: Any,
    x: float, y: float,
) -> tuple[float, float]:
    """Unit vector from the centre of the trunk nearest to (x, y) towards it; (0, 0) if the
    nearest obstacle is impassable ground (or there is none).

    Trunks are exact circles, so the normal is exact. Impassable ground is known only on the
    raster's nearest node, a 0.1 m staircase along a slanted edge: a slide along it would step
    into a lower cell every few steps, so contact with ground stays a stall.
    """
    ny, nx = clearance.shape
    j = int(min(max(round((x - x0) / res), 0), nx - 1))
    i = int(min(max(round((y - y0) / res), 0), ny - 1))
    best = clearance[i, j]
    k_best = -1
    for k in range(len(tx)):
        d = math.hypot(x - tx[k], y - ty[k]) - tr[k]
        if d < best:
            best, k_best = d, k
    if k_best < 0:
        return 0.0, 0.0
    gx, gy = x - tx[k_best], y - ty[k_best]
    norm = math.hypot(gx, gy)
    if norm == 0.0:
        return 0.0, 0.0
    return gx / norm, gy / norm


_contact_normal = numba.njit(cache=True)(_contact_normal_py)


# the kernel's parameters, by index in its float64 array (JackalModel._kernel_arrays)
(_R, _VMAX, _AMAX, _TRACK, _RADIUS, _HL, _HW, _IDLE, _VREF, _SLOPE, _MINF, _ACC, _TOUT, _TIN,
 _DIVE, _PLOUGH, _PLOUGH_RAD, _ROUGH, _STALL, _STALL_MAX, _FRICTION, _X0, _Y0, _RES) = range(24)


def _slide_py(
    height: Any, clearance: Any, surface: Any, tx: Any, ty: Any, tr: Any, prm: Any,
    x0_: float, y0_: float, x: float, y: float, yaw: float, clear_here: float,
) -> tuple[bool, float, float, float, float, float, float, int, float]:
    """The pose a disc bumper slides to when the move from (x0_, y0_) to (x, y) would hit an
    obstacle.

    The part of the move along the contact normal is blocked; the tangential part remains,
    less Coulomb friction (the friction impulse is at most `contact_friction` times the
    normal one, so a push near head-on stalls). Returns (slid, x, y, blocked fraction of the
    push, then the probe of the slid pose); not slid (a stall) when the contact is impassable
    ground, nothing is left, or the slid pose is itself not clear.
    """
    nx, ny = _contact_normal(clearance, prm[_X0], prm[_Y0], prm[_RES], tx, ty, tr, x0_, y0_)
    dx, dy = x - x0_, y - y0_
    dn = dx * nx + dy * ny
    if not dn < 0.0:  # no normal, or the move is not into it: another obstacle
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0
    ux, uy = dx - dn * nx, dy - dn * ny
    # CPython's hypot, through object mode (on slide steps only): numba's (the C library's)
    # differs from it in the last bit now and then, and the simulator's bytes would change
    with numba.objmode(tang="float64", push="float64"):
        tang, push = math.hypot(ux, uy), math.hypot(dx, dy)
    keep = 1.0 - prm[_FRICTION] * -dn / tang if tang > 0.0 else 0.0
    if keep <= 1e-6:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0
    sx, sy = x0_ + keep * ux, y0_ + keep * uy
    z, pitch, roll, sidx, clear = _probe(height, clearance, surface, prm[_X0], prm[_Y0],
                                         prm[_RES], tx, ty, tr, sx, sy, yaw, prm[_HL],
                                         prm[_HW])
    if clear < prm[_RADIUS] and clear < clear_here - 1e-9:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0  # the slid pose is not clear either
    blocked = 1.0 - keep * tang / push
    return True, sx, sy, blocked, z, pitch, roll, sidx, clear


_slide = numba.njit(cache=True)(_slide_py)


def _step_py(
    height: Any, clearance: Any, surface: Any, surfaces: Any, tx: Any, ty: Any, tr: Any,
    prm: Any, x0_: float, y0_: float, yaw0: float, v0: float, wl0: float, wr0: float,
    pitch0: float, roll0: float, cmd_l: float, cmd_r: float, dt: float, n0: float, n1: float,
) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float,
           float, bool, float, float, float]:
    """One step of JackalModel.step (see there) on the previous pose and wheel speeds;
    ``surfaces`` rows: speed factor, current, current noise per surface index; ``n0, n1``:
    the two standard normal draws of the current noise. Returns the new state's fields in
    JackalState's order, then the two currents."""
    r = prm[_R]
    wmax = prm[_VMAX] / r
    dw = prm[_AMAX] / r * dt
    cl = min(max(cmd_l, -wmax), wmax)
    cr = min(max(cmd_r, -wmax), wmax)
    wl = wl0 + min(max(cl - wl0, -dw), dw)
    wr = wr0 + min(max(cr - wr0, -dw), dw)

    x0, y0, res, hl, hw = prm[_X0], prm[_Y0], prm[_RES], prm[_HL], prm[_HW]
    _z, _p, _r, sidx, clear_here = _probe(height, clearance, surface, x0, y0, res, tx, ty, tr,
                                          x0_, y0_, yaw0, hl, hw)
    factor = surfaces[0, sidx]
    v_wheel = 0.5 * r * (wl + wr)
    omega = r * (wl - wr) / prm[_TRACK]  # compass sense: left faster turns clockwise
    v = factor * v_wheel
    om = factor * omega
    yaw = yaw0 + om * dt
    mid = yaw0 + 0.5 * om * dt
    x = x0_ + v * dt * math.sin(mid)
    y = y0_ + v * dt * math.cos(mid)
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))

    z, pitch, roll, sidx, clear = _probe(height, clearance, surface, x0, y0, res, tx, ty, tr,
                                         x, y, yaw, hl, hw)
    stalled = False
    blocked = 0.0
    if clear < prm[_RADIUS] and clear < clear_here - 1e-9:
        # The disc would touch a tree or impassable ground: it slides along the contact
        # if it can (the wheels keep turning and slip, like on slow ground)...
        slid, sx, sy, sb, sz, sp, sr, ss, sc = _slide(height, clearance, surface, tx, ty, tr,
                                                      prm, x0_, y0_, x, y, yaw, clear_here)
        if slid:
            x, y, blocked = sx, sy, sb
            z, pitch, roll, sidx, clear = sz, sp, sr, ss, sc
            v = ((x - x0_) * math.sin(mid) + (y - y0_) * math.cos(mid)) / dt
        else:
            # ...else translation stops, the wheels are held (only the in-place
            # rotation part turns them), the motors push.
            stalled = True
            blocked = 1.0
            x, y, v = x0_, y0_, 0.0
            z, pitch, roll, sidx, clear = _probe(height, clearance, surface, x0, y0, res,
                                                 tx, ty, tr, x, y, yaw, hl, hw)
            spin = 0.5 * (wl - wr)
            wl, wr = spin, -spin

    # measured (not commanded) wheel motion drives the current model
    ul, ur = wl * r, wr * r
    al = (wl - wl0) * r / dt
    ar = (wr - wr0) * r / dt
    pitch_rate = (pitch - pitch0) / dt
    roll_rate = (roll - roll0) / dt
    base = surfaces[1, sidx]
    noise = surfaces[2, sidx]
    sign = 1.0 if v_wheel >= 0 else -1.0
    grade = math.tan(pitch) * sign
    nose_down = -pitch * sign
    diving = nose_down > 0.0  # levelling out at the top of a climb is benign
    climb = prm[_SLOPE] * grade  # negative downhill, but braking is never free...
    jolt = ((prm[_DIVE] * max(0.0, -pitch_rate * sign) if diving else 0.0)
            + prm[_PLOUGH] * max(0.0, nose_down - prm[_PLOUGH_RAD])
            + prm[_ROUGH] * (abs(pitch_rate) + abs(roll_rate)))  # ...nor is a rut
    turning = abs(om) if not stalled else abs(omega)
    outer_is_left = omega > 0
    i_left = _side_current(prm, base, ul, al, cl, outer_is_left, climb, jolt, turning, blocked)
    i_right = _side_current(prm, base, ur, ar, cr, not outer_is_left, climb, jolt, turning,
                            blocked)
    return (x, y, yaw, v, om if not stalled else factor * omega, wl, wr, z, pitch, roll,
            pitch_rate, roll_rate, (v - v0) / dt, stalled, blocked,
            abs(i_left + noise * n0), abs(i_right + noise * n1))


def _side_current_py(prm: Any, base: float, u: float, a: float, cmd: float, outer: bool,
                     climb: float, jolt: float, turning: float, blocked: float) -> float:
    """One side's motor current before noise (A)."""
    moving = min(1.0, abs(u) / 0.05)
    roll_i = base * (0.8 + 0.2 * abs(u) / prm[_VREF]) * moving
    i_s = max(roll_i + moving * climb, prm[_MINF] * roll_i) + moving * jolt
    i_s += prm[_ACC] * min(abs(a), prm[_AMAX])  # a collision is not a spike
    i_s += (prm[_TOUT] if outer else prm[_TIN]) * turning
    if blocked > 0.0:  # the motors push against the blocked part of the motion
        i_s += blocked * min(prm[_STALL] * abs(cmd * prm[_R]), prm[_STALL_MAX])
    i_s += prm[_IDLE]
    return float(i_s)


_side_current = numba.njit(cache=True)(_side_current_py)
_step: Callable[..., tuple[Any, ...]] = numba.njit(cache=True)(_step_py)


class JackalModel:
    """Steps a JackalState; holds parameters, and the kernels' arrays of the last world (the
    state is passed in and returned)."""

    def __init__(self, params: JackalParams | None = None) -> None:
        self.params = params or JackalParams()
        self._kept: tuple[World, tuple[Any, ...]] | None = None

    def _kernel_arrays(self, world: World) -> tuple[Any, ...]:
        """The world's raster and trees and the parameters as the kernels take them (kept
        for the last world: one per simulation)."""
        if self._kept is not None and self._kept[0] is world:
            return self._kept[1]
        r = world.raster
        p = self.params
        prm = np.array([p.wheel_radius_m, p.max_speed_mps, p.max_accel_mps2, p.track_m,
                        p.robot_radius_m, p.half_wheelbase_m, p.half_track_m, p.idle_a,
                        p.speed_ref_mps, p.slope_a, p.min_fraction, p.accel_a, p.turn_outer_a,
                        p.turn_inner_a, p.dive_a, p.plough_a, p.plough_rad, p.rough_a,
                        p.stall_a_per_mps, p.stall_max_a, p.contact_friction, r.x0, r.y0,
                        r.res], dtype=np.float64)
        surfaces = np.ascontiguousarray(np.stack(
            (r.speed_factor, r.current_a, r.current_noise_a)).astype(np.float64))
        arrays = (r.height, r.clearance, r.surface, surfaces,
                  np.array([t.x for t in world.trees], dtype=float),
                  np.array([t.y for t in world.trees], dtype=float),
                  np.array([t.radius for t in world.trees], dtype=float), prm)
        self._kept = (world, arrays)
        return arrays

    def probe(self, world: World, x: float, y: float, yaw: float) -> tuple[
            float, float, float, int, float]:
        """(z, pitch, roll, surface index, clearance) of the robot at a pose."""
        height, clearance, surface, _s, tx, ty, tr, prm = self._kernel_arrays(world)
        out = _probe(height, clearance, surface, prm[_X0], prm[_Y0], prm[_RES], tx, ty, tr,
                     float(x), float(y), float(yaw), prm[_HL], prm[_HW])
        return float(out[0]), float(out[1]), float(out[2]), int(out[3]), float(out[4])

    def initial_state(self, world: World, x: float, y: float, yaw: float) -> JackalState:
        z, pitch, roll, _, _ = self.probe(world, x, y, yaw)
        return JackalState(x=float(x), y=float(y), yaw=float(yaw), z=z, pitch=pitch, roll=roll)

    def step(
        self,
        state: JackalState,
        cmd_left_wheel_rad_s: float,
        cmd_right_wheel_rad_s: float,
        dt: float,
        world: World,
        rng: np.random.Generator,
    ) -> tuple[JackalState, MotorCurrents]:
        """Advance by `dt` seconds under wheel-speed commands; return the state and currents.

        The arithmetic is one numba kernel (`_step_py` is its source); the current noise is two
        standard normal draws from ``rng`` per step."""
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        n = rng.standard_normal(2)
        (x, y, yaw, v, omega, wl, wr, z, pitch, roll, pitch_rate, roll_rate, accel, stalled,
         blocked, left, right) = _step(
            *self._kernel_arrays(world), float(state.x), float(state.y), float(state.yaw),
            float(state.v), float(state.wheel_left), float(state.wheel_right),
            float(state.pitch), float(state.roll), float(cmd_left_wheel_rad_s),
            float(cmd_right_wheel_rad_s), float(dt), float(n[0]), float(n[1]))
        new = JackalState(x, y, yaw, v, omega, wl, wr, z, pitch, roll, pitch_rate, roll_rate,
                          accel, stalled, blocked)
        return new, MotorCurrents(left, right)


def teleport(state: JackalState, model: JackalModel, world: World, x: float, y: float,
             yaw: float | None = None) -> JackalState:
    """Move the robot by hand (as the field crew did when it was stuck), at rest."""
    yaw_ = state.yaw if yaw is None else yaw
    z, pitch, roll, _, _ = model.probe(world, x, y, yaw_)
    return replace(state, x=x, y=y, yaw=yaw_, v=0.0, omega=0.0, wheel_left=0.0,
                   wheel_right=0.0, z=z, pitch=pitch, roll=roll, pitch_rate=0.0,
                   roll_rate=0.0, accel=0.0, stalled=False, blocked=0.0)
