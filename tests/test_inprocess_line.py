"""The simulator's in-process line on its own: the driver's end and the device's end.

What the runtime tests show end to end (same bytes and stamps as over a pty and TCP), here
piece by piece: bytes are queued until the driver asks for pushes and then go straight into its
receive path, in order, none lost or doubled; what the driver writes reaches the device; a
hang-up is what the driver's next read reports; a closed emulator cannot be opened again.
"""

from __future__ import annotations

import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.core.errors import FieldnavError
from fieldnav.devices.transport import NO_OBSERVER, serial_line
from fieldnav.sim.clock import SimClock
from fieldnav.sim.emulators.base import Link
from fieldnav.sim.emulators.inprocess import InProcessLine


def line() -> InProcessLine:
    return InProcessLine("gnss", NO_OBSERVER, what="the test device")


def test_a_link_with_a_line_is_the_drivers_stand_in() -> None:
    link = Link(SimClock(), "jackal_mcu")
    assert serial_line("motors", "/dev/ttyUSB0", 115200, link).device == "motors"  # no line: pty
    link.line = InProcessLine("jackal_mcu", link, what="the MCU emulator")
    got = serial_line("motors", "/dev/ttyUSB0", 115200, link)
    assert got is link.line and got.device == "motors"  # the driver's name in its messages
    assert serial_line("gnss", "/dev/ttyUSB1", 9600).device == "gnss"  # the robot: its port


@settings(max_examples=60, deadline=None)
@given(bursts=st.lists(st.binary(min_size=1, max_size=40), min_size=1, max_size=12),
       switch=st.integers(min_value=0, max_value=12))
def test_bytes_are_pulled_then_pushed_in_order_none_lost(bursts: list[bytes],
                                                          switch: int) -> None:
    ln = line()
    ln.open()
    got = bytearray()
    for i, b in enumerate(bursts):
        if i == switch:
            ln.push_to(got.extend)  # what was queued comes first, then every burst as sent
        assert ln.far_end.write(b) == len(b)
        if i < switch and i % 2:
            got += ln.read()  # the driver reads some of it before asking for pushes
    if switch >= len(bursts):
        got += ln.read()
    assert bytes(got) == b"".join(bursts)


def test_host_bytes_reach_the_device_and_reads_report_a_hang_up() -> None:
    ln = line()
    with pytest.raises(FieldnavError, match="not open"):
        ln.write(b"x")
    ln.open()
    ln.write(b"$PMTK220,100*2F\r\n")
    assert ln.far_end.wait_readable(1.0)
    assert ln.far_end.read() == b"$PMTK220,100*2F\r\n" and ln.far_end.read() == b""
    ln.push_to(lambda data: None)
    errors: list[str] = []

    def reader() -> None:  # blocks while bytes are pushed, until the line is lost
        try:
            ln.read()
        except FieldnavError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=reader)
    t.start()
    ln.far_end.hang_up()
    t.join(5.0)
    assert not t.is_alive() and errors == ["gnss: connection closed by the test device"]
    assert ln.far_end.write(b"lost") == 0  # nobody is listening on a cut line
    with pytest.raises(ConnectionError):
        ln.write(b"x")
    ln.close()
    ln.open()  # a new connection
    assert ln.far_end.write(b"ok") == 2 and ln.read() == b"ok"


def test_stopping_pushes_wakes_a_blocked_reader_and_a_closed_device_cannot_be_opened() -> None:
    ln = line()
    ln.open()
    ln.push_to(lambda data: None)
    done = threading.Event()

    def reader() -> None:
        assert ln.read() == b""  # woken: pushes stopped, nothing to report
        done.set()

    t = threading.Thread(target=reader)
    t.start()
    ln.push_to(None)
    t.join(5.0)
    assert done.is_set()
    ln.close()
    ln.far_end.close()
    with pytest.raises(FieldnavError, match="cannot open in-process:gnss"):
        ln.open()
