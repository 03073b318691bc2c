"""A CPU hog and a session fingerprint: the tools to show that a seed gives the same bytes on a
busy machine (``tests/test_determinism_load.py``, ``benchmarks/determinism.py``).

The hog runs one process per core that spins in bursts at a higher priority than the caller
(when allowed: lowering a nice value needs privilege), so the simulator's threads are preempted
at arbitrary instants. The fingerprint hashes every checkpoint (its weights and
its provenance) and every MCAP message of a session (topic, log and publish time, data), with
the session's own name, which holds its start time, replaced by a placeholder (and the hash of
the parent checkpoint's file, which contains that name, left out).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import time
from collections.abc import Iterator
from pathlib import Path

from mcap.reader import make_reader

from fieldnav.core.weights import load_weights


def _spin(burst_s: float, pause_s: float, stop: mp.synchronize.Event) -> None:  # pragma: no cover
    with contextlib.suppress(OSError):  # higher priority than the simulation, where allowed
        os.setpriority(os.PRIO_PROCESS, 0, -5)
    while not stop.is_set():
        end = time.perf_counter() + burst_s
        while time.perf_counter() < end:
            pass
        time.sleep(pause_s)


@contextlib.contextmanager
def cpu_hog(processes: int | None = None, burst_s: float = 0.03,
            pause_s: float = 0.005) -> Iterator[int]:
    """Keep every core busy (one spinning process each) inside the block; yields the count."""
    n = processes or os.cpu_count() or 1
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    procs = [ctx.Process(target=_spin, args=(burst_s, pause_s, stop), daemon=True)
             for _ in range(n)]
    for p in procs:
        p.start()
    try:
        yield n
    finally:
        stop.set()
        for p in procs:
            p.join(5.0)
            if p.is_alive():
                p.kill()


def session_fingerprint(session: Path, *, versions: bool = True) -> dict[str, str]:
    """sha256 per checkpoint and per trial log, the session's name aside; ``versions=False``
    leaves out the checkpoints' record of the Python and numpy that wrote them, to compare
    sessions run under two interpreters."""
    name = session.name.encode()
    out: dict[str, str] = {}
    # the parent's file hash covers the parent's provenance, which names the session
    aside = {"parent_sha256"} if versions else {"parent_sha256", "versions"}
    for ckpt in sorted(session.glob("trial-*.weights.npz")):
        w = load_weights(ckpt)
        h = hashlib.sha256(w.values.tobytes())
        prov = {k: v for k, v in w.provenance.items() if k not in aside}
        h.update(json.dumps(prov, sort_keys=True, default=str).encode().replace(
            name, b"<session>"))
        out[ckpt.name] = h.hexdigest()
    for log in sorted(session.glob("trial-*.mcap")):
        h = hashlib.sha256()
        with log.open("rb") as f:
            for _schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
                h.update(channel.topic.encode())
                h.update(msg.log_time.to_bytes(8, "little"))
                h.update(msg.publish_time.to_bytes(8, "little"))
                h.update(msg.data.replace(name, b"<session>"))
        out[log.name] = h.hexdigest()
    return out


def differences(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """The files whose fingerprints differ (or exist in one session only)."""
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
