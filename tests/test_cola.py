"""CoLa A/B codec: the real LMS111 capture, round trips, fuzzing, chunk-split invariance."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldnav.devices.base import CodecError
from fieldnav.devices.lidar.cola import (
    _PARSE_ERRORS,
    Channel,
    ColaDecoder,
    Encoder,
    Position,
    Reply,
    Scan,
    ScanEvent,
    ScanTime,
    encode,
    encode_payload,
    encode_scan_b,
    frame,
    parse_payload,
    telegram,
)
from fieldnav.devices.lidar.cola import _BinReader as BinReader
from fieldnav.devices.lidar.cola import _BinWriter as BinWriter
from fieldnav.devices.lidar.cola import _read_scan as read_scan_general
from fieldnav.devices.lidar.cola import _read_scan_bin as read_scan_fast
from fieldnav.devices.lidar.cola import _write_scan as write_scan_general
from fieldnav.devices.lidar.cola import _write_scan_bin as write_scan_fast

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "sick-lms111-colab.hex"


def _segments(direction: str, capture: Path = FIXTURE) -> list[bytes]:
    """One TCP payload per line of a ``> HEX`` / ``< HEX`` capture, one direction's."""
    out = []
    for line in capture.read_text().splitlines():
        if line.strip():
            d, hexdata = line.split()
            if d == direction:
                out.append(bytes.fromhex(hexdata))
    return out


SENSOR = _segments("<")
CLIENT = _segments(">")
SENSOR_STREAM = b"".join(SENSOR)
CLIENT_STREAM = b"".join(CLIENT)


def _walk(stream: bytes) -> list[tuple[int, bytes]]:
    """Independent CoLa B framing walk with struct: (offset, payload) per telegram, its XOR
    checked."""
    out = []
    i = 0
    while i < len(stream):
        assert stream[i:i + 4] == b"\x02\x02\x02\x02"
        (length,) = struct.unpack_from(">I", stream, i + 4)
        payload = stream[i + 8:i + 8 + length]
        xor = 0
        for byte in payload:
            xor ^= byte
        assert stream[i + 8 + length] == xor
        out.append((i, payload))
        i += 9 + length
    assert i == len(stream)
    return out


def _decode_segments(segments: list[bytes]) -> tuple[list[object], ColaDecoder]:
    dec = ColaDecoder("auto")
    msgs: list[object] = []
    for seg in segments:
        msgs.extend(dec.feed(seg))
    msgs.extend(dec.flush())
    return msgs, dec


# ---------------------------------------------------------------------------------- capture


def test_capture_every_telegram_accounted_for_both_directions() -> None:
    for segments, stream, n_expected in ((SENSOR, SENSOR_STREAM, 228), (CLIENT, CLIENT_STREAM, 49)):
        walked = _walk(stream)
        assert len(walked) == n_expected
        msgs, dec = _decode_segments(segments)
        assert len(msgs) == len(walked)
        assert dec.stats.frames == len(walked)
        assert dec.stats.dropped == 0 and dec.stats.bytes_skipped == 0
        for (_, payload), msg in zip(walked, msgs, strict=True):
            words = payload.split(b" ")
            assert msg.kind in ("scan", "reply")
            if msg.kind == "reply":
                assert isinstance(msg, Reply)
                assert msg.method == words[0].decode()
                assert msg.name == words[1].decode()


def test_capture_has_175_scans_and_they_are_in_order() -> None:
    msgs, _ = _decode_segments(SENSOR)
    scans = [m for m in msgs if isinstance(m, Scan)]
    assert len(scans) == 175
    counters = [s.scan_counter for s in scans]
    assert counters[0] == 4 and counters[-1] == 175
    # The capture repeats 3 scans (same counters): retransmitted TCP segments.
    assert all(b - a in (0, 1) for a, b in itertools.pairwise(counters))
    assert sum(b == a for a, b in itertools.pairwise(counters)) == 3
    for s in scans:
        assert s.count == 541 and s.frequency_hz == 50.0
        assert s.ranges_m.shape == (541,)


def test_capture_scan_values_match_a_hand_decode() -> None:
    walked = _walk(SENSOR_STREAM)
    payload = next(p for _, p in walked if p.startswith(b"sSN LMDscandata "))
    b = payload[len(b"sSN LMDscandata "):]
    # by hand: version, device, serial, status x2, telegram counter, scan counter
    version, device, serial, _, _, tel_counter, scan_counter = struct.unpack_from(">HHIBBHH", b, 0)
    t_power, t_tx = struct.unpack_from(">II", b, 14)
    freq, meas_freq = struct.unpack_from(">II", b, 28)
    (n_enc,) = struct.unpack_from(">H", b, 36)
    (n16,) = struct.unpack_from(">H", b, 38 + 6 * n_enc)
    o = 40 + 6 * n_enc
    name = b[o:o + 5]
    scale, offset, start, step, count = struct.unpack_from(">ffiHH", b, o + 5)
    first = struct.unpack_from(">H", b, o + 21)[0]
    last = struct.unpack_from(">H", b, o + 21 + 2 * (count - 1))[0]

    scan = ColaDecoder("b").feed(frame(payload, "b"))[0]
    assert isinstance(scan, Scan)
    assert (scan.version, scan.device_number, scan.serial_number) == (version, device, serial)
    assert scan.telegram_counter == tel_counter and scan.scan_counter == scan_counter
    assert scan.time_since_power_up_us == t_power and scan.time_of_transmission_us == t_tx
    assert scan.scan_frequency == freq and scan.frequency_hz == freq / 100
    assert scan.measurement_frequency == meas_freq
    assert n16 == 1 and len(scan.channels16) == 1 and name == b"DIST1"
    ch = scan.channels16[0]
    assert ch.name == "DIST1" and ch.scale == scale and ch.offset == offset
    assert scan.start_angle_deg == start / 10000 and scan.step_deg == step / 10000
    assert scan.count == count
    assert scan.ranges_m[0] == pytest.approx(first / 1000) and ch.values[0] == first
    assert scan.ranges_m[-1] == pytest.approx(last / 1000)
    assert scan.angles_deg[0] == pytest.approx(start / 10000)
    assert scan.angles_deg[-1] == pytest.approx((start + step * (count - 1)) / 10000)
    # numbers seen in this capture
    assert (start, step, count, freq) == (-450000, 5000, 541, 5000)
    assert scan.time is not None and scan.time.year == 1970  # the sensor clock was never set
    assert scan.channels8 == () and scan.encoders == () and scan.position is None


def test_capture_segment_splits_and_chunking_do_not_matter() -> None:
    boundaries = set()
    for off, payload in _walk(SENSOR_STREAM):
        boundaries.add(off + 9 + len(payload))
    ends, pos = [], 0
    for seg in SENSOR:
        pos += len(seg)
        ends.append(pos)
    # Finding: contrary to the data README, every line of this capture holds exactly one whole
    # telegram, so splits are exercised by re-segmenting the real stream below.
    assert set(ends) <= boundaries
    by_segment, _ = _decode_segments(SENSOR)
    whole = ColaDecoder().feed(SENSOR_STREAM)
    assert whole == by_segment
    mss = [SENSOR_STREAM[i:i + 1448] for i in range(0, len(SENSOR_STREAM), 1448)]
    assert sum(1 for i in range(1448, len(SENSOR_STREAM), 1448) if i not in boundaries) > 100
    resegmented, dec = _decode_segments(mss)
    assert resegmented == whole and dec.stats.dropped == 0
    dec = ColaDecoder()
    tiny: list[object] = []
    part = SENSOR_STREAM[:20000]
    for i in range(0, len(part), 7):
        tiny.extend(dec.feed(part[i:i + 7]))
    assert tiny == ColaDecoder().feed(part)


def test_capture_reencodes_byte_for_byte() -> None:
    for stream in (SENSOR_STREAM, CLIENT_STREAM):
        pairs = ColaDecoder().feed_raw(stream)
        assert b"".join(encode(m, "b") for m, _ in pairs) == stream
        for m, raw in pairs:
            assert encode(m, "b") == raw


def test_cola_a_and_cola_b_give_identical_messages_for_the_capture() -> None:
    msgs = ColaDecoder("b").feed(SENSOR_STREAM + CLIENT_STREAM)
    as_a = b"".join(encode(m, "a") for m in msgs)
    again = ColaDecoder("a").feed(as_a)
    assert again == msgs
    scans = [m for m in again if isinstance(m, Scan)]
    assert len(scans) == 175
    assert scans[0].to_json() == next(m for m in msgs if isinstance(m, Scan)).to_json()


def test_capture_replies_decoded_into_fields() -> None:
    msgs = ColaDecoder().feed(SENSOR_STREAM)
    replies = {(m.method, m.name): m for m in msgs if isinstance(m, Reply)}
    assert replies["sAN", "SetAccessMode"].params == {"success": 1}
    assert replies["sRA", "FirmwareVersion"].params["version"] == "V1.80.2  "
    assert replies["sRA", "LocationName"].params["name"] == "not defined"
    rng = replies["sRA", "LMPoutputRange"].params
    assert rng["resolution"] == 5000 and rng["start_angle"] == -449997
    assert replies["sAN", "LMCstartmeas"].params == {"error_code": 0}
    assert replies["sAN", "Run"].params == {"success": 1}
    assert replies["sEA", "LMDscandata"].params == {"enable": 1}
    # LIDinputstate carries the bytes 02 02 02 02 inside its payload: framing is by length
    assert "02020202" in replies["sRA", "LIDinputstate"].params["extra"]
    j = replies["sAN", "SetAccessMode"].to_json()
    assert j == {"kind": "reply", "command": "SetAccessMode", "method": "sAN", "success": 1}
    requests = ColaDecoder().feed(CLIENT_STREAM)
    login = requests[0]
    assert isinstance(login, Reply) and login.is_request
    assert login.params == {"user_level": 3, "password_hash": 0xF4724744}


# --------------------------------------------------------------------------------- CoLa A text


def test_cola_a_documented_telegrams() -> None:
    login = telegram("sMN", "SetAccessMode", "a", user_level=3, password_hash=0xF4724744)
    assert login == b"\x02sMN SetAccessMode 03 F4724744\x03"
    assert telegram("sEN", "LMDscandata", "a", enable=1) == b"\x02sEN LMDscandata 1\x03"
    assert telegram("sRN", "STlms", "a") == b"\x02sRN STlms\x03"
    assert telegram("sMN", "Run", "b") in CLIENT_STREAM
    assert telegram("sEN", "LMDscandata", "b", enable=1) in CLIENT_STREAM
    assert telegram("sMN", "SetAccessMode", "b", user_level=3,
                    password_hash=0xF4724744) == CLIENT[0]
    cfg = ColaDecoder("a").feed(b"\x02sRA LMPscancfg 1388 1 1388 FFF92230 225510\x03")[0]
    assert isinstance(cfg, Reply)
    assert cfg.params["frequency_hz"] == 50.0
    assert cfg.params["sectors"] == [
        {"resolution": 5000, "start_angle": -450000, "stop_angle": 2250000}]
    assert cfg.params["start_angle_deg"] == -45.0 and cfg.params["stop_angle_deg"] == 225.0
    # + prefix = decimal; hex is two's complement for signed fields
    cfg2 = ColaDecoder("a").feed(b"\x02sRA LMPscancfg +5000 1 +5000 -450000 +2250000\x03")[0]
    assert cfg2 == cfg
    assert encode(cfg, "a") == b"\x02sRA LMPscancfg 1388 1 1388 FFF92230 225510\x03"
    st_ready = ColaDecoder("a").feed(b"\x02sRA STlms 7 0 8 00:00:00 8 00:00:00 0 0 0\x03")[0]
    assert isinstance(st_ready, Reply) and st_ready.params["status"] == 7
    assert st_ready.params["extra"] == "0 8 00:00:00 8 00:00:00 0 0 0"


def test_cola_a_scan_tokens() -> None:
    text = ("sRA LMDscandata 1 1 89A27F 0 0 343 347 27477BA9 2747813B 0 0 7 0 0 1388 168 0 1 "
            "DIST1 3F800000 00000000 FFF92230 1388 3 8A1 0 +17 0 0 0 1 8 date 123 0 0")
    scan = ColaDecoder("a").feed(b"\x02" + text.encode() + b"\x03")[0]
    assert isinstance(scan, Scan) and scan.method == "sRA"
    assert scan.serial_number == 0x89A27F and scan.scan_counter == 0x347
    assert scan.start_angle_deg == -45.0 and scan.step_deg == 0.5
    assert scan.channels16[0].values.tolist() == [0x8A1, 0, 17]
    assert scan.ranges_m.tolist() == [2.209, 0.0, 0.017]
    assert scan.comment == "date 123" and scan.device_name is None


def test_cola_a_bulk_values_lowercase_decimal_and_range() -> None:
    def scan_text(values: list[str], n8: bool = False) -> bytes:
        chan = (f"0 1 RSSI1 3F800000 0 0 1388 {len(values):X} " if n8 else
                f"1 DIST1 3F800000 0 0 1388 {len(values):X} ")
        body = " ".join(values) + (" 0" if not n8 else "")
        head = "sSN LMDscandata 1 1 1 0 0 1 1 0 0 0 0 0 0 0 1388 168 0 "
        return b"\x02" + (head + chan + body + " 0 0 0 0 0").encode() + b"\x03"

    hexes = [f"{v:x}" for v in range(100, 140)]
    (s1,) = ColaDecoder("a").feed(scan_text(hexes))
    assert isinstance(s1, Scan) and s1.channels16[0].values.tolist() == list(range(100, 140))
    mixed = [*hexes[:20], "+120", *hexes[21:]]
    (s2,) = ColaDecoder("a").feed(scan_text(mixed))
    assert isinstance(s2, Scan) and s2.channels16[0].values.tolist() == list(range(100, 140))
    (s3,) = ColaDecoder("a").feed(scan_text([f"{v:X}" for v in range(40)], n8=True))
    assert isinstance(s3, Scan) and s3.channels8[0].values.dtype == np.uint8
    for bad in ([*hexes[:39], "10000"], [*hexes[:39], "-1"], [*hexes[:39], "xyz"]):
        dec = ColaDecoder("a")
        assert dec.feed(scan_text(bad)) == [] and dec.stats.reasons == {"bad telegram": 1}
    dec = ColaDecoder("a")
    assert dec.feed(scan_text(["100"] * 40, n8=True)) == [] and dec.stats.dropped == 1


# ------------------------------------------------------------------------------- round trips

_u16 = st.integers(0, 0xFFFF)
_u32 = st.integers(0, 0xFFFFFFFF)
_u8 = st.integers(0, 255)
_f32 = st.floats(width=32, allow_nan=False)
_text = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=12)


@st.composite
def channels(draw: st.DrawFn, eight: bool) -> Channel:
    n = draw(st.integers(0, 40))
    vals = draw(st.lists(st.integers(0, 255 if eight else 0xFFFF), min_size=n, max_size=n))
    name = draw(st.sampled_from(["DIST1", "DIST2", "RSSI1", "RSSI2", "ANGL1"]))
    return Channel(name, draw(_f32), draw(_f32), draw(st.integers(-(2**31), 2**31 - 1)),
                   draw(_u16), np.array(vals, dtype=np.uint8 if eight else np.uint16))


@st.composite
def scans(draw: st.DrawFn) -> Scan:
    return Scan(
        method=draw(st.sampled_from(["sSN", "sRA"])), version=draw(_u16),
        device_number=draw(_u16), serial_number=draw(_u32),
        device_status=(draw(_u8), draw(_u8)), telegram_counter=draw(_u16),
        scan_counter=draw(_u16), time_since_power_up_us=draw(_u32),
        time_of_transmission_us=draw(_u32), inputs=(draw(_u8), draw(_u8)),
        outputs=(draw(_u8), draw(_u8)), reserved=draw(_u16), scan_frequency=draw(_u32),
        measurement_frequency=draw(_u32),
        encoders=tuple(Encoder(draw(_u32), draw(_u16)) for _ in range(draw(st.integers(0, 2)))),
        channels16=tuple(draw(st.lists(channels(False), max_size=3))),
        channels8=tuple(draw(st.lists(channels(True), max_size=2))),
        position=draw(st.none() | st.builds(Position, _f32, _f32, _f32, _f32, _f32, _f32, _u8)),
        device_name=draw(st.none() | _text), comment=draw(st.none() | _text),
        time=draw(st.none() | st.builds(ScanTime, _u16, _u8, _u8, _u8, _u8, _u8, _u32)),
        event=draw(st.none() | st.builds(
            ScanEvent, st.sampled_from(["FDIN", "SSIN"]), _u32, _u32,
            st.integers(-(2**31), 2**31 - 1))),
    )


@settings(max_examples=150, deadline=None)
@given(scans())
def test_scan_round_trip_both_framings(scan: Scan) -> None:
    for fr in ("a", "b"):
        out = ColaDecoder(fr).feed(encode(scan, fr))
        assert out == [scan]
    assert parse_payload(encode_payload(scan, "a"), "a") == parse_payload(
        encode_payload(scan, "b"), "b")


def _plain(scan: Scan) -> Scan:
    """The layouts an LMS111 streams: no encoders, no optional block but the time."""
    return dataclasses.replace(scan, encoders=(), position=None, device_name=None,
                               comment=None, event=None)


def _general_body(scan: Scan) -> bytes:
    w = BinWriter()
    write_scan_general(scan, w)
    return w.body()


def _general_read(method: str, body: bytes) -> Scan | None:
    """What the general reader makes of a body; None where it refuses it."""
    try:
        return read_scan_general(method, BinReader(body))
    except (CodecError, *_PARSE_ERRORS):
        return None


@settings(max_examples=200, deadline=None)
@given(scans(), st.booleans())
def test_binary_scan_fast_path_is_the_general_code_or_declines(scan: Scan, plain: bool) -> None:
    """The one-struct-per-part CoLa B scan reader and writer give exactly the general code's
    bytes and Scan, for the plain layout always, and decline (None) every other layout."""
    if plain:
        scan = _plain(scan)
    body = _general_body(scan)
    fast_body = write_scan_fast(scan)
    fast_scan = read_scan_fast(scan.method, body)
    if scan == _plain(scan):
        assert fast_body == body
        assert fast_scan == scan
    else:
        assert fast_body is None
        assert fast_scan is None


@settings(max_examples=300, deadline=None)
@given(scans().map(_plain), st.data())
def test_binary_scan_fast_reader_on_damaged_bodies_agrees_or_declines(
        scan: Scan, data: st.DataObject) -> None:
    """Bit flips, cuts and extra bytes: the fast reader gives the general reader's Scan or
    declines (and then the general code decodes it or raises, as before)."""
    body = bytearray(_general_body(scan))
    how = data.draw(st.sampled_from(["flip", "cut", "extend"]))
    if how == "flip":  # anywhere, or in the block flags and time at the end
        pos = data.draw(st.integers(0, len(body) - 1) | st.integers(max(0, len(body) - 24),
                                                                    len(body) - 1))
        body[pos] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "cut":
        del body[data.draw(st.integers(0, len(body) - 1)):]
    else:
        body += data.draw(st.binary(min_size=1, max_size=8))
    fast = read_scan_fast(scan.method, bytes(body))
    assert fast is None or fast == _general_read(scan.method, bytes(body))


def test_binary_scan_fast_reader_on_every_damaged_tail() -> None:
    """Every bit of the block flags and time flipped, every cut and a byte added: the general
    reader's answer or a decline, for a scan with the time block and one without."""
    base = Scan.from_ranges(np.linspace(0.5, 19.0, 541), scan_counter=7, time_us=123)
    for scan in (base, dataclasses.replace(base, time=ScanTime(2026, 6, 1, 12, 0, 1, 9))):
        body = _general_body(scan)
        tail = 24 if scan.time is not None else 12
        damaged = [body[:cut] for cut in range(len(body) - tail, len(body))]
        damaged += [body + b"\x00", body + b"\x01"]
        for pos in range(len(body) - tail, len(body)):
            for bit in range(8):
                b = bytearray(body)
                b[pos] ^= 1 << bit
                damaged.append(bytes(b))
        for d in damaged:
            fast = read_scan_fast(scan.method, d)
            assert fast is None or fast == _general_read(scan.method, d)


def test_binary_scan_fast_reader_takes_the_real_capture() -> None:
    """Every scan of the real LMS111 capture (time block on) goes through the fast reader and
    writer, with the general code's Scan and the sensor's own bytes."""
    scans_b = [p for _, p in _walk(SENSOR_STREAM)
               if p.startswith((b"sSN LMDscandata ", b"sRA LMDscandata "))]
    taken = 0
    for payload in scans_b:
        at = payload.index(b"LMDscandata") + len("LMDscandata ")
        fast = read_scan_fast(payload[:3].decode(), payload[at:])
        if fast is not None:
            taken += 1
            assert fast == parse_payload(payload, "b")
            assert write_scan_fast(fast) == payload[at:]
    assert taken == len(scans_b) > 100


_REPLIES = [
    Reply("sMN", "SetAccessMode", {"user_level": 3, "password_hash": 0xF4724744}),
    Reply("sAN", "SetAccessMode", {"success": 1}),
    Reply("sRN", "LMPscancfg"),
    Reply("sRA", "LMPscancfg", {"scan_frequency": 5000, "sectors": [
        {"resolution": 5000, "start_angle": -450000, "stop_angle": 2250000}]}),
    Reply("sMN", "LMCstartmeas"), Reply("sAN", "LMCstartmeas", {"error_code": 0}),
    Reply("sRN", "STlms"), Reply("sRA", "STlms", {"status": 7}),
    Reply("sMN", "Run"), Reply("sAN", "Run", {"success": 1}),
    Reply("sEN", "LMDscandata", {"enable": 1}), Reply("sEA", "LMDscandata", {"enable": 0}),
    Reply("sRN", "LMDscandata"), Reply("sRA", "FirmwareVersion", {"version": "V1.80 x "}),
    Reply("sWA", "EIHstCola"),
]


@pytest.mark.parametrize("framing", ["a", "b"])
def test_reply_round_trips(framing: str) -> None:
    fr = "a" if framing == "a" else "b"
    blob = b"".join(encode(r, fr) for r in _REPLIES)
    out = ColaDecoder(fr).feed(blob)
    assert len(out) == len(_REPLIES)
    for got, want in zip(out, _REPLIES, strict=True):
        assert isinstance(got, Reply)
        assert (got.method, got.name) == (want.method, want.name)
        for k, v in want.params.items():
            assert got.params[k] == v
        assert encode(got, fr) == encode(want, fr)


def test_from_ranges_builds_an_lms111_scan() -> None:
    ranges = np.linspace(0.0, 20.0, 541)
    scan = Scan.from_ranges(ranges, scan_counter=9, rssi=[100] * 541)
    j = scan.to_json()
    assert j["kind"] == "scan" and j["scan_counter"] == 9 and j["frequency_hz"] == 50.0
    assert j["start_angle_deg"] == -45.0 and j["step_deg"] == 0.5 and len(j["ranges_m"]) == 541
    assert scan.angles_deg[-1] == 225.0
    assert np.allclose(scan.ranges_m, np.round(ranges * 1000) / 1000)
    assert scan.channel("RSSI1") is not None
    for fr in ("a", "b"):
        assert ColaDecoder(fr).feed(encode(scan, fr)) == [scan]


def test_encode_rejects_unencodable_values() -> None:
    with pytest.raises(CodecError):
        encode(Reply("sMN", "SetAccessMode", {"user_level": 3}), "b")
    with pytest.raises(CodecError):
        encode(Reply("sAN", "Run", {"success": 300}), "b")


# ----------------------------------------------------------------------- robustness / fuzzing

GOOD_B = encode(Reply("sAN", "Run", {"success": 1}), "b")
GOOD_A = encode(Reply("sAN", "Run", {"success": 1}), "a")
SCAN_B = encode(Scan.from_ranges([1.0] * 20), "b")


def test_resync_after_garbage_and_drops_are_counted() -> None:
    dec = ColaDecoder()
    bad = bytearray(GOOD_B)
    bad[-1] ^= 0xFF  # checksum
    out = dec.feed(b"garbage\x00\xff" + GOOD_B + bytes(bad) + GOOD_A + b"\x02sAN Ru" + GOOD_B)
    assert len(out) == 3
    assert dec.stats.reasons == {"bad checksum": 1, "truncated": 1}
    assert dec.stats.bytes_skipped >= 9
    dec.feed(GOOD_B[:10])
    dec.flush()
    assert dec.stats.reasons["truncated"] == 2
    assert dec.feed(GOOD_B) == [Reply("sAN", "Run", {"success": 1})]



@pytest.mark.parametrize("bit", [0x80, 0x01])
def test_a_corrupted_length_near_the_end_costs_only_its_own_telegram(bit: int) -> None:
    """A length made longer by one flipped bit leaves the decoder waiting on bytes that hold
    whole telegrams; at the end of the stream those are decoded, not thrown away with it."""
    walked = _walk(SENSOR_STREAM)
    k, payload = [(i, p) for i, p in walked if i < len(SENSOR_STREAM) - 20000][-1]
    assert int.from_bytes(SENSOR_STREAM[k + 4:k + 8], "big") == len(payload)
    damaged = bytearray(SENSOR_STREAM)
    damaged[k + 6] ^= bit  # + 32768 or + 256 bytes (or - 1): past the following telegrams
    msgs, dec = _decode_segments([bytes(damaged)])
    assert len(msgs) == len(walked) - 1  # every telegram but the damaged one
    assert dec.stats.frames == len(walked) - 1
    assert dec.stats.dropped == 1
    assert dec.stats.bytes_skipped == 9 + len(payload)  # exactly the damaged telegram's bytes
    clean, _ = _decode_segments(SENSOR)
    assert msgs == [m for m, (i, _) in zip(clean, walked, strict=True) if i != k]


def test_explicit_framing_ignores_the_other() -> None:
    assert ColaDecoder("b").feed(GOOD_A) == []
    assert ColaDecoder("a").feed(GOOD_B) == []
    assert len(ColaDecoder("auto").feed(GOOD_A + GOOD_B + GOOD_A)) == 3
    with pytest.raises(ValueError):
        ColaDecoder("c")  # type: ignore[arg-type]


def test_malformed_telegrams_are_dropped() -> None:
    dec = ColaDecoder()
    out = dec.feed(frame(b"xyz", "b") + frame(b"sSN LMDscandata \x00\x01", "b")
                   + frame(b"sRA STlms 7", "a") + frame(b"sAN Run \x01\x02", "b"))
    # the last one is fine (extra byte kept); 'sRA STlms 7' in A is fine too
    assert [m.kind for m in out] == ["reply", "reply"]
    assert dec.stats.reasons == {"bad telegram": 2}


def _feed_all(data: bytes, cuts: list[int]) -> tuple[list[object], dict[str, int]]:
    dec = ColaDecoder()
    out: list[object] = []
    prev = 0
    for c in [*sorted(set(cuts)), len(data)]:
        c = min(c, len(data))
        out.extend(dec.feed(data[prev:c]))
        prev = max(prev, c)
    out.extend(dec.flush())
    return out, dec.stats.as_dict()


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 2000), max_size=10))
def test_fuzz_random_bytes_never_raise_and_chunking_is_invariant(
    data: bytes, cuts: list[int]
) -> None:
    whole, stats_whole = _feed_all(data, [])
    split, stats_split = _feed_all(data, cuts)
    assert whole == split and stats_whole == stats_split


_VALID = [GOOD_B, GOOD_A, SCAN_B, SENSOR_STREAM[:500], encode(Scan.from_ranges([2.0] * 5), "a")]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.sampled_from(_VALID), min_size=1, max_size=6),
    st.lists(st.integers(0, 10**6), max_size=4),
    st.lists(st.integers(0, 10**6), max_size=5),
    st.integers(0, 10**6),
)
def test_fuzz_concatenations_bitflips_truncations(
    parts: list[bytes], flips: list[int], cuts: list[int], trunc: int
) -> None:
    data = bytearray(b"".join(parts))
    for f in flips:
        data[f % len(data)] ^= 1 << (f % 8)
    blob = bytes(data[: max(1, len(data) - trunc % 50)])
    whole, sw = _feed_all(blob, [])
    split, ss = _feed_all(blob, [c % (len(blob) + 1) for c in cuts])
    assert whole == split and sw == ss
    if not flips and trunc % 50 == 0:
        clean = ColaDecoder().feed(b"".join(parts))
        assert len(clean) >= len(parts) - 1  # SENSOR_STREAM[:500] ends mid-telegram


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.sampled_from(["a", "b"]))
def test_parse_payload_only_raises_codec_error(payload: bytes, framing: str) -> None:
    fr = "a" if framing == "a" else "b"
    for p in (payload, b"sSN LMDscandata " + payload, b"sRA LMPscancfg " + payload,
              b"sRA FirmwareVersion " + payload):
        with contextlib.suppress(CodecError):
            parse_payload(p, fr)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, len(SCAN_B) - 1), st.integers(0, 7))
def test_every_bitflip_of_a_scan_is_dropped_or_decoded(pos: int, bit: int) -> None:
    data = bytearray(SCAN_B)
    data[pos] ^= 1 << bit
    dec = ColaDecoder("b")
    # A corrupted length can hold back up to 64 kB; the frames behind it are then recovered.
    out = dec.feed(bytes(data) + GOOD_B * 2500)
    dec.flush()
    runs = [m for m in out if m == Reply("sAN", "Run", {"success": 1})]
    assert len(runs) == 2500
    assert len(out) == 2501 or dec.stats.dropped >= 1 or dec.stats.bytes_skipped > 0


_TOKENS = ["0", "1", "2", "5", "FFFF", "FFFFFFFF", "+5", "-3", "DIST1", "RSSI1", "", "zz",
           "3F800000", "21D", "1388", "FFF92230", "100000000", "+99999999999"]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(_TOKENS), max_size=60),
       st.sampled_from(["sSN LMDscandata", "sRA LMPscancfg", "sRA FirmwareVersion",
                        "sMN SetAccessMode", "sAN Run", "sXY Whatever"]))
def test_fuzz_cola_a_token_soup_only_drops(tokens: list[str], command: str) -> None:
    text = (command + " " + " ".join(tokens)).encode()
    dec = ColaDecoder("a")
    out = dec.feed(b"\x02" + text + b"\x03")
    assert len(out) + dec.stats.dropped == 1
    if out:  # whatever decodes must re-encode and decode to the same message
        assert ColaDecoder("a").feed(encode(out[0], "a")) == out


def test_error_reply_sfa() -> None:
    (a,) = ColaDecoder("a").feed(b"\x02sFA 5\x03")
    assert isinstance(a, Reply) and (a.method, a.name, a.params) == ("sFA", "", {"extra": "5"})
    assert encode(a, "a") == b"\x02sFA 5\x03"
    (b,) = ColaDecoder("b").feed(frame(b"sFA\x00\x05", "b"))
    assert isinstance(b, Reply) and b.method == "sFA" and b.params == {"extra": "0005"}


@settings(max_examples=300, deadline=None)
@given(st.lists(st.text(st.sampled_from("0123456789abcdefABCDEF+-x \t\n_"), max_size=6),
                min_size=1, max_size=40),
       st.sampled_from([2, 4]))
def test_fixed_width_hex_fast_path_is_exact_or_declines(toks: list[str], width: int) -> None:
    import re

    from fieldnav.devices.lidar.cola import _hex_fixed

    got = _hex_fixed(toks, width)
    plain = all(re.fullmatch(f"[0-9A-Fa-f]{{1,{width}}}", t) for t in toks)
    if got is None:
        assert not plain  # it only declines what the careful parser must look at
    else:
        assert plain and got.tolist() == [int(t, 16) for t in toks]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(-5.0, 80.0, allow_nan=False),
                          st.sampled_from([0.0, 0.0005, 0.0015, 65.535, 65.5355, 70.0])),
                min_size=1, max_size=600),
       st.integers(0, 2**20), st.integers(0, 2**20), st.integers(0, 2**40),
       st.sampled_from(["sSN", "sRA"]), st.sampled_from([(-45.0, 0.5), (-45.0, 0.25), (0.0, 1.0)]),
       st.sampled_from([25.0, 50.0]))
def test_encode_scan_b_is_encode_of_from_ranges(
        ranges: list[float], scans: int, telegrams: int, time_us: int, method: str,
        geometry: tuple[float, float], hz: float) -> None:
    """The emulator's direct scan telegram is the codec's, byte for byte: millimetres rounded
    half to even and clipped at 0 and 65535, counters and clocks wrapped, any method and
    geometry; and it decodes to the same scan."""
    arr = np.array(ranges)
    kw: dict[str, Any] = dict(start_angle_deg=geometry[0], step_deg=geometry[1],
                              frequency_hz=hz, scan_counter=scans, telegram_counter=telegrams,
                              time_us=time_us, serial_number=11310001, method=method)
    fast = encode_scan_b(arr, **kw)
    assert fast == encode(Scan.from_ranges(arr, **kw), "b")
    (scan,) = ColaDecoder("b").feed(fast)
    assert isinstance(scan, Scan) and scan.count == len(ranges)
