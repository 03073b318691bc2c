"""A minimal Foxglove WebSocket client (protocol `foxglove.sdk.v1`) for tests, on 127.0.0.1.

Speaks what Foxglove and Lichtblick speak: reads `serverInfo` and `advertise`, sends `subscribe`,
and decodes binary `messageData` frames (opcode 0x01, u32 subscription id, u64 log time, payload).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Received:
    topic: str
    schema_name: str
    encoding: str
    log_time_ns: int
    payload: bytes


@dataclass
class FoxgloveClient:
    """Subscribes to every advertised channel (or `topics`) and records what arrives."""

    url: str
    topics: set[str] | None = None
    read: bool = True  # False: subscribe, then never read (a stalled client)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    server_info: dict[str, Any] = field(default_factory=dict)
    _subs: dict[int, int] = field(default_factory=dict)
    _ws: ClientConnection | None = None
    _thread: threading.Thread | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> FoxgloveClient:
        self._ws = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=10)  # type: ignore[list-item]
        self._ws.__enter__()
        assert self._ws.subprotocol == SUBPROTOCOL
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._ws is not None:
            self._ws.__exit__(None, None, None)
        if self._thread is not None:
            self._thread.join(timeout=10)

    def by_topic(self, topic: str) -> list[Received]:
        with self._lock:
            return [m for m in self.messages if m.topic == topic]

    def schema_of(self, topic: str) -> dict[str, Any]:
        for ch in self.channels.values():
            if ch["topic"] == topic:
                return ch
        raise KeyError(topic)

    def _run(self) -> None:
        ws = self._ws
        assert ws is not None
        next_id = 1
        try:
            while not self._stop.is_set():
                if not self.read and self._subs:
                    time.sleep(0.05)  # subscribed, and now never reads: the server must cope
                    continue
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op["op"] == "serverInfo":
                        self.server_info = op
                    elif op["op"] == "advertise":
                        subs = []
                        for ch in op["channels"]:
                            self.channels[ch["id"]] = ch
                            if self.topics is None or ch["topic"] in self.topics:
                                self._subs[next_id] = ch["id"]
                                subs.append({"id": next_id, "channelId": ch["id"]})
                                next_id += 1
                        if subs:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    elif op["op"] == "unadvertise":
                        for cid in op["channelIds"]:
                            self.channels.pop(cid, None)
                elif frame[0] == 0x01:
                    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                    ch = self.channels[self._subs[sub_id]]
                    with self._lock:
                        self.messages.append(Received(ch["topic"], ch["schemaName"],
                                                      ch["encoding"], log_time, bytes(frame[13:])))
        except ConnectionClosed:
            return
