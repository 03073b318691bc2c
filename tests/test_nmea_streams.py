"""The NMEA framer on real receiver streams: u-blox binary + NMEA, truncations, comments, dates.

Expected values come from the bytes, by scans written here independently of the codec: every
"$" tried as the start of a sentence (printable ASCII up to "*", XOR checksum), UBX packets with
the textbook Fletcher byte loop, RTCM3 messages with a bit-by-bit CRC-24Q. pynmeagps' own stream
reader is a second opinion: fieldnav must find every GGA/RMC it finds.
"""

from __future__ import annotations

import collections
import datetime as dt
import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pynmeagps import NMEAReader

from fieldnav.devices.gnss.nmea import (
    Fix,
    NmeaDecoder,
    NmeaMessage,
    encode_gga,
    encode_rmc,
    nmea_sentence,
    novatel_log,
)

from .test_nmea import check_total

FIXTURES = Path(__file__).parent.parent / "fixtures"
F9P = (FIXTURES / "gpsd-ublox-zed-f9p-hpg1.11-head.log").read_bytes()
F9T = (FIXTURES / "gpsd-ublox-zed-f9t-rtcm3.log").read_bytes()
M9N = (FIXTURES / "pyubx2-neo-m9n-ucenter.ubx").read_bytes()
MTK = (FIXTURES / "gpsd-mtk-3301.log").read_bytes()
GP320 = (FIXTURES / "gpsd-gp-320fw-2019-04-07-coldboot.log").read_bytes()
NOVATEL = (FIXTURES / "novatel-nmea-and-ascii.txt").read_bytes()
STREAMS = {"zed-f9p": F9P, "zed-f9t": F9T, "neo-m9n": M9N, "mtk-3301": MTK, "gp-320fw": GP320,
           "novatel": NOVATEL}
FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# -- independent references ---------------------------------------------------------------------


def reference_sentences(data: bytes) -> list[bytes]:
    """Every valid NMEA sentence, by brute force: each "$" is tried; the bytes up to the next "*"
    must be printable ASCII without another "$" and XOR to the two hex digits after the "*"."""
    found = []
    for i, byte in enumerate(data):
        if byte != 0x24:
            continue
        j = data.find(b"*", i)
        if j < 0 or j - i > 200:
            continue
        content, check = data[i + 1 : j], data[j + 1 : j + 3]
        if any(c < 0x20 or c > 0x7E or c == 0x24 for c in content):
            continue
        try:
            want = int(check, 16) if len(check) == 2 else -1
        except ValueError:
            continue
        x = 0
        for c in content:
            x ^= c
        if x == want:
            found.append(data[i : j + 3])
    return found


def gga_rmc(sentences: list[bytes]) -> collections.Counter[bytes]:
    return collections.Counter(s for s in sentences if s[3:6] in (b"GGA", b"RMC"))


def reference_ubx(data: bytes) -> list[tuple[int, int]]:
    """(offset, size) of every UBX packet whose checksum verifies, scanning left to right."""
    out, i = [], 0
    while (i := data.find(b"\xb5b", i)) >= 0:
        if i + 6 <= len(data):
            size = 8 + int.from_bytes(data[i + 4 : i + 6], "little")
            a = b = 0
            for c in data[i + 2 : i + size - 2]:
                a = (a + c) & 0xFF
                b = (b + a) & 0xFF
            if i + size <= len(data) and bytes((a, b)) == data[i + size - 2 : i + size]:
                out.append((i, size))
                i += size
                continue
        i += 1
    return out


def crc24q_bitwise(data: bytes) -> int:
    crc = 0
    for c in data:
        crc ^= c << 16
        for _ in range(8):
            crc <<= 1
            if crc & 0x1000000:
                crc ^= 0x1864CFB
    return crc & 0xFFFFFF


def reference_rtcm3(data: bytes) -> list[tuple[int, int]]:
    out, i = [], 0
    while (i := data.find(b"\xd3", i)) >= 0:
        if i + 3 <= len(data) and not data[i + 1] & 0xFC:
            size = 6 + ((data[i + 1] & 3) << 8 | data[i + 2])
            body = data[i : i + size - 3]
            if i + size <= len(data) and crc24q_bitwise(body) == int.from_bytes(
                data[i + size - 3 : i + size], "big"
            ):
                out.append((i, size))
                i += size
                continue
        i += 1
    return out


def decode_all(data: bytes) -> tuple[list[NmeaMessage], NmeaDecoder]:
    dec = NmeaDecoder()
    return dec.feed(data) + dec.flush(), dec


def decoded_gga_rmc(msgs: list[NmeaMessage]) -> collections.Counter[bytes]:
    return collections.Counter(
        line for m in msgs if isinstance(m, Fix) for line in m.raw.splitlines()
    )


# -- no valid GGA/RMC lost on real streams ------------------------------------------------------


# (GGA, RMC) per capture, as the reference scan counts them (checked once by hand with grep on
# the NMEA-only captures); pinned so that a broken reference cannot pass silently
EXPECTED = {"zed-f9p": (36, 36), "zed-f9t": (0, 0), "neo-m9n": (81, 90), "mtk-3301": (11, 11),
            "gp-320fw": (10, 16), "novatel": (40, 40)}


@pytest.mark.parametrize("name", sorted(STREAMS))
def test_every_valid_gga_and_rmc_is_decoded(name: str) -> None:
    data = STREAMS[name]
    want = gga_rmc(reference_sentences(data))
    n_gga = sum(n for s, n in want.items() if s[3:6] == b"GGA")
    assert (n_gga, want.total() - n_gga) == EXPECTED[name]
    msgs, dec = decode_all(data)
    assert decoded_gga_rmc(msgs) == want  # the same sentences: none lost, none invented
    s = dec.stream_stats
    assert s.counts.get("GGA", 0) + s.counts.get("RMC", 0) == want.total()
    assert s.accounted() == len(data) and sum(s.skipped_bytes.values()) == s.bytes_skipped


# what each capture decodes to, pinned before the field checks (values outside NMEA 0183 are
# dropped) and the comment rule (a comment ends where a NovAtel log starts) came in: real
# receivers' output, cold-boot defaults included, must not change
DECODED = {  # name: (messages per kind, frames, drop reasons, skipped per kind)
    "gp-320fw": ({"fix": 19}, 26, {"nmea_checksum": 31, "truncated": 7}, {"comment": 15}),
    "mtk-3301": ({"fix": 11}, 22, {"truncated": 3}, {"comment": 17}),
    "zed-f9p": ({"fix": 36}, 72, {}, {"comment": 12, "ubx": 106}),
    "zed-f9t": ({}, 0, {}, {"comment": 11, "rtcm3": 182, "ubx": 136}),
    "neo-m9n": ({"fix": 90}, 171, {}, {"ubx": 160}),
    "novatel": ({"bestpos": 40, "fix": 40}, 120, {}, {}),
}


@pytest.mark.parametrize("name", sorted(STREAMS))
def test_real_captures_decode_as_before_the_field_checks(name: str) -> None:
    msgs, dec = decode_all(STREAMS[name])
    s = dec.stream_stats
    kinds, frames, reasons, skipped = DECODED[name]
    assert collections.Counter(m.kind for m in msgs) == kinds
    assert (s.frames, s.reasons, s.skipped_counts) == (frames, reasons, skipped)
    if name == "mtk-3301":  # its cold-boot position 8960.000000 (89 deg 60') is the pole
        poles = [m for m in msgs if isinstance(m, Fix) and m.lat == 90.0]
        assert len(poles) == 6 and not any(m.has_position for m in poles)


@pytest.mark.parametrize("name", sorted(STREAMS))
def test_every_sentence_pynmeagps_reads_is_read(name: str) -> None:
    data = STREAMS[name]
    theirs: collections.Counter[bytes] = collections.Counter()
    for raw, msg in NMEAReader(io.BytesIO(data), quitonerror=0):
        if raw is not None and msg is not None:
            theirs[raw.rstrip(b"\r\n")] += 1
    mine = collections.Counter(reference_sentences(data))
    msgs, dec = decode_all(data)
    assert not theirs - mine  # the reference scan is at least as good as pynmeagps...
    assert not gga_rmc(list(theirs.elements())) - decoded_gga_rmc(msgs)  # ...and so is fieldnav
    valid = dec.stream_stats.frames + dec.stream_stats.ignored
    assert valid == mine.total() + sum(1 for line in data.splitlines() if line[:1] == b"#"
                                       and line[1:2].isalpha())  # + NovAtel logs


def test_zed_f9p_capture_of_the_issue() -> None:
    """The u-blox stream of issue 13 (the old line framer kept 1 of these 36 RMC)."""
    msgs, dec = decode_all(F9P)
    s = dec.stream_stats
    fixes = [m for m in msgs if isinstance(m, Fix)]
    assert len(fixes) == 36 and all(f.sentences == ("RMC", "GGA") for f in fixes)
    assert all(f.has_position and f.talker == "GN" and f.date == "2019-04-12" for f in fixes)
    assert [f.utc_s for f in fixes] == [1 * 3600 + 19 * 60 + sec for sec in range(3, 39)]
    assert s.counts == {"RMC": 36, "VTG": 36, "GGA": 36, "GLL": 36}
    ubx = reference_ubx(F9P)
    assert s.skipped_counts["ubx"] == len(ubx) == 106
    assert s.skipped_bytes["ubx"] == sum(size for _, size in ubx)
    assert sum(b"#" in F9P[i : i + n] for i, n in ubx) == 72  # the bytes that broke the old one
    assert s.skipped_counts["comment"] == 12  # gpsd's header lines, not NovAtel logs
    # all that is left unnamed: the capture starts inside a UBX packet, cut after gpsd's header
    head_end = F9P.index(b"details.\n#\n") + len(b"details.\n#\n")
    assert s.skipped_bytes["comment"] == head_end
    assert s.skipped_bytes["noise"] == ubx[0][0] - head_end == 377
    assert s.dropped == 0


@pytest.mark.parametrize("name,kinds", [("zed-f9t", {"ubx", "rtcm3"}), ("neo-m9n", {"ubx"})])
def test_binary_packets_named_and_counted(name: str, kinds: set[str]) -> None:
    data = STREAMS[name]
    _, dec = decode_all(data)
    s = dec.stream_stats
    ubx, rtcm = reference_ubx(data), reference_rtcm3(data)
    assert s.skipped_counts.get("ubx", 0) == len(ubx) and s.skipped_counts.get("rtcm3", 0) == len(
        rtcm)
    assert {k for k in s.skipped_counts if k != "comment"} == kinds
    assert s.skipped_bytes.get("noise", 0) < 0.005 * len(data)  # every packet is recognised
    assert s.dropped == 0


@FAST
@given(st.sampled_from(["zed-f9p", "zed-f9t", "neo-m9n", "gp-320fw"]),
       st.lists(st.integers(0, 70_000), max_size=30))
def test_real_streams_any_chunking_same_result(name: str, cuts: list[int]) -> None:
    data = STREAMS[name]
    whole, dec_whole = decode_all(data)
    dec = NmeaDecoder()
    out: list[NmeaMessage] = []
    prev = 0
    for p in [*sorted({c for c in cuts if c <= len(data)}), len(data)]:
        out += dec.feed(data[prev:p])
        prev = p
    out += dec.flush()
    assert out == whole
    assert dec.stream_stats.as_dict() == dec_whole.stream_stats.as_dict()


# -- the failure modes, one by one, on real bytes -----------------------------------------------


def real_ubx_with(byte: bytes) -> bytes:
    i, size = next((i, n) for i, n in reference_ubx(F9P) if byte in F9P[i : i + n])
    return F9P[i : i + size]


RMC = next(s for s in reference_sentences(F9P) if s[3:6] == b"RMC") + b"\r\n"
GGA = next(s for s in reference_sentences(F9P) if s[3:6] == b"GGA") + b"\r\n"


@pytest.mark.parametrize("marker", [b"#", b"$", b"\n", b"\r"])
def test_binary_packet_holding_a_framing_byte_before_a_sentence(marker: bytes) -> None:
    pkt = real_ubx_with(marker)
    for data in (pkt + RMC + GGA, pkt + b"\r\n" + RMC + GGA, b"\n" + pkt + RMC + GGA):
        msgs, dec = decode_all(data)
        assert [m.sentences for m in msgs if isinstance(m, Fix)] == [("RMC", "GGA")]
        assert dec.stream_stats.skipped_counts["ubx"] == 1 and dec.stream_stats.dropped == 0


def test_truncated_sentence_directly_followed_by_a_complete_one() -> None:
    cut = RMC[:40]
    for data in (cut + RMC + GGA, GGA[:30] + b"#BESTPOSA,COM1,0" + RMC + GGA,
                 novatel_log("TIMEA,COM1,0;VALID")[:18] + RMC + GGA):
        msgs, dec = decode_all(data)
        assert [m.sentences for m in msgs if isinstance(m, Fix)] == [("RMC", "GGA")]
        assert dec.stream_stats.reasons["truncated"] >= 1
        assert dec.stream_stats.accounted() == len(data)
    # the same in a real receiver's output: GPS-320FW lines like "$GPGSA,...*1E$GPRMC,...*44"
    msgs, _ = decode_all(GP320)
    rmc_lines = [line for line in GP320.splitlines() if b"$GPRMC" in line and not
                 line.startswith(b"$GPRMC")]
    assert len(rmc_lines) >= 2
    got = decoded_gga_rmc(msgs)
    for line in rmc_lines:
        i = line.index(b"$GPRMC")
        assert got[line[i:]] == 1


def test_bogus_binary_length_does_not_delay_a_sentence() -> None:
    """A UBX header claiming 8 kB (or 64 kB) must not hold back the sentences after it."""
    dec = NmeaDecoder()
    for header in (b"\xb5b\x02\x15\xff\x1f", b"\xb5b\x02\x15\xff\xff", b"\xd3\x03\xff"):
        out = dec.feed(header + RMC + GGA)
        assert [m.sentences for m in out if isinstance(m, Fix)] == [("RMC", "GGA")]


def test_a_sentence_is_emitted_as_soon_as_it_ends() -> None:
    dec = NmeaDecoder()
    assert dec.feed(RMC) == []  # waits for its GGA (epoch rule), not for more bytes
    assert len(dec.feed(GGA)) == 1
    assert dec.feed(RMC[:-2]) == [] and len(dec.feed(GGA)) == 1  # no CRLF: ends at the next "$"


# -- gpsd-style comments ------------------------------------------------------------------------


def test_comment_lines_are_not_novatel_logs() -> None:
    for data in (MTK, GP320):
        _, dec = decode_all(data)
        s = dec.stream_stats
        n_comments = sum(1 for line in data.splitlines() if line.startswith(b"#"))
        assert s.skipped_counts["comment"] == n_comments
        assert not any(r.startswith("novatel") for r in s.reasons)
    data = (b"# Name: x\r\n# Submitter: K\xc3\xa9vin\n#\n" + novatel_log("TIMEA,COM1,0;VALID")
            + b"# $GPGGA in a comment\n" + RMC + GGA)
    msgs, dec = decode_all(data)
    s = dec.stream_stats
    assert s.counts["TIMEA"] == 1 and len(msgs) == 1 and s.dropped == 0
    assert s.skipped_counts["comment"] == 4


NOVATEL_LINES = NOVATEL.splitlines(keepends=True)
BESTPOSA = next(line for line in NOVATEL_LINES if line.startswith(b"#BESTPOSA"))
TIMEA = next(line for line in NOVATEL_LINES if line.startswith(b"#TIMEA"))


@pytest.mark.parametrize("stray", [b"#", b"#B", b"##", b"#BESTPOSA", b"#\xff", b"\x00#",
                                   b"# Name: a comment, then "])
@pytest.mark.parametrize("log", [BESTPOSA, TIMEA], ids=["BESTPOSA", "TIMEA"])
def test_stray_hash_before_a_novatel_log_costs_only_itself(stray: bytes, log: bytes) -> None:
    """A "#" (or "#"-fragment) at a line's start is no comment that runs over the log after it."""
    for data in (b"\r\n" + stray + log, stray + log, RMC + stray + log):
        msgs, dec = decode_all(data)
        s = dec.stream_stats
        assert s.counts[log[1 : log.index(b",")].decode()] == 1
        assert len([m for m in msgs if m.kind == "bestpos"]) == (log is BESTPOSA)
        assert s.dropped == 0 and s.accounted() == len(data)
        assert s.bytes_skipped == len(data) - len(log) - len(RMC) * data.startswith(RMC)
        assert sum(s.skipped_counts.values()) <= 1  # one comment at most, never the log


@pytest.mark.parametrize("garbage", [b"#", b"#B", b"#BEST", b"##", b"#\xff", b"\x00#",
                                     b"#BESTPOSA,ICOM1,0", b"$GP", b"# x\r\n#"])
def test_garbage_before_every_line_of_the_novatel_capture_costs_only_itself(
        garbage: bytes) -> None:
    """The real NovAtel stream with junk before each of its 122 lines: every message stays."""
    clean, dec_clean = decode_all(NOVATEL)
    data = b"".join(garbage + line for line in NOVATEL_LINES)
    check_total(data, 1)  # byte by byte, as a slow port delivers it: the same result
    msgs, dec = decode_all(data)
    s, c = dec.stream_stats, dec_clean.stream_stats
    assert msgs == clean  # 40 fixes, 40 BESTPOSA: the same values, the same raw bytes
    assert (s.counts, s.bytes_framed) == (c.counts, c.bytes_framed)  # TIMEA too
    assert s.bytes_skipped + s.bytes_dropped == len(garbage) * len(NOVATEL_LINES)
    assert not any(r.startswith(("novatel", "nmea")) for r in s.reasons)  # only the junk's own


@FAST
@given(st.lists(st.tuples(st.integers(0, len(NOVATEL_LINES)), st.lists(st.sampled_from([
    b"#", b"##", b"#B", b"#BESTPOSA", b"#BESTPOSA,ICOM1,0", b"#TIMEA,", b"$", b"$GP", b"$GPGGA,1",
    b"A,", b";", b",", b"\r", b"\n", b"\r\n", b"\x00", b"\xff", b"# Name: x", b"\xc3\xa9",
    b"\xb5b", b"\xd3\x00"]), min_size=1, max_size=6)), max_size=20), st.integers(0, 40))
def test_fuzz_junk_inserted_into_the_novatel_capture(inserts: list[tuple[int, list[bytes]]],
                                                     chunk: int) -> None:
    """Junk without a "*" can never be a frame: whatever it is, it costs only its own bytes."""
    lines = list(NOVATEL_LINES)
    junk = 0
    for at, tokens in sorted(inserts, reverse=True):
        lines.insert(at, b"".join(tokens))
        junk += len(lines[at])
    data = b"".join(lines)
    check_total(data, chunk)
    clean, dec_clean = decode_all(NOVATEL)
    msgs, dec = decode_all(data)
    assert msgs == clean and dec.stream_stats.counts == dec_clean.stream_stats.counts
    assert dec.stream_stats.bytes_skipped + dec.stream_stats.bytes_dropped == junk


def test_binary_that_looks_like_a_frame_start_is_not_dropped() -> None:
    """Bytes met inside real UBX packets: "#tA," (in the full ZED-F9P capture), "$GN", "#\\n"."""
    for junk in (b"\xb8#tA,\x1bZ", b"\x00$GN\x01", b"#\n\x00", b"$\r\n", b"\xff#\xff$"):
        msgs, dec = decode_all(junk + RMC + GGA)
        assert len(msgs) == 1 and dec.stream_stats.dropped == 0
        assert dec.stream_stats.bytes_skipped == len(junk)


def test_hash_inside_a_line_or_binary_is_not_a_comment() -> None:
    pkt = real_ubx_with(b"\n#")  # a "#" right after a 0x0A byte inside binary data
    msgs, dec = decode_all(pkt + RMC + GGA)
    assert len(msgs) == 1 and "comment" not in dec.stream_stats.skipped_counts
    assert dec.stream_stats.skipped_counts["ubx"] == 1


# -- dates: two-digit years and receiver defaults (issue 11) ------------------------------------


def rmc_with_date(ddmmyy: str) -> bytes:
    return nmea_sentence(f"GPRMC,120000.00,A,4807.0380,N,01131.0000,E,0.0,0.0,{ddmmyy},,,A")


@pytest.mark.parametrize("ddmmyy,iso,trusted", [
    ("060180", "1980-01-06", False),  # u-blox cold-boot default (GPS epoch)
    ("010180", "1980-01-01", False),
    ("050180", "1980-01-05", False),  # MediaTek / SiRF default (see the MTK capture)
    ("220899", "1999-08-22", False),  # a receiver hit by the 2019 week rollover
    ("010100", "2000-01-01", True),
    ("120419", "2019-04-12", True),
    ("291224", "2024-12-29", True),
    ("311279", "2079-12-31", True),
])
def test_two_digit_year_rule(ddmmyy: str, iso: str, trusted: bool) -> None:
    (fix,), _ = decode_all(rmc_with_date(ddmmyy))
    assert isinstance(fix, Fix)
    assert fix.date == iso and fix.date_trusted is trusted
    assert fix.to_json()["date_trusted"] is trusted
    if trusted:
        assert fix.utc_datetime == dt.datetime.fromisoformat(iso).replace(hour=12, tzinfo=dt.UTC)
    else:
        assert fix.utc_datetime is None


def test_cold_boot_capture_default_dates_not_trusted() -> None:
    msgs, _ = decode_all(MTK)
    dates = [(m.date, m.date_trusted) for m in msgs if isinstance(m, Fix) and m.date]
    assert {d for d, _ in dates} == {"1980-01-05", "1980-01-12", "2008-08-23"}
    assert all(t == (d == "2008-08-23") for d, t in dates)
    assert sum(t for _, t in dates) == 5
    last = next(m for m in reversed(msgs) if isinstance(m, Fix) and m.date_trusted)
    assert last.utc_datetime is not None and last.utc_datetime.year == 2008


def test_gga_alone_has_no_trusted_date() -> None:
    (fix,), _ = decode_all(encode_gga(utc_s=1.0, lat=1.0, lon=2.0, alt=3.0, quality=1, sats=5,
                                      hdop=1.0))
    assert isinstance(fix, Fix) and fix.date is None and not fix.date_trusted
    assert fix.utc_datetime is None
    (fix,), _ = decode_all(encode_rmc(utc_s=1.0, valid=True, lat=1.0, lon=2.0, speed_m_s=0.0,
                                      course_deg=0.0, date=None))
    assert isinstance(fix, Fix) and not fix.date_trusted


@pytest.mark.parametrize("name", ["neo-m9n", "gp-320fw", "novatel"])
def test_one_byte_at_a_time_same_as_whole(name: str) -> None:
    """Fed whole, most sentences take the one-match fast path; fed byte by byte, none can."""
    data = STREAMS[name]
    whole, dec_whole = decode_all(data)
    dec = NmeaDecoder()
    out: list[NmeaMessage] = []
    for i in range(len(data)):
        out += dec.feed(data[i : i + 1])
    out += dec.flush()
    assert out == whole and dec.stream_stats.as_dict() == dec_whole.stream_stats.as_dict()


@FAST
@given(st.sampled_from(["zed-f9p", "zed-f9t", "neo-m9n"]), st.data())
def test_fuzz_slices_of_real_binary_streams(name: str, draw: st.DataObject) -> None:
    """Random windows of the real mixed streams, bit-flipped and chunked: total and accounted."""
    data = STREAMS[name]
    start = draw.draw(st.integers(0, len(data) - 1))
    piece = bytearray(data[start : start + draw.draw(st.integers(0, 4000))])
    for _ in range(draw.draw(st.integers(0, 6)) if piece else 0):
        piece[draw.draw(st.integers(0, len(piece) - 1))] ^= 1 << draw.draw(st.integers(0, 7))
    check_total(bytes(piece), draw.draw(st.integers(0, 64)))
