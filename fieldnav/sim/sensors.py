"""Physical sensor models of the simulated world: LiDAR ranges, GNSS positions, IMU readings.

These produce values (metres, degrees, m/s^2, rad/s), not bytes; the device emulators encode them.
All randomness comes from the numpy Generator passed in, so the same seed gives the same values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import pymap3d
from numpy.typing import NDArray

from fieldnav.sim.physics import JackalState
from fieldnav.sim.world import World

FloatArray = NDArray[np.float64]
G = 9.80665

# ---- LiDAR -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LidarParams:
    """SICK LMS111 geometry and mounting (beam angle 0 = sensor right, 90 = ahead)."""

    start_deg: float = -45.0
    step_deg: float = 0.5
    beams: int = 541
    range_min_m: float = 0.05
    range_max_m: float = 20.0
    range_noise_m: float = 0.012  # LMS111 statistical error (1 sigma)
    foliage_depth_m: float = 0.15  # mean penetration into grass/brush before a return
    mount_height_m: float = 0.3
    mount_forward_m: float = 0.0
    mount_yaw_deg: float = 0.0  # sensor frame rotated counter-clockwise from the usual mounting

    def angles_rad(self) -> FloatArray:
        deg = self.start_deg + self.step_deg * np.arange(self.beams, dtype=np.float64)
        return np.asarray(np.radians(deg), dtype=np.float64)


HIT_NONE, HIT_SOLID, HIT_FOLIAGE, HIT_GROUND = 0, 1, 2, 3


def _march_py(
    ox: float, oy: float, oz: float, dx: float, dy: float, dz: float,
    top: Any, height: Any, smooth: Any, cf: int, pyr: Any, radii: Any,
    inv_blocks: Any, tslope: Any, x0: float, y0: float, res: float, rmin: float, rmax: float,
) -> tuple[float, int]:
    """Distance along one beam to the ground or to vegetation above the beam, and what it hit.

    See World._build_raster for the pyramids that make long steps safe; largest step first,
    fine steps (one cell, or 1 % of the range far away) only near a surface.
    """
    ny, nx = top.shape
    nl = radii.shape[0]
    down = max(0.0, -dz)
    # multiplications, not divisions, in the loop: this is the simulator's hottest code
    inv_res = 1.0 / res
    inv_cf = 1.0 / cf
    inv_b0 = inv_blocks[0]
    xmax = nx - 1.000001
    ymax = ny - 1.000001
    s = rmin
    s_prev = -1.0
    c_prev = 0.0
    lvl = nl - 1
    while s <= rmax:
        fx = min(max((ox + s * dx - x0) * inv_res, 0.0), xmax)
        fy = min(max((oy + s * dy - y0) * inv_res, 0.0), ymax)
        pz = oz + s * dz
        j0 = int(fx)
        i0 = int(fy)
        gxs = fx * inv_cf
        gys = fy * inv_cf
        sj = int(gxs)
        si = int(gys)
        bx = gxs - sj
        by = gys - si
        cs = pz - (smooth[si, sj] * (1 - bx) * (1 - by) + smooth[si, sj + 1] * bx * (1 - by)
                   + smooth[si + 1, sj] * (1 - bx) * by + smooth[si + 1, sj + 1] * bx * by)
        stepped = False
        q = min(lvl + 1, nl - 1)
        while q >= 0:
            bi = int(fy * inv_blocks[q])
            bj = int(fx * inv_blocks[q])
            if cs - radii[q] * (down + pyr[q, bi, bj, 1]) > pyr[q, bi, bj, 0]:
                s += radii[q]
                lvl = q
                stepped = True
                break
            q -= 1
        if stepped:
            s_prev = -1.0
            continue
        lvl = 0
        ax = fx - j0
        ay = fy - i0
        w00 = (1 - ax) * (1 - ay)
        w01 = ax * (1 - ay)
        w10 = (1 - ax) * ay
        w11 = ax * ay
        t = (top[i0, j0] * w00 + top[i0, j0 + 1] * w01 + top[i0 + 1, j0] * w10
             + top[i0 + 1, j0 + 1] * w11)
        c = pz - t
        if c <= 0.0:
            hit = s
            if s_prev >= 0.0 and c_prev > 0.0:
                hit = s_prev + (s - s_prev) * c_prev / (c_prev - c)
            h = (height[i0, j0] * w00 + height[i0, j0 + 1] * w01 + height[i0 + 1, j0] * w10
                 + height[i0 + 1, j0 + 1] * w11)
            return hit, (3 if t - h < 0.05 else 2)
        s_prev = s
        c_prev = c
        # near a surface: a step that cannot pass through it given the local slope, but at
        # least a cell (or 1 % of the range far away; the hit is interpolated)
        safe = c / (down + tslope[int(fy * inv_b0), int(fx * inv_b0)] + 1e-9)
        s += max(res, 0.01 * s, min(radii[0], safe))
    return 0.0, 0


_march = numba.njit(cache=True, error_model="numpy")(_march_py)


def _circles_py(ox: float, oy: float, ux: Any, uy: Any, cx: Any, cy: Any, cr: Any,
                rmax: float, out: Any, kind: Any) -> None:
    """Intersect every beam with the circles (trees, people) exactly: a nearer circle than the
    terrain's return (or any circle, without one) within range becomes the beam's hit."""
    n = ux.shape[0]
    # Only circles within reach can be hit: one farther than rmax (plus its radius and a metre
    # of margin) gives every beam th >= its distance - radius > rmax, which the test below
    # never applies, so leaving it out changes no range. The terms that do not depend on the
    # beam are worked out once a scan (the test per beam and circle was 30 % of a scan).
    near_wx = np.empty(cx.shape[0])
    near_wy = np.empty(cx.shape[0])
    near_cq = np.empty(cx.shape[0])
    n_near = 0
    for q in range(cx.shape[0]):
        wx = ox - cx[q]
        wy = oy - cy[q]
        d2 = wx * wx + wy * wy
        reach = rmax + cr[q] + 1.0
        if d2 <= reach * reach:
            near_wx[n_near] = wx
            near_wy[n_near] = wy
            near_cq[n_near] = d2 - cr[q] * cr[q]
            n_near += 1
    for b in range(n):
        dx, dy = ux[b], uy[b]
        hz = math.sqrt(dx * dx + dy * dy)
        if hz <= 1e-9:
            continue
        ex = dx / hz
        ey = dy / hz
        best = out[b] if kind[b] != 0 else rmax + 1.0
        hitc = False
        for k in range(n_near):
            bq = near_wx[k] * ex + near_wy[k] * ey
            if bq > 0.0:  # behind the sensor
                continue
            disc = bq * bq - near_cq[k]
            if disc < 0.0:
                continue
            th = -bq - math.sqrt(disc)
            if th < 0.0:
                continue
            sq = th / hz
            if sq < best:
                best = sq
                hitc = True
        if hitc and best <= rmax:
            out[b] = best
            kind[b] = 1


_circles = numba.njit(cache=True, error_model="numpy")(_circles_py)


def _cast_py(
    ox: float, oy: float, oz: float, ux: Any, uy: Any, uz: Any,
    cx: Any, cy: Any, cr: Any, top: Any, height: Any, smooth: Any, cf: int, pyr: Any,
    radii: Any, inv_blocks: Any, tslope: Any,
    x0: float, y0: float, res: float, rmin: float, rmax: float, out: Any, kind: Any,
) -> None:
    """All beams: march every 4th beam over the terrain and fill the beams between by
    interpolation where both ends agree (same kind, ranges within 3 % + 3 cm), else march them
    too; then intersect every beam with the circles (trees, people) exactly."""
    n = ux.shape[0]
    stride = 4
    b = 0
    while True:
        r_, k_ = _march(ox, oy, oz, ux[b], uy[b], uz[b], top, height, smooth, cf, pyr,
                        radii, inv_blocks, tslope, x0, y0, res, rmin, rmax)
        out[b] = r_
        kind[b] = k_
        if b == n - 1:
            break
        b = min(b + stride, n - 1)
    a = 0
    while a < n - 1:
        e = min(a + stride, n - 1)
        ra, rb = out[a], out[e]
        same = kind[a] == kind[e] and (
            kind[a] == 0 or abs(ra - rb) <= 0.03 * min(ra, rb) + 0.03)
        for m in range(a + 1, e):
            if same:
                f = (m - a) / (e - a)
                out[m] = ra + f * (rb - ra)
                kind[m] = kind[a]
            else:
                r_, k_ = _march(ox, oy, oz, ux[m], uy[m], uz[m], top, height, smooth, cf,
                                pyr, radii, inv_blocks, tslope, x0, y0, res, rmin, rmax)
                out[m] = r_
                kind[m] = k_
        a = e
    _circles(ox, oy, ux, uy, cx, cy, cr, rmax, out, kind)


_cast = numba.njit(cache=True, error_model="numpy")(_cast_py)


class LidarModel:
    """Caches the beam table and the world's circle arrays between scans."""

    def __init__(self, world: World, params: LidarParams | None = None) -> None:
        self.world = world
        self.params = params or LidarParams()
        a = self.params.angles_rad() + math.radians(self.params.mount_yaw_deg)
        self._f = np.sin(a)  # body forward component
        self._l = -np.cos(a)  # body left component
        self._trees = np.array([[t.x, t.y, t.radius] for t in world.trees],
                               dtype=float).reshape(-1, 3)
        self._circles = np.ascontiguousarray(self._trees.T)
        n = self.params.beams
        self._out = np.zeros(n)
        self._kind = np.zeros(n, dtype=np.int64)
        self._beams = np.ascontiguousarray(np.stack((self._f, self._l)))
        self._work = np.zeros((3, n))  # beam directions in the world (x, y, z)
        ras = world.raster
        p = self.params
        # scalars for the kernel: [0:6] trig of the pose, [6:9] origin, then the constants
        self._sc = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0,
                             round(ras.smooth_res / ras.res), ras.x0, ras.y0, ras.res,
                             p.range_min_m, p.range_max_m, p.range_noise_m, p.foliage_depth_m],
                            dtype=np.float64)
        self._cf = round(world.raster.smooth_res / world.raster.res)
        self._inv_blocks = 1.0 / world.raster.step_block.astype(np.float64)
        # detail and slope bounds side by side: one cache line per lookup
        self._pyr = np.ascontiguousarray(np.stack(
            (world.raster.detail_max, world.raster.slope_max), axis=-1))

    def scan(self, pose: JackalState, t: float, rng: np.random.Generator,
             with_kind: bool = False) -> Any:
        """541 ranges (m, 0 = no return); with `with_kind`, also what each beam hit."""
        p = self.params
        r = self.world.raster
        th, ph = pose.pitch, pose.roll
        cth, sth, cph, sph = math.cos(th), math.sin(th), math.cos(ph), math.sin(ph)
        sy, cy = math.sin(pose.yaw), math.cos(pose.yaw)
        # sensor origin: mount offset rotated with the body
        mf, mh = p.mount_forward_m, p.mount_height_m
        of = mf * cth - mh * cph * sth
        ol = -mh * sph
        ou = mf * sth + mh * cph * cth
        ox = pose.x + of * sy - ol * cy
        oy = pose.y + of * cy + ol * sy
        oz = pose.z + ou
        c = self._circles
        if self.world.pedestrians:
            peds = self.world.pedestrians_at(t)
            if len(peds):
                c = np.ascontiguousarray(np.vstack((self._trees, peds)).T)
        ranges = np.empty(p.beams)
        kind = np.empty(p.beams, dtype=np.int64)
        sc = self._sc
        sc[0], sc[1], sc[2], sc[3], sc[4], sc[5] = cth, sth, cph, sph, sy, cy
        sc[6], sc[7], sc[8] = ox, oy, oz
        seed = rng.bit_generator.random_raw() & 0xFFFFFFFF
        _scan(self._beams, self._work, sc, c[0], c[1], c[2], r.top, r.height, r.smooth,
              self._pyr, r.step_radius, self._inv_blocks, r.top_slope, self._out, self._kind,
              seed, ranges, kind)
        if with_kind:
            return ranges, kind
        return ranges


def _directions_py(f: Any, l_: Any, cth: float, sth: float, cph: float, sph: float,
                   sy: float, cy: float, ux: Any, uy: Any, uz: Any) -> None:
    """World unit vectors of the beams: body (forward, left) tilted by pitch and roll."""
    for b in range(f.shape[0]):
        fw = f[b] * cth - l_[b] * sph * sth
        lw = l_[b] * cph
        uz[b] = f[b] * sth + l_[b] * sph * cth
        ux[b] = fw * sy - lw * cy
        uy[b] = fw * cy + lw * sy


_directions = numba.njit(cache=True)(_directions_py)


def _finish_py(out: Any, kind: Any, seed: int, sigma: float, foliage: float,
               rmin: float, rmax: float, ranges: Any, kinds: Any) -> None:
    """Add range noise (and foliage penetration), then apply the sensor's range limits.

    The noise comes from numba's generator seeded per scan from the caller's Generator: the
    same seed gives the same scans, and no draws are wasted on beams without a return.
    """
    np.random.seed(seed)
    for b in range(out.shape[0]):
        k = kind[b]
        r = 0.0
        if k != HIT_NONE:
            r = out[b] + sigma * np.random.standard_normal()
            if k == HIT_FOLIAGE:
                r += foliage * np.random.exponential(1.0)
            if r < rmin or r > rmax:
                r = 0.0
                k = HIT_NONE
        ranges[b] = r
        kinds[b] = k


_finish = numba.njit(cache=True)(_finish_py)


def _scan_py(
    beams: Any, work: Any, sc: Any, cx: Any, ccy: Any, cr: Any, top: Any, height: Any,
    smooth: Any, pyr: Any, radii: Any, inv_blocks: Any, tslope: Any, out: Any, kind: Any,
    seed: int, ranges: Any, kinds: Any,
) -> None:
    """One call per scan with few arguments (dispatch costs per argument): directions,
    casting, noise and limits. `sc` packs the scalars, see LidarModel.scan."""
    _directions(beams[0], beams[1], sc[0], sc[1], sc[2], sc[3], sc[4], sc[5], work[0],
                work[1], work[2])
    _cast(sc[6], sc[7], sc[8], work[0], work[1], work[2], cx, ccy, cr, top, height, smooth,
          int(sc[9]), pyr, radii, inv_blocks, tslope, sc[10], sc[11], sc[12], sc[13], sc[14],
          out, kind)
    _finish(out, kind, seed, sc[15], sc[16], sc[13], sc[14], ranges, kinds)


_scan = numba.njit(cache=True, nogil=True)(_scan_py)  # overlaps the drivers' decoding


def lidar_scan(world: World, pose: JackalState, t: float, rng: np.random.Generator,
               params: LidarParams | None = None) -> FloatArray:
    """One scan (541 ranges, metres, 0 = no return). Prefer a LidarModel in loops."""
    return np.asarray(LidarModel(world, params).scan(pose, t, rng))


# ---- GNSS --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Datum:
    """The site origin: waypoint cell (0, 0)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


@dataclass(frozen=True, slots=True)
class GnssParams:
    sigma_m: float = 1.2  # horizontal RMS error
    tau_s: float = 30.0  # correlation time of the error (first-order Gauss-Markov)
    white_m: float = 0.03  # uncorrelated jitter per axis
    vertical_factor: float = 1.6  # vertical error / per-axis horizontal error
    speed_noise_mps: float = 0.03
    hdop: float = 0.9
    satellites: int = 12


@dataclass(frozen=True, slots=True)
class GnssFix:
    """What the receiver reports (before NMEA encoding), plus its error for tests and logs."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    east_m: float  # measured local position
    north_m: float
    speed_mps: float
    course_deg: float  # over ground, clockwise from true north
    hdop: float
    satellites: int
    quality: int  # NMEA GGA fix quality: 1 = GPS fix
    error_east_m: float
    error_north_m: float


class _LocalGeodetic:
    """pymap3d's enu2geodetic about one datum, as a quadratic in (e, n, u).

    The coefficients are fitted to pymap3d itself on a +-200 m stencil; within a few hundred
    metres the difference is far below a millimetre, and a fix costs 1 us instead of 100 us.
    """

    _TERMS = 10

    def __init__(self, datum: Datum) -> None:
        v = np.array([-200.0, -100.0, 0.0, 100.0, 200.0])
        e, n, u = (a.ravel() for a in np.meshgrid(v, v, v * 0.25, indexing="ij"))
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, datum.lat_deg, datum.lon_deg,
                                             datum.alt_m)
        a = self._basis(e, n, u)
        self.origin = (datum.lat_deg, datum.lon_deg, datum.alt_m)
        self.coef = [np.linalg.lstsq(a, np.asarray(q) - o, rcond=None)[0].tolist()
                     for q, o in zip((lat, lon, alt), self.origin, strict=True)]

    @staticmethod
    def _basis(e: Any, n: Any, u: Any) -> FloatArray:
        return np.stack([np.ones_like(e), e, n, u, e * e, n * n, u * u, e * n, e * u, n * u],
                        axis=-1)

    def convert(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        b = (1.0, e, n, u, e * e, n * n, u * u, e * n, e * u, n * u)
        out = []
        for c, o in zip(self.coef, self.origin, strict=True):
            acc = 0.0
            for ci, bi in zip(c, b, strict=True):
                acc += ci * bi
            out.append(o + acc)
        return out[0], out[1], out[2]


_GEODETIC: dict[Datum, _LocalGeodetic] = {}


def _local_geodetic(datum: Datum) -> _LocalGeodetic:
    conv = _GEODETIC.get(datum)
    if conv is None:
        conv = _GEODETIC[datum] = _LocalGeodetic(datum)
    return conv


class GnssErrorModel:
    """Correlated position error: per-axis Gauss-Markov with the stationary RMS of `sigma_m`."""

    def __init__(self, params: GnssParams | None = None) -> None:
        self.params = params or GnssParams()
        self._err: FloatArray | None = None

    @property
    def axis_sigma(self) -> FloatArray:
        s = self.params.sigma_m / math.sqrt(2.0)
        return np.array([s, s, s * self.params.vertical_factor])

    def advance(self, dt: float, rng: np.random.Generator) -> FloatArray:
        """Error (east, north, up) metres after `dt` more seconds (correlated part + jitter)."""
        sig = self.axis_sigma
        if self._err is None:
            self._err = rng.normal(0.0, 1.0, 3) * sig
        else:
            phi = math.exp(-dt / self.params.tau_s)
            self._err = phi * self._err + math.sqrt(1.0 - phi * phi) * sig * rng.normal(0.0, 1.0, 3)
        return self._err + rng.normal(0.0, 1.0, 3) * self.params.white_m

    def fix(self, state: JackalState, t: float, dt: float, datum: Datum,
            rng: np.random.Generator) -> GnssFix:
        """The receiver's report at time `t`, `dt` seconds after the previous one."""
        e = self.advance(dt, rng)
        east = state.x + float(e[0])
        north = state.y + float(e[1])
        up = state.z + float(e[2])
        lat, lon, alt = _local_geodetic(datum).convert(east, north, up)
        speed = abs(state.v) + float(rng.normal(0.0, self.params.speed_noise_mps))
        heading = state.yaw if state.v >= 0 else state.yaw + math.pi
        course = math.degrees(heading) % 360.0
        return GnssFix(t=t, lat_deg=float(lat), lon_deg=float(lon), alt_m=float(alt),
                       east_m=east, north_m=north, speed_mps=max(0.0, speed),
                       course_deg=course, hdop=self.params.hdop,
                       satellites=self.params.satellites, quality=1,
                       error_east_m=float(e[0]), error_north_m=float(e[1]))


# ---- IMU ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ImuParams:
    heading_noise_deg: float = 0.2
    heading_bias_deg: float = 0.5  # mean of the filter's heading bias
    heading_bias_sigma_deg: float = 0.5  # its spread from unit to unit (drawn once)
    attitude_noise_deg: float = 0.1
    gyro_noise_radps: float = 0.003
    gyro_bias_sigma_radps: float = 0.002
    accel_noise_mps2: float = 0.03
    mag_north_gauss: float = 0.24  # horizontal field (Irvine, CA)
    mag_down_gauss: float = 0.39


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Body frame FRD (x forward, y right, z down), as the 3DM-GX5 reports it."""

    t: float
    accel_mps2: tuple[float, float, float]  # specific force (at rest, level: (0, 0, -g))
    gyro_radps: tuple[float, float, float]
    mag_gauss: tuple[float, float, float]
    roll: float  # rad, right side down positive
    pitch: float  # rad, nose up positive
    yaw: float  # rad, NED yaw = compass heading - heading_offset, wrapped to (-pi, pi]

    def quaternion(self) -> tuple[float, float, float, float]:
        """(w, x, y, z) of the NED-from-body rotation (ZYX Euler)."""
        return quaternion_of(self.roll, self.pitch, self.yaw)


def quaternion_of(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the NED-from-body rotation of ZYX Euler angles (also a numba kernel's
    source: the IMU emulator's)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def wrap_pi(a: float) -> float:
    """Wrap to (-pi, pi]."""
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if w == -math.pi else w


# the model's constants for the kernel, in this order (ImuModel.constants)
_ACC_NOISE, _GYRO_NOISE, _ATT_NOISE, _HEAD_NOISE, _HEAD_OFFSET, _MAG_N, _MAG_D = range(7)


_wrap_pi = numba.njit(cache=True)(wrap_pi)


def _imu_sample_py(
    z: float, pitch: float, roll: float, accel: float, v: float, omega: float, roll_rate: float,
    pitch_rate: float, yaw: float, t: float, prev: Any, bias: Any, c: Any, n: Any, at: int,
) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float]:
    """One IMU sample from the robot's state and nine standard normals ``n[at:at + 9]``.

    ``prev`` is the model's memory of the last sample, updated here: [has one, t, z, vz];
    ``bias``: [heading bias rad, gyro bias x, y, z]; ``c``: the constants (ImuModel.constants).
    The source of the numba kernel ``imu_sample`` (ImuModel.sample, the IMU emulator)."""
    # vertical acceleration from the ground height history (bumps of the relief)
    az = 0.0
    if prev[0] != 0.0 and t > prev[1]:
        dtp = t - prev[1]
        vz = (z - prev[2]) / dtp
        az = max(-4 * G, min(4 * G, (vz - prev[3]) / dtp))
        prev[3] = vz
    else:
        prev[3] = 0.0
    prev[0], prev[1], prev[2] = 1.0, t, z
    th, ph = pitch, roll
    a_fwd = max(-4 * G, min(4 * G, accel))  # a bump into a trunk: clipped
    a_lat = v * omega  # to the right when turning clockwise
    an, gn = c[_ACC_NOISE], c[_GYRO_NOISE]
    fx = a_fwd + G * math.sin(th) + an * n[at]
    fy = a_lat - G * math.cos(th) * math.sin(ph) + an * n[at + 1]
    fz = -(G + az) * math.cos(th) * math.cos(ph) + an * n[at + 2]
    gx = roll_rate + bias[1] + gn * n[at + 3]
    gy = pitch_rate + bias[2] + gn * n[at + 4]
    gz = omega + bias[3] + gn * n[at + 5]
    att = c[_ATT_NOISE]
    s_roll = ph + att * n[at + 6]
    s_pitch = th + att * n[at + 7]
    s_yaw = _wrap_pi(yaw - c[_HEAD_OFFSET] + bias[0] + c[_HEAD_NOISE] * n[at + 8])
    # magnetometer: the field in the IMU's yaw frame, rotated into the body
    mx_n, mz_n = c[_MAG_N], c[_MAG_D]
    cyy, syy = math.cos(s_yaw), math.sin(s_yaw)
    # level body frame: north component rotated by -yaw
    bx, by, bz = mx_n * cyy, -mx_n * syy, mz_n
    ct, st, cp_, sp_ = math.cos(s_pitch), math.sin(s_pitch), math.cos(s_roll), math.sin(s_roll)
    mx = ct * bx - st * bz
    my = sp_ * st * bx + cp_ * by + sp_ * ct * bz
    mz = cp_ * st * bx - sp_ * by + cp_ * ct * bz
    return fx, fy, fz, gx, gy, gz, mx, my, mz, s_roll, s_pitch, s_yaw


imu_sample = numba.njit(cache=True)(_imu_sample_py)


class ImuModel:
    """Heading with a bias and noise; accel and gyro consistent with the motion and the relief.

    The yaw is reported in the IMU's own frame, `heading_offset_deg` behind the true compass
    heading, so that the navigator's `yaw + heading_offset_deg` is the true heading (SPEC 8).
    The arithmetic is the numba kernel ``imu_sample``; the noise is nine standard normals from
    ``rng`` per sample, after the unit's biases (drawn once: one normal for the heading, then
    three for the gyro).
    """

    def __init__(self, params: ImuParams | None = None, heading_offset_deg: float = 0.0) -> None:
        self.params = params or ImuParams()
        self.heading_offset = math.radians(heading_offset_deg)
        p = self.params
        self.constants = np.array([
            p.accel_noise_mps2, p.gyro_noise_radps, math.radians(p.attitude_noise_deg),
            math.radians(p.heading_noise_deg), self.heading_offset, p.mag_north_gauss,
            p.mag_down_gauss])
        self.bias: NDArray[np.float64] | None = None  # heading, gyro x, y, z: see draw_bias
        self.prev = np.zeros(4)  # the last sample: has one, t, z, vertical speed

    def draw_bias(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """The unit's heading and gyro biases, drawn from ``rng`` the first time."""
        if self.bias is None:
            p = self.params
            hb = math.radians(p.heading_bias_deg + p.heading_bias_sigma_deg * rng.normal())
            self.bias = np.array([hb, *rng.normal(0.0, p.gyro_bias_sigma_radps, 3).tolist()])
        return self.bias

    def sample(self, state: JackalState, t: float, rng: np.random.Generator) -> ImuSample:
        bias = self.draw_bias(rng)
        n = rng.normal(0.0, 1.0, 9)
        v = imu_sample(state.z, state.pitch, state.roll, state.accel, state.v, state.omega,
                        state.roll_rate, state.pitch_rate, state.yaw, t, self.prev, bias,
                        self.constants, n, 0)
        return ImuSample(t=t, accel_mps2=(v[0], v[1], v[2]), gyro_radps=(v[3], v[4], v[5]),
                         mag_gauss=(v[6], v[7], v[8]), roll=v[9], pitch=v[10], yaw=v[11])
