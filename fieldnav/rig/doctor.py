"""Pre-flight check: every device of a site answers and streams at its expected rate."""

from __future__ import annotations

import math
import threading
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fieldnav.clock import Clock
from fieldnav.core.errors import FieldnavError
from fieldnav.rig.robot import DEVICE_NAMES, DevicesConfig, Record, Robot

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"


@dataclass
class DeviceReport:
    name: str
    verdict: str = FAIL
    rate_hz: float = 0.0
    expected_hz: float = 0.0
    messages: int = 0
    errors: int = 0
    details: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "rate_hz": self.rate_hz, "expected_hz": self.expected_hz,
                "messages": self.messages, "errors": self.errors, "details": self.details}


class _Collector:
    """Counts the messages each device delivers and keeps the last of each kind."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.times: dict[str, list[float]] = defaultdict(list)
        self.last: dict[tuple[str, str], Any] = {}

    def __call__(self, rec: Record) -> None:
        kind = getattr(rec.message, "kind", "")
        with self.lock:
            imu_epoch = kind == "mip" and getattr(rec.message, "descriptor_set", 0) == 0x80
            if kind in ("fix", "scan", "motor_status") or imu_epoch:  # one per device epoch
                self.times[rec.device].append(rec.t)
            self.last[(rec.device, kind)] = rec.message


def _rate(times: list[float], window: float) -> float:
    if len(times) < 2:
        return len(times) / window if window > 0 else 0.0
    span = times[-1] - times[0]
    return (len(times) - 1) / span if span > 0 else 0.0


def check_devices(
    devices: DevicesConfig,
    datum: tuple[float, float],
    heading_offset_deg: float,
    clock: Clock,
    seconds: float = 3.0,
    attach: Callable[[Any], None] | None = None,
) -> dict[str, DeviceReport]:
    """Open each device on its own (one dead device does not hide the others), watch them for
    ``seconds`` on ``clock``, and judge each one."""
    collector = _Collector()
    robot = Robot(devices, datum, heading_offset_deg, clock, collector, attach)
    reports = {n: DeviceReport(n) for n in DEVICE_NAMES}
    expected = {"gnss": devices.gnss.expected_hz, "imu": devices.imu.expected_hz,
                "lidar": devices.lidar.expected_hz, "motors": devices.motors.expected_hz}
    try:
        for name in DEVICE_NAMES:
            reports[name].expected_hz = expected[name]
            try:
                robot.start_device(name)
            except FieldnavError as exc:
                reports[name].details.append(str(exc))
        started = clock.now()
        clock.sleep(seconds)
        window = clock.now() - started
        health = robot.health()
        heading = robot.state().heading
    finally:
        robot.close()
    for name, rep in reports.items():
        if rep.details:  # failed to open
            continue
        with collector.lock:  # only the watched window: not what came during the start-ups
            times = [t for t in collector.times.get(name, []) if t >= started]
        rep.messages = len(times)
        rep.rate_hz = _rate(times, window)
        h = health.get(name)
        rep.errors = h.errors if h is not None else 0
        ok_rate = rep.rate_hz >= 0.8 * rep.expected_hz
        rep.details.append(f"{rep.messages} messages in {window:.1f} s")
        if not ok_rate:
            rep.details.append(f"rate {rep.rate_hz:.1f} Hz is below 80% of {rep.expected_hz:g} Hz")
        specific_ok = _specific(name, collector, rep, heading)
        rep.verdict = PASS if ok_rate and specific_ok else FAIL
        if rep.verdict == PASS and rep.errors:
            rep.verdict = WARN
            rep.details.append(f"{rep.errors} dropped frames")
    return reports


def _specific(name: str, c: _Collector, rep: DeviceReport, heading: Any) -> bool:
    if name == "gnss":
        fix = c.last.get(("gnss", "fix"))
        if fix is None:
            rep.details.append("no position fix")
            return False
        rep.details.append(f"fix quality {fix.quality}, {fix.sats} satellites, HDOP {fix.hdop}")
        if not fix.has_position:
            rep.details.append("the receiver reports no position (quality 0 or RMC 'V')")
            return False
        return True
    if name == "imu":
        if heading is None:
            rep.details.append("no heading (neither filter nor AHRS Euler angles)")
            return False
        rep.details.append(f"heading {math.degrees(heading.heading):.1f} deg")
        return True
    if name == "lidar":
        scan = c.last.get(("lidar", "scan"))
        if scan is None:
            rep.details.append("no scan")
            return False
        beams = len(scan.ranges_m)
        rep.details.append(f"{beams} beams, {scan.frequency_hz:g} Hz configured")
        return beams > 0
    status = c.last.get(("motors", "motor_status"))
    if status is None:
        rep.details.append("no motor status")
        return False
    rep.details.append(f"current L {status.left_current_a:.2f} A, R {status.right_current_a:.2f} A")
    return True
