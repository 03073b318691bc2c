"""Device commands: ``decode`` (raw byte dumps) and ``doctor`` (pre-flight check of a site)."""

from __future__ import annotations

import io
import json
import math
import re
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, BinaryIO

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from fieldnav.core.errors import FieldnavError
from fieldnav.core.jsonable import jsonable
from fieldnav.core.text import plural

err = Console(stderr=True, soft_wrap=True)  # a line is never broken inside a path
console = Console(soft_wrap=True)  # a line is never broken inside a path

CHUNK = 1 << 16
MAX_HEX_LINE = (1 << 22) + 64  # a hex capture's line: a TCP payload of up to 2 MiB as hex
_HEX_LINE = re.compile(rb"^[<>] [0-9A-Fa-f]*\s*$")


class Protocol(StrEnum):
    nmea = "nmea"
    mip = "mip"
    cola = "cola"
    rosserial = "rosserial"
    puma = "puma"


def _decoder(protocol: Protocol, direction: str | None = None,
             decoders: dict[str | None, Any] | None = None) -> Any:
    if protocol is Protocol.rosserial:  # a stock Jackal's MCU link
        from fieldnav.devices.jackal_mcu.topics import HostStreamDecoder, McuStreamDecoder

        if direction == "to_device" and decoders is not None:  # the computer's side: with
            # the ids the MCU's side announces (that decoder may see its bytes only later)
            peer = decoders.setdefault("from_device", McuStreamDecoder())
            return HostStreamDecoder(peer=peer)
        return McuStreamDecoder()
    if protocol is Protocol.puma:  # a CAN bus of Puma controllers, as `candump -L` logs it
        from fieldnav.devices.motors.candump import CandumpPumaDecoder

        return CandumpPumaDecoder()
    if protocol is Protocol.nmea:
        from fieldnav.devices.gnss.nmea import NmeaDecoder

        return NmeaDecoder()
    if protocol is Protocol.mip:
        from fieldnav.devices.imu.mip import MipDecoder

        return MipDecoder()
    from fieldnav.devices.lidar.cola import ColaDecoder

    return ColaDecoder("auto")


def _is_hex_capture(head: bytes) -> bool:
    """Most of the first lines are `> HEX` or `< HEX` (the last may be cut by the read): a note
    at the top, or a first line cut by `tail -c`, is one line skipped, not the whole capture
    read as raw bytes."""
    lines = [ln for ln in head.splitlines()[:20] if ln.strip()]
    lines = lines[:-1] or lines
    return sum(1 for ln in lines if _HEX_LINE.match(ln)) * 2 > len(lines)


class _Capture:
    """A dump read in pieces (memory stays bounded whatever its size), with what it held:
    its byte count, whether it was blank, and the hex lines that could not be read."""

    def __init__(self, f: BinaryIO) -> None:
        self.f = f
        self.bytes = 0
        self.blank = True
        self.bad_lines: list[int] = []
        self.long_lines: list[int] = []  # longer than MAX_HEX_LINE: not held, skipped

    def _saw(self, piece: bytes) -> None:
        self.bytes += len(piece)
        if self.blank and piece.strip():
            self.blank = False

    def streams(self) -> Iterator[tuple[str | None, bytes]]:
        """(direction, chunk) pieces: a hex capture (`> HEX` client->device, `< HEX`
        device->client, one TCP payload per line) is split by direction, a line that is not one
        (a capture cut mid-line, a stray note) skipped and counted; anything else is one raw
        stream."""
        head = self.f.read(CHUNK)
        if not _is_hex_capture(head):  # the whole head: a scan's line alone is 2.4 kB
            piece = head
            while piece:
                self._saw(piece)
                yield None, piece
                piece = self.f.read(CHUNK)
            return
        self.f.seek(0)  # a regular file (_open_capture), read again line by line
        number = 0
        while line := self.f.readline(MAX_HEX_LINE):
            number += 1
            if len(line) == MAX_HEX_LINE and not line.endswith(b"\n"):
                # longer than any payload (the whole line was held: 100 MB of memory for 100
                # MB of line): one line skipped, read past in bounded pieces
                self._saw(line)
                while line and not line.endswith(b"\n"):
                    line = self.f.readline(MAX_HEX_LINE)
                    self._saw(line)
                self.long_lines.append(number)
                continue
            yield from self._hex_line(number, line)

    def _hex_line(self, number: int, line: bytes) -> Iterator[tuple[str | None, bytes]]:
        self._saw(line)
        if not line.strip():
            return
        try:
            if not _HEX_LINE.match(line):
                raise ValueError
            data = bytes.fromhex(line[2:].decode().strip())
        except ValueError:
            self.bad_lines.append(number)
            return
        yield ("to_device" if line[:1] == b">" else "from_device"), data


def _open_capture(path: Path) -> BinaryIO:
    """The dump, opened; a device, pipe or socket is refused (it could stream for ever)."""
    try:
        if path.exists() and not path.is_file() and not path.is_dir():
            raise FieldnavError(
                f"{path}: is not a regular file (a device, pipe or socket); capture its bytes "
                f"to a file first, e.g. `timeout 10 cat {path} > dump.bin`")
        return path.open("rb")
    except FileNotFoundError:
        raise FieldnavError(f"{path}: no such file") from None
    except OSError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def decode(
    protocol: Annotated[Protocol, typer.Argument(
        help="nmea (GNSS), mip (IMU), cola (LiDAR), rosserial (a stock Jackal's MCU) or puma "
        "(CAN motor controllers).")],
    file: Annotated[Path, typer.Argument(
        help="Raw byte dump, a '> HEX' / '< HEX' capture, or (puma) a CAN log: `candump -L` "
        "(.log or any other name), Vector ASC or BLF, PEAK TRC (by suffix).")],
    as_json: Annotated[bool, typer.Option("--json", help="One JSON object per message on stdout.")] = False,
) -> None:
    """Decode a raw byte dump of a device's traffic; a summary goes to stderr.

    Example: fieldnav decode cola fixtures/sick-lms111-colab.hex --json
    """
    if protocol is Protocol.puma:
        from fieldnav.devices.motors.canlog import vendor_log

        if vendor_log(file) is not None:
            _decode_vendor_log(file, as_json)
            return
    decoders: dict[str | None, Any] = {}
    counts: Counter[str] = Counter()

    def emit(direction: str | None, messages: Iterable[Any]) -> None:
        _emit(messages, direction, as_json, counts)

    with _open_capture(file) as f:
        capture = _Capture(f)
        for direction, chunk in capture.streams():
            if direction not in decoders:
                decoders[direction] = _decoder(protocol, direction, decoders)
            dec = decoders[direction]
            emit(direction, dec.feed(chunk))
        for direction, dec in decoders.items():
            emit(direction, dec.flush())
        head = b""
        if not counts and not capture.blank:
            f.seek(0)
            head = f.read(CHUNK)
    if not counts and capture.blank:  # one sentence, not a summary of nothing before it
        held = "is empty" if not capture.bytes else \
            f"holds only white space ({plural(capture.bytes, 'byte')})"
        raise FieldnavError(f"{file}: {held}: nothing to decode", exit_code=1)
    dropped = sum(d.stats.dropped for d in decoders.values())
    skipped = sum(d.stats.bytes_skipped for d in decoders.values())
    reasons: Counter[str] = Counter()
    for d in decoders.values():
        reasons.update(d.stats.reasons)
    kinds = _tally(counts) or "no messages"
    why = f" ({_tally(reasons)})" if reasons else ""
    what: Counter[str] = Counter()  # what the skipped bytes were, where the codec names them
    for d in decoders.values():
        what.update(getattr(d.stats, "skipped_counts", {}))
    named = f" ({_tally(what)})" if what else ""
    # valid frames no message is made of (NMEA's VTG, a rosserial topic fieldnav does not
    # decode): counted, so every frame of the dump is accounted for
    ignored = sum(getattr(d.stats, "ignored", 0) for d in decoders.values())
    if ignored:
        named += f", {plural(ignored, 'valid frame')} unused"
    bad = capture.bad_lines
    unread = ""
    if bad:
        unread = (f"; {plural(len(bad), 'line')} of the hex capture not '> HEX' or '< HEX' "
                  f"skipped (the first: line {bad[0]})")
    if capture.long_lines:
        unread += (f"; {plural(len(capture.long_lines), 'line')} of the hex capture longer "
                   f"than any payload ({MAX_HEX_LINE >> 20} MiB) skipped (the first: line "
                   f"{capture.long_lines[0]})")
    err.print(f"{file.name}: {plural(capture.bytes, 'byte')}: {kinds}; "
              f"{plural(dropped, 'frame')} dropped{why}, {plural(skipped, 'byte')} skipped"
              f"{named}{unread}", highlight=False, soft_wrap=True, markup=False)
    if counts:
        return
    if dropped:  # frames were there, none survived: say so rather than "nothing looks like"
        raise FieldnavError(f"{file}: none of its {plural(dropped, 'frame')} of "
                            f"{_NAMES[protocol]} decoded (why: above)", exit_code=1)
    if protocol is Protocol.puma:
        from fieldnav.devices.motors.candump import plain_candump

        if plain_candump(head):
            raise FieldnavError(
                f"{file}: its lines are candump's default output, not the `candump -L` log "
                f"python-can reads: record the bus with `candump -L can0 > bus.log`",
                exit_code=1)
    hint = _guess_protocol(head, protocol)
    raise FieldnavError(
        f"{file}: nothing in its {capture.bytes} bytes looks like {_NAMES[protocol]}"
        + (f"; it decodes as {_NAMES[hint]}: try `fieldnav decode {hint.value} {file}`"
           if hint is not None else ""), exit_code=1)


def _emit(messages: Iterable[Any], direction: str | None, as_json: bool,
          counts: Counter[str]) -> None:
    """Each message as one line, or one JSON object (with its direction in a two-way
    capture), counted by kind."""
    for msg in messages:
        counts[msg.kind] += 1
        if as_json:
            obj = jsonable(msg.to_json())
            if direction is not None:
                obj["direction"] = direction
            typer.echo(json.dumps(obj))
        else:
            console.print(_one_line(msg, direction), highlight=False, soft_wrap=True)


def _decode_vendor_log(file: Path, as_json: bool) -> None:
    """`decode puma` of a Vector ASC / BLF or PEAK TRC file, read by python-can frame by
    frame: the same lines or JSON objects as a candump log, then the summary."""
    from fieldnav.devices.motors.canlog import VendorLogPumaReader

    counts: Counter[str] = Counter()
    with _open_capture(file) as f:
        reader = VendorLogPumaReader(f, file.suffix)
        _emit(reader.messages(), None, as_json, counts)
    st = reader.stats
    kinds = _tally(counts) or "no messages"
    why = f" ({_tally(st.reasons)})" if st.reasons else ""
    unread = st.skipped_counts.get("unreadable", 0)
    lines = f", {plural(unread, 'line')} python-can could not read skipped" if unread else ""
    if others := reader.other_records:
        n = sum(others.values())
        lines += (f", {plural(n, 'record')} that {'is not a frame' if n == 1 else 'are not frames'}"
                  f" skipped ({_tally(others)})")
    err.print(f"{file.name}: {plural(reader.size, 'byte')}, {plural(reader.frames_read, 'CAN frame')} "
              f"({reader.format}): {kinds}; {plural(st.dropped, 'frame')} dropped{why}{lines}",
              highlight=False, soft_wrap=True, markup=False)
    if reader.stopped is not None:
        raise FieldnavError(f"{file}: {reader.stopped}"
                            + ("; the frames before it are above" if counts else ""),
                            exit_code=1)
    if not counts:
        held = (f"none of its {plural(reader.frames_read, 'CAN frame')} is a Puma one"
                if reader.frames_read else "it holds no CAN frames")
        raise FieldnavError(f"{file}: {held} ({reader.format} log)", exit_code=1)


def _tally(counts: Mapping[str, int]) -> str:
    """``3 fix, 1 time``: counts by name, as every summary of ``decode`` says them."""
    return ", ".join(f"{n} {name}" for name, n in sorted(counts.items()))


_NAMES = {Protocol.nmea: "NMEA 0183", Protocol.mip: "MicroStrain MIP",
          Protocol.cola: "SICK CoLa A/B", Protocol.rosserial: "rosserial (Jackal MCU)",
          Protocol.puma: "Puma CAN (a candump -L log)"}


def _guess_protocol(data: bytes, tried: Protocol) -> Protocol | None:
    """The other protocol a dump decodes as (on its first 64 KiB), to point the user at it."""
    best: tuple[int, Protocol | None] = (0, None)
    for other in Protocol:
        if other is tried:
            continue
        n = 0
        for _direction, chunk in _Capture(io.BytesIO(data[:CHUNK])).streams():
            dec = _decoder(other)
            n += len(dec.feed(chunk)) + len(dec.flush())
        best = max(best, (n, other), key=lambda b: b[0])
    return best[1] if best[0] > 0 else None


def _one_line(msg: Any, direction: str | None) -> str:
    j = msg.to_json()
    arrow = {"to_device": "> ", "from_device": "< "}.get(direction or "", "")
    kind = j.get("kind")
    if kind == "fix":
        return (f"{arrow}fix  lat {j['lat']} lon {j['lon']} alt {j['alt']} q {j['quality']} "
                f"sats {j['sats']} hdop {j['hdop']}")
    if kind == "scan":
        r = np.asarray(j["ranges_m"], dtype=float)
        hits = r[r > 0]
        near = f"{hits.min():.3f}" if hits.size else "-"
        return (f"{arrow}scan #{j['scan_counter']}  {len(r)} beams from {j['start_angle_deg']:g} "
                f"deg step {j['step_deg']:g}, {j['frequency_hz']:g} Hz, nearest {near} m")
    if isinstance(kind, str) and kind.startswith("puma_") and "t" in j:  # a CAN log's frame
        value = (f" = {_short(j['value'])} (raw {j['raw']})"
                 if "value" in j and j["item"] != "speed_enable" else "")  # that one has no data
        return (f"{j['t']:.6f} {j['channel']}  {kind.removeprefix('puma_')} {j['item']} "
                f"device {j['device']}{value}")
    if kind == "reply" and isinstance(j.get("method"), str):
        kind = _cola_role(j["method"])
    fields = {k: v for k, v in j.items() if k != "kind" and not isinstance(v, dict)}
    text = " ".join(f"{k}={_short(v)}" for k, v in list(fields.items())[:10])
    return f"{arrow}{kind}  {text}"


# CoLa command types: a request (read, write, method, event subscription), its answer, an event
_COLA_ROLES = {"sRN": "request", "sWN": "request", "sMN": "request", "sEN": "request",
               "sRA": "reply", "sWA": "reply", "sAN": "reply", "sEA": "reply", "sSN": "event",
               "sFA": "error"}


def _cola_role(method: str) -> str:
    """What a CoLa telegram is, from its command type: the codec calls all of them replies."""
    return _COLA_ROLES.get(method, "telegram")


def _short(v: Any) -> str:
    """A value for a text line: floats to 5 significant digits, short lists in full."""
    if isinstance(v, float):
        return f"{v:.5g}"
    if isinstance(v, list):
        if len(v) > 9:
            return f"[{len(v)} values]"
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v)




def doctor(
    site_file: Annotated[Path, typer.Argument(help="Site file whose devices to check.")],
    seconds: Annotated[float, typer.Option(help="How long to watch each device stream.")] = 3.0,
    sim: Annotated[bool, typer.Option("--sim", help="Check the simulated devices instead.")] = False,
    sim_transport: Annotated[str | None, typer.Option(
        "--sim-transport", metavar="in-process|os",
        help="With --sim: in-process lines, or the OS transports (pseudo-terminals, a loopback "
             "TCP socket) the robot's ports use. \\[default: in-process]")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Pre-flight check: every device answers and streams at its expected rate.

    Example: fieldnav doctor sites/aldrich-park.yaml
    """
    from rich.table import Table

    from fieldnav.clock import MonotonicClock
    from fieldnav.core.site import load_site
    from fieldnav.rig.doctor import FAIL, check_devices
    from fieldnav.rig.robot import site_devices

    if not (math.isfinite(seconds) and 0.2 <= seconds <= 600):
        raise FieldnavError(f"--seconds must be between 0.2 and 600, got {seconds}")
    if sim_transport is not None and not sim:
        raise FieldnavError("--sim-transport only applies with --sim (the robot uses its ports)")
    site = load_site(site_file)
    if sim:
        from fieldnav.core.site import require_sim_world
        from fieldnav.sim.harness import check_sim_site, check_transport, simulated_rig

        transport = check_transport(sim_transport)
        require_sim_world(site)
        check_sim_site(site)
        with simulated_rig(site, seed=0, transport=transport) as rig:
            reports = check_devices(rig.devices, site.grid.datum, site.heading_offset_deg,
                                    rig.clock, seconds, rig.observer)
    else:
        devices = site_devices(site.devices, site.source)
        reports = check_devices(devices, site.grid.datum, site.heading_offset_deg,
                                MonotonicClock(), seconds)
    failed = [n for n, r in reports.items() if r.verdict == FAIL]
    if as_json:
        typer.echo(json.dumps({"site": site.name, "ok": not failed,
                               "devices": {n: r.as_dict() for n, r in reports.items()}}))
    else:
        table = Table(title=f"{site.name}: device check" + (" (simulated)" if sim else ""))
        for col in ("device", "verdict", "rate", "details"):
            table.add_column(col)
        colour = {"PASS": "green", "WARN": "yellow", "FAIL": "red"}
        for n, r in reports.items():
            table.add_row(n, f"[{colour[r.verdict]}]{r.verdict}[/]",
                          f"{r.rate_hz:.1f} / {r.expected_hz:g} Hz", escape("; ".join(r.details)))
        console.print(table)
    if failed:
        raise FieldnavError(f"{len(failed)} device(s) failed: {', '.join(failed)}", exit_code=1)


def register(app: typer.Typer) -> None:
    app.command("decode")(decode)
    app.command("doctor")(doctor)
