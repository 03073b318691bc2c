"""NMEA / NovAtel codec: the real capture, hand-decoded values, chunking, round trips, fuzzing."""

from __future__ import annotations

import functools
import json
import math
import operator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldnav.devices.gnss.kind import position
from fieldnav.devices.gnss.nmea import (
    KNOT_M_S,
    BestPos,
    Fix,
    NmeaDecoder,
    NmeaMessage,
    encode_bestposa,
    encode_fix,
    encode_gga,
    encode_rmc,
    nmea_checksum,
    nmea_sentence,
    novatel_crc32,
    novatel_log,
)
from fieldnav.devices.kind import SiteFrame

CAPTURE = (Path(__file__).parent.parent / "fixtures" / "novatel-nmea-and-ascii.txt").read_bytes()
LINES = CAPTURE.splitlines(keepends=True)
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def decode_all(data: bytes) -> tuple[list[NmeaMessage], NmeaDecoder]:
    dec = NmeaDecoder()
    return dec.feed(data) + dec.flush(), dec


def ref_crc32(data: bytes) -> int:
    """Bit-by-bit NovAtel CRC (reflected 0xEDB88320, init 0, no final XOR), independent of zlib."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc


def dm_to_deg(value: str, hemi: str) -> float:
    dot = value.index(".")
    deg = float(value[: dot - 2]) + float(value[dot - 2 :]) / 60.0
    return -deg if hemi in "SW" else deg


# -- the real capture ---------------------------------------------------------------------------


def test_capture_decodes_completely_with_independent_counts() -> None:
    kinds = [line[:6] for line in LINES]
    n_gga, n_rmc = kinds.count(b"$GPGGA"), kinds.count(b"$GPRMC")
    n_best, n_time = kinds.count(b"#BESTP"), kinds.count(b"#TIMEA")
    assert (n_gga, n_rmc, n_best, n_time) == (40, 40, 40, 2)  # as counted with grep
    assert n_gga + n_rmc + n_best + n_time == len(LINES)
    epochs = {line.split(b",")[1] for line in LINES if line[3:6] in (b"GGA", b"RMC")}

    msgs, dec = decode_all(CAPTURE)
    s = dec.stream_stats
    assert s.counts == {"GGA": n_gga, "RMC": n_rmc, "BESTPOSA": n_best, "TIMEA": n_time}
    assert s.dropped == 0 and s.bytes_skipped == 0
    assert s.frames == n_gga + n_rmc + n_best and s.ignored == n_time
    assert s.accounted() == len(CAPTURE) == s.bytes_framed
    fixes = [m for m in msgs if isinstance(m, Fix)]
    assert len(fixes) == len(epochs) == 40
    assert all(f.sentences in (("GGA", "RMC"), ("RMC", "GGA")) for f in fixes)
    assert all(f.has_position for f in fixes)
    assert sum(isinstance(m, BestPos) for m in msgs) == n_best
    # every byte of the capture is in exactly one message, except the ignored TIMEA logs
    used = sum(len(m.raw) for m in msgs)
    assert used == len(CAPTURE) - sum(len(x) for x in LINES if x.startswith(b"#TIMEA"))


def test_every_capture_checksum_verified_independently() -> None:
    for line in LINES:
        body = line.rstrip(b"\r\n")
        content, _, check = body[1:].rpartition(b"*")
        if body[:1] == b"$":
            assert functools.reduce(operator.xor, content, 0) == int(check, 16)
            assert nmea_checksum(content) == int(check, 16)
        else:
            assert ref_crc32(content) == int(check, 16) == novatel_crc32(content)


def test_hand_decoded_gga_and_rmc_match_the_fix() -> None:
    gga = next(x for x in LINES if x.startswith(b"$GPGGA")).decode().strip()
    f = gga.split("*")[0].split(",")
    rmc = next(x for x in LINES if x.startswith(b"$GPRMC," + f[1].encode())).decode().strip()
    r = rmc.split("*")[0].split(",")
    hh, mm, ss = int(f[1][:2]), int(f[1][2:4]), float(f[1][4:])
    msgs, _ = decode_all(CAPTURE)
    fix = next(m for m in msgs if isinstance(m, Fix))
    assert fix.utc_s == pytest.approx(hh * 3600 + mm * 60 + ss)
    assert fix.quality == int(f[6]) and fix.sats == int(f[7]) and fix.hdop == float(f[8])
    assert fix.alt == float(f[9])
    # lat/lon come from the more precise RMC; the GGA agrees to its 4 decimals of minutes
    assert fix.lat == pytest.approx(dm_to_deg(r[3], r[4]), abs=1e-9)
    assert fix.lon == pytest.approx(dm_to_deg(r[5], r[6]), abs=1e-9)
    assert fix.lat == pytest.approx(dm_to_deg(f[2], f[3]), abs=0.0001 / 60)
    assert fix.lon == pytest.approx(dm_to_deg(f[4], f[5]), abs=0.0001 / 60)
    assert fix.speed_m_s == pytest.approx(float(r[7]) * 1852 / 3600)
    assert fix.course_deg == float(r[8])
    assert fix.date == f"20{r[9][4:6]}-{r[9][2:4]}-{r[9][0:2]}"
    j = fix.to_json()
    json.dumps(j)
    for key in ("kind", "lat", "lon", "alt", "quality", "sats", "hdop", "speed_m_s", "course_deg"):
        assert key in j
    assert j["kind"] == "fix" and fix.kind == "fix"


def test_hand_decoded_bestposa() -> None:
    line = next(x for x in LINES if x.startswith(b"#BESTPOSA")).decode().strip()
    head, data = line[1:].split("*")[0].split(";")
    h, d = head.split(","), data.split(",")
    bp = next(m for m in decode_all(CAPTURE)[0] if isinstance(m, BestPos))
    assert (bp.gps_week, bp.gps_seconds) == (int(h[5]), float(h[6]))
    assert (bp.lat, bp.lon, bp.height) == (float(d[2]), float(d[3]), float(d[4]))
    assert (bp.lat_std_m, bp.lon_std_m, bp.height_std_m) == (float(d[7]), float(d[8]), float(d[9]))
    assert bp.solution_status == "SOL_COMPUTED" and bp.has_position
    assert bp.to_json()["kind"] == "bestpos"


# -- flags, drops, talkers, epochs --------------------------------------------------------------


def test_quality_zero_and_status_v_mean_no_position() -> None:
    bad_q = encode_gga(utc_s=10.0, lat=1.0, lon=2.0, alt=3.0, quality=0, sats=0, hdop=None)
    ok_r = encode_rmc(utc_s=10.0, valid=True, lat=1.0, lon=2.0, speed_m_s=0, course_deg=0,
                      date="2020-01-02")
    ok_q = encode_gga(utc_s=11.0, lat=1.0, lon=2.0, alt=3.0, quality=1, sats=9, hdop=0.9)
    void = encode_rmc(utc_s=11.0, valid=False, lat=None, lon=None, speed_m_s=None,
                      course_deg=None, date="2020-01-02")
    good = encode_gga(utc_s=12.0, lat=1.0, lon=2.0, alt=3.0, quality=4, sats=9, hdop=0.9)
    msgs, _ = decode_all(bad_q + ok_r + ok_q + void + good)
    assert [m.has_position for m in msgs if isinstance(m, Fix)] == [False, False, True]
    assert msgs[1].to_json()["has_position"] is False


def test_bad_checksum_dropped_counted_never_used() -> None:
    gga = next(x for x in LINES if x.startswith(b"$GPGGA"))
    corrupt = gga.replace(b",08,", b",09,")  # same checksum digits: now wrong
    best = next(x for x in LINES if x.startswith(b"#BESTPOSA"))
    corrupt_best = best.replace(b"2.1423", b"2.1424")
    msgs, dec = decode_all(corrupt + corrupt_best + gga)
    assert dec.stream_stats.reasons == {"nmea_checksum": 1, "novatel_crc": 1}
    assert dec.stream_stats.dropped == 2
    assert [m.sats for m in msgs if isinstance(m, Fix)] == [8]
    assert not any(isinstance(m, BestPos) for m in msgs)
    assert dec.stream_stats.accounted() == len(corrupt + corrupt_best + gga)


def test_noise_between_frames_is_skipped_and_named_never_dropped() -> None:
    gga = next(x for x in LINES if x.startswith(b"$GPGGA"))
    data = b"\x00\xffnoise\r\n" + b"junk" + gga + b"\r\n" + b"more junk\n"
    msgs, dec = decode_all(data)
    s = dec.stream_stats
    assert s.dropped == 0 and s.reasons == {}  # noise is not a frame: nothing was dropped
    assert s.bytes_skipped == len(data) - len(gga) == s.skipped_bytes["noise"]
    assert len(msgs) == 1 and isinstance(msgs[0], Fix) and msgs[0].raw == gga
    assert s.accounted() == len(data)


# -- checksum-valid but impossible: fields outside what NMEA 0183 defines ----------------------


def gga_with(**fields: str) -> bytes:
    """NMEA's textbook GGA (48 07.038' N, 11 31.000' E at 12:35:19) with some fields replaced."""
    f = {"time": "123519", "lat": "4807.038", "ns": "N", "lon": "01131.000", "ew": "E",
         "quality": "1", "sats": "08", "hdop": "0.9", "alt": "545.4", **fields}
    return nmea_sentence("GPGGA,{time},{lat},{ns},{lon},{ew},{quality},{sats},{hdop},{alt},M,"
                         "46.9,M,,".format(**f))


def rmc_with(**fields: str) -> bytes:
    """The RMC of the same epoch, with some fields replaced."""
    f = {"time": "123519", "lat": "4807.038", "ns": "N", "lon": "01131.000", "ew": "E",
         "speed": "022.4", "course": "084.4", "date": "230394", **fields}
    return nmea_sentence("GPRMC,{time},A,{lat},{ns},{lon},{ew},{speed},{course},{date},003.1,W"
                         .format(**f))


IMPOSSIBLE = {  # id: (a sentence with a correct checksum, the reason it is dropped for)
    "lat-99-degrees": (gga_with(lat="9959.000"), "nmea_bad_latitude"),  # the issue's sentence
    "lat-60.5-minutes": (gga_with(lat="4860.500"), "nmea_bad_latitude"),
    "lat-past-the-pole": (gga_with(lat="9000.001"), "nmea_bad_latitude"),
    "lat-signed": (gga_with(lat="-4807.038", ns="S"), "nmea_bad_latitude"),
    "lat-exponent": (gga_with(lat="48e1"), "nmea_bad_latitude"),  # pynmeagps: silently no lat
    "lat-no-hemisphere": (gga_with(ns=""), "nmea_bad_latitude"),  # pynmeagps: silently north
    "lon-199-degrees": (gga_with(lon="19931.000"), "nmea_bad_longitude"),
    "lon-past-180": (gga_with(lon="18000.001"), "nmea_bad_longitude"),
    "lon-hemisphere-x": (gga_with(ew="X"), "nmea_bad_longitude"),
    "rmc-lat-99-degrees": (rmc_with(lat="9959.000"), "nmea_bad_latitude"),
    "rmc-lon-199-degrees": (rmc_with(lon="19931.000"), "nmea_bad_longitude"),
    "quality-9": (gga_with(quality="9"), "nmea_bad_quality"),
    "quality-negative": (gga_with(quality="-1"), "nmea_bad_quality"),
    "sats-99": (gga_with(sats="99"), "nmea_bad_satellites"),
    "sats-negative": (gga_with(sats="-1"), "nmea_bad_satellites"),
    "hdop-nan": (gga_with(hdop="nan"), "nmea_bad_hdop"),
    "hdop-inf": (gga_with(hdop="inf"), "nmea_bad_hdop"),
    "hdop-negative": (gga_with(hdop="-1"), "nmea_bad_hdop"),
    "alt-nan": (gga_with(alt="nan"), "nmea_bad_altitude"),
    "alt-inf": (gga_with(alt="-inf"), "nmea_bad_altitude"),
    "alt-overflow": (gga_with(alt="1e999"), "nmea_bad_altitude"),
    "time-99h": (gga_with(time="999999"), "nmea_bad_time"),
    "time-24h": (gga_with(time="240000"), "nmea_bad_time"),
    "time-exponent": (gga_with(time="1e5"), "nmea_bad_time"),
    "speed-nan": (rmc_with(speed="nan"), "nmea_bad_speed"),
    "speed-negative": (rmc_with(speed="-1.0"), "nmea_bad_speed"),
    "course-inf": (rmc_with(course="inf"), "nmea_bad_course"),
    "course-past-360": (rmc_with(course="360.5"), "nmea_bad_course"),
    "date-32nd": (rmc_with(date="320194"), "nmea_bad_date"),
    "date-29-feb-2023": (rmc_with(date="290223"), "nmea_bad_date"),
    "date-4-digits": (rmc_with(date="1194"), "nmea_bad_date"),  # strptime would read 1994-01-01
}


@pytest.mark.parametrize("bad,reason", IMPOSSIBLE.values(), ids=IMPOSSIBLE.keys())
def test_impossible_field_dropped_counted_and_the_next_sentence_used(bad: bytes,
                                                                     reason: str) -> None:
    good = gga_with() + rmc_with()
    msgs, dec = decode_all(bad + good)
    s = dec.stream_stats
    assert s.reasons == {reason: 1} and s.dropped == 1 and s.bytes_dropped == len(bad)
    assert s.frames == 2 and s.accounted() == len(bad + good) == s.bytes_dropped + s.bytes_framed
    (fix,) = msgs  # the valid epoch right after it, whole
    assert isinstance(fix, Fix) and fix.raw == good and fix.sentences == ("GGA", "RMC")
    assert fix.has_position and fix.lat == pytest.approx(48.1173) and fix.sats == 8


def test_the_issues_impossible_sentences_never_become_a_position() -> None:
    """The sentences of the report, each with a correct checksum: none is a fix, each counted."""
    bad = (gga_with(lat="9959.000", lon="19931.000") + rmc_with(lat="9959.000", lon="19931.000")
           + gga_with(alt="nan") + gga_with(hdop="inf", alt="1e999")
           + gga_with(time="999999", quality="9", sats="99", hdop="-1")
           + rmc_with(date="320194") + gga_with(time="1e5", lat="48e1", lon="011e2")
           + gga_with(lat="-4807.038", ns="S", lon="01131.000", ew="W"))
    frame = SiteFrame((48.1173, 11.5166667), 0.0)
    msgs, dec = decode_all(bad + gga_with() + rmc_with())
    assert dec.stream_stats.dropped == 8 and dec.stream_stats.reasons == {
        "nmea_bad_latitude": 3, "nmea_bad_altitude": 1, "nmea_bad_hdop": 1, "nmea_bad_time": 2,
        "nmea_bad_date": 1}
    samples = [position(frame, 1.0, m) for m in msgs if isinstance(m, Fix)]
    assert len(samples) == 1 and samples[0].valid and samples[0].hdop == 0.9
    assert math.hypot(samples[0].east, samples[0].north) < 1.0  # at the datum, not 99 N 199 E


@pytest.mark.parametrize("sentence", [
    gga_with(lat="9000.0000"),  # the pole
    gga_with(lat="8960.000000"),  # 89 deg 60': MediaTek's cold-boot default, the pole again
    gga_with(lat="4860.0000"),  # a rounding to 60' not carried into the degrees: 49 N
    gga_with(lon="18000.0000", ew="W"),
    gga_with(quality="0"), gga_with(quality="8"),  # 8: simulator mode
    gga_with(sats="00"), gga_with(sats="40"),  # NMEA writes 00-12; multi-GNSS receivers count on
    gga_with(hdop="0.0"), gga_with(hdop="99.99"),  # u-blox's "no DOP"
    gga_with(alt="-430.5"),  # the Dead Sea shore
    gga_with(time="235960.00"),  # a leap second
    gga_with(lat="", ns="", lon="", ew="", quality="0", sats="00", hdop="", alt=""),  # no fix
    rmc_with(course="360.00"),  # 359.996 printed with two decimals
    rmc_with(speed="0.0", course=""), rmc_with(date="290224"), rmc_with(date=""),
])
def test_fields_at_the_edges_of_nmea_are_still_used(sentence: bytes) -> None:
    """No limit stricter than the standard (nor than the receivers the captures come from)."""
    (fix,), dec = decode_all(sentence)
    assert isinstance(fix, Fix) and dec.stream_stats.dropped == 0
    assert fix.lat is None or -90.0 <= fix.lat <= 90.0
    assert fix.lon is None or -180.0 <= fix.lon <= 180.0


def test_any_talker_accepted() -> None:
    for talker in ("GN", "GL", "GA", "GP"):
        gga = encode_gga(utc_s=5.0, lat=-33.5, lon=151.25, alt=10.0, quality=1, sats=7, hdop=1.0,
                         talker=talker)
        rmc = encode_rmc(utc_s=5.0, valid=True, lat=-33.5, lon=151.25, speed_m_s=1.0,
                         course_deg=90.0, date="2024-02-29", talker=talker)
        (fix,), _ = decode_all(gga + rmc)
        assert isinstance(fix, Fix)
        assert fix.talker == talker and fix.lat == pytest.approx(-33.5) and fix.sats == 7


def test_epoch_rules_nothing_lost_nothing_duplicated() -> None:
    def g(t: float) -> bytes:
        return encode_gga(utc_s=t, lat=1.0, lon=2.0, alt=3.0, quality=1, sats=5, hdop=1.0)

    def r(t: float) -> bytes:
        return encode_rmc(utc_s=t, valid=True, lat=1.0, lon=2.0, speed_m_s=0.0, course_deg=0.0,
                          date="2020-01-01")

    dec = NmeaDecoder()
    assert [m.sentences for m in dec.feed(g(1) + r(1))] == [("GGA", "RMC")]  # complete: at once
    assert dec.feed(r(2)) == []  # waits for its GGA
    assert [m.sentences for m in dec.feed(g(2))] == [("RMC", "GGA")]
    assert dec.feed(g(3)) == []
    out = dec.feed(g(4))  # no RMC for 3: emitted alone when epoch 4 starts
    assert [(m.utc_s, m.sentences) for m in out] == [(3.0, ("GGA",))]
    out = dec.feed(g(4))  # a second GGA of the same time: the first is emitted, not replaced
    assert [(m.utc_s, m.sentences) for m in out] == [(4.0, ("GGA",))]
    assert [(m.utc_s, m.sentences) for m in dec.flush()] == [(4.0, ("GGA",))]
    assert dec.flush() == []


def test_line_without_newline_at_end_and_truncation() -> None:
    gga = next(x for x in LINES if x.startswith(b"$GPGGA")).rstrip(b"\r\n")
    msgs, dec = decode_all(gga)
    assert len(msgs) == 1 and dec.stream_stats.dropped == 0
    msgs, dec = decode_all(gga[:-5])
    assert msgs == [] and dec.stream_stats.reasons == {"truncated": 1}
    assert dec.stream_stats.accounted() == len(gga) - 5


def test_overlong_line_dropped_whole_in_any_chunking() -> None:
    gga = next(x for x in LINES if x.startswith(b"$GPGGA"))
    data = b"$GPGGA," + b"A" * 10000 + b"\r\n" + gga
    for step in (1, 7, 4096, len(data)):
        dec = NmeaDecoder()
        msgs: list[NmeaMessage] = []
        for i in range(0, len(data), step):
            msgs += dec.feed(data[i : i + step])
        msgs += dec.flush()
        assert dec.stream_stats.reasons == {"overlong": 1}
        assert len(msgs) == 1 and dec.stream_stats.accounted() == len(data)


# -- properties ---------------------------------------------------------------------------------


@FAST
@given(st.lists(st.integers(0, len(CAPTURE)), max_size=40))
def test_chunking_invariance(cuts: list[int]) -> None:
    whole, dec_whole = decode_all(CAPTURE)
    points = sorted(set(cuts))
    dec = NmeaDecoder()
    out: list[NmeaMessage] = []
    prev = 0
    for p in [*points, len(CAPTURE)]:
        out += dec.feed(CAPTURE[prev:p])
        prev = p
    out += dec.flush()
    assert out == whole
    assert dec.stream_stats.as_dict() == dec_whole.stream_stats.as_dict()


lat_st = st.floats(-89.9, 89.9)
lon_st = st.floats(-179.9, 179.9)


@FAST
@given(
    utc=st.integers(0, 8_639_999).map(lambda c: c / 100),
    lat=lat_st,
    lon=lon_st,
    alt=st.floats(-400, 9000),
    quality=st.integers(0, 8),
    sats=st.integers(0, 40),
    hdop=st.floats(0.5, 50),
    speed=st.floats(0, 100),
    course=st.floats(0, 359.99),
    valid=st.booleans(),
    date=st.dates(min_value=__import__("datetime").date(2000, 1, 1),
                  max_value=__import__("datetime").date(2079, 12, 31)),  # two-digit years
    talker=st.sampled_from(["GP", "GN", "GL"]),
)
def test_round_trip_fix(utc: float, lat: float, lon: float, alt: float, quality: int, sats: int,
                        hdop: float, speed: float, course: float, valid: bool,
                        date: object, talker: str) -> None:
    fix = Fix(utc_s=utc, date=str(date), lat=lat, lon=lon, alt=alt, quality=quality, sats=sats,
              hdop=hdop, speed_m_s=speed, course_deg=course, rmc_status="A" if valid else "V",
              has_position=valid and quality != 0, talker=talker, sentences=("GGA", "RMC"))
    raw = encode_fix(fix)
    (back,), dec = decode_all(raw)
    assert isinstance(back, Fix) and dec.stream_stats.dropped == 0
    assert back.raw == raw
    assert back.utc_s == pytest.approx(utc, abs=1e-6)
    assert back.lat == pytest.approx(lat, abs=1e-8) and back.lon == pytest.approx(lon, abs=1e-8)
    assert back.alt == pytest.approx(alt, abs=1e-3) and back.hdop == pytest.approx(hdop, abs=0.01)
    assert (back.quality, back.sats, back.talker, back.date) == (quality, sats, talker, str(date))
    assert back.speed_m_s == pytest.approx(speed, abs=1e-4 * KNOT_M_S)
    assert back.course_deg == pytest.approx(course, abs=0.01)
    assert (back.rmc_status, back.has_position) == (fix.rmc_status, fix.has_position)
    assert back.date_trusted


@FAST
@given(lat=lat_st, lon=lon_st, std=st.tuples(*[st.floats(0, 99)] * 3), week=st.integers(0, 4000),
       sec=st.integers(0, 604_799_999).map(lambda ms: ms / 1000), sats=st.integers(0, 60))
def test_round_trip_bestposa(lat: float, lon: float, std: tuple[float, float, float], week: int,
                             sec: float, sats: int) -> None:
    bp = BestPos(port="COM1", gps_week=week, gps_seconds=sec, time_status="FINESTEERING",
                 solution_status="SOL_COMPUTED", position_type="SINGLE", lat=lat, lon=lon,
                 height=12.5, undulation=-26.0, datum="WGS84", lat_std_m=std[0],
                 lon_std_m=std[1], height_std_m=std[2], diff_age_s=0.0, solution_age_s=0.0,
                 sats_tracked=sats, sats_used=sats)
    raw = encode_bestposa(bp)
    (back,), _ = decode_all(raw)
    assert isinstance(back, BestPos) and back.raw == raw
    assert back.lat == pytest.approx(lat, abs=1e-10) and back.lon == pytest.approx(lon, abs=1e-10)
    assert back.lat_std_m == pytest.approx(std[0], abs=1e-4)
    assert back.height_std_m == pytest.approx(std[2], abs=1e-4)
    assert (back.gps_week, back.sats_used) == (week, sats)
    assert back.gps_seconds == pytest.approx(sec, abs=1e-6)


def test_other_novatel_logs_and_sentences_skipped_cleanly() -> None:
    data = novatel_log("TIMEA,COM1,0,0.0,FINE,1,2.0,0,0,0;VALID,1") + nmea_sentence(
        "GPGSV,1,1,01,01,02,003,04") + nmea_sentence("PNVGX,1")
    msgs, dec = decode_all(data)
    assert msgs == [] and dec.stream_stats.dropped == 0 and dec.stream_stats.ignored == 3
    assert dec.stream_stats.counts == {"TIMEA": 1, "GSV": 1, "PNVGX": 1}
    assert dec.stream_stats.bytes_framed == len(data)


# -- fuzzing: never raises, always terminates, every byte accounted --------------------------


def check_total(data: bytes, chunk: int = 0) -> None:
    """Total: no exception of any kind (a CodecError on stream input is a bug too), every byte
    framed, dropped or skipped (and every skipped byte named), and the chunking changes nothing."""
    whole, dec_whole = decode_all(data)
    dec = NmeaDecoder()
    out: list[NmeaMessage] = []
    step = chunk or len(data) or 1
    for i in range(0, len(data), step):
        out += dec.feed(data[i : i + step])
    out += dec.flush()
    s = dec.stream_stats
    assert s.accounted() == len(data)
    assert sum(s.skipped_bytes.values()) == s.bytes_skipped
    assert out == whole and s.as_dict() == dec_whole.stream_stats.as_dict()
    assert sum(len(m.raw) for m in out) <= s.bytes_framed


@FAST
@given(st.binary(max_size=600), st.integers(0, 50))
def test_fuzz_random_bytes(data: bytes, chunk: int) -> None:
    check_total(data, chunk)


@FAST
@given(st.lists(st.sampled_from(LINES), max_size=12), st.data())
def test_fuzz_concatenations_truncations_bitflips(picks: list[bytes], draw: st.DataObject) -> None:
    data = bytearray(b"".join(picks))
    if data:
        for _ in range(draw.draw(st.integers(0, 4))):
            pos = draw.draw(st.integers(0, len(data) - 1))
            data[pos] ^= 1 << draw.draw(st.integers(0, 7))
        data = data[: draw.draw(st.integers(0, len(data)))]
    check_total(bytes(data), draw.draw(st.integers(0, 20)))


@FAST
@given(st.lists(st.sampled_from([b"$", b"#", b"*", b",", b";", b"\r", b"\n", b"GPGGA", b"RMC",
                                 b"BESTPOSA", b"00", b"ff", b"\xff", b"1.5", b"",
                                 b"\xb5b", b"\xb5", b"\xd3\x00", b"\x13", b"# Name: x",
                                 b"\xc3\xa9", b"*4F", LINES[0], LINES[1]]), max_size=60),
       st.integers(0, 20))
def test_fuzz_structured_tokens(tokens: list[bytes], chunk: int) -> None:
    check_total(b"".join(tokens), chunk)


@FAST
@given(st.lists(st.one_of(st.sampled_from(LINES), st.binary(max_size=30)), max_size=15),
       st.lists(st.integers(0, 2000), max_size=20))
def test_chunking_invariance_with_noise(parts: list[bytes], cuts: list[int]) -> None:
    data = b"".join(parts)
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
