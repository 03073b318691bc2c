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


class JackalModel:
    """Steps a JackalState; holds only parameters (the state is passed in and returned)."""

    def __init__(self, params: JackalParams | None = None) -> None:
        self.params = params or JackalParams()
        self._trees: dict[int, tuple[np.ndarray[Any, Any], ...]] = {}
        self._last: tuple[World, tuple[float, float, float],
                          tuple[float, float, float, int, float]] | None = None

    def _tree_arrays(self, world: World) -> tuple[np.ndarray[Any, Any], ...]:
        key = id(world)
        arr = self._trees.get(key)
        if arr is None:
            arr = (np.array([t.x for t in world.trees], dtype=float),
                   np.array([t.y for t in world.trees], dtype=float),
                   np.array([t.radius for t in world.trees], dtype=float))
            self._trees = {key: arr}
        return arr

    def probe(self, world: World, x: float, y: float, yaw: float) -> tuple[
            float, float, float, int, float]:
        """(z, pitch, roll, surface index, clearance) of the robot at a pose."""
        r = world.raster
        tx, ty, tr = self._tree_arrays(world)
        out = _probe(r.height, r.clearance, r.surface, r.x0, r.y0, r.res, tx, ty, tr,
                     float(x), float(y), float(yaw), self.params.half_wheelbase_m,
                     self.params.half_track_m)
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
        """Advance by `dt` seconds under wheel-speed commands; return the state and currents."""
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        p = self.params
        r = p.wheel_radius_m
        wmax = p.max_speed_mps / r
        dw = p.max_accel_mps2 / r * dt
        cl = min(max(cmd_left_wheel_rad_s, -wmax), wmax)
        cr = min(max(cmd_right_wheel_rad_s, -wmax), wmax)
        wl = state.wheel_left + min(max(cl - state.wheel_left, -dw), dw)
        wr = state.wheel_right + min(max(cr - state.wheel_right, -dw), dw)

        ras = world.raster
        last = self._last
        if last is not None and last[0] is world and last[1] == (state.x, state.y, state.yaw):
            surf_here = last[2]  # the pose this model produced on the previous step
        else:
            surf_here = self.probe(world, state.x, state.y, state.yaw)
        sidx = surf_here[3]
        factor = float(ras.speed_factor[sidx])
        v_wheel = 0.5 * r * (wl + wr)
        omega = r * (wl - wr) / p.track_m  # compass sense: left faster turns clockwise
        v = factor * v_wheel
        om = factor * omega
        yaw = state.yaw + om * dt
        mid = state.yaw + 0.5 * om * dt
        x = state.x + v * dt * math.sin(mid)
        y = state.y + v * dt * math.cos(mid)
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))

        z, pitch, roll, sidx_new, clear = self.probe(world, x, y, yaw)
        stalled = False
        blocked = 0.0
        if clear < p.robot_radius_m and clear < surf_here[4] - 1e-9:
            # The disc would touch a tree or impassable ground: it slides along the contact
            # if it can (the wheels keep turning and slip, like on slow ground)...
            slid = self._slide(world, state, x, y, yaw, surf_here[4])
            if slid is not None:
                x, y, blocked, (z, pitch, roll, sidx_new, clear) = slid
                v = ((x - state.x) * math.sin(mid) + (y - state.y) * math.cos(mid)) / dt
            else:
                # ...else translation stops, the wheels are held (only the in-place
                # rotation part turns them), the motors push.
                stalled = True
                blocked = 1.0
                x, y, v = state.x, state.y, 0.0
                z, pitch, roll, sidx_new, clear = self.probe(world, x, y, yaw)
                spin = 0.5 * (wl - wr)
                wl, wr = spin, -spin
        sidx = sidx_new

        # measured (not commanded) wheel motion drives the current model
        ul, ur = wl * r, wr * r
        al = (wl - state.wheel_left) * r / dt
        ar = (wr - state.wheel_right) * r / dt
        pitch_rate = (pitch - state.pitch) / dt
        roll_rate = (roll - state.roll) / dt
        base = float(ras.current_a[sidx])
        noise = float(ras.current_noise_a[sidx])
        grade = math.tan(pitch) * (1.0 if v_wheel >= 0 else -1.0)
        nose_down = -pitch * _sign(v_wheel)
        diving = nose_down > 0.0  # levelling out at the top of a climb is benign
        climb = p.slope_a * grade  # negative downhill, but braking is never free...
        jolt = ((p.dive_a * max(0.0, -pitch_rate * _sign(v_wheel)) if diving else 0.0)
                + p.plough_a * max(0.0, nose_down - p.plough_rad)
                + p.rough_a * (abs(pitch_rate) + abs(roll_rate)))  # ...nor is a rut
        turning = abs(om) if not stalled else abs(omega)
        outer_is_left = omega > 0
        currents = []
        for u, a, cmd, outer in ((ul, al, cl, outer_is_left), (ur, ar, cr, not outer_is_left)):
            moving = min(1.0, abs(u) / 0.05)
            roll_i = base * (0.8 + 0.2 * abs(u) / p.speed_ref_mps) * moving
            i_s = max(roll_i + moving * climb, p.min_fraction * roll_i) + moving * jolt
            i_s += p.accel_a * min(abs(a), p.max_accel_mps2)  # a collision is not a spike
            i_s += (p.turn_outer_a if outer else p.turn_inner_a) * turning
            if blocked > 0.0:  # the motors push against the blocked part of the motion
                i_s += blocked * min(p.stall_a_per_mps * abs(cmd * r), p.stall_max_a)
            i_s += p.idle_a
            currents.append(i_s)
        n = rng.standard_normal(2)
        left = abs(currents[0] + noise * float(n[0]))
        right = abs(currents[1] + noise * float(n[1]))

        self._last = (world, (x, y, yaw), (z, pitch, roll, sidx, clear))
        new = JackalState(
            x=x, y=y, yaw=yaw, v=v, omega=om if not stalled else factor * omega,
            wheel_left=wl, wheel_right=wr, z=z, pitch=pitch, roll=roll,
            pitch_rate=pitch_rate, roll_rate=roll_rate, accel=(v - state.v) / dt,
            stalled=stalled, blocked=blocked,
        )
        return new, MotorCurrents(left, right)

    def _slide(self, world: World, state: JackalState, x: float, y: float, yaw: float,
               clear_here: float) -> tuple[float, float, float, tuple[
                   float, float, float, int, float]] | None:
        """The pose a disc bumper slides to when the move to (x, y) would hit an obstacle.

        The part of the move along the contact normal is blocked; the tangential part remains,
        less Coulomb friction (the friction impulse is at most `contact_friction` times the
        normal one, so a push near head-on stalls). Returns (x, y, blocked fraction of the
        push, probe of the slid pose), or None (a stall) when the contact is impassable
        ground, nothing is left, or the slid pose is itself not clear.
        """
        p = self.params
        ras = world.raster
        tx, ty, tr = self._tree_arrays(world)
        nx, ny = _contact_normal(ras.clearance, ras.x0, ras.y0, ras.res, tx, ty, tr,
                                 float(state.x), float(state.y))
        dx, dy = x - state.x, y - state.y
        dn = dx * nx + dy * ny
        if not dn < 0.0:  # no normal, or the move is not into it: another obstacle
            return None
        ux, uy = dx - dn * nx, dy - dn * ny
        tang = math.hypot(ux, uy)
        keep = 1.0 - p.contact_friction * -dn / tang if tang > 0.0 else 0.0
        if keep <= 1e-6:
            return None
        sx, sy = state.x + keep * ux, state.y + keep * uy
        probe = self.probe(world, sx, sy, yaw)
        if probe[4] < p.robot_radius_m and probe[4] < clear_here - 1e-9:
            return None  # the slid pose is not clear either (a second trunk, a bank)
        blocked = 1.0 - keep * tang / math.hypot(dx, dy)
        return sx, sy, blocked, probe


def _sign(v: float) -> float:
    return 1.0 if v >= 0 else -1.0


def teleport(state: JackalState, model: JackalModel, world: World, x: float, y: float,
             yaw: float | None = None) -> JackalState:
    """Move the robot by hand (as the field crew did when it was stuck), at rest."""
    yaw_ = state.yaw if yaw is None else yaw
    z, pitch, roll, _, _ = model.probe(world, x, y, yaw_)
    return replace(state, x=x, y=y, yaw=yaw_, v=0.0, omega=0.0, wheel_left=0.0,
                   wheel_right=0.0, z=z, pitch=pitch, roll=roll, pitch_rate=0.0,
                   roll_rate=0.0, accel=0.0, stalled=False, blocked=0.0)
