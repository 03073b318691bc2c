"""What every codec and driver shares: its error type, its counters and its health report."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol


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
