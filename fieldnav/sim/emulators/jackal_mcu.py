"""A stock Jackal's MCU on a pseudo-terminal: the rosserial *client* side, driven by the physics.

It behaves as ``rosserial_client``'s ``node_handle.h`` does on the MCU: silent and unconfigured
at power-on; a topic request (topic 0, empty) makes it send a time request and one
``TopicInfo`` per publisher (on topic 0) and subscriber (on topic 1), and become configured;
configured, it publishes ``feedback`` at 50 Hz from the world snapshot (currents, wheel speeds,
integrated travel), ``status`` at 1 Hz, ``imu/data_raw`` and ``navsat/nmea_sentence`` at their
rates, asks for the time every 2.5 s and drops its configuration after 11 s without an answer
or on a TX stop (topic 11). Ids follow the client's numbering: subscribers from 100, publishers
from 100 + MAX_SUBSCRIBERS (25).

``cmd_drive`` sets the wheel targets (mode 0 rad/s, 1 PWM fraction of ``max_wheel_rad_s``,
-1 none); with no command for ``command_timeout_s`` the targets drop to zero (as
``MotorsEmulator`` does: a dead host must not leave the robot driving). Faults: :meth:`reset`
(reboot: drops sync mid-frame if asked, forgets its configuration, stops the wheels, waits for
a topic request), :meth:`garbage`, :meth:`silence`.
"""

from __future__ import annotations

import datetime as dt
import math
import threading

import numpy as np

from fieldnav.devices.base import CodecError
from fieldnav.devices.gnss.nmea import encode_gga, encode_rmc
from fieldnav.devices.jackal_mcu import ros1
from fieldnav.devices.jackal_mcu.rosserial import (
    FIRST_USER_ID,
    ID_PUBLISHER,
    ID_SUBSCRIBER,
    ID_TIME,
    ID_TX_STOP,
    RosserialDecoder,
    encode_frame,
)
from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import SerialEmulator, WorldSnapshot
from fieldnav.sim.sensors import Datum, GnssErrorModel, GnssParams, ImuModel, ImuParams

MAX_SUBSCRIBERS = 25  # node_handle.h default: publishers are numbered after them
SYNC_REQUEST_S = 2.5  # node_handle.h: SYNC_SECONDS * 500 ms
SYNC_LOST_S = 11.0  # node_handle.h: SYNC_SECONDS * 2200 ms
START_UTC = dt.datetime(2026, 6, 1, 16, 0, 0, tzinfo=dt.UTC)  # as the GNSS emulator's t = 0

PUBLISHES = (("feedback", ros1.Feedback), ("status", ros1.Status),
             ("imu/data_raw", ros1.Imu), ("navsat/nmea_sentence", ros1.Sentence))
SUBSCRIBES = (("cmd_drive", ros1.Drive), ("wifi_connected", ros1.Bool))


class JackalMcuEmulator(SerialEmulator):
    def __init__(self, clock: SimClock, world: WorldSnapshot, rng: np.random.Generator, *,
                 datum: Datum | None = None, gnss_params: GnssParams | None = None,
                 imu_params: ImuParams | None = None, feedback_hz: float = 50.0,
                 status_hz: float = 1.0, imu_hz: float = 50.0, nmea_hz: float = 10.0,
                 max_wheel_rad_s: float = 20.4, command_timeout_s: float = 0.5,
                 tick_s: float = 0.01, md5_overrides: dict[str, str] | None = None,
                 record: bool = False, in_process: bool = False) -> None:
        super().__init__(clock, "jackal_mcu", record, in_process)
        self.world = world
        self.rng = rng
        self.datum = datum
        self.gnss_model = GnssErrorModel(gnss_params) if datum is not None else None
        self.imu_model = ImuModel(imu_params)
        self.rates = {"feedback": feedback_hz, "status": status_hz, "imu/data_raw": imu_hz,
                      "navsat/nmea_sentence": nmea_hz if datum is not None else 0.0}
        self.max_wheel_rad_s = max_wheel_rad_s
        self.command_timeout_s = command_timeout_s
        self.tick_s = tick_s
        self.md5_overrides = dict(md5_overrides or {})
        self.sub_ids = {name: FIRST_USER_ID + i for i, (name, _) in enumerate(SUBSCRIBES)}
        self.pub_ids = {name: FIRST_USER_ID + MAX_SUBSCRIBERS + i
                        for i, (name, _) in enumerate(PUBLISHES)}
        self._lock = threading.Lock()
        self._travel = [0.0, 0.0]  # wheel rad, since power-on
        self.silent_until = -math.inf
        self.estop = False  # the external stop is engaged: no drive, status says so
        self.driver_fault = (False, False)  # left, right: as the bridges report it
        self.boots = 0
        self.negotiations = 0
        self.time_requests = 0
        self.time_replies: list[ros1.Time] = []
        self.drives: list[ros1.Drive] = []  # every cmd_drive received, in order
        self.watchdog_stops = 0
        self.published: dict[str, int] = {name: 0 for name, _ in PUBLISHES}
        self._power_on(0.0)

    # -- state ----------------------------------------------------------------------------------
    def _power_on(self, t: float) -> None:
        with self._lock:
            self.boot_t = t
            self.configured = False
            self.connected_at: float | None = None
            self.decoder = RosserialDecoder()
            self._target = (0.0, 0.0)
            self._command_at: float | None = None
            self._last_sync_rx = t
            self._last_sync_tx = t
            self._next: dict[str, float] = {}
            self._seq = 0
            self._last_fix_t: float | None = None
        self.boots += 1

    @property
    def mcu_t(self) -> float:
        """Seconds since the MCU last powered on."""
        return self.clock.now() - self.boot_t

    # -- host -> MCU ----------------------------------------------------------------------------
    def on_host_bytes(self, t: float, data: bytes) -> None:
        out = b""
        for f in self.decoder.feed(data):
            if f.topic_id == ID_PUBLISHER and not f.body:
                out += self._negotiate(t)
            elif f.topic_id == ID_TIME:
                try:
                    self.time_replies.append(ros1.Time.decode(f.body))
                except CodecError:
                    continue
                self._last_sync_rx = t
            elif f.topic_id == ID_TX_STOP:
                self.configured = False
            elif f.topic_id == self.sub_ids["cmd_drive"] and self.configured:
                try:
                    drive = ros1.Drive.decode(f.body)
                except CodecError:
                    continue
                self._drive(t, drive)
        if t >= self.silent_until:  # a silent MCU's transmit line is dead
            self.send(out)

    def _negotiate(self, t: float) -> bytes:
        """What ``negotiateTopics()`` answers, after its time request."""
        out = self._time_request(t)
        for name, cls in PUBLISHES:
            info = ros1.TopicInfo(self.pub_ids[name], name, cls.TYPE,
                                  self.md5_overrides.get(name, cls.MD5), 512)
            out += encode_frame(ID_PUBLISHER, info.encode())
        for name, sub in SUBSCRIBES:
            info = ros1.TopicInfo(self.sub_ids[name], name, sub.TYPE,
                                  self.md5_overrides.get(name, sub.MD5), 512)
            out += encode_frame(ID_SUBSCRIBER, info.encode())
        self.configured = True
        self.connected_at = t
        self._last_sync_rx = t
        self._next = {}
        self.negotiations += 1
        return out

    def _time_request(self, t: float) -> bytes:
        self.time_requests += 1
        self._last_sync_tx = t
        return encode_frame(ID_TIME, ros1.Time().encode())

    def _drive(self, t: float, d: ros1.Drive) -> None:
        self.drives.append(d)
        if d.mode == ros1.MODE_VELOCITY:
            target = (d.left, d.right)
        elif d.mode == ros1.MODE_PWM:
            clip = [max(-1.0, min(1.0, x)) * self.max_wheel_rad_s for x in (d.left, d.right)]
            target = (clip[0], clip[1])
        else:  # none, or torque (not modelled): no drive
            target = (0.0, 0.0)
        with self._lock:
            self._target = (target[0] if math.isfinite(target[0]) else 0.0,
                            target[1] if math.isfinite(target[1]) else 0.0)
            self._command_at = t

    # -- MCU -> host ----------------------------------------------------------------------------
    def _due(self, name: str, t: float) -> bool:
        rate = self.rates[name]
        if rate <= 0:
            return False
        nxt = self._next.get(name)
        if nxt is None or t >= nxt - 1e-9:
            period = 1.0 / rate
            self._next[name] = (math.floor(t / period + 1e-9) + 1) * period
            return True
        return False

    def _header(self, t: float, frame_id: str) -> ros1.Header:
        self._seq += 1
        return ros1.Header.at(t, self._seq, frame_id)

    def step(self, t: float, world: WorldSnapshot | None = None) -> None:
        """Publish whatever is due at ``t`` (one write per call)."""
        if world is not None:
            self.world = world
        if not self.configured:
            return
        if t - self._last_sync_rx > SYNC_LOST_S:
            self.configured = False  # no time answer for too long: wait for a topic request
            return
        if t < self.silent_until:
            return
        out = b""
        if t - self._last_sync_tx >= SYNC_REQUEST_S:
            out += self._time_request(t)
        for name, _cls in PUBLISHES:
            if self._due(name, t):
                for body in self._messages(name, t):
                    out += encode_frame(self.pub_ids[name], body)
                    self.published[name] += 1
        self.send(out)

    def _messages(self, name: str, t: float) -> list[bytes]:
        if name == "navsat/nmea_sentence":
            return self._nmea(t)
        body = self._message(name, t)
        return [] if body is None else [body]

    def _message(self, name: str, t: float) -> bytes | None:
        w = self.world
        s = w.state
        if name == "feedback":
            def side(current: float, speed: float, travel: float,
                     fault: bool) -> ros1.DriveFeedback:
                duty = max(-1.0, min(1.0, speed / self.max_wheel_rad_s))
                return ros1.DriveFeedback(current, duty, 30.0, 30.0, speed, travel, fault)
            actual = ros1.MODE_NONE if self.estop else ros1.MODE_VELOCITY
            return ros1.Feedback(
                self._header(t, ""),
                side(w.currents.left, s.wheel_left, self._travel[0], self.driver_fault[0]),
                side(w.currents.right, s.wheel_right, self._travel[1], self.driver_fault[1]),
                35.0, 40.0, ros1.MODE_VELOCITY, actual).encode()
        if name == "status":
            up = ros1.split_time(t - self.boot_t)
            conn = ros1.split_time(t - (self.connected_at if self.connected_at is not None
                                        else t))
            drive_i = abs(w.currents.left) + abs(w.currents.right)
            return ros1.Status(
                self._header(t, ""), "fieldnav-sim", up, conn, not self.estop, True, self.estop,
                27.5, 12.0,
                5.0, drive_i, 0.0, 1.5, drive_i + 1.5, drive_i + 2.0, 0.0).encode()
        if name == "imu/data_raw":
            smp = self.imu_model.sample(s, t, self.rng)
            ax, ay, az = smp.accel_mps2
            gx, gy, gz = smp.gyro_radps
            # the 3DM-GX5 model's body frame is FRD; ROS (REP 103) wants FLU
            return ros1.Imu(self._header(t, "imu_link"), (0.0, 0.0, 0.0, 1.0),
                            (-1.0,) + (0.0,) * 8, (gx, -gy, -gz), (0.0,) * 9, (ax, -ay, -az),
                            (0.0,) * 9).encode()
        return None

    def _nmea(self, t: float) -> list[bytes]:
        """One GGA + RMC epoch: two Sentence bodies (without CR LF, as a relay passes lines)."""
        if self.gnss_model is None or self.datum is None:
            return []
        last = self._last_fix_t
        fix = self.gnss_model.fix(self.world.state, t, 0.1 if last is None else t - last,
                                  self.datum, self.rng)
        self._last_fix_t = t
        when = START_UTC + dt.timedelta(seconds=round(t, 6))
        utc_s = when.hour * 3600 + when.minute * 60 + when.second + when.microsecond / 1e6
        gga = encode_gga(utc_s=utc_s, lat=fix.lat_deg, lon=fix.lon_deg, alt=fix.alt_m,
                         quality=fix.quality, sats=fix.satellites, hdop=fix.hdop)
        rmc = encode_rmc(utc_s=utc_s, valid=True, lat=fix.lat_deg, lon=fix.lon_deg,
                         speed_m_s=fix.speed_mps, course_deg=fix.course_deg,
                         date=when.date().isoformat())
        return [ros1.Sentence(self._header(t, "gps"), line.decode("ascii").rstrip("\r\n")).encode()
                for line in (gga, rmc)]

    # -- the runtime's side ---------------------------------------------------------------------
    def wheel_targets(self, t: float) -> tuple[float, float]:
        """Set-points for the next physics step; zero once commands stopped coming (or with
        the external stop engaged)."""
        if self.estop:
            return 0.0, 0.0
        with self._lock:
            at = self._command_at
            if at is not None and t - at > self.command_timeout_s + 1e-9:
                if self._target != (0.0, 0.0):
                    self.watchdog_stops += 1
                self._target = (0.0, 0.0)
                self._command_at = None
            return self._target

    def clear(self) -> None:
        """Forget the set-points (the robot was moved by hand)."""
        with self._lock:
            self._target = (0.0, 0.0)
            self._command_at = None

    def advance(self, dt: float) -> None:
        """Integrate the wheels' travel (after a physics step)."""
        s = self.world.state
        with self._lock:
            self._travel[0] += s.wheel_left * dt
            self._travel[1] += s.wheel_right * dt

    # -- faults ---------------------------------------------------------------------------------
    def reset(self, t: float, *, cut_frame: bool = True) -> None:
        """The MCU reboots: optionally cut off mid-frame, then unconfigured and silent."""
        if cut_frame and self.configured:
            frame = encode_frame(self.pub_ids["feedback"], self._message("feedback", t) or b"")
            self.send(frame[: len(frame) // 2])
        self._power_on(t)
        with self._lock:
            self._travel = [0.0, 0.0]

    def garbage(self, n: int) -> bytes:
        """Send ``n`` random bytes (line noise); returns them."""
        data = self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        self.send(data)
        return data

    def silence(self, t: float, seconds: float) -> None:
        """Publish nothing for ``seconds`` (a stalled MCU that still takes commands)."""
        self.silent_until = t + seconds
