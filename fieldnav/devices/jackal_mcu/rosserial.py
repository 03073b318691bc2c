"""rosserial wire frames (protocol version 2, ROS Hydro and later): a pure incremental codec.

A frame is ``0xFF 0xFE | len u16 LE | len_checksum | topic_id u16 LE | body[len] | checksum``
with ``len_checksum = 255 - ((len_lo + len_hi) % 256)`` and
``checksum = 255 - ((topic_lo + topic_hi + sum(body)) % 256)``.

Verified against the public sources (ros-drivers/rosserial, noetic-devel):

- ``rosserial_client/src/ros_lib/ros/node_handle.h``: ``PROTOCOL_VER1 = 0xff`` (through Groovy),
  ``PROTOCOL_VER2 = 0xfe`` (Hydro on); ``publish()`` writes the header exactly as above; the
  client parses with the same two checksums (``checksum_ % 256 == 255``) and abandons a frame
  whose length checksum is wrong; topic ids 0 (publisher info / topic request), 10 (time),
  11 (TX stop); user subscribers get ids from 100, publishers from 100 + MAX_SUBSCRIBERS.
- ``rosserial_server/include/rosserial_server/session.h`` (the server ``jackal_node`` embeds):
  the same header on write; the reader looks for 0xFF then 0xFE, drops a frame with a bad length
  checksum and re-syncs; its receive buffer is ``buffer_max = 1023`` bytes (body + checksum), so
  a longer frame is an overrun and re-syncs too (hence :data:`MAX_BODY`).
- ``rosserial_python/src/rosserial_python/SerialClient.py``: the topic request is the literal
  ``ff fe 00 00 ff 00 00 ff`` and the TX stop request ``ff fe 00 00 ff 0b 00 f4``.

Every input byte ends in exactly one of the :class:`StreamStats` counters once flushed: a
verified frame is ``bytes_framed``; a frame with a bad message checksum drops its two sync bytes
(``bytes_dropped``) and the rest is scanned again, since a corrupted length may hide good frames;
anything else is ``bytes_skipped``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from fieldnav.devices.base import CodecError, CodecStats
from fieldnav.devices.framing import StreamStats

SYNC = 0xFF
PROTOCOL_VER1 = 0xFF  # through Groovy: not spoken (its length field has no checksum)
PROTOCOL_VER2 = 0xFE  # Hydro and later
HEADER_LEN = 7  # sync, version, len (2), len checksum, topic id (2)
OVERHEAD = HEADER_LEN + 1  # plus the message checksum
MAX_BODY = 1022  # rosserial_server reads body + checksum into a 1023-byte buffer

# Reserved topic ids (rosserial_msgs/TopicInfo constants).
ID_PUBLISHER = 0
ID_SUBSCRIBER = 1
ID_SERVICE_SERVER = 2
ID_SERVICE_CLIENT = 4
ID_PARAMETER_REQUEST = 6
ID_LOG = 7
ID_TIME = 10
ID_TX_STOP = 11
FIRST_USER_ID = 100

RESERVED_NAMES = {
    ID_PUBLISHER: "publisher",
    ID_SUBSCRIBER: "subscriber",
    ID_SERVICE_SERVER + ID_PUBLISHER: "service_server_publisher",
    ID_SERVICE_SERVER + ID_SUBSCRIBER: "service_server_subscriber",
    ID_SERVICE_CLIENT + ID_PUBLISHER: "service_client_publisher",
    ID_SERVICE_CLIENT + ID_SUBSCRIBER: "service_client_subscriber",
    ID_PARAMETER_REQUEST: "parameter_request",
    ID_LOG: "log",
    ID_TIME: "time",
    ID_TX_STOP: "tx_stop",
}


def length_checksum(length: int) -> int:
    return 255 - (((length & 0xFF) + (length >> 8)) % 256)


def message_checksum(topic_id: int, body: bytes) -> int:
    return 255 - (((topic_id & 0xFF) + (topic_id >> 8) + sum(body)) % 256)


def encode_frame(topic_id: int, body: bytes = b"") -> bytes:
    """One frame; a body or topic id the wire cannot carry is a :class:`CodecError`."""
    if not 0 <= topic_id <= 0xFFFF:
        raise CodecError(f"rosserial topic id {topic_id} is outside 0..65535")
    if len(body) > MAX_BODY:
        raise CodecError(f"rosserial body of {len(body)} bytes exceeds the {MAX_BODY}-byte limit")
    n = len(body)
    head = struct.pack("<BBHBH", SYNC, PROTOCOL_VER2, n, length_checksum(n), topic_id)
    return head + body + bytes((message_checksum(topic_id, body),))


REQUEST_TOPICS = encode_frame(ID_PUBLISHER)  # == ff fe 00 00 ff 00 00 ff (SerialClient.py)
TX_STOP = encode_frame(ID_TX_STOP)  # == ff fe 00 00 ff 0b 00 f4 (SerialClient.py)


@dataclass(frozen=True, slots=True)
class RosserialFrame:
    """One verified frame: topic id and serialized body; ``raw`` is the frame as received."""

    topic_id: int
    body: bytes
    raw: bytes = field(default=b"", repr=False)

    @property
    def kind(self) -> str:
        return "rosserial_frame"

    @property
    def topic_name(self) -> str | None:
        """The reserved topic's role (``time``, ``log``...) or None for a user topic."""
        return RESERVED_NAMES.get(self.topic_id)

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "topic_id": self.topic_id, "reserved": self.topic_name,
                "length": len(self.body), "body_hex": self.body.hex()}


class RosserialDecoder:
    """Incremental and total: ``feed(bytes) -> list[RosserialFrame]``; never raises.

    ``max_body`` bounds how long a header may make the decoder wait: a garbage header that passes
    the length checksum (1 in 256) claims at most that many bytes before it is checked.
    """

    def __init__(self, max_body: int = MAX_BODY) -> None:
        self.stream_stats = StreamStats()
        self.stats: CodecStats = self.stream_stats  # the shared Decoder contract's view
        self.max_body = max_body
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[RosserialFrame]:
        buf = self._buf
        buf += data
        out: list[RosserialFrame] = []
        stats = self.stream_stats
        n = len(buf)
        i = 0
        while True:
            j = buf.find(b"\xff\xfe", i)
            if j < 0:
                keep = 1 if n > i and buf[n - 1] == SYNC else 0  # maybe the first sync byte
                stats.bytes_skipped += n - i - keep
                i = n - keep
                break
            stats.bytes_skipped += j - i
            i = j
            if n - i < HEADER_LEN:
                break
            length = buf[i + 2] | buf[i + 3] << 8
            if buf[i + 4] != length_checksum(length) or length > self.max_body:
                stats.drop("length checksum" if buf[i + 4] != length_checksum(length)
                           else "too long")
                stats.bytes_dropped += 2
                i += 2
                continue
            total = length + OVERHEAD
            if n - i < total:
                break
            topic_id = buf[i + 5] | buf[i + 6] << 8
            body = bytes(buf[i + HEADER_LEN : i + HEADER_LEN + length])
            if buf[i + total - 1] != message_checksum(topic_id, body):
                stats.drop("checksum")
                stats.bytes_dropped += 2
                i += 2
                continue
            stats.frames += 1
            stats.bytes_framed += total
            stats.count(RESERVED_NAMES.get(topic_id, "user"))
            out.append(RosserialFrame(topic_id, body, bytes(buf[i : i + total])))
            i += total
        if i:
            del buf[:i]
        return out

    def flush(self) -> list[RosserialFrame]:
        """End of stream: a frame still waiting for bytes can never complete.

        Its sync pair is dropped as 'truncated' and the rest scanned again (as in the MIP codec),
        since a corrupted length may have made the decoder wait on bytes holding whole frames.
        """
        out: list[RosserialFrame] = []
        buf = self._buf
        while buf:
            if buf.startswith(b"\xff\xfe"):
                self.stream_stats.drop("truncated")
                self.stream_stats.bytes_dropped += 2
                del buf[:2]
                out += self.feed(b"")
            else:
                self.stream_stats.bytes_skipped += len(buf)
                buf.clear()
        return out

    @property
    def pending(self) -> int:
        """Bytes held for a frame not yet complete (counted once they complete or are flushed)."""
        return len(self._buf)
