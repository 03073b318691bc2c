"""Reliability benchmark (issue 12): a kill matrix of ``explore`` and a damaged-log matrix of
``replay``, bounded in time; prints the counts as one JSON object.

    python benchmarks/reliability.py [--trials 2] [--seed 7] [--max-seconds 900]

Kill matrix: ``explore --sim`` is SIGKILLed the instant (inotify-timed) a chosen file appears in
its session (the session directory itself, the first ``session.yaml`` temporary, each trial's
``.partial`` log, its finished log, its checkpoint temporary, its checkpoint), then resumed;
each run is counted as ``identical`` (the resumed session's checkpoints equal an uninterrupted
run's bit for bit, no ``.partial`` or temporary left, replay verifies every trial), ``reported``
(killed before the session existed: resume refuses it in one sentence) or ``failed``.

Damaged-log matrix: copies of the uninterrupted session with one trial's log truncated or with
bits flipped, and with a tampered checkpoint behind a damaged log; each ``replay --json`` is
counted as ``caught`` (the damaged trial is a mismatch, exit 1), ``lied`` (a damaged completed
trial counted as verified) or ``crashed`` (a traceback).  Baseline in the same run: the intact
copy must verify every trial.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import random
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SITE = ROOT / "sites" / "aldrich-park.yaml"
sys.path.insert(0, str(ROOT))

from fieldnav.core.weights import load_weights  # noqa: E402

IN_CREATE, IN_MOVED_TO, IN_ISDIR = 0x100, 0x80, 0x40000000


class Inotify:
    """Just enough inotify (ctypes) to see files appear anywhere under a directory tree."""

    def __init__(self) -> None:
        self.libc = ctypes.CDLL(None, use_errno=True)
        self.fd = self.libc.inotify_init1(os.O_CLOEXEC)
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), "inotify_init1")
        self.dirs: dict[int, Path] = {}

    def watch(self, path: Path) -> None:
        wd = self.libc.inotify_add_watch(self.fd, str(path).encode(), IN_CREATE | IN_MOVED_TO)
        if wd >= 0:
            self.dirs[wd] = path

    def events(self, timeout: float) -> list[Path]:
        """Paths created or renamed into place since the last call (new directories are
        watched at once)."""
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return []
        buf = os.read(self.fd, 65536)
        out, i = [], 0
        while i < len(buf):
            wd, mask, _cookie, length = struct.unpack_from("iIII", buf, i)
            name = buf[i + 16: i + 16 + length].rstrip(b"\0").decode()
            i += 16 + length
            path = self.dirs.get(wd, Path("?")) / name
            if mask & IN_ISDIR:
                self.watch(path)
            out.append(path)
        return out

    def close(self) -> None:
        os.close(self.fd)


def explore_cmd(runs: Path, trials: int, seed: int, resume: Path | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "fieldnav", "explore", str(SITE), "--sim", "--trials",
           str(trials), "--seed", str(seed), "--runs", str(runs), "--json"]
    return cmd + (["--resume", str(resume)] if resume else [])


def run(cmd: list[str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, NO_COLOR="1", COLUMNS="200")
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


def replay_json(session: Path) -> tuple[int, dict[str, Any] | None, str]:
    r = run([sys.executable, "-m", "fieldnav", "replay", str(session), "--json"])
    try:
        return r.returncode, json.loads(r.stdout.strip().splitlines()[0]), r.stderr
    except (json.JSONDecodeError, IndexError):
        return r.returncode, None, r.stderr


def kill_at(runs: Path, trials: int, seed: int, pattern: str) -> Path | None:
    """Start explore, SIGKILL it the instant a file matching ``pattern`` appears; its session."""
    runs.mkdir(parents=True, exist_ok=True)
    ino = Inotify()
    ino.watch(runs)
    proc = subprocess.Popen(explore_cmd(runs, trials, seed), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rx = re.compile(pattern)
    session: Path | None = None
    try:
        end = time.monotonic() + 300
        while time.monotonic() < end and proc.poll() is None:
            for p in ino.events(0.5):
                if p.parent.parent.parent == runs:  # runs/<site>/<session>/<file>
                    session = p.parent
                if rx.search(p.name):
                    proc.send_signal(signal.SIGKILL)
                    break
            else:
                continue
            break
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        ino.close()
    if session is None:
        found = sorted(runs.glob("*/*"))
        session = found[0] if found else None
    return session


def kill_matrix(work: Path, trials: int, seed: int, reference: Path,
                deadline: float) -> dict[str, Any]:
    # the session directory just made (before its first session.yaml), that first write's
    # temporary, then each trial's files as they appear
    patterns = [r"^\d{8}-\d{6}-seed\d+$", r"^\.session\.yaml\..*\.tmp$"]
    for n in range(1, trials + 1):
        stem = f"trial-{n:04d}"
        patterns += [rf"^{stem}\.mcap\.partial$", rf"^{stem}\.mcap$",
                     rf"^\.{stem}\.weights\.npz\..*\.tmp$", rf"^{stem}\.weights\.npz$"]
    want = [load_weights(reference / f"trial-{n:04d}.weights.npz").values
            for n in range(1, trials + 1)]
    counts = {"runs": 0, "identical": 0, "reported": 0, "failed": 0}
    failures: list[str] = []
    for k, pattern in enumerate(patterns):
        if time.monotonic() > deadline:
            break
        runs = work / f"kill{k}"
        session = kill_at(runs, trials, seed, pattern)
        counts["runs"] += 1
        if session is None or not (session / "session.yaml").exists():
            # killed before the session existed: it must be refused in one sentence
            target = session or runs
            r = run(explore_cmd(runs, trials, seed, target))
            ok = r.returncode != 0 and "Traceback" not in r.stderr and \
                ("being created" in r.stderr or "not a session directory" in r.stderr)
            counts["reported" if ok else "failed"] += 1
            if not ok:
                failures.append(f"{pattern}: {r.stderr.strip()[-200:]}")
            continue
        r = run(explore_cmd(runs, trials, seed, session))
        rc, out, _err = replay_json(session)
        leftovers = [p.name for p in session.iterdir()
                     if p.name.endswith((".partial", ".tmp"))]
        same = r.returncode == 0 and all(
            (session / f"trial-{n:04d}.weights.npz").exists() and np.array_equal(
                load_weights(session / f"trial-{n:04d}.weights.npz").values, want[n - 1])
            for n in range(1, trials + 1))
        ok = same and not leftovers and rc == 0 and out is not None and out["verified"] == trials
        counts["identical" if ok else "failed"] += 1
        if not ok:
            failures.append(f"{pattern}: resume rc {r.returncode} {r.stderr.strip()[-160:]}; "
                            f"replay rc {rc} {out}; left {leftovers}")
    return {**counts, "failures": failures}


def damaged_matrix(work: Path, reference: Path, trials: int, cases: int, seed: int,
                   deadline: float) -> dict[str, Any]:
    rng = random.Random(seed)
    counts = {"cases": 0, "caught": 0, "lied": 0, "crashed": 0, "baseline_verified": 0}
    failures: list[str] = []
    base = work / "intact" / reference.name
    shutil.copytree(reference, base)
    rc, out, _ = replay_json(base)
    counts["baseline_verified"] = out["verified"] if out else -1
    for k in range(cases):
        if time.monotonic() > deadline:
            break
        copy = work / f"damaged{k}" / reference.name
        shutil.copytree(reference, copy)
        n = rng.randint(1, trials)
        log = copy / f"trial-{n:04d}.mcap"
        data = bytearray(log.read_bytes())
        kind = ("truncate", "flip", "flip-and-tamper")[k % 3]
        if kind == "truncate":
            cut = rng.randint(0, len(data) - 1)
            log.write_bytes(bytes(data[:cut]))
        else:
            for _ in range(rng.randint(1, 3)):
                pos = rng.randrange(len(data))
                data[pos] ^= 1 << rng.randrange(8)
            log.write_bytes(bytes(data))
        if kind == "flip-and-tamper":  # a forged checkpoint hiding behind the damaged log
            from fieldnav.core.weights import save_weights

            ckpt = copy / f"trial-{n:04d}.weights.npz"
            w = load_weights(ckpt)
            w.values[0, 0] += 1.0
            save_weights(w, ckpt)
        counts["cases"] += 1
        rc, out, err = replay_json(copy)
        if "Traceback" in err or out is None:
            counts["crashed"] += 1
            failures.append(f"{kind} trial {n}: {err.strip()[-200:]}")
        elif out["verified"] > trials - 1 or rc == 0:
            counts["lied"] += 1
            failures.append(f"{kind} trial {n}: replay rc {rc}, {out}")
        else:
            counts["caught"] += 1
    return {**counts, "failures": failures}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--damaged", type=int, default=24, help="damaged-log cases")
    ap.add_argument("--max-seconds", type=float, default=900.0,
                    help="stop starting new cases after this long")
    args = ap.parse_args()
    t0 = time.monotonic()
    deadline = t0 + args.max_seconds
    with tempfile.TemporaryDirectory(prefix="fieldnav-reliability-") as tmp:
        work = Path(tmp)
        r = run(explore_cmd(work / "reference", args.trials, args.seed))
        if r.returncode != 0:
            raise SystemExit(f"the uninterrupted session failed: {r.stderr.strip()}")
        reference = Path(json.loads(r.stdout.strip().splitlines()[-1])["session"])
        kills = kill_matrix(work, args.trials, args.seed, reference, deadline)
        damaged = damaged_matrix(work, reference, args.trials, args.damaged, args.seed, deadline)
    print(json.dumps({"trials": args.trials, "seed": args.seed, "kill_matrix": kills,
                      "damaged_logs": damaged,
                      "wall_s": round(time.monotonic() - t0, 1)}, indent=1))


if __name__ == "__main__":
    main()
