"""MicroStrain 3DM-GX5 emulator: MIP commands with ACK/NACK, 0x80 and 0x82 data streams.

It powers up idle with empty message formats (so nothing streams until the host has configured
it and sent *resume*), answers every command in the command's descriptor set with an ACK/NACK
field (0 ok, 1 unknown command, 3 invalid parameter), and streams only enabled streams with the
configured fields, each at base rate / decimation (IMU base 1000 Hz, filter base 500 Hz).
Fields due at the same base tick share one packet, in the configured order.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from fieldnav.core.config import Section
from fieldnav.devices.imu.driver import ImuConfig
from fieldnav.devices.imu.mip import (
    SET_3DM,
    SET_BASE,
    SET_FILTER,
    SET_IMU,
    STREAM_FILTER,
    STREAM_GNSS,
    STREAM_IMU,
    MipCommand,
    MipDecoder,
    encode_ack,
    field_spec,
)
from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import SerialEmulator, WorldSnapshot
from fieldnav.sim.emulators.kind import EmulatorContext, EmulatorKind, SimDevice
from fieldnav.sim.sensors import G, ImuModel, ImuParams, imu_sample, quaternion_of

ACK_OK, NACK_UNKNOWN, NACK_PARAM = 0, 1, 3
FORMAT_REPLY = {SET_IMU: 0x81, SET_FILTER: 0x82}
STREAM_OF_SET = {SET_IMU: STREAM_IMU, SET_FILTER: STREAM_FILTER}
GPS_WEEK = 2421  # the week of the simulated start date (June 2026)


class ImuEmulator(SerialEmulator):
    def __init__(self, clock: SimClock, rng: np.random.Generator, *,
                 heading_offset_deg: float = 0.0, params: ImuParams | None = None,
                 imu_base_hz: int = 1000, filter_base_hz: int = 500,
                 filter_valid_after_s: float = 0.5, tick_s: float = 0.01,
                 record: bool = False, in_process: bool = False) -> None:
        super().__init__(clock, "imu", record, in_process)
        self.rng = rng
        self.model = ImuModel(params, heading_offset_deg)
        self.base_hz = {SET_IMU: imu_base_hz, SET_FILTER: filter_base_hz}
        self.filter_valid_after_s = filter_valid_after_s
        self.tick_s = tick_s
        self.decoder = MipDecoder()
        self.commands: list[str] = []  # names of the commands received, in order
        self.packets = 0
        self._noise = np.zeros(NOISE_BLOCK)  # normals drawn ahead (used up: a new block)
        self._noise_at = NOISE_BLOCK
        self._scratch = np.zeros(1)  # the kernel's bit casts
        self._out = np.zeros(0, dtype=np.uint8)
        self._reset()

    def _reset(self) -> None:
        self.idle = True
        self.formats: dict[int, list[tuple[int, int]]] = {SET_IMU: [], SET_FILTER: []}
        self.enabled = {STREAM_IMU: True, STREAM_GNSS: False, STREAM_FILTER: True}
        self.resumed_at: float | None = None
        self._last_tick = np.full(256, NO_TICK, dtype=np.int64)  # by descriptor set
        self._table: NDArray[np.int64] | None = None  # what streams, worked out when it changes

    # -- commands -------------------------------------------------------------------------------
    def on_host_bytes(self, t: float, data: bytes) -> None:
        out = b""
        for msg in self.decoder.feed(data):
            if isinstance(msg, MipCommand):
                out += self._command(t, msg)
        self.send(out)

    def _command(self, t: float, cmd: MipCommand) -> bytes:
        dset, desc = cmd.descriptor_set, cmd.descriptor
        data = cmd.fields[0].data if cmd.fields else b""
        self.commands.append(cmd.name)
        extra: list[tuple[int, bytes]] = []
        code = ACK_OK
        if dset == SET_BASE and desc in (0x01, 0x03):
            pass  # ping, device info (no info block: the driver does not ask)
        elif dset == SET_BASE and desc == 0x02:
            self.idle = True
        elif dset == SET_BASE and desc == 0x06:
            if self.idle:
                self.idle = False
                self.resumed_at = t
                self._last_tick[:] = NO_TICK
        elif dset == SET_BASE and desc == 0x7E:
            self._reset()
        elif dset == SET_3DM and desc in (0x08, 0x0A):
            target = SET_IMU if desc == 0x08 else SET_FILTER
            code, reply = self._format(target, data)
            extra = reply
        elif dset == SET_3DM and desc == 0x0F:
            if len(data) < 2 or data[1] not in self.formats:
                code = NACK_PARAM
            else:
                code, extra = self._format(data[1], data[:1] + data[2:])
        elif dset == SET_3DM and desc == 0x11:
            if len(data) != 3 or data[0] not in (1, 2, 3, 4, 5) or data[1] not in self.enabled:
                code = NACK_PARAM
            elif data[0] == 1:
                self.enabled[data[1]] = bool(data[2])
                self._table = None
            elif data[0] == 2:
                extra = [(0x85, bytes((data[1], int(self.enabled[data[1]]))))]
        elif dset == SET_3DM and desc == 0x30:
            pass
        else:
            code = NACK_UNKNOWN
        return encode_ack(dset, desc, code, extra)

    def _format(self, target: int, data: bytes) -> tuple[int, list[tuple[int, bytes]]]:
        """``function | count | count x (descriptor u8, decimation u16)``."""
        if not data or data[0] not in (1, 2, 3, 4, 5):
            return NACK_PARAM, []
        function = data[0]
        if function == 2:
            fmt = self.formats[target]
            body = bytes((len(fmt),)) + b"".join(struct.pack(">BH", d, n) for d, n in fmt)
            return ACK_OK, [(FORMAT_REPLY[target], body)]
        if function != 1:
            return ACK_OK, []
        if len(data) < 2 or len(data) != 2 + 3 * data[1]:
            return NACK_PARAM, []
        entries = []
        for k in range(data[1]):
            desc, dec = struct.unpack_from(">BH", data, 2 + 3 * k)
            if field_spec(target, desc) is None or dec < 1:
                return NACK_PARAM, []
            entries.append((desc, dec))
        payload = sum(_field_size(target, desc) + 2 for desc, _ in entries)
        if payload > MAX_PAYLOAD:
            return NACK_PARAM, []
        self.formats[target] = entries
        self._table = None
        return ACK_OK, []

    # -- data -----------------------------------------------------------------------------------
    def step(self, t: float, world: WorldSnapshot) -> None:
        """This tick's data packets: one numba kernel call (``_stream_py``)."""
        if self.idle:
            return
        table = self._table if self._table is not None else self._schedule()
        bias = self.model.draw_bias(self.rng)
        if self._noise_at == NOISE_BLOCK:  # nine normals a sample, drawn ahead in one call
            self._noise = self.rng.normal(0.0, 1.0, NOISE_BLOCK)
            self._noise_at = 0
        s = world.state
        valid = self.resumed_at is not None and t - self.resumed_at >= self.filter_valid_after_s
        nbytes, packets, sampled = _stream(
            table, self._last_tick, t, s.z, s.pitch, s.roll, s.accel, s.v, s.omega, s.roll_rate,
            s.pitch_rate, s.yaw, self.model.prev, bias, self.model.constants, self._noise,
            self._noise_at, valid, self._out, self._scratch)
        if sampled:
            self._noise_at += 9
        if packets:
            self.packets += packets
            self.send(self._out[:nbytes].tobytes())

    def _schedule(self) -> NDArray[np.int64]:
        """The streaming sets (configured and enabled), in set order, as the kernel's table:
        a row per set of [set, base rate, base ticks per physics tick, tick step (the gcd of the
        decimations), field count, all due together, then (descriptor, decimation) pairs]."""
        rows = []
        for dset, stream in STREAM_OF_SET.items():
            fmt = self.formats[dset]
            if not fmt or not self.enabled[stream]:
                continue
            base = self.base_hz[dset]
            decimations = {dec for _, dec in fmt}
            rows.append([dset, base, round(self.tick_s * base), math.gcd(*decimations), len(fmt),
                         int(len(decimations) == 1), *(v for pair in fmt for v in pair)])
        width = _T_FIELDS + 2 * max((row[_T_COUNT] for row in rows), default=0)
        table = np.zeros((len(rows), width), dtype=np.int64)
        for i, row in enumerate(rows):
            table[i, :len(row)] = row
        # room for every packet a tick can hold: per set, one per tick step, and one more
        packets = sum(row[_T_PER_TICK] // row[_T_STEP] + 1 for row in rows)
        self._out = np.zeros(packets * MAX_PACKET + 1, dtype=np.uint8)
        self._table = table
        return table


def _field_size(dset: int, desc: int) -> int:
    spec = field_spec(dset, desc)
    assert spec is not None  # a format holds known fields only (ImuEmulator._format)
    return spec[0].size


NO_TICK = np.iinfo(np.int64).min  # a set that has not streamed since the resume
NOISE_BLOCK = 9 * 128  # standard normals drawn at once (a whole number of samples)
MAX_PAYLOAD = 255  # what one packet's length byte can say
MAX_PACKET = 4 + MAX_PAYLOAD + 2  # with the header and the checksum
# the stream table's columns (ImuEmulator._schedule); the fields' pairs follow
_T_SET, _T_BASE, _T_PER_TICK, _T_STEP, _T_COUNT, _T_TOGETHER, _T_FIELDS = range(7)


def _put_uint_py(out: Any, at: int, value: int, size: int) -> int:
    """``value`` big-endian in ``size`` bytes at ``out[at]``; the next offset."""
    for b in range(size):
        out[at + b] = (value >> (8 * (size - 1 - b))) & 0xFF
    return at + size


def _put_f32_py(out: Any, at: int, x: float, scratch: Any) -> int:
    """``x`` as a big-endian IEEE single (rounded to nearest, as ``struct`` packs ``>f``)."""
    f4 = scratch[:1].view(np.float32)
    f4[0] = x
    return _put_uint(out, at, int(f4.view(np.uint32)[0]), 4)


def _put_f64_py(out: Any, at: int, x: float, scratch: Any) -> int:
    scratch[0] = x
    return _put_uint(out, at, int(scratch.view(np.uint64)[0]), 8)


def _packet_py(out: Any, at: int, dset: int, due: Any, ndue: int, tk: float, base_hz: int,
               smp: Any, valid: bool, scratch: Any) -> int:
    """One MIP data packet at ``out[at]``: the fields ``due[:ndue]`` of ``dset`` at base tick
    time ``tk``, from the sample ``smp`` (the kernel sample's twelve values, see
    ``sensors._imu_sample_py``), then the Fletcher-16; the offset after it. The formats are
    ``mip.FIELDS``' (tested against ``mip.encode_packet``)."""
    p = at + 4
    for f in range(ndue):
        desc = due[f]
        head = p
        p += 2
        if desc == 0xD5:
            p = _put_uint(out, p, round(tk * 1e9), 8)
        elif desc == 0xD6:
            p = _put_uint(out, p, round(1e9 / base_hz), 8)
        elif desc == 0xD3 or desc == 0x12 or desc == 0x11:
            p = _put_f64(out, p, tk % 604800.0, scratch)
            p = _put_uint(out, p, GPS_WEEK, 2)
            p = _put_uint(out, p, 0, 2)
        elif dset == SET_IMU:
            if desc == 0x04:
                for j in range(3):
                    p = _put_f32(out, p, smp[j] / G, scratch)
            elif desc == 0x05 or desc == 0x06:
                first = 3 if desc == 0x05 else 6
                for j in range(first, first + 3):
                    p = _put_f32(out, p, smp[j], scratch)
            elif desc == 0x0A:
                for q in _quaternion(smp[9], smp[10], smp[11]):
                    p = _put_f32(out, p, q, scratch)
            else:  # 0x0C Euler
                for j in range(9, 12):
                    p = _put_f32(out, p, smp[j], scratch)
        elif desc == 0x05:
            for j in range(9, 12):
                p = _put_f32(out, p, smp[j], scratch)
            p = _put_uint(out, p, int(valid), 2)
        elif desc == 0x03:
            for q in _quaternion(smp[9], smp[10], smp[11]):
                p = _put_f32(out, p, q, scratch)
            p = _put_uint(out, p, int(valid), 2)
        else:  # 0x10 status: state (2 = running, 1 = initialising), dynamics, flags
            p = _put_uint(out, p, 2 if valid else 1, 2)
            p = _put_uint(out, p, 1, 2)
            p = _put_uint(out, p, 0, 2)
        out[head] = p - head
        out[head + 1] = desc
    out[at] = 0x75
    out[at + 1] = 0x65
    out[at + 2] = dset
    out[at + 3] = p - at - 4
    a = 0
    b = 0
    for i in range(at, p):
        a = (a + out[i]) & 0xFF
        b = (b + a) & 0xFF
    out[p] = a
    out[p + 1] = b
    return p + 2


def _stream_py(table: Any, last: Any, t: float, z: float, pitch: float, roll: float,
               accel: float, v: float, omega: float, roll_rate: float, pitch_rate: float,
               yaw: float, prev: Any, bias: Any, constants: Any, noise: Any, at: int,
               valid: bool, out: Any, scratch: Any) -> tuple[int, int, bool]:
    """The packets of one physics tick at time ``t`` into ``out``: for each streaming set, the
    base ticks since its last tick (``last``, by set) where a field is due (a multiple of its
    decimation), each packet with the fields due, in their configured order; the sample is made
    at the first packet, from ``noise[at:at + 9]``. Returns bytes written, packets, and whether
    a sample (nine normals) was used. After a jump in time (skip_to) a set carries on from now
    and does not replay the gap."""
    nbytes = 0
    packets = 0
    sampled = False
    smp = np.zeros(12)
    due = np.zeros(max(table.shape[1] - _T_FIELDS, 0) // 2 + 1, dtype=np.int64)
    for i in range(table.shape[0]):
        dset = table[i, _T_SET]
        base = table[i, _T_BASE]
        g = table[i, _T_STEP]
        count = table[i, _T_COUNT]
        k1 = round(t * base)
        k0 = k1 - table[i, _T_PER_TICK]
        if last[dset] != NO_TICK and last[dset] > k0:
            k0 = last[dset]
        last[dset] = k1
        k = (k0 // g + 1) * g
        while k <= k1:
            ndue = 0
            for f in range(count):
                if table[i, _T_TOGETHER] != 0 or k % table[i, _T_FIELDS + 2 * f + 1] == 0:
                    due[ndue] = table[i, _T_FIELDS + 2 * f]
                    ndue += 1
            if ndue:
                if not sampled:
                    sampled = True
                    values = imu_sample(z, pitch, roll, accel, v, omega, roll_rate,
                                         pitch_rate, yaw, t, prev, bias, constants, noise, at)
                    for j in range(12):
                        smp[j] = values[j]
                nbytes = _packet(out, nbytes, dset, due, ndue, k / base, base, smp, valid,
                                 scratch)
                packets += 1
            k += g
    return nbytes, packets, sampled


_put_uint = numba.njit(cache=True)(_put_uint_py)
_put_f32 = numba.njit(cache=True)(_put_f32_py)
_put_f64 = numba.njit(cache=True)(_put_f64_py)
_quaternion = numba.njit(cache=True)(quaternion_of)
_packet = numba.njit(cache=True)(_packet_py)
_stream = numba.njit(cache=True)(_stream_py)


def heading_of(yaw_rad: float, heading_offset_deg: float) -> float:
    """The compass heading (rad, [0, 2 pi)) the navigator derives from an IMU yaw."""
    return (yaw_rad + math.radians(heading_offset_deg)) % (2 * math.pi)


# -- the emulator kind ------------------------------------------------------------------------------
def _prepare(settings: dict[str, Any], site_dir: Path) -> None:
    settings["port"] = "<pty>"


def _build(ctx: EmulatorContext, settings: dict[str, Any]) -> SimDevice:
    cfg = ImuConfig.from_section(Section(settings, ctx.source, "devices.imu."))
    em = ImuEmulator(ctx.clock, ctx.rng, heading_offset_deg=ctx.heading_offset_deg,
                     imu_base_hz=cfg.imu_base_rate_hz, filter_base_hz=cfg.filter_base_rate_hz,
                     tick_s=ctx.tick_s, record=ctx.record, in_process=ctx.in_process)
    settings["port"] = em.path
    return SimDevice("imu", em, em.close, lambda: {"imu_packets": em.packets}, link=em.link,
                     serial=em)


KIND = EmulatorKind("imu", _prepare, _build)
