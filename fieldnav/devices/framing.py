"""Byte accounting shared by the serial codecs, so a test can prove no input byte went missing."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fieldnav.devices.base import CodecStats


@dataclass
class StreamStats(CodecStats):
    """:class:`CodecStats` plus where every input byte went and how many frames of each type.

    Every byte fed to a decoder ends up in exactly one of ``bytes_framed`` (inside a frame whose
    checksum verified, used or ignored), ``bytes_dropped`` (inside a frame that was dropped) or
    ``bytes_skipped`` (noise between frames), once the decoder has been flushed.
    """

    bytes_framed: int = 0
    bytes_dropped: int = 0
    ignored: int = 0  # valid frames of a type this codec does not turn into messages
    counts: dict[str, int] = field(default_factory=dict)  # valid frames per type, e.g. "GGA"

    def count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    def accounted(self) -> int:
        """Bytes attributed so far (equals the bytes fed once the decoder is flushed)."""
        return self.bytes_framed + self.bytes_dropped + self.bytes_skipped

    def as_dict(self) -> dict[str, Any]:
        out = super().as_dict()
        out.update(
            bytes_framed=self.bytes_framed,
            bytes_dropped=self.bytes_dropped,
            ignored=self.ignored,
            counts=dict(self.counts),
        )
        return out
