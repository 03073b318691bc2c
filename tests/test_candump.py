"""`fieldnav decode puma`: a Puma bus as `candump -L` logs it, recorded by python-can's own
candump writer while the real driver sets up and polls controllers on a virtual bus."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.devices.motors.candump import CandumpPumaDecoder
from fieldnav.devices.motors.driver import MotorsDriver, MotorStatus
from tests.conftest import run_cli
from tests.helpers import Received, wait_until
from tests.test_motors import VALUES, OffsetClock, PumaNode, channel, puma_config

LINES = [  # written here from can-utils' format: (time) interface id#data, id#R remote
    b"(1766650000.000000) can0 02021482#",  # current of controller 2 asked for
    b"(1766650000.000500) can0 02021482#8002",  # 0x0280 / 256 = 2.5 A
    b"(1766650000.001000) can0 02020402#",  # speed mode enabled
    b"(1766650000.001500) can0 02021C42#0008",  # 2048 encoder lines
    b"(1766650000.002000) can0 02021482#80",  # one byte: a bad length
    b"(1766650000.002500) can0 123#R",  # a standard remote frame: not a Puma one
    b"(1766650000.003000) can0 20000004#0004000000000000",  # an error frame (CAN_ERR_FLAG)
    b"a note someone typed",  # not a candump line
]


def _decode(data: bytes, cuts: list[int] | None = None) -> tuple[list[dict], CandumpPumaDecoder]:  # type: ignore[type-arg]
    dec = CandumpPumaDecoder()
    out, last = [], 0
    for cut in [*sorted(cuts or []), len(data)]:
        out += dec.feed(data[last:cut])
        last = cut
    out += dec.flush()
    return [m.to_json() for m in out], dec


def test_hand_written_lines_decode_and_the_rest_is_counted() -> None:
    msgs, dec = _decode(b"\n".join(LINES) + b"\n(1766650000.0035")  # the last line cut short
    assert msgs == [
        {"kind": "puma_request", "t": 1766650000.0, "channel": "can0", "item": "current",
         "device": 2},
        {"kind": "puma_status", "t": 1766650000.0005, "channel": "can0", "item": "current",
         "device": 2, "value": 2.5, "raw": 640},
        {"kind": "puma_command", "t": 1766650000.001, "channel": "can0", "item": "speed_enable",
         "device": 2, "value": 0.0, "raw": 0},
        {"kind": "puma_setting", "t": 1766650000.0015, "channel": "can0",
         "item": "encoder_lines", "device": 2, "value": 2048.0, "raw": 2048},
    ]
    st_ = dec.stats
    assert st_.reasons == {"bad length": 1, "not a Puma frame": 1, "CAN error frame": 1}
    assert st_.skipped_counts == {"unreadable": 2}
    assert st_.bytes_skipped == len(LINES[-1]) + len(b"(1766650000.0035")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, len(b"\n".join(LINES))), max_size=8))
def test_any_chunking_gives_the_same_messages(cuts: list[int]) -> None:
    data = b"\n".join(LINES) + b"\n"
    whole, a = _decode(data)
    pieces, b = _decode(data, cuts)
    assert pieces == whole and (a.stats.reasons, a.stats.skipped_counts) == (
        b.stats.reasons, b.stats.skipped_counts)


def record_set_up_and_polls(writers: list[can.Listener]) -> tuple[str, int]:
    """The real driver sets two controllers up (2048 encoder lines) and polls them on a
    virtual bus, recorded by ``writers`` (python-can's log writers) as they stop: the bus's
    channel and the frames it carried."""
    chan = channel()
    recorder = can.Bus(interface="virtual", channel=chan)
    node = PumaNode(chan, VALUES)
    sink = Received()
    driver = MotorsDriver(dataclasses.replace(puma_config(chan), encoder_cpr=2048), sink,
                          OffsetClock())
    seen = 0
    try:
        driver.start()
        wait_until(lambda: len(sink.messages(MotorStatus)) >= 3)
    finally:
        driver.close()
        node.close()
        while (msg := recorder.recv(timeout=0.2)) is not None:
            for w in writers:
                w.on_message_received(msg)
            seen += 1
        for w in writers:
            w.stop()
        recorder.shutdown()
    return chan, seen


def test_a_recorded_bus_shows_each_controllers_set_up_then_its_polls(tmp_path: Path) -> None:
    """python-can's candump writer records the virtual bus while the driver sets two
    controllers up and polls them: `fieldnav decode puma` reads the set-up back in order."""
    log = tmp_path / "bus.log"
    # its lines end " R" (received), as it writes
    chan, seen = record_set_up_and_polls([can.io.CanutilsLogWriter(str(log))])
    r = run_cli("decode", "puma", str(log), "--json")
    assert r.returncode == 0, r.stderr
    msgs = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(msgs) == seen  # every frame on the bus is a Puma one, and none was lost
    assert all(m["channel"] == chan for m in msgs)  # the writer names the frames' own bus
    times = [m["t"] for m in msgs]
    assert times == sorted(times)
    for dev in (1, 2):
        steps = [(m["kind"], m["item"]) for m in msgs if m["device"] == dev
                 and (m["kind"] == "puma_setting" or m["item"] == "speed_enable")]
        wrote = list(dict.fromkeys(steps))  # in the order first seen (each is sent again)
        assert [item for _, item in wrote] == ["power", "position_ref", "speed_ref",
                                               "encoder_lines", "speed_enable", "mode",
                                               "speed_p", "speed_i", "speed_d"]
        lines = next(m for m in msgs if m["device"] == dev and m["item"] == "encoder_lines")
        assert lines["raw"] == 2048
        first_poll = next(i for i, m in enumerate(msgs) if m["device"] == dev
                          and m["kind"] == "puma_request" and m["item"] == "speed")
        last_step = max(i for i, m in enumerate(msgs) if m["device"] == dev
                        and m["item"] == "speed_d")
        assert last_step < first_poll  # set up before it is polled or driven
    assert "0 frames dropped, 0 bytes skipped" in r.stderr


def test_decode_points_at_puma_for_a_candump_log_and_away_for_other_bytes(
        tmp_path: Path) -> None:
    log = tmp_path / "bus.log"
    log.write_bytes(b"\n".join(LINES[:4]) + b"\n")
    r = run_cli("decode", "nmea", str(log))
    assert r.returncode == 1 and "try `fieldnav decode puma" in r.stderr, r.stderr
    nmea = Path(__file__).resolve().parent.parent / "fixtures" / "gpsd-mtk-3301.log"
    r = run_cli("decode", "puma", str(nmea))
    assert r.returncode == 1 and "try `fieldnav decode nmea" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_candumps_default_output_is_named_with_the_way_to_record_a_log(tmp_path: Path) -> None:
    """`candump can0` without -L (with or without `-t a`) prints what python-can cannot read:
    the one sentence says so and how to record instead."""
    for name, text in (("plain.log", b"  can0  02021482   [2]  80 02\n  can0  02021483   [0]\n"),
                       ("timed.log", b" (1766650000.123456)  can0  02021482   [2]  80 02\n")):
        path = tmp_path / name
        path.write_bytes(text)
        r = run_cli("decode", "puma", str(path))
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert "its lines are candump's default output" in r.stderr
        assert "`candump -L can0 > bus.log`" in r.stderr
    log = tmp_path / "other.log"  # a note and nothing else: no such advice
    log.write_bytes(b"a note someone typed\n")
    r = run_cli("decode", "puma", str(log))
    assert r.returncode == 1 and "default output" not in r.stderr
