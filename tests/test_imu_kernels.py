"""The IMU's numba kernels against their Python source, and their byte packing against struct."""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.devices.imu.mip import FIELDS, SET_FILTER, SET_IMU, MipData, MipDecoder
from fieldnav.sim.emulators.imu import (
    _T_FIELDS,
    MAX_PACKET,
    NO_TICK,
    _put_f32,
    _put_f64,
    _stream,
    _stream_py,
)
from fieldnav.sim.sensors import ImuModel, ImuParams, _imu_sample_py, imu_sample

_finite = st.floats(-50.0, 50.0, allow_nan=False)
_state = st.tuples(*([_finite] * 9))
_normals = st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=9, max_size=9)
# the descriptors each set may stream (mip.FIELDS), shared ones included
_ALLOWED = {dset: sorted({d for (s, d) in FIELDS if s in (dset, -1)})
            for dset in (SET_IMU, SET_FILTER)}


def _same(a: object, b: object) -> bool:
    """Bit for bit (NaN included); numpy and Python floats alike."""
    return repr(_plain(a)) == repr(_plain(b))


def _plain(v: object) -> object:
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return float(v) if isinstance(v, (float, np.floating)) else v


@settings(max_examples=300, deadline=None)
@given(_state, st.floats(0.0, 1e5, allow_nan=False), st.booleans(),
       st.tuples(_finite, _finite, _finite), _normals,
       st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4))
def test_the_sample_kernel_is_its_python_source(
        state: tuple[float, ...], t: float, has_prev: bool, prev_vals: tuple[float, ...],
        normals: list[float], bias: list[float]) -> None:
    """Any state, with and without a previous sample (before or after ``t``): the compiled
    sample and the model's memory afterwards are the Python source's, float for float."""
    c = ImuModel(ImuParams(heading_noise_deg=0.7), heading_offset_deg=11.6).constants
    prev = np.array([float(has_prev), t + prev_vals[0] * 1e-3, *prev_vals[1:]])
    n, b = np.array(normals), np.array(bias)
    p_kernel, p_python = prev.copy(), prev.copy()
    got = imu_sample(*state, t, p_kernel, b, c, n, 0)
    want = _imu_sample_py(*state, t, p_python, b, c, n, 0)
    assert _same(got, want)
    assert _same(p_kernel.tolist(), p_python.tolist())


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.floats(-3.4e38, 3.4e38, allow_nan=False),
                 st.sampled_from([0.0, -0.0, math.inf, -math.inf, 1e-45, 1.4e-45, 3e-39,
                                  1.0000000596046448, 16777217.0])))
def test_floats_are_packed_as_struct_packs_them(x: float) -> None:
    """Big-endian singles rounded to nearest (ties, subnormals, infinities) and doubles."""
    out, scratch = np.zeros(16, dtype=np.uint8), np.zeros(1)
    assert _put_f32(out, 3, x, scratch) == 7
    assert out[3:7].tobytes() == struct.pack(">f", x)
    assert _put_f64(out, 0, x, scratch) == 8
    assert out[:8].tobytes() == struct.pack(">d", x)


_format = st.lists(st.tuples(st.integers(0, 20), st.sampled_from([1, 2, 4, 5, 10, 20, 50])),
                   min_size=1, max_size=6)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([SET_IMU, SET_FILTER]), _format), min_size=1,
                max_size=2, unique_by=lambda r: r[0]),
       st.lists(st.floats(0.0, 0.2, allow_nan=False), min_size=1, max_size=12),
       st.booleans(), _state)
def test_the_stream_kernel_is_its_python_source(
        sets: list[tuple[int, list[tuple[int, int]]]], steps: list[float], valid: bool,
        state: tuple[float, ...]) -> None:
    """Any streamed sets and decimations (the emulator's table), ticks of any length and jumps
    in time: the compiled schedule writes the Python source's packets, counts the same, and
    leaves the same last ticks and sample memory."""
    rows = []
    for dset, fmt in sets:
        allowed = _ALLOWED[dset]
        fields = [(allowed[i % len(allowed)], dec) for i, dec in fmt]
        base = 1000 if dset == SET_IMU else 500
        decs = {dec for _, dec in fields}
        rows.append([dset, base, round(0.01 * base), math.gcd(*decs), len(fields),
                     int(len(decs) == 1), *(v for pair in fields for v in pair)])
    width = _T_FIELDS + 2 * max(r[4] for r in rows)
    table = np.zeros((len(rows), width), dtype=np.int64)
    for i, r in enumerate(rows):
        table[i, :len(r)] = r
    out_size = sum(r[2] // r[3] + 1 for r in rows) * MAX_PACKET * 40 + 1
    c = ImuModel().constants
    bias = np.array([0.01, 0.002, -0.001, 0.003])
    noise = np.random.default_rng(len(steps)).standard_normal(9 * 64)
    runs = []
    for fn in (_stream, _stream_py):
        last, prev = np.full(256, NO_TICK, dtype=np.int64), np.zeros(4)
        t, at, got = 0.0, 0, []
        for dt in steps:
            t = round(t + dt, 9)
            out, scratch = np.zeros(out_size, dtype=np.uint8), np.zeros(1)
            n, packets, sampled = fn(table, last, t, *state, prev, bias, c, noise, at, valid,
                                     out, scratch)
            got.append((out[:n].tobytes(), packets, sampled))
            at += 9 if sampled else 0
        runs.append((got, last.tolist(), prev.tolist()))
    assert _same(runs[0], runs[1])


def test_the_stream_kernel_streams_at_the_configured_rates() -> None:
    """One simulated second of 10 ms ticks: accel at 1000/10 Hz with gyro at 1000/20 Hz in the
    same packets when both are due, the filter's Euler angles at 500/5 Hz; every packet decodes,
    each base tick once, and one sample (nine normals) a tick."""
    table = np.array([[SET_IMU, 1000, 10, 10, 2, 0, 0x04, 10, 0x05, 20],
                      [SET_FILTER, 500, 5, 5, 1, 1, 0x05, 5, 0, 0]], dtype=np.int64)
    last, prev, scratch = np.full(256, NO_TICK, dtype=np.int64), np.zeros(4), np.zeros(1)
    noise = np.zeros(9 * 200)
    out = np.zeros(4 * MAX_PACKET, dtype=np.uint8)
    data, at = b"", 0
    for k in range(1, 101):
        n, packets, sampled = _stream(table, last, k / 100, *([0.0] * 9), prev, np.zeros(4),
                                      ImuModel().constants, noise, at, True, out, scratch)
        assert packets == 2 and sampled
        at += 9
        data += out[:n].tobytes()
    msgs = MipDecoder().feed(data)
    imu = [m for m in msgs if isinstance(m, MipData) and m.descriptor_set == SET_IMU]
    filt = [m for m in msgs if isinstance(m, MipData) and m.descriptor_set == SET_FILTER]
    assert len(imu) == len(filt) == 100 and not any(m.unknown for m in msgs)
    assert [len(m.fields) for m in imu] == [1, 2] * 50  # gyro on every other accel tick
