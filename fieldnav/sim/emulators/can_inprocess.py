"""The simulator's in-process CAN bus: python-can's plugin interface ``fieldnav-sim``.

Over the OS transports the motor emulator sits on python-can's ``virtual`` bus, whose ``send``
deep-copies every frame and hands it through a ``queue.Queue`` (about a third of the motor
poll's cost: four requests and four answers fifty times a simulated second). With in-process
lines the emulator opens a :class:`CanNode` instead, and the driver opens this bus by the name
the site's settings give it (``interface: fieldnav-sim``), through python-can's own plugin
mechanism (the ``can.interface`` entry point), so ``MotorsDriver`` is the robot's code: it sends
with ``bus.send`` and reads with ``bus.recv``, filters and all.

A frame a bus sends is handled by the node in the sender's thread (so an answer is there when
the driver looks, as on the hooked virtual bus) and heard by every other bus on the channel;
what the node sends reaches every bus, each as its own ``can.Message``.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

import can

INTERFACE = "fieldnav-sim"
"""The python-can interface name (the ``can.interface`` entry point in ``pyproject.toml``)."""

_nodes: dict[str, CanNode] = {}
_nodes_lock = threading.Lock()


class CanNode:
    """The emulator's place on one in-process channel (one per simulated robot)."""

    def __init__(self, channel: str, handler: Callable[[can.Message], None]) -> None:
        self.channel = channel
        self._handler = handler
        # replaced whole under the lock, read without it: a send never waits for a lock
        self._buses: tuple[InProcessCanBus, ...] = ()
        self._lock = threading.Lock()
        with _nodes_lock:
            if channel in _nodes:
                raise can.CanInitializationError(f"simulated CAN channel {channel!r} is in use")
            _nodes[channel] = self

    def send(self, arbitration_id: int, data: bytes, is_extended_id: bool,
             timestamp: float) -> None:
        """Put one frame on the channel: every attached bus receives it."""
        for bus in self.buses():
            bus.arrive(can.Message(arbitration_id=arbitration_id, data=data,
                                   is_extended_id=is_extended_id, channel=self.channel,
                                   is_rx=True, timestamp=timestamp))

    def buses(self) -> tuple[InProcessCanBus, ...]:
        return self._buses

    def close(self) -> None:
        """Leave the channel; the buses still open on it hear nothing more."""
        with _nodes_lock:
            if _nodes.get(self.channel) is self:
                del _nodes[self.channel]
        with self._lock:
            self._buses = ()

    # -- the buses' side --------------------------------------------------------------------------
    def attach(self, bus: InProcessCanBus) -> None:
        with self._lock:
            self._buses = (*self._buses, bus)

    def detach(self, bus: InProcessCanBus) -> None:
        with self._lock:
            self._buses = tuple(b for b in self._buses if b is not bus)

    def sent(self, bus: InProcessCanBus, msg: can.Message) -> None:
        """A bus sent ``msg``: the emulator handles it now, the other buses hear a copy."""
        self._handler(msg)
        for other in self.buses():
            if other is not bus:
                other.arrive(can.Message(
                    arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                    is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                    is_error_frame=msg.is_error_frame, dlc=msg.dlc, channel=self.channel,
                    is_rx=True, timestamp=msg.timestamp))


class InProcessCanBus(can.BusABC):
    """A python-can bus on a simulated channel; opened as ``can.Bus(interface="fieldnav-sim",
    channel=...)`` while the simulator that made the channel runs."""

    def __init__(self, channel: Any = None, can_filters: Any = None, **kwargs: Any) -> None:
        name = str(channel)
        with _nodes_lock:
            node = _nodes.get(name)
        if node is None:
            raise can.CanInitializationError(
                f"no simulated CAN channel {name!r}: the {INTERFACE} interface only exists "
                "inside fieldnav's simulator")
        super().__init__(channel=name, can_filters=can_filters, **kwargs)
        self.channel_info = f"fieldnav simulator CAN channel {name}"
        self._node = node
        self._inbox: collections.deque[can.Message] = collections.deque()
        self._inbox_lock = threading.Lock()  # entered directly, not via Condition.__enter__
        self._cond = threading.Condition(self._inbox_lock)
        self._waiting = 0  # receivers blocked in _recv_internal (only they need a notify)
        self._shut = False
        node.attach(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._shut:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        self._node.sent(self, msg)

    def arrive(self, msg: can.Message) -> None:
        with self._inbox_lock:
            self._inbox.append(msg)
            if self._waiting:
                self._cond.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._inbox_lock:
            if not self._inbox and timeout != 0.0:
                self._waiting += 1
                try:
                    self._cond.wait_for(lambda: bool(self._inbox) or self._shut, timeout)
                finally:
                    self._waiting -= 1
            msg = self._inbox.popleft() if self._inbox else None
        return msg, False

    def shutdown(self) -> None:
        with self._inbox_lock:
            self._shut = True
            self._cond.notify_all()
        self._node.detach(self)
        super().shutdown()
