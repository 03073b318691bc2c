"""Jackal kinematics on the simulated terrain, and the per-side motor current it draws.

Differential drive with wheel-speed and wheel-acceleration limits. Slow ground (tall grass,
brush) cuts the ground speed through slip; impassable ground and trees stop the robot (a stall:
the motors push, the robot does not move, the current climbs). The current model is what eq. 7
measures, calibrated so that `(mean(min(I_l, I_r)) * 10) ** 2` is about 1-2 on grass or pavement,
several times that on the rutted dirt road and tens against scrub.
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
    stalled: bool = False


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
        if clear < p.robot_radius_m and clear < surf_here[4] - 1e-9:
            # The disc would touch a tree or impassable ground: translation stops, the
            # wheels are held (only the in-place rotation part turns them), the motors push.
            stalled = True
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
            if stalled:
                i_s += min(p.stall_a_per_mps * abs(cmd * r), p.stall_max_a)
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
            stalled=stalled,
        )
        return new, MotorCurrents(left, right)


def _sign(v: float) -> float:
    return 1.0 if v >= 0 else -1.0


def teleport(state: JackalState, model: JackalModel, world: World, x: float, y: float,
             yaw: float | None = None) -> JackalState:
    """Move the robot by hand (as the field crew did when it was stuck), at rest."""
    yaw_ = state.yaw if yaw is None else yaw
    z, pitch, roll, _, _ = model.probe(world, x, y, yaw_)
    return replace(state, x=x, y=y, yaw=yaw_, v=0.0, omega=0.0, wheel_left=0.0,
                   wheel_right=0.0, z=z, pitch=pitch, roll=roll, pitch_rate=0.0,
                   roll_rate=0.0, accel=0.0, stalled=False)
