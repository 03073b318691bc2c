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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.config import Section
from fieldnav.devices.imu.driver import ImuConfig
from fieldnav.devices.imu.mip import (
    FIELDS,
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
    fletcher16,
)
from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import SerialEmulator, WorldSnapshot
from fieldnav.sim.emulators.kind import EmulatorContext, EmulatorKind, SimDevice
from fieldnav.sim.sensors import G, ImuModel, ImuParams, ImuSample

ACK_OK, NACK_UNKNOWN, NACK_PARAM = 0, 1, 3
SHARED = -1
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
        self._reset()

    def _reset(self) -> None:
        self.idle = True
        self.formats: dict[int, list[tuple[int, int]]] = {SET_IMU: [], SET_FILTER: []}
        self.enabled = {STREAM_IMU: True, STREAM_GNSS: False, STREAM_FILTER: True}
        self.resumed_at: float | None = None
        self._last_tick: dict[int, int] = {}
        self._streams: list[_Stream] | None = None  # what streams, worked out when it changes
        self._packers: dict[tuple[int, tuple[int, ...]], struct.Struct] = {}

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
                self._last_tick = {}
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
                self._streams = None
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
            known = (target, desc) in FIELDS or (SHARED, desc) in FIELDS
            if not known or dec < 1:
                return NACK_PARAM, []
            entries.append((desc, dec))
        self.formats[target] = entries
        self._streams = None
        return ACK_OK, []

    # -- data -----------------------------------------------------------------------------------
    def step(self, t: float, world: WorldSnapshot) -> None:
        if self.idle:
            return
        streams = self._streams if self._streams is not None else self._schedule()
        sample: ImuSample | None = None
        out: list[bytes] = []
        for st in streams:
            k1 = round(t * st.base_hz)
            # after a jump in time (skip_to) carry on from now, do not replay the gap
            k0 = max(self._last_tick.get(st.dset, k1 - st.per_tick), k1 - st.per_tick)
            self._last_tick[st.dset] = k1
            g = st.step
            for k in range((k0 // g + 1) * g, k1 + 1, g):  # only ticks where a field can be due
                due = st.every if st.every else tuple(d for d, dec in st.fields if k % dec == 0)
                if not due:
                    continue
                if sample is None:
                    sample = self.model.sample(world.state, t, self.rng)
                out.append(self._packet(st.dset, due, sample, k / st.base_hz, t))
        if out:
            self.packets += len(out)
            self.send(b"".join(out))

    def _schedule(self) -> list[_Stream]:
        """The streaming sets (configured and enabled), in set order, with their tick steps."""
        self._streams = []
        for dset, stream in STREAM_OF_SET.items():
            fmt = self.formats[dset]
            if not fmt or not self.enabled[stream]:
                continue
            base = self.base_hz[dset]
            decimations = {dec for _, dec in fmt}
            self._streams.append(_Stream(
                dset, base, round(self.tick_s * base), math.gcd(*decimations), tuple(fmt),
                tuple(d for d, _ in fmt) if len(decimations) == 1 else ()))
        return self._streams

    def _packer(self, dset: int, due: tuple[int, ...]) -> struct.Struct:
        """One struct for the whole payload, field headers included (built once per layout)."""
        key = (dset, due)
        st = self._packers.get(key)
        if st is None:
            fmt = ">"
            for desc in due:
                spec = FIELDS.get((dset, desc)) or FIELDS[(SHARED, desc)]
                fmt += "BB" + spec[0].format.lstrip("<>!=@")
            st = struct.Struct(fmt)
            self._packers[key] = st
        return st

    def _packet(self, dset: int, key: tuple[int, ...], s: ImuSample, tk: float,
                t: float) -> bytes:
        """Same bytes as ``mip.encode_packet`` with the fields' structs, built in one pack."""
        valid = self.resumed_at is not None and t - self.resumed_at >= self.filter_valid_after_s
        st = self._packer(dset, key)
        args: list[float | int] = []
        for desc in key:
            spec = FIELDS.get((dset, desc)) or FIELDS[(SHARED, desc)]
            args += (spec[0].size + 2, desc)
            if desc == 0xD5:
                args.append(round(tk * 1e9))
            elif desc == 0xD6:
                args.append(round(1e9 / self.base_hz[dset]))
            elif desc in (0xD3, 0x12, 0x11):
                args += (tk % 604800.0, GPS_WEEK, 0)
            elif dset == SET_IMU:
                if desc == 0x04:
                    ax, ay, az = s.accel_mps2
                    args += (ax / G, ay / G, az / G)
                elif desc == 0x05:
                    args += s.gyro_radps
                elif desc == 0x06:
                    args += s.mag_gauss
                elif desc == 0x0A:
                    args += s.quaternion()
                else:  # 0x0C Euler
                    args += (s.roll, s.pitch, s.yaw)
            elif desc == 0x05:
                args += (s.roll, s.pitch, s.yaw, int(valid))
            elif desc == 0x03:
                args += (*s.quaternion(), int(valid))
            else:  # 0x10 status: state (2 = running, 1 = initialising), dynamics, flags
                args += (2 if valid else 1, 1, 0)
        body = bytes((0x75, 0x65, dset, st.size)) + st.pack(*args)
        return body + fletcher16(body)


@dataclass(frozen=True, slots=True)
class _Stream:
    """One streaming descriptor set: fields are due at base ticks that are multiples of their
    decimation, so only multiples of ``step`` (their gcd) need a look; ``every``: all fields,
    when they share one decimation (as the driver configures them)."""

    dset: int
    base_hz: int
    per_tick: int  # base ticks per physics tick
    step: int
    fields: tuple[tuple[int, int], ...]  # (descriptor, decimation)
    every: tuple[int, ...]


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
