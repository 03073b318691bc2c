"""Pre-flight check: every device of a site answers and streams at its expected rate."""

from __future__ import annotations

import threading
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from fieldnav.clock import Clock
from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import CodecStats
from fieldnav.devices.registry import kind
from fieldnav.rig.robot import DEVICE_NAMES, DevicesConfig, ObserverFor, Record, Robot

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
    """Counts the messages each device delivers and keeps the last of each kind (and, for a
    Puma controller, of each item and controller: what its set-up read back)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.times: dict[str, list[float]] = defaultdict(list)
        self.last: dict[str, dict[str, Any]] = defaultdict(dict)

    def __call__(self, rec: Record) -> None:
        with self.lock:
            if kind(rec.device).is_epoch(rec.message):  # one per device epoch
                self.times[rec.device].append(rec.t)
            msg = rec.message
            self.last[rec.device][getattr(msg, "kind", "")] = msg
            item, device = getattr(msg, "item", None), getattr(msg, "device", None)
            if isinstance(item, str) and isinstance(device, int):  # a CAN controller's value
                self.last[rec.device][f"{msg.kind}.{item}.{device}"] = msg  # (its set-up)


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
    observers: ObserverFor | None = None,
) -> dict[str, DeviceReport]:
    """Open each device on its own (one dead device does not hide the others), watch them for
    ``seconds`` on ``clock``, and judge each one."""
    collector = _Collector()
    robot = Robot(devices, datum, heading_offset_deg, clock, collector, observers)
    reports = {n: DeviceReport(n) for n in DEVICE_NAMES}
    try:
        for name in DEVICE_NAMES:
            reports[name].expected_hz = kind(name).expected_hz(devices.of(name))
            try:
                robot.start_device(name)
            except FieldnavError as exc:
                reports[name].details.append(str(exc))
        started = clock.now()
        before = robot.stream_stats()
        clock.sleep(seconds)
        window = clock.now() - started
        health = robot.health()
        state = robot.state()
        after = robot.stream_stats()
    finally:
        robot.close()
    unopened = {name for name, rep in reports.items() if rep.details}
    for name, rep in reports.items():
        if name in unopened:
            continue
        relay = kind(name).relayed_by(devices.of(name))
        if relay in unopened:  # e.g. a stock Jackal's GNSS, whose NMEA comes through its MCU
            rep.details.append(f"its data comes through devices.{relay}, which did not open")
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
        with collector.lock:
            last = dict(collector.last.get(name, {}))
        specific_ok, details = kind(name).check(last, state)
        rep.details.extend(details)
        rep.details.extend(_unreadable(before.get(name), after.get(name), rep.messages))
        rep.verdict = PASS if ok_rate and specific_ok else FAIL
        if rep.verdict == PASS and rep.errors:
            rep.verdict = WARN
            rep.details.append(f"{rep.errors} dropped frames")
        if rep.verdict == FAIL and h is not None and h.last_error:
            rep.details.append(f"last error: {h.last_error}")  # e.g. the port went away
    return reports


def _unreadable(before: CodecStats | None, after: CodecStats | None, messages: int) -> list[str]:
    """What the watch brought that did not decode: a line of garbage is not a silent one."""
    if before is None or after is None:
        return []
    dropped = after.dropped - before.dropped
    skipped = after.bytes_skipped - before.bytes_skipped
    if not dropped and not skipped:
        return []
    why = {r: n - before.reasons.get(r, 0) for r, n in after.reasons.items()}
    named = ", ".join(f"{n} {r}" for r, n in sorted(why.items()) if n)
    parts = ([f"{dropped} frame(s) dropped{f' ({named})' if named else ''}"] if dropped else []) \
        + ([f"{skipped} byte(s) skipped"] if skipped else [])
    out = [f"unreadable during the watch: {', '.join(parts)}"]
    if messages == 0:
        out.append("bytes arrive but none decode: a wrong baud rate, or another device on "
                   "this port?")
    return out
