"""The CoLa codec on real captures of two other SICK scanners: an LMS511 and a TiM781S.

fieldnav drives an LMS111, but the codec is written by hand (no library speaks CoLa), so it is
held to what other members of the family really send: an LMS511 (1141 beams at 25 Hz, a
DIST1 channel and an 8-bit RSSI1 channel, field-evaluation and output-state events between the
scans) and a TiM781S (811 beams at 15 Hz, DIST1 and a 16-bit RSSI1). The LMS111 capture has one
16-bit channel only. Expected values come from walks over the bytes with ``struct`` (the
framing walk of ``test_cola``, and here the LMDscandata layout of SICK's telegram listing),
never from the decoder.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from fieldnav.devices.lidar.cola import ColaDecoder, Reply, Scan, encode

from .conftest import FIXTURES, run_cli
from .test_cola import _decode_segments, _segments, _walk

CAPTURES = {
    "lms511": FIXTURES / "sick-lms511-colab.hex",
    "tim781s": FIXTURES / "sick-tim781s-colab.hex",
}
SCAN_PREFIX = b"sSN LMDscandata "


@dataclass
class HandChannel:
    name: str
    scale: float
    offset: float
    start: int
    step: int
    values: list[int]


@dataclass
class HandScan:
    header: tuple[int, ...]
    channels16: list[HandChannel]
    channels8: list[HandChannel]
    time: tuple[int, ...] | None


def _hand_scan(payload: bytes) -> HandScan:
    """An LMDscandata telegram field by field (no encoders, position, name or comment here)."""
    b = payload[len(SCAN_PREFIX):]
    # version, device, serial, status x2, telegram and scan counters, two times, inputs x2,
    # outputs x2, reserved, scan and measurement frequencies
    header = struct.unpack_from(">HHIBBHHIIBBBBHII", b, 0)
    o = struct.calcsize(">HHIBBHHIIBBBBHII")
    (n_encoders,) = struct.unpack_from(">H", b, o)
    assert n_encoders == 0
    o += 2
    groups: list[list[HandChannel]] = []
    for width in ("H", "B"):
        (n,) = struct.unpack_from(">H", b, o)
        o += 2
        chans = []
        for _ in range(n):
            name = b[o:o + 5].decode("ascii")
            scale, offset, start, step, count = struct.unpack_from(">ffiHH", b, o + 5)
            o += 5 + 16
            values = list(struct.unpack_from(f">{count}{width}", b, o))
            o += count * struct.calcsize(width)
            chans.append(HandChannel(name, scale, offset, start, step, values))
        groups.append(chans)
    position, name, comment = struct.unpack_from(">HHH", b, o)
    assert (position, name, comment) == (0, 0, 0)
    o += 6
    (has_time,) = struct.unpack_from(">H", b, o)
    o += 2
    time = None
    if has_time:
        time = struct.unpack_from(">HBBBBBI", b, o)
        o += struct.calcsize(">HBBBBBI")
    (has_event,) = struct.unpack_from(">H", b, o)
    assert has_event == 0 and o + 2 == len(b)
    return HandScan(header, groups[0], groups[1], time)


@pytest.mark.parametrize("scanner", sorted(CAPTURES))
def test_every_telegram_is_decoded_in_both_directions(scanner: str) -> None:
    for direction in ("<", ">"):
        segments = _segments(direction, CAPTURES[scanner])
        walked = _walk(b"".join(segments))
        msgs, dec = _decode_segments(segments)
        assert len(msgs) == len(walked) == dec.stats.frames
        assert dec.stats.dropped == 0 and dec.stats.bytes_skipped == 0
        for (_, payload), msg in zip(walked, msgs, strict=True):
            method, name = payload.split(b" ")[:2]
            assert msg.method == method.decode()
            assert isinstance(msg, Scan) == payload.startswith(SCAN_PREFIX)
            if isinstance(msg, Reply):
                assert msg.name == name.decode()
                assert msg.is_request == (direction == ">")


# what this file's walk finds in each capture, checked against the decoder below
EXPECTED = {
    # scans, (start 1/10000 deg, step, beams), scan frequency 1/100 Hz, RSSI width
    "lms511": (12, (-50000, 1667, 1141), 2500, "B"),
    "tim781s": (12, (-450000, 3333, 811), 1500, "H"),
}


@pytest.mark.parametrize("scanner", sorted(CAPTURES))
def test_every_scan_matches_a_decode_by_hand(scanner: str) -> None:
    segments = _segments("<", CAPTURES[scanner])
    walked = [p for _, p in _walk(b"".join(segments)) if p.startswith(SCAN_PREFIX)]
    scans = [m for m in _decode_segments(segments)[0] if isinstance(m, Scan)]
    n_scans, geometry, frequency, rssi_width = EXPECTED[scanner]
    assert len(scans) == len(walked) == n_scans
    for payload, scan in zip(walked, scans, strict=True):
        hand = _hand_scan(payload)
        (version, device, serial, status0, status1, telegrams, counter, t_power, t_tx,
         in0, in1, out0, out1, reserved, scan_freq, meas_freq) = hand.header
        assert (scan.version, scan.device_number, scan.serial_number) == (version, device, serial)
        assert scan.device_status == (status0, status1)
        assert (scan.telegram_counter, scan.scan_counter) == (telegrams, counter)
        assert (scan.time_since_power_up_us, scan.time_of_transmission_us) == (t_power, t_tx)
        assert (scan.inputs, scan.outputs, scan.reserved) == ((in0, in1), (out0, out1), reserved)
        assert (scan.scan_frequency, scan.measurement_frequency) == (scan_freq, meas_freq)
        assert scan_freq == frequency
        decoded = [("H", c) for c in scan.channels16] + [("B", c) for c in scan.channels8]
        by_hand = [("H", c) for c in hand.channels16] + [("B", c) for c in hand.channels8]
        assert [(w, c.name) for w, c in decoded] == [(w, c.name) for w, c in by_hand]
        for (width, got), (_, want) in zip(decoded, by_hand, strict=True):
            assert (got.scale, got.offset) == (want.scale, want.offset)
            assert (got.start_angle, got.step, got.count) == (want.start, want.step,
                                                              len(want.values))
            assert got.values.dtype == np.dtype(np.uint16 if width == "H" else np.uint8)
            assert got.values.tolist() == want.values
        dist = hand.channels16[0]
        assert dist.name == "DIST1" and (dist.start, dist.step, len(dist.values)) == geometry
        rssi = scan.channel("RSSI1")
        assert rssi is not None and rssi in (scan.channels8 if rssi_width == "B" else
                                             scan.channels16)
        # ranges in metres are DIST1 x scale (mm), a raw 0 (no return) stays 0
        expected = np.array(dist.values, dtype=np.float64) * dist.scale / 1000
        assert np.array_equal(scan.ranges_m, expected)
        start, step, count = geometry
        assert scan.angles_deg[0] == pytest.approx(start / 10000)
        assert scan.angles_deg[-1] == pytest.approx((start + step * (count - 1)) / 10000)
        assert hand.time is not None and scan.time is not None
        assert (scan.time.year, scan.time.month, scan.time.day, scan.time.hour,
                scan.time.minute, scan.time.second, scan.time.microsecond) == hand.time
    counters = [s.scan_counter for s in scans]
    assert counters == sorted(counters) and len(set(counters)) == len(counters)


def test_the_lms511s_events_between_its_scans_are_kept_whole() -> None:
    """LIDoutputstate and LFErec arrive unasked between the scans: decoded as events, their
    bytes kept, so a log of them re-encodes to what the sensor sent."""
    segments = _segments("<", CAPTURES["lms511"])
    walked = _walk(b"".join(segments))
    pairs = ColaDecoder().feed_raw(b"".join(segments))
    events = [(m, raw) for m, raw in pairs if isinstance(m, Reply) and m.method == "sSN"]
    names = sorted({m.name for m, _ in events})
    assert names == sorted({p.split(b" ")[1].decode() for _, p in walked
                            if p.startswith(b"sSN ") and not p.startswith(SCAN_PREFIX)})
    assert names == ["LFErec", "LIDoutputstate"]
    for m, raw in events:
        assert encode(m, "b") == raw


@pytest.mark.parametrize("scanner", sorted(CAPTURES))
def test_the_captures_reencode_byte_for_byte_and_survive_cola_a(scanner: str) -> None:
    for direction in ("<", ">"):
        stream = b"".join(_segments(direction, CAPTURES[scanner]))
        pairs = ColaDecoder().feed_raw(stream)
        assert b"".join(raw for _, raw in pairs) == stream
        for m, raw in pairs:
            assert encode(m, "b") == raw
        msgs = [m for m, _ in pairs]
        as_a = b"".join(encode(m, "a") for m in msgs)
        assert ColaDecoder("a").feed(as_a) == msgs


@pytest.mark.parametrize("scanner", sorted(CAPTURES))
def test_splitting_the_stream_anywhere_changes_nothing(scanner: str) -> None:
    stream = b"".join(_segments("<", CAPTURES[scanner]))
    whole = ColaDecoder().feed(stream)
    for size in (1, 7, 1448, 4096):
        dec = ColaDecoder()
        parts: list[Any] = []
        for i in range(0, len(stream), size):
            parts.extend(dec.feed(stream[i:i + size]))
        assert parts == whole and dec.stats.dropped == 0


def test_decode_cli_counts_the_lms511_capture() -> None:
    r = run_cli("decode", "cola", str(CAPTURES["lms511"]))
    assert r.returncode == 0, r.stderr
    n_from = len(_walk(b"".join(_segments("<", CAPTURES["lms511"]))))
    n_to = len(_walk(b"".join(_segments(">", CAPTURES["lms511"]))))
    assert f"{n_from + n_to - 12} reply, 12 scan; 0 frames dropped, 0 bytes skipped" in r.stderr
    assert len([ln for ln in r.stdout.splitlines() if ln.startswith("< scan")]) == 12
