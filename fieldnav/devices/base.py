"""What every codec and driver shares: its error type, its counters and its health report."""

from __future__ import annotations

import collections
import dataclasses
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from fieldnav.clock import Clock


class CodecError(Exception):
    """A codec's own typed parse error; the only exception a codec may raise."""


@dataclass
class CodecStats:
    """Counts a decoder keeps while it consumes a stream (dropped frames never raise)."""

    frames: int = 0  # complete frames decoded into messages
    dropped: int = 0  # frames dropped (bad checksum, bad length, unknown, truncated)
    bytes_skipped: int = 0  # bytes discarded while re-synchronising
    reasons: dict[str, int] = field(default_factory=dict)  # why frames were dropped

    def drop(self, reason: str) -> None:
        self.dropped += 1
        self.reasons[reason] = self.reasons.get(reason, 0) + 1

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "dropped": self.dropped,
            "bytes_skipped": self.bytes_skipped,
            "reasons": dict(self.reasons),
        }


class Message(Protocol):
    """A decoded message: ``kind`` plus a JSON-able view for ``fieldnav decode --json`` and logs."""

    @property
    def kind(self) -> str: ...

    def to_json(self) -> dict[str, Any]: ...


class Decoder(Protocol):
    """Incremental and total: any chunking of the same bytes yields the same messages."""

    stats: CodecStats

    def feed(self, data: bytes) -> list[Any]: ...

    def flush(self) -> list[Any]:
        """End of stream: any incomplete frame left is counted as dropped ('truncated')."""
        ...


@dataclass
class DeviceHealth:
    """A driver's health as the robot facade, the live display and `doctor` report it."""

    name: str
    connected: bool = False
    messages: int = 0
    rate_hz: float = 0.0
    last_message_at: float | None = None  # clock time of the last decoded message
    errors: int = 0
    last_error: str | None = None
    reconnects: int = 0

    def age(self, now: float) -> float | None:
        return None if self.last_message_at is None else now - self.last_message_at


RATE_WINDOW_S = 2.0


class HealthMeter:
    """One device's health as every driver keeps it: counts, errors, connection state and the
    epoch rate over the last ``window_s`` of clock time. Thread-safe; :meth:`snapshot` copies.

    Only the device's *epochs* count towards the rate (fixes, IMU packets, scans, statuses), so
    it compares directly with the device's ``expected_hz``.
    """

    def __init__(self, name: str, clock: Clock, window_s: float = RATE_WINDOW_S) -> None:
        self.clock = clock
        self.window_s = window_s
        self._h = DeviceHealth(name=name)
        self._lock = threading.Lock()
        self._times: collections.deque[float] = collections.deque()
        self._first_at: float | None = None

    def snapshot(self) -> DeviceHealth:
        """A copy, with the rate as of now."""
        now = self.clock.now()
        with self._lock:
            h = dataclasses.replace(self._h)
            self._forget(now)
            span = self.window_s if self._first_at is None else min(self.window_s,
                                                                     now - self._first_at)
            h.rate_hz = len(self._times) / span if span > 0 and self._times else 0.0
        return h

    def _forget(self, now: float) -> None:
        while self._times and self._times[0] <= now - self.window_s:
            self._times.popleft()

    def message(self, now: float, epoch: bool) -> None:
        with self._lock:
            self._h.messages += 1
            self._h.last_message_at = now
            if epoch:
                if self._first_at is None:
                    self._first_at = now
                self._times.append(now)
                self._forget(now)

    def error(self, what: str) -> int:
        """Count an error; returns how many there were so far."""
        with self._lock:
            self._h.errors += 1
            self._h.last_error = what
            return self._h.errors

    def connected(self, up: bool) -> None:
        with self._lock:
            self._h.connected = up

    def reconnected(self) -> None:
        with self._lock:
            self._h.connected = True
            self._h.reconnects += 1
