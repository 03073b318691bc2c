"""Could foxglove-sdk's MCAP sink replace fieldnav's durable trial-log writer? The evidence.

    python benchmarks/mcap_sinks.py LOG.mcap

Writes the messages of a real trial log again, with the same flush-and-fsync every second of log
time, through (a) `TrialLogWriter` and (b) foxglove-sdk's `open_mcap` on a file object fieldnav
owns (flush() ends the chunk, then os.fsync), both from decoded messages (so both pay the JSON
encoding). Then checks the guarantees the trial log needs: the same bytes twice, salvage of a
half-written file by fieldnav's reader, and what happens when the disk fails (a file object whose
writes raise ENOSPC). Prints JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from fieldnav.log import TrialLogWriter, read_trial_log
from fieldnav.log.schemas import schema_bytes

NS = 1_000_000_000


class _Clock:
    t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def sdk_write(msgs: list[tuple[str, str, Any, int]], path: Path) -> tuple[float, int]:
    ctx = Context()
    with path.open("wb") as f:
        w = foxglove.open_mcap(f, context=ctx, writer_options=MCAPWriteOptions(
            compression=MCAPCompression.Zstd, compression_threads=0))
        chans: dict[str, Any] = {}
        c0, last, fsyncs = time.process_time(), msgs[0][3], 0
        for topic, schema, msg, t in msgs:
            ch = chans.get(topic)
            if ch is None:
                ch = chans[topic] = Channel(topic, schema=Schema(
                    name=schema, encoding="jsonschema", data=schema_bytes(schema)),
                    message_encoding="json", context=ctx)
            ch.log(json.dumps(msg, separators=(",", ":"), allow_nan=False).encode(), log_time=t)
            if t - last >= NS:
                w.flush()
                f.flush()
                os.fsync(f.fileno())
                last, fsyncs = t, fsyncs + 1
        w.close()
        return time.process_time() - c0, fsyncs


def ours_write(msgs: list[tuple[str, str, Any, int]], path: Path) -> float:
    clock = _Clock()
    c0 = time.process_time()
    with TrialLogWriter(path, clock) as w:
        for topic, schema, msg, t in msgs:
            clock.t = t / NS
            w.write(topic, schema, msg, t)
    return time.process_time() - c0


class _FullDisk(io.RawIOBase):
    def __init__(self) -> None:
        self.calls = 0
        self.pos = 0

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        self.calls += 1
        if self.calls > 3:
            raise OSError(28, "No space left on device")
        self.pos += len(b)
        return len(b)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self.pos

    def tell(self) -> int:
        return self.pos


def sdk_on_full_disk() -> dict[str, str]:
    ctx = Context()
    w = foxglove.open_mcap(_FullDisk(), context=ctx)
    ch = Channel("/a", message_encoding="json", context=ctx)
    out: dict[str, str] = {}
    for step, fn in (("log", lambda: [ch.log(b'{"x":%d}' % i, log_time=i) for i in range(20000)]),
                     ("flush", w.flush), ("close", w.close)):
        try:
            fn()
            out[step] = "no error"
        except Exception as exc:
            out[step] = f"{type(exc).__name__}: {exc}"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path, help="a trial log (e.g. runs/<site>/<session>/trial-0001.mcap)")
    args = ap.parse_args()
    msgs = [(m.topic, m.schema_name, m.message, m.log_time_ns) for m in read_trial_log(args.log)]
    span_s = (msgs[-1][3] - msgs[0][3]) / NS
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        sdk_cpu, fsyncs = sdk_write(msgs, d / "sdk-a.mcap")
        sdk_write(msgs, d / "sdk-b.mcap")
        ours_cpu = ours_write(msgs, d / "ours.mcap")
        same = (hashlib.sha256((d / "sdk-a.mcap").read_bytes()).digest()
                == hashlib.sha256((d / "sdk-b.mcap").read_bytes()).digest())
        raw = (d / "sdk-a.mcap").read_bytes()
        cut = d / "cut.mcap.partial"
        cut.write_bytes(raw[: len(raw) // 2])
        salvaged = read_trial_log(cut).messages_recovered
        sizes = {"sdk": len(raw), "ours": (d / "ours.mcap").stat().st_size}
    print(json.dumps({
        "benchmark": "mcap_sinks", "log": str(args.log), "messages": len(msgs),
        "trial_seconds": span_s, "sdk_fsyncs": fsyncs,
        "ours_cpu_s": ours_cpu, "sdk_cpu_s": sdk_cpu,
        "ours_fraction_of_one_core": ours_cpu / span_s, "sdk_fraction_of_one_core": sdk_cpu / span_s,
        "bytes": sizes, "sdk_same_bytes_twice": same,
        "sdk_half_file_salvaged_messages": salvaged,
        "sdk_on_full_disk": sdk_on_full_disk(),
    }, indent=2))


if __name__ == "__main__":
    main()
