"""The simulator's in-process CAN bus on its own, opened through python-can as a driver opens it.

End to end (the same frames at the same instants as python-can's virtual bus) it is checked by
tests/test_sim_runtime.py; here piece by piece: a frame a bus sends is handled by the node in
the sender's thread and heard by the other buses, what the node sends reaches every bus in
order, filters and timeouts are python-can's, and a bus that cannot be opened says why.
"""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.sim.emulators.can_inprocess import INTERFACE, CanNode, InProcessCanBus

_names = itertools.count()


def channel() -> str:
    return f"test-can-{next(_names)}"


def test_python_can_opens_the_bus_by_its_interface_name() -> None:
    assert INTERFACE in can.interfaces.VALID_INTERFACES  # the can.interface entry point
    name = channel()
    node = CanNode(name, lambda msg: None)
    try:
        with can.Bus(interface=INTERFACE, channel=name) as bus:
            assert isinstance(bus, InProcessCanBus)
            assert name in bus.channel_info
    finally:
        node.close()


def test_a_sent_frame_is_handled_in_the_senders_thread_and_answered() -> None:
    name = channel()
    seen: list[tuple[int, bytes, int]] = []
    node: CanNode

    def handler(msg: can.Message) -> None:
        seen.append((msg.arbitration_id, bytes(msg.data), threading.get_ident()))
        node.send(msg.arbitration_id + 1, b"\x01\x02", False, 12.5)  # the answer

    node = CanNode(name, handler)
    try:
        with can.Bus(interface=INTERFACE, channel=name) as bus:
            bus.send(can.Message(arbitration_id=0x100, data=b"\xaa", is_extended_id=False))
            assert seen == [(0x100, b"\xaa", threading.get_ident())]
            got = bus.recv(timeout=0.0)  # already there: no waiting
            assert got is not None and got.arbitration_id == 0x101
            assert bytes(got.data) == b"\x01\x02" and got.timestamp == 12.5 and got.is_rx
            assert not got.is_extended_id
            assert bus.recv(timeout=0.0) is None
    finally:
        node.close()


@settings(max_examples=40, deadline=None)
@given(frames=st.lists(st.tuples(st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
                                 st.booleans()), min_size=1, max_size=20))
def test_every_bus_hears_every_frame_in_order_none_lost(
        frames: list[tuple[int, bytes, bool]]) -> None:
    name = channel()
    node = CanNode(name, lambda msg: None)
    try:
        a = InProcessCanBus(channel=name)
        b = InProcessCanBus(channel=name)
        for ident, data, ext in frames:
            if not ext:
                ident &= 0x7FF
            node.send(ident, data, ext, 1.0)
        for bus in (a, b):
            got = [bus.recv(timeout=0.0) for _ in frames]
            assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got if m] == [
                (i if e else i & 0x7FF, d, e) for i, d, e in frames]
            assert bus.recv(timeout=0.0) is None
        # what one bus sends, the other hears (a copy); the sender does not
        a.send(can.Message(arbitration_id=7, data=b"x", is_extended_id=False))
        heard = b.recv(timeout=0.0)
        assert heard is not None and heard.arbitration_id == 7 and bytes(heard.data) == b"x"
        assert a.recv(timeout=0.0) is None
        a.shutdown()
        b.shutdown()
    finally:
        node.close()


def test_filters_and_a_blocking_receive_are_python_cans() -> None:
    name = channel()
    node = CanNode(name, lambda msg: None)
    try:
        bus = InProcessCanBus(channel=name, can_filters=[
            {"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
        node.send(0x201, b"", False, 0.0)  # filtered out
        assert bus.recv(timeout=0.0) is None
        later = threading.Timer(0.05, lambda: node.send(0x200, b"\x05", False, 0.0))
        later.start()
        got = bus.recv(timeout=5.0)  # waits for the frame another thread puts on the bus
        later.join()
        assert got is not None and bytes(got.data) == b"\x05"
        t0 = time.monotonic()
        assert bus.recv(timeout=0.05) is None
        assert time.monotonic() - t0 >= 0.04
        bus.shutdown()
    finally:
        node.close()


def test_a_bus_that_cannot_be_opened_or_used_says_why() -> None:
    with pytest.raises(can.CanInitializationError, match="no simulated CAN channel 'nowhere'"):
        can.Bus(interface=INTERFACE, channel="nowhere")
    name = channel()
    node = CanNode(name, lambda msg: None)
    with pytest.raises(can.CanInitializationError, match="in use"):
        CanNode(name, lambda msg: None)
    bus = InProcessCanBus(channel=name)
    bus.shutdown()
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.send(can.Message(arbitration_id=1, data=b""))
    node.close()
    with pytest.raises(can.CanInitializationError, match="no simulated CAN channel"):
        InProcessCanBus(channel=name)  # the simulator that made it is gone
