"""A Puma bus recorded by a vendor's tool on a laptop, decoded with python-can's readers.

Off the robot the bus is often recorded with a USB adapter: Vector's tools write ASC (text) or
BLF (binary, zlib-compressed), PEAK's PCAN-View TRC (text). python-can reads all three
(``can.LogReader`` by suffix); the SocketCAN ``candump -L`` log stays with
:mod:`fieldnav.devices.motors.candump`, which reads it line by line.

python-can's readers stop at the first line or object they cannot parse, so a damaged log is
read up to there: every frame before it is decoded and the reason is kept in :attr:`stopped`
for the caller to report; nothing after it is guessed at. Lines PCAN's reader skips with a
warning are counted as unreadable, and python-can's warnings are kept off the terminal.
"""

from __future__ import annotations

import contextlib
import io
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import can

from fieldnav.core.text import plural
from fieldnav.devices.motors.candump import CandumpStats, LoggedPuma, logged_puma
from fieldnav.devices.motors.puma import PumaDecoder

# suffix -> (what writes it, text or binary)
VENDOR_LOGS: dict[str, tuple[str, bool]] = {
    ".asc": ("Vector ASC", True),
    ".blf": ("Vector BLF", False),
    ".trc": ("PEAK TRC", True),
}
_UNPARSED = "TRCReader: Failed to parse message"  # python-can's warning for a skipped line
_OTHER_TYPE = "TRCReader: Unsupported type"  # its note for a record that is not a frame


def vendor_log(path: Path) -> str | None:
    """The vendor format ``path``'s suffix names (case-insensitive), or None."""
    entry = VENDOR_LOGS.get(path.suffix.lower())
    return entry[0] if entry else None


class _Notes(logging.Handler):
    """python-can's reader notes during a read: the lines it skipped counted, none printed."""

    LOGGERS = ("can.io.asc", "can.io.trc", "can.io.blf")

    def __init__(self, stats: CandumpStats) -> None:
        super().__init__(logging.INFO)
        self.stats = stats
        self.other_types: dict[str, int] = {}  # records that are not frames (a TRC status)

    def emit(self, record: logging.LogRecord) -> None:
        if not isinstance(record.msg, str) or not isinstance(record.args, tuple) \
                or not record.args:
            return
        what = str(record.args[0])
        if record.msg.startswith(_UNPARSED):
            self.stats.skip(what.encode("utf-8", "replace") + b"\n")
        elif record.msg.startswith(_OTHER_TYPE):
            self.other_types[what] = self.other_types.get(what, 0) + 1

    @contextlib.contextmanager
    def taking_over(self) -> Iterator[None]:
        """python-can's reader loggers send their notes here only, for the ``with`` block."""
        loggers = [logging.getLogger(name) for name in self.LOGGERS]
        saved = [(lg.propagate, lg.level) for lg in loggers]
        for lg in loggers:
            lg.addHandler(self)
            lg.propagate = False
            lg.setLevel(logging.INFO)
        try:
            yield
        finally:
            for lg, (propagate, level) in zip(loggers, saved, strict=True):
                lg.removeHandler(self)
                lg.propagate = propagate
                lg.setLevel(level)


class VendorLogPumaReader:
    """The Puma messages of an ASC, BLF or TRC file, frame by frame (memory stays bounded)."""

    def __init__(self, f: BinaryIO, suffix: str) -> None:
        self.format, self._text = VENDOR_LOGS[suffix.lower()]
        self.f = f
        self.stats = CandumpStats()
        self._puma = PumaDecoder()
        self._puma.stats = self.stats  # one set of counts: frames, drops and their reasons
        self.frames_read = 0  # CAN frames python-can gave, Puma or not
        self.stopped: str | None = None  # why reading ended before the file's end
        self._notes = _Notes(self.stats)
        self.size = f.seek(0, io.SEEK_END)  # the file's bytes (python-can's text readers
        f.seek(0)  # close it when they end)

    @property
    def other_records(self) -> dict[str, int]:
        """Records python-can read past as not frames, by type (PCAN's `ST` status, ...)."""
        return dict(self._notes.other_types)

    def messages(self) -> Iterator[LoggedPuma]:
        with self._notes.taking_over():
            for msg in self._frames():
                self.frames_read += 1
                if (m := logged_puma(msg, self._puma)) is not None:
                    yield m

    def _frames(self) -> Iterator[can.Message]:
        """python-can's frames, to the file's end or to the first thing it cannot parse (then
        :attr:`stopped` says why)."""
        try:
            reader = self._reader()  # BLF's reads the file's header as it is made
            yield from reader
        except Exception as exc:  # python-can raises ValueError, struct.error, zlib's error,
            # BLFParseError, ... at the first object it cannot parse
            self.stopped = (f"python-can's {self.format} reader stopped after "
                            f"{plural(self.frames_read, 'frame')}: {_reason(exc)}")
            return
        if isinstance(reader, can.BLFReader) and reader.file_size > self.size:
            # python-can ends quietly at a cut container: its header knows better
            self.stopped = (f"the file is cut short: {self.size} of the {reader.file_size} "
                            f"bytes its header gives, {plural(self.frames_read, 'frame')} read")

    def _reader(self) -> can.io.generic.MessageReader:
        if not self._text:
            return can.BLFReader(self.f)
        # a stray byte that is not UTF-8 (in a note) must not end the read
        text = io.TextIOWrapper(self.f, encoding="utf-8", errors="replace", newline=None)
        return can.ASCReader(text) if self.format == "Vector ASC" else can.TRCReader(text)


def _reason(exc: Exception) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
