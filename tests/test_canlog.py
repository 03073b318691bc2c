"""`fieldnav decode puma` of a bus recorded by a vendor's tool: Vector ASC and BLF, PEAK TRC,
read by python-can. The same Puma bus recorded in all four formats decodes to the same messages;
real files of those tools (python-can's test data) decode to the frame counts read off them
here; a damaged file decodes up to its damage and says where it stopped."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import can
import pytest

from tests.conftest import run_cli
from tests.test_candump import record_set_up_and_polls

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
SUFFIXES = (".log", ".asc", ".blf", ".trc")


def _messages(path: Path) -> tuple[list[dict], str]:  # type: ignore[type-arg]
    r = run_cli("decode", "puma", str(path), "--json")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    return [json.loads(line) for line in r.stdout.splitlines()], r.stderr


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One bus, the real driver setting two controllers up and polling them, written by
    python-can's candump, ASC, BLF and TRC writers at once."""
    out = tmp_path_factory.mktemp("bus")
    paths = {s: out / f"bus{s}" for s in SUFFIXES}
    record_set_up_and_polls([can.Logger(p) for p in paths.values()])
    return paths


def _what(msgs: list[dict]) -> list[tuple]:  # type: ignore[type-arg]
    return [(m["kind"], m["item"], m["device"], m.get("raw")) for m in msgs]


@pytest.mark.parametrize("suffix", SUFFIXES[1:])
def test_every_format_of_one_bus_decodes_to_the_same_messages(
        recorded: dict[str, Path], suffix: str) -> None:
    reference, _ = _messages(recorded[".log"])
    msgs, summary = _messages(recorded[suffix])
    assert len(reference) > 20 and _what(msgs) == _what(reference)
    # the formats keep time to 1 us (ASC, candump), 10 ns (BLF) or 0.1 ms (TRC) from their start
    first = (reference[0]["t"], msgs[0]["t"])
    for a, b in zip(reference, msgs, strict=True):
        assert abs((a["t"] - first[0]) - (b["t"] - first[1])) < 2e-4
    assert "0 frames dropped" in summary and "Traceback" not in summary
    kinds = {m["kind"] for m in msgs}
    assert {"puma_setting", "puma_request", "puma_status", "puma_command"} <= kinds


def test_the_text_lines_match_the_candump_ones(recorded: dict[str, Path]) -> None:
    """Without --json a vendor log prints the same line per message as a candump log."""
    text = run_cli("decode", "puma", str(recorded[".blf"]))
    ref = run_cli("decode", "puma", str(recorded[".log"]))
    assert text.returncode == 0 and ref.returncode == 0
    strip = [line.split(None, 2)[2] for line in text.stdout.splitlines()]  # time, channel
    assert strip == [line.split(None, 2)[2] for line in ref.stdout.splitlines()]
    assert "(Vector BLF)" in text.stderr


def test_a_real_vector_asc_log_counts_every_frame(tmp_path: Path) -> None:
    """CANalyzer 9's log (python-can's logfile.asc), frames read off its lines: 4 error frames
    (three `ErrorFrame` lines and a CAN FD one); 8 standard or remote frames (remote 100, 200,
    300; data 6F9, 6F8; CAN FD 300 and 4EE; the CAN FD 50005x with no data, i.e. remote); 8
    extended 18EBFF00x frames, not a Puma id. Statistic, status and J1939TP lines are not
    frames."""
    r = run_cli("decode", "puma", str(FIXTURES / "vector-canalyzer-logfile.asc"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert ("20 CAN frames (Vector ASC): no messages; 20 frames dropped (4 CAN error frame, "
            "8 not a Puma frame, 8 unknown id)") in r.stderr
    assert "none of its 20 CAN frames is a Puma one" in r.stderr


def test_a_real_peak_trc_log_counts_every_frame() -> None:
    """PEAK-Converter's TRC 2.1 (python-can's test_CanMessage_V2_1.trc), read off its lines:
    12 records, of which one `ST` (a status, not a frame); 7 data frames on the 8-digit (so
    extended) id 00000100, not a Puma id; 3 on the 4-digit standard id 0000 and one standard
    remote (`RR`) on 0704: not Puma frames."""
    r = run_cli("decode", "puma", str(FIXTURES / "peak-converter-v2.1.trc"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert ("11 CAN frames (PEAK TRC): no messages; 11 frames dropped (4 not a Puma frame, "
            "7 unknown id), 1 record that is not a frame skipped (1 ST)") in r.stderr


def _blf_objects(data: bytes) -> list[tuple[int, int]]:
    """(object type, CAN id) of every object in a BLF file's containers, walked here with
    struct and zlib from the format's headers: `LOGG` file header, `LOBJ` objects of type 10
    holding zlib-compressed objects; a CAN FD 64 message (type 101) has its id at byte 4."""
    assert data[:4] == b"LOGG"
    pos, inner = struct.unpack_from("<I", data, 4)[0], b""
    while pos + 16 <= len(data):
        sig, _hsize, _hver, size, kind = struct.unpack_from("<4sHHII", data, pos)
        assert sig == b"LOBJ"
        if kind == 10:
            inner += zlib.decompress(data[pos + 32:pos + size])
        pos += size + size % 4
    out, pos = [], 0
    while pos + 16 <= len(inner):
        sig, hsize, _hver, size, kind = struct.unpack_from("<4sHHII", inner, pos)
        assert sig == b"LOBJ"
        can_id = struct.unpack_from("<I", inner, pos + hsize + 4)[0] if kind == 101 else -1
        out.append((kind, can_id))
        pos += size + size % 4
    return out


def test_a_real_vector_blf_log_counts_every_frame() -> None:
    """A user's BLF (python-can issue 1905): 22 CAN FD frames on the standard id 0x6A9 and two
    objects that are not frames, found by walking its bytes here."""
    path = FIXTURES / "vector-canfd-issue-1905.blf"
    objects = _blf_objects(path.read_bytes())
    frames = [i for kind, i in objects if kind == 101]
    assert len(frames) == 22 and set(frames) == {0x6A9} and len(objects) == 24
    r = run_cli("decode", "puma", str(path))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "22 CAN frames (Vector BLF): no messages; 22 frames dropped (22 not a Puma frame)" \
        in r.stderr


def test_a_damaged_log_decodes_up_to_the_damage_and_says_so(
        recorded: dict[str, Path], tmp_path: Path) -> None:
    whole, _ = _messages(recorded[".asc"])
    lines = recorded[".asc"].read_bytes().splitlines(keepends=True)
    first = next(i for i, ln in enumerate(lines) if b" Rx " in ln or b" Tx " in ln)
    bad = tmp_path / "bad.asc"  # ten frames in, a line whose last field is not hex
    head = lines[first + 10].rstrip().rsplit(b" ", 1)[0]
    bad.write_bytes(b"".join(lines[:first + 10]) + head + b" ZZ\n" + b"".join(
        lines[first + 11:]))
    r = run_cli("decode", "puma", str(bad), "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    got = [json.loads(line) for line in r.stdout.splitlines()]
    assert _what(got) == _what(whole[:10])  # every frame before the damage
    assert "python-can's Vector ASC reader stopped after 10 frames: ValueError" in r.stderr
    assert "the frames before it are above" in r.stderr

    blf = recorded[".blf"].read_bytes()
    cut_short = f"the file is cut short: 300 of the {len(blf)} bytes its header gives"
    for size, says in ((10, "stopped after 0 frames"), (0, "stopped after 0 frames"),
                       (300, cut_short)):
        short = tmp_path / f"short{size}.blf"
        short.write_bytes(blf[:size])
        r = run_cli("decode", "puma", str(short))
        assert r.returncode == 1 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 2  # the summary, then one sentence


def test_a_stray_byte_in_a_note_and_an_unreadable_trc_line_cost_nothing_else(
        recorded: dict[str, Path], tmp_path: Path) -> None:
    whole, _ = _messages(recorded[".trc"])
    lines = recorded[".trc"].read_bytes().splitlines(keepends=True)
    body = next(i for i, ln in enumerate(lines) if not ln.startswith(b";"))
    odd = tmp_path / "odd.trc"
    odd.write_bytes(b"".join(lines[:body]) + b";   a note in Latin-1: \xe9t\xe9\n"
                    + b"".join(lines[body:body + 3]) + b"  17 cut\n" + b"".join(lines[body + 3:]))
    r = run_cli("decode", "puma", str(odd), "--json")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert _what([json.loads(line) for line in r.stdout.splitlines()]) == _what(whole)
    assert "1 line python-can could not read skipped" in r.stderr
    assert "TRCReader" not in r.stderr  # python-can's own warning is counted, not printed


def test_an_empty_vendor_log_says_it_holds_no_frames(tmp_path: Path) -> None:
    empty = tmp_path / "empty.asc"
    empty.write_bytes(b"")
    r = run_cli("decode", "puma", str(empty))
    assert r.returncode == 1 and "empty.asc: it holds no CAN frames (Vector ASC log)" in r.stderr
