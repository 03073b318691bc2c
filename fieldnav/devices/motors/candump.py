"""A Puma bus recorded with SocketCAN's ``candump -L`` (can-utils), decoded line by line.

On the robot, ``candump -L can0 > bus.log`` records every frame with its time and interface:
``(1766650000.123456) can0 02021482#8002``. python-can reads each line (its
``CanutilsLogReader``); a line it cannot read (a note, a line cut short by a full disk) is
skipped and counted, never the end of the log, and a frame that is not a Puma one (another
node's, an error frame) is dropped and counted by the Puma decoder's rules.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from typing import Any

import can
from can.io.canutils import CanutilsLogReader

from fieldnav.devices.base import CodecStats
from fieldnav.devices.motors.puma import ERR_FLAG, CanFrame, PumaDecoder, PumaMessage

UNREADABLE = "unreadable"  # said as "51 bytes skipped (3 unreadable)"


@dataclass(frozen=True, slots=True)
class LoggedPuma:
    """One Puma message of the log, with when and where it was on the bus."""

    t: float  # the log's timestamp, seconds
    channel: str  # the interface, e.g. can0
    msg: PumaMessage

    @property
    def kind(self) -> str:
        return self.msg.kind

    def to_json(self) -> dict[str, Any]:
        inner = self.msg.to_json()
        return {"kind": inner.pop("kind"), "t": self.t, "channel": self.channel, **inner}


@dataclass
class CandumpStats(CodecStats):
    """:class:`CodecStats` plus what the skipped bytes were (lines python-can could not read)."""

    skipped_counts: dict[str, int] = field(default_factory=dict)

    def skip(self, line: bytes) -> None:
        self.bytes_skipped += len(line)
        self.skipped_counts[UNREADABLE] = self.skipped_counts.get(UNREADABLE, 0) + 1


# candump's own format without -L: "  can0  02021482   [2]  80 02", with -t a time before it
_PLAIN_LINE = re.compile(rb"^\s*(\(\d+\.\d+\)\s+)?\S+\s+[0-9A-Fa-f]{3,8}\s+\[\d\]")


def plain_candump(head: bytes) -> bool:
    """Most of the first lines are candump's default output, which python-can does not read
    (and which, without ``-t``, holds no time): the user is to record with ``candump -L``."""
    lines = [ln for ln in head.splitlines()[:20] if ln.strip()]
    return bool(lines) and sum(1 for ln in lines if _PLAIN_LINE.match(ln)) * 2 > len(lines)


def _error_flagged(line: bytes) -> bool:
    """candump writes an error frame with CAN_ERR_FLAG (0x20000000) in its id; python-can takes
    one without CAN_ERR_BUSERROR for a data frame of the id without the flag."""
    fields = line.split()
    can_id = fields[2].split(b"#", 1)[0] if len(fields) > 2 else b""
    try:
        return len(can_id) == 8 and bool(int(can_id, 16) & ERR_FLAG)
    except ValueError:
        return False


class CandumpPumaDecoder:
    """Incremental: ``feed`` bytes of a ``candump -L`` log, get the Puma messages in it."""

    def __init__(self) -> None:
        self.stats = CandumpStats()
        self._puma = PumaDecoder()
        self._puma.stats = self.stats  # one set of counts: frames, drops and their reasons
        self._tail = b""

    def feed(self, data: bytes) -> list[LoggedPuma]:
        lines = (self._tail + data).split(b"\n")
        self._tail = lines.pop()  # a line not ended yet
        return [m for line in lines if (m := self._line(line)) is not None]

    def flush(self) -> list[LoggedPuma]:
        tail, self._tail = self._tail, b""
        m = self._line(tail)
        return [m] if m is not None else []

    def _line(self, line: bytes) -> LoggedPuma | None:
        text = line.strip()
        if not text:
            return None
        try:
            msgs = list(CanutilsLogReader(io.StringIO(text.decode("ascii"))))
        except Exception:  # python-can raises ValueError, IndexError, ... on a bad line
            msgs = []
        if len(msgs) != 1:
            self.stats.skip(line)
            return None
        return logged_puma(msgs[0], self._puma, _error_flagged(text))


def logged_puma(msg: can.Message, puma: PumaDecoder, error: bool = False) -> LoggedPuma | None:
    """python-can's frame of a log as a Puma message (None: an error frame, or not a Puma
    frame; both dropped and counted in ``puma``'s stats)."""
    if msg.is_error_frame or error:
        puma.stats.drop("CAN error frame")
        return None
    decoded = puma.decode_frame(CanFrame(msg.arbitration_id, bytes(msg.data),
                                         bool(msg.is_extended_id), bool(msg.is_remote_frame)))
    if decoded is None:
        return None
    return LoggedPuma(float(msg.timestamp), "" if msg.channel is None else str(msg.channel),
                      decoded)
