"""The MCU's topics and a decoder of what it sends: frames -> typed ROS messages.

The topic set is the one ``jackal_node`` requires of the MCU (jackal/jackal_robot
``jackal_base/launch/base.launch``, parameter ``~require``): publishers ``status``, ``feedback``,
``imu/data_raw``, ``navsat/nmea_sentence``; subscribers ``cmd_drive``, ``wifi_connected``. Their
types are the ones ``jackal_base`` and its diagnostic updater subscribe and publish with.

Topic ids are not fixed: the client numbers its subscribers from 100 and its publishers from
100 + MAX_SUBSCRIBERS (``node_handle.h``) and announces each as a ``TopicInfo`` on topic 0
(publisher) or 1 (subscriber). :class:`McuStreamDecoder` learns the ids from those
announcements, so it decodes a recorded stream from its first bytes, as the driver does live.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fieldnav.core.errors import FieldnavError
from fieldnav.devices.base import CodecError, CodecStats
from fieldnav.devices.framing import StreamStats
from fieldnav.devices.jackal_mcu import ros1
from fieldnav.devices.jackal_mcu.rosserial import (
    FIRST_USER_ID,
    ID_LOG,
    ID_PUBLISHER,
    ID_SUBSCRIBER,
    ID_TIME,
    ID_TX_STOP,
    MAX_BODY,
    RosserialDecoder,
    RosserialFrame,
)

PUBLISHER = "publisher"  # the MCU publishes, fieldnav receives
SUBSCRIBER = "subscriber"  # the MCU subscribes, fieldnav sends


@dataclass(frozen=True, slots=True)
class TopicSpec:
    name: str
    type: type[Any]  # one of the ros1 message classes
    endpoint: str  # PUBLISHER or SUBSCRIBER, seen from the MCU
    required: bool  # fieldnav cannot drive without it


TOPICS: dict[str, TopicSpec] = {
    s.name: s for s in (
        TopicSpec("feedback", ros1.Feedback, PUBLISHER, True),
        TopicSpec("status", ros1.Status, PUBLISHER, False),
        TopicSpec("imu/data_raw", ros1.Imu, PUBLISHER, False),
        TopicSpec("navsat/nmea_sentence", ros1.Sentence, PUBLISHER, False),
        TopicSpec("cmd_drive", ros1.Drive, SUBSCRIBER, True),
        TopicSpec("wifi_connected", ros1.Bool, SUBSCRIBER, False),
    )
}


def normalize(topic: str) -> str:
    """``/feedback`` and ``feedback`` name the same topic for a node in the root namespace."""
    return topic.lstrip("/")


class NegotiationError(FieldnavError):
    """The MCU announced a topic fieldnav needs with the wrong type or md5."""


def check_announcement(endpoint: str, info: ros1.TopicInfo) -> tuple[str | None, str | None]:
    """(error, warning) for one announced topic; both None when fieldnav can use it as is.

    An error is a topic fieldnav knows announced with the wrong direction, type or md5 (its
    messages would be misread); a warning is a topic of a type fieldnav does not decode (its
    messages are counted and ignored).
    """
    name = normalize(info.topic_name)
    spec = TOPICS.get(name)
    where = f"jackal_mcu: the MCU announced topic {info.topic_name!r}"
    if spec is not None:
        if spec.endpoint != endpoint:
            return (f"{where} as a {endpoint}, fieldnav expects a {spec.endpoint}; the "
                    f"firmware does not match the stock Jackal's", None)
        if info.message_type != spec.type.TYPE:
            return (f"{where} with type {info.message_type!r}, fieldnav expects "
                    f"{spec.type.TYPE}; the firmware does not match the stock Jackal's", None)
        if info.md5sum != spec.type.MD5:
            return (f"{where} ({info.message_type}) with md5 {info.md5sum!r}, fieldnav speaks "
                    f"{spec.type.MD5}; the firmware's message definition differs", None)
        return None, None
    known = ros1.MESSAGE_TYPES.get(info.message_type)
    if known is None:
        return None, (f"{where} of type {info.message_type!r}, which fieldnav does not decode; "
                      f"its messages are ignored")
    if info.md5sum != known.MD5:
        return (f"{where} ({info.message_type}) with md5 {info.md5sum!r}, fieldnav speaks "
                f"{known.MD5}; the firmware's message definition differs", None)
    return None, None


@dataclass(frozen=True, slots=True)
class McuMessage:
    """One verified frame from the MCU, decoded: ``msg`` is a ros1 message, or None for a
    frame on a topic id nobody announced (the MCU is configured but we missed negotiation)."""

    topic_id: int
    topic: str  # the topic name, or "(time)", "(log)", "(publisher)", "(subscriber)"...
    msg: Any
    raw: bytes = field(default=b"", repr=False)
    error: str | None = None  # negotiation error for a TopicInfo
    warning: str | None = None  # negotiation warning for a TopicInfo

    @property
    def kind(self) -> str:
        return "rosserial_unknown_topic" if self.msg is None else str(self.msg.kind)

    def to_json(self) -> dict[str, Any]:
        """The message's own fields, flat, after ``kind``, ``topic_id`` and ``topic``."""
        out: dict[str, Any] = {"kind": self.kind, "topic_id": self.topic_id, "topic": self.topic}
        if self.msg is not None:
            out.update((k, v) for k, v in self.msg.to_json().items() if k != "kind")
        if self.error is not None:
            out["error"] = self.error
        if self.warning is not None:
            out["warning"] = self.warning
        return out


class McuStreamDecoder:
    """Incremental, total decoder of the MCU -> computer byte stream: ``feed -> McuMessage``.

    A frame whose checksum verified but whose body does not parse as its topic's type is moved
    from ``bytes_framed`` to ``bytes_dropped`` (reason ``bad <type>``), so byte accounting
    stays exact.
    """

    def __init__(self, max_body: int = MAX_BODY) -> None:
        self.frames = RosserialDecoder(max_body)
        self.stream_stats: StreamStats = self.frames.stream_stats
        self.stats: CodecStats = self.stream_stats
        self.publishers: dict[int, tuple[str, type[Any] | None]] = {}  # id -> (topic, class)
        self.subscribers: dict[str, int] = {}  # topic -> id the MCU listens on

    def feed(self, data: bytes) -> list[McuMessage]:
        return self._decode(self.frames.feed(data))

    def flush(self) -> list[McuMessage]:
        return self._decode(self.frames.flush())

    def forget_topics(self) -> None:
        """A new session: ids learned so far no longer hold."""
        self.publishers.clear()
        self.subscribers.clear()

    def _decode(self, frames: list[RosserialFrame]) -> list[McuMessage]:
        out: list[McuMessage] = []
        for f in frames:
            try:
                m = self._frame(f)
            except CodecError:
                st = self.stream_stats
                st.frames -= 1
                st.bytes_framed -= len(f.raw)
                st.bytes_dropped += len(f.raw)
                st.drop(f"bad {self._type_name(f.topic_id)}")
                continue
            if m is not None:
                out.append(m)
        return out

    def _type_name(self, tid: int) -> str:
        if tid in (ID_PUBLISHER, ID_SUBSCRIBER):
            return ros1.TopicInfo.TYPE
        if tid in (ID_TIME, ID_LOG):
            return ros1.Time.TYPE if tid == ID_TIME else ros1.Log.TYPE
        cls = self.publishers.get(tid, (None, None))[1]
        return str(cls.TYPE) if cls is not None else "frame body"

    def _frame(self, f: RosserialFrame) -> McuMessage | None:
        tid = f.topic_id
        if tid in (ID_PUBLISHER, ID_SUBSCRIBER):
            info = ros1.TopicInfo.decode(f.body)
            endpoint = PUBLISHER if tid == ID_PUBLISHER else SUBSCRIBER
            error, warning = check_announcement(endpoint, info)
            name = normalize(info.topic_name)
            if endpoint == PUBLISHER:
                cls = None if error or warning else (
                    TOPICS[name].type if name in TOPICS else ros1.MESSAGE_TYPES[info.message_type])
                self.publishers[info.topic_id] = (name, cls)
            elif error is None:
                self.subscribers[name] = info.topic_id
            return McuMessage(tid, f"({endpoint})", info, f.raw, error, warning)
        if tid == ID_TIME:
            return McuMessage(tid, "(time)", ros1.Time.decode(f.body), f.raw)
        if tid == ID_LOG:
            return McuMessage(tid, "(log)", ros1.Log.decode(f.body), f.raw)
        if tid < FIRST_USER_ID:  # service and parameter frames: nothing the MCU uses
            self.stream_stats.ignored += 1
            return None
        known = self.publishers.get(tid)
        if known is None:
            self.stream_stats.count("unknown topic id")
            return McuMessage(tid, f"(id {tid})", None, f.raw)
        name, cls = known
        if cls is None:
            self.stream_stats.ignored += 1
            return None
        msg = ros1.decode_as(cls, f.body)
        self.stream_stats.count(name)
        return McuMessage(tid, name, msg, f.raw)


class HostStreamDecoder:
    """Incremental, total decoder of the computer -> MCU stream (what ``fieldnav decode`` shows
    for ``>`` lines): topic requests, time answers, TX stop and the MCU's subscriptions.

    The ids of ``cmd_drive`` and ``wifi_connected`` are announced in the *other* direction:
    pass that direction's :class:`McuStreamDecoder` as ``peer`` to use what it learned; without
    it a user topic comes out as an unknown id.
    """

    def __init__(self, peer: McuStreamDecoder | None = None, max_body: int = MAX_BODY) -> None:
        self.frames = RosserialDecoder(max_body)
        self.stream_stats: StreamStats = self.frames.stream_stats
        self.stats: CodecStats = self.stream_stats
        self.peer = peer

    def feed(self, data: bytes) -> list[McuMessage]:
        return self._decode(self.frames.feed(data))

    def flush(self) -> list[McuMessage]:
        return self._decode(self.frames.flush())

    def _decode(self, frames: list[RosserialFrame]) -> list[McuMessage]:
        out: list[McuMessage] = []
        subs = {v: k for k, v in self.peer.subscribers.items()} if self.peer is not None else {}
        for f in frames:
            tid = f.topic_id
            try:
                if tid == ID_PUBLISHER and not f.body:
                    out.append(McuMessage(tid, "(topic request)", TopicRequest(), f.raw))
                elif tid == ID_TX_STOP and not f.body:
                    out.append(McuMessage(tid, "(tx stop)", TxStop(), f.raw))
                elif tid == ID_TIME:
                    out.append(McuMessage(tid, "(time)", ros1.Time.decode(f.body), f.raw))
                elif tid in subs and subs[tid] in TOPICS:
                    cls = TOPICS[subs[tid]].type
                    out.append(McuMessage(tid, subs[tid], ros1.decode_as(cls, f.body), f.raw))
                elif tid >= FIRST_USER_ID:
                    self.stream_stats.count("unknown topic id")
                    out.append(McuMessage(tid, f"(id {tid})", None, f.raw))
                else:
                    self.stream_stats.ignored += 1
            except CodecError:
                st = self.stream_stats
                st.frames -= 1
                st.bytes_framed -= len(f.raw)
                st.bytes_dropped += len(f.raw)
                st.drop("bad frame body")
        return out


@dataclass(frozen=True, slots=True)
class TopicRequest:
    """Topic 0 with an empty body, from the server: "announce your topics"."""

    @property
    def kind(self) -> str:
        return "topic_request"

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind}


@dataclass(frozen=True, slots=True)
class TxStop:
    """Topic 11, from the server: the client drops its configuration (rosserial_python sends
    it on Ctrl-C; fieldnav on close)."""

    @property
    def kind(self) -> str:
        return "tx_stop"

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind}
