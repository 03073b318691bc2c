"""`fieldnav decode` on the real captures, through a real subprocess."""

import json
import os
from collections import Counter
from pathlib import Path

from .conftest import FIXTURES, run_cli


def _decode(protocol: str, path: Path) -> tuple[list[dict], str]:  # type: ignore[type-arg]
    r = run_cli("decode", protocol, str(path), "--json")
    assert r.returncode == 0, r.stderr
    return [json.loads(line) for line in r.stdout.splitlines()], r.stderr


def _ddmm(text: str, hemi: str) -> float:
    head, minutes = text[: text.index(".") - 2], text[text.index(".") - 2 :]
    value = int(head) + float(minutes) / 60
    return -value if hemi in "SW" else value


def test_decode_nmea_capture_matches_the_text() -> None:
    path = FIXTURES / "novatel-nmea-and-ascii.txt"
    msgs, summary = _decode("nmea", path)
    kinds = Counter(m["kind"] for m in msgs)
    lines = path.read_text().splitlines()
    assert kinds["fix"] == sum(1 for ln in lines if "GGA," in ln) == 40
    assert kinds["bestpos"] == sum(1 for ln in lines if ln.startswith("#BESTPOSA")) == 40
    assert "0 frames dropped" in summary
    gga = next(ln for ln in lines if "GGA," in ln).split(",")
    fix = next(m for m in msgs if m["kind"] == "fix")
    assert abs(fix["alt"] - float(gga[9])) < 1e-9
    assert fix["quality"] == int(gga[6]) and fix["sats"] == int(gga[7])
    assert abs(fix["hdop"] - float(gga[8])) < 1e-9
    assert abs(fix["lat"] - _ddmm(gga[2], gga[3])) < 1e-6  # RMC's extra digits may refine it
    assert abs(fix["lon"] - _ddmm(gga[4], gga[5])) < 1e-6


def test_decode_mip_capture_counts_every_packet() -> None:
    path = FIXTURES / "microstrain-mip-stream.bin"
    msgs, summary = _decode("mip", path)
    data = path.read_bytes()
    # independent count: walk the framing by hand (sync, set, length, payload, checksum)
    i, packets = 0, 0
    while i + 4 <= len(data):
        assert data[i : i + 2] == b"\x75\x65"
        i += 4 + data[i + 3] + 2
        packets += 1
    assert i == len(data)
    assert len(msgs) == packets
    assert Counter(m["kind"] for m in msgs) == {"mip": packets - 1, "reply": 1}
    assert "0 frames dropped, 0 bytes skipped" in summary


def test_decode_cola_hex_capture_both_directions() -> None:
    msgs, summary = _decode("cola", FIXTURES / "sick-lms111-colab.hex")
    scans = [m for m in msgs if m["kind"] == "scan"]
    assert len(scans) == 175
    assert all(m["direction"] == "from_device" for m in scans)
    assert all(len(m["ranges_m"]) == 541 and m["step_deg"] == 0.5 for m in scans)
    requests = [m for m in msgs if m["direction"] == "to_device"]
    assert requests[0]["command"] == "SetAccessMode"
    assert "0 frames dropped" in summary


def test_decode_rosserial_capture_accounts_for_the_frame_it_does_not_decode() -> None:
    """A real Arduino's three frames: two messages, and the String topic fieldnav does not
    decode counted as unused (it had vanished from the summary)."""
    msgs, summary = _decode("rosserial", FIXTURES / "rosserial-arduino-helloworld.bin")
    assert [m["kind"] for m in msgs] == ["ros_time", "topic_info"]
    assert msgs[1]["topic_name"] == "chatter" and msgs[1]["buffer_size"] == 512
    assert ("120 bytes: 1 ros_time, 1 topic_info; 0 frames dropped, 0 bytes skipped, "
            "1 valid frame unused") in summary


def test_decode_garbage_and_missing_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 40)
    for protocol in ("nmea", "mip", "cola"):  # nothing decodes: say so and fail (issue 11)
        r = run_cli("decode", protocol, str(junk), "--json")
        assert r.returncode == 1 and "Traceback" not in r.stderr and r.stdout == ""
        assert "junk.bin" in r.stderr and "nothing in its 10240 bytes looks like" in r.stderr
    r = run_cli("decode", "mip", str(tmp_path / "none.bin"))
    assert r.returncode != 0 and "no such file" in r.stderr and "Traceback" not in r.stderr




def test_decode_says_when_there_was_nothing_or_nothing_survived(tmp_path: Path) -> None:
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    blank = tmp_path / "blank.txt"
    blank.write_bytes(b"\r\n  \n")
    for path, said in ((empty, "empty.bin: is empty: nothing to decode"),
                       (blank, "blank.txt: holds only white space (5 bytes): nothing to decode")):
        r = run_cli("decode", "nmea", str(path))
        assert r.returncode == 1 and said in r.stderr, r.stderr
        assert "no messages" not in r.stderr, r.stderr  # one sentence, no summary of nothing
    bad = tmp_path / "bad.nmea"  # checksums good, latitude past the pole: every frame dropped
    sentence = b"GPGGA,123519,9959.000,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
    checksum = 0
    for byte in sentence:
        checksum ^= byte
    bad.write_bytes(b"$" + sentence + b"*%02X\r\n" % checksum)
    r = run_cli("decode", "nmea", str(bad))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "1 nmea_bad_latitude" in r.stderr
    assert "bad.nmea: none of its 1 frame of NMEA 0183 decoded (why: above)" in r.stderr


def test_decode_refuses_a_pipe_or_device_instead_of_hanging(tmp_path: Path) -> None:
    fifo = tmp_path / "gnss.fifo"
    os.mkfifo(fifo)  # no writer: reading it would block for ever
    for path in (fifo, Path("/dev/zero")):  # /dev/zero would fill the memory
        r = run_cli("decode", "nmea", str(path), timeout=60)
        assert r.returncode != 0 and "Traceback" not in r.stderr
        assert f"{path}: is not a regular file (a device, pipe or socket)" in r.stderr


def test_decode_a_hex_capture_cut_mid_line_decodes_the_rest_and_counts_the_line(
        tmp_path: Path) -> None:
    text = (FIXTURES / "sick-lms111-colab.hex").read_bytes()
    lines = text.splitlines(keepends=True)
    cut = tmp_path / "cut.hex"
    kept = b"".join(lines[:224])
    cut.write_bytes(kept + lines[224][:101])  # an odd number of hex digits on line 225
    noted = tmp_path / "noted.hex"
    noted.write_bytes(b"".join(lines[:100]) + b"# the robot was lifted here\n"
                      + b"".join(lines[100:]))
    whole_lines = tmp_path / "whole-lines.hex"
    whole_lines.write_bytes(kept)
    whole, _ = _decode("cola", FIXTURES / "sick-lms111-colab.hex")
    msgs, summary = _decode("cola", cut)
    part, _ = _decode("cola", whole_lines)
    assert msgs == part  # the unreadable last line costs only itself
    assert "1 line of the hex capture not '> HEX' or '< HEX' skipped (the first: line 225)" \
        in summary
    msgs, summary = _decode("cola", noted)
    assert msgs == whole
    assert "skipped (the first: line 101)" in summary
    # at the top, a note (or a first line cut by `tail -c`) read the whole capture as raw
    # bytes: "nothing in its 424114 bytes looks like SICK CoLa A/B"
    top = tmp_path / "note-on-top.hex"
    top.write_bytes(b"# capture of 2019-05-02, LMS111 at 192.168.0.1\n" + text)
    msgs, summary = _decode("cola", top)
    assert msgs == whole
    assert "skipped (the first: line 1)" in summary
    tail = tmp_path / "tail.hex"
    tail.write_bytes(lines[10][7:] + b"".join(lines[11:]))
    msgs, summary = _decode("cola", tail)
    assert msgs and "skipped (the first: line 1)" in summary
    # where the scans' lines (2.4 kB each) begin: the first 4 kB held one line whole
    assert all(len(ln) > 2000 for ln in lines[151:160])
    for name, start in (("note-on-scans.hex", b"# a note\n"), ("tail-scans.hex", lines[150][9:])):
        scans = tmp_path / name
        scans.write_bytes(start + b"".join(lines[151:]))
        msgs, summary = _decode("cola", scans)
        assert len(msgs) > 100 and "skipped (the first: line 1)" in summary


def test_a_hex_line_longer_than_any_payload_is_one_line_skipped(tmp_path: Path) -> None:
    """The capture was read in bounded pieces, but a line was held whole: one line of 100 MB
    took 440 MB of memory, one of 1 GB ran out of it."""
    text = (FIXTURES / "sick-lms111-colab.hex").read_bytes()
    lines = text.splitlines(keepends=True)
    long = tmp_path / "long-line.hex"
    long.write_bytes(b"".join(lines[:50]) + b"< " + b"00" * (3 << 20) + b"\n"
                     + b"".join(lines[50:]))
    whole, _ = _decode("cola", FIXTURES / "sick-lms111-colab.hex")
    msgs, summary = _decode("cola", long)
    assert msgs == whole
    assert "1 line of the hex capture longer than any payload (4 MiB) skipped (the first: " \
           "line 51)" in summary
    at_limit = tmp_path / "at-the-limit.hex"  # a 2 MiB payload is a line, not skipped
    at_limit.write_bytes(b"".join(lines[:50]) + b"< " + b"00" * (2 << 20) + b"\n"
                         + b"".join(lines[50:]))
    msgs, summary = _decode("cola", at_limit)
    assert msgs == whole and "skipped (the first" not in summary


def test_decode_points_a_hex_capture_of_another_protocol_at_it(tmp_path: Path) -> None:
    """The hint reads the first 64 KiB, which usually end inside a hex line."""
    text = (FIXTURES / "sick-lms111-colab.hex").read_bytes()
    if len(text[:1 << 16].rsplit(b"\n", 1)[1][2:]) % 2 == 0:
        text = b"< 00\n" + text  # so the 64 KiB end inside a line, after an odd hex digit
    assert len(text[:1 << 16].rsplit(b"\n", 1)[1][2:]) % 2 == 1
    capture = tmp_path / "lidar.hex"
    capture.write_bytes(text)
    r = run_cli("decode", "mip", str(capture))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "try `fieldnav decode cola" in r.stderr


def test_doctor_reports_every_simulated_device() -> None:
    from .conftest import SITES

    r = run_cli("doctor", str(SITES / "aldrich-park.yaml"), "--sim", "--seconds", "2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] is True
    for name in ("gnss", "imu", "lidar", "motors"):
        dev = out["devices"][name]
        assert dev["verdict"] in ("PASS", "WARN"), (name, dev)
        assert dev["rate_hz"] >= 0.8 * dev["expected_hz"]
    assert any("541 beams" in d for d in out["devices"]["lidar"]["details"])
    assert any("fix quality 1" in d for d in out["devices"]["gnss"]["details"])


def _offline_site(tmp_path: Path, gnss_port: str) -> Path:
    """Aldrich Park with the GNSS on ``gnss_port``, no IMU, a closed loopback LiDAR port and a
    virtual CAN bus: only loopback, nothing real."""
    from .conftest import SITES

    text = (SITES / "aldrich-park.yaml").read_text()
    text = text.replace("port: /dev/ttyUSB0", f"port: {gnss_port}")
    text = text.replace("port: /dev/ttyACM0", f"port: {tmp_path}/no-imu")
    text = text.replace("host: 192.168.131.20", "host: 127.0.0.1").replace("port: 2111", "port: 9")
    text = text.replace("interface: socketcan", "interface: virtual")
    text = text.replace("sim: aldrich-park.sim.yaml", "")
    site = tmp_path / "offline.yaml"
    site.write_text(text)
    return site


def test_doctor_names_a_device_that_cannot_be_opened(tmp_path: Path) -> None:

    site = _offline_site(tmp_path, gnss_port=f"{tmp_path}/no-such-tty")
    r = run_cli("doctor", str(site), "--seconds", "0.5", "--json", timeout=120)
    assert r.returncode == 1, r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] is False
    assert out["devices"]["gnss"]["verdict"] == "FAIL"
    assert any("devices.gnss.port" in d for d in out["devices"]["gnss"]["details"])
    assert any("devices.lidar" in d for d in out["devices"]["lidar"]["details"])
    assert "Traceback" not in r.stderr


def test_doctor_on_a_stock_jackal_says_the_gnss_waits_on_the_mcu(tmp_path: Path) -> None:
    """The GNSS of a stock Jackal reaches the computer through the MCU: with the MCU's port
    missing, the GNSS row says so instead of only 'no position fix'."""
    from .conftest import SITES

    text = (SITES / "jackal-stock.yaml").read_text()
    text = text.replace("port: /dev/jackal", f"port: {tmp_path}/no-mcu")
    text = text.replace("port: /dev/ttyACM0", f"port: {tmp_path}/no-imu")
    text = text.replace("host: 192.168.131.20", "host: 127.0.0.1").replace("port: 2111", "port: 9")
    site = tmp_path / "stock.yaml"
    site.write_text(text.replace("sim: aldrich-park.sim.yaml", ""))
    r = run_cli("doctor", str(site), "--seconds", "0.5", "--json", timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    devices = json.loads(r.stdout)["devices"]
    assert any("devices.motors.port" in d for d in devices["motors"]["details"])
    assert "its data comes through devices.motors, which did not open" \
        in devices["gnss"]["details"], devices["gnss"]["details"]
    assert not any("comes through" in d for d in devices["imu"]["details"])


def test_decode_rosserial_of_both_directions_of_a_stock_jackal_link(tmp_path: Path) -> None:
    """A two-way capture: the computer asks for topics, the MCU announces feedback and
    publishes it; the computer's cmd_drive is named with the id the MCU announced."""
    from fieldnav.devices.jackal_mcu import ros1
    from fieldnav.devices.jackal_mcu.rosserial import ID_PUBLISHER, ID_SUBSCRIBER, REQUEST_TOPICS
    from fieldnav.devices.jackal_mcu.rosserial import encode_frame as frame

    from .test_rosserial import sample_feedback

    fb, drive = sample_feedback(), ros1.Drive(ros1.MODE_VELOCITY, 1.5, -1.5)
    mcu = (frame(ID_PUBLISHER, ros1.TopicInfo(125, "feedback", ros1.Feedback.TYPE,
                                              ros1.Feedback.MD5).encode())
           + frame(ID_SUBSCRIBER, ros1.TopicInfo(100, "cmd_drive", ros1.Drive.TYPE,
                                                 ros1.Drive.MD5).encode())
           + frame(125, fb.encode()))
    capture = tmp_path / "jackal.hex"
    capture.write_text(f"> {REQUEST_TOPICS.hex()}\n< {mcu.hex()}\n> {frame(100, drive.encode()).hex()}\n")
    r = run_cli("decode", "rosserial", str(capture), "--json")
    assert r.returncode == 0, r.stderr
    msgs = [json.loads(line) for line in r.stdout.splitlines()]
    kinds = [(m["direction"], m["kind"]) for m in msgs]
    assert ("from_device", "jackal_feedback") in kinds and ("to_device", "jackal_drive") in kinds
    fb_json = next(m for m in msgs if m["kind"] == "jackal_feedback")
    assert fb_json["topic"] == "feedback" and fb_json["topic_id"] == 125


def test_doctor_tells_a_gnss_line_of_garbage_from_a_silent_one(tmp_path: Path) -> None:
    import threading

    from fieldnav.sim.emulators.base import PtyPort


    pty = PtyPort(wanted=lambda: False)  # what the driver does not read is lost, as on a line
    done = threading.Event()

    def babble() -> None:
        while not done.wait(0.02):
            pty.write(bytes(range(256)) * 4)  # no '$' sentence ever ends in a valid checksum

    talker = threading.Thread(target=babble)
    talker.start()
    site = _offline_site(tmp_path, gnss_port=pty.path)
    try:
        r = run_cli("doctor", str(site), "--seconds", "1", "--json", timeout=120)
    finally:
        done.set()
        talker.join()
        pty.close()
    assert r.returncode == 1 and "Traceback" not in r.stderr
    gnss = json.loads(r.stdout)["devices"]["gnss"]
    assert gnss["verdict"] == "FAIL" and gnss["messages"] == 0
    assert any(d.startswith("unreadable during the watch: ") and "byte(s) skipped" in d
               for d in gnss["details"]), gnss["details"]
    assert "bytes arrive but none decode: a wrong baud rate, or another device on this port?" \
        in gnss["details"]


def test_doctor_shows_what_each_controllers_set_up_read_back(tmp_path: Path) -> None:
    """The motors row names each Puma controller's mode, encoder and gains as the (simulated)
    controller answered them: the site's own values, not the defaults."""
    import shutil

    from .conftest import SITES

    text = (SITES / "aldrich-park.yaml").read_text().replace(
        "    right_device: 2\n",
        "    right_device: 2\n    encoder_cpr: 2048\n    speed_gains: {p: 0.5, i: 0.02, d: 0.25}\n")
    site = tmp_path / "aldrich-park.yaml"
    site.write_text(text)
    shutil.copy(SITES / "aldrich-park.sim.yaml", tmp_path)
    r = run_cli("doctor", str(site), "--sim", "--seconds", "1", "--json")
    assert r.returncode == 0, r.stderr
    details = json.loads(r.stdout)["devices"]["motors"]["details"]
    for dev in (1, 2):  # 16.16 fixed point, shown to 3 digits: 0.02 reads back as 0.019989
        assert (f"controller {dev}: speed mode, 2048 encoder lines, speed gains P/I/D "
                f"0.5/0.02/0.25 (read back)") in details, details
