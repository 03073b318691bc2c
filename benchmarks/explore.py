"""explore benchmark: wall time of a simulated session, and what the live display and the logging
cost at real device rates.

    python benchmarks/explore.py [--trials 10] [--site sites/aldrich-park.yaml]

Prints one JSON object.  The session runs through the same code as `fieldnav explore --sim`.
Logging cost: CPU time of the calls that write the trial logs (sensor messages, raw bytes, poses,
commands, plan, costs), per simulated second -- at real time that is the fraction of one core
logging takes on the robot.  Display cost: CPU time of one render of the live display, times its
refresh rate (4 Hz).  Baseline for the wall time: the simulated time itself (x real time).
Live view cost (`--live`): the first trial's logged messages are written again, paced at
`--live-speed` x their real rate, once by a plain TrialLogWriter (the baseline) and once with a
LiveView sink and a Foxglove WebSocket client (in another process, so its CPU is not counted)
subscribed to every channel; the difference in process CPU time (Python and the SDK's Rust
server threads) per second of trial is the fraction of one core the live view costs on the
robot.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fieldnav.app.display import render
from fieldnav.core.site import load_site
from fieldnav.core.weights import load_weights
from fieldnav.log import TrialLogWriter, read_trial_log
from fieldnav.log.live import LiveView
from fieldnav.sim.harness import SimRig
from fieldnav.trial import explore as explore_mod
from fieldnav.trial import record as triallog
from fieldnav.trial.explore import LiveStatus, explore

ROOT = Path(__file__).resolve().parent.parent


class CpuMeter:
    """Accumulates the thread CPU time spent inside wrapped functions."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.depth = 0

    def wrap(self, fn: Any) -> Any:
        def wrapped(*a: Any, **k: Any) -> Any:
            if self.depth:
                return fn(*a, **k)
            self.depth += 1
            t0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                self.seconds += time.thread_time() - t0
                self.depth -= 1
        wrapped.__wrapped__ = fn  # type: ignore[attr-defined]
        return wrapped


# A Foxglove WebSocket client: subscribes to every channel, counts messages for `seconds`.
CLIENT = r"""
import json, sys, time
from websockets.sync.client import connect
url, seconds = sys.argv[1], float(sys.argv[2])
n = 0
with connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            frame = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "advertise":
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": c["id"], "channelId": c["id"]} for c in op["channels"]]}))
                print("subscribed", flush=True)
        else:
            n += 1
print(n, flush=True)
"""


class _Clock:
    t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def live_cost(log: Path, tmp: Path, speed: float, maps: tuple[str, ...]) -> dict[str, Any]:
    """CPU of the live view at `speed` x real time, against a plain writer in the same run."""
    msgs = [(m.topic, m.schema_name, m.message, m.log_time_ns) for m in read_trial_log(log)]
    first = msgs[0][3]
    span_s = (msgs[-1][3] - first) / 1e9

    def feed(sinks: list[Any], out: Path) -> float:
        clock = _Clock()
        w = TrialLogWriter(out, clock, sinks=sinks)
        c0, t0 = time.process_time(), time.perf_counter()
        for topic, schema, msg, t in msgs:
            due = (t - first) / 1e9 / speed - (time.perf_counter() - t0)
            if due > 0.001:
                time.sleep(due)
            clock.t = t / 1e9
            w.write(topic, schema, msg, t)
        w.close()
        return time.process_time() - c0

    base = feed([], tmp / "plain.mcap")
    with LiveView(port=0, maps=maps, devices=("gnss", "imu", "lidar", "motors")) as view:
        client = subprocess.Popen([sys.executable, "-c", CLIENT, view.url,
                                   str(span_s / speed + 3.0)], stdout=subprocess.PIPE, text=True)
        assert client.stdout is not None
        client.stdout.readline()  # "subscribed"
        time.sleep(0.5)
        live = feed([view], tmp / "live.mcap")
        received = int(client.communicate(timeout=120)[0].split()[-1])
    return {
        "live_trial_seconds": span_s,
        "live_speed_x_real_time": speed,
        "live_messages": len(msgs),
        "live_client_received": received,
        "live_baseline_writer_cpu_s": base,
        "live_with_view_cpu_s": live,
        "live_fraction_of_one_core_at_real_time": (live - base) / span_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--site", type=Path, default=ROOT / "sites" / "aldrich-park.yaml")
    ap.add_argument("--live-speed", type=float, default=4.0,
                    help="pace of the live-view measurement, x real time")
    args = ap.parse_args()
    site = load_site(args.site)
    meter = CpuMeter()
    for name in ("write_record", "write_pose", "write_plan", "write_weights", "write_eprop"):
        wrapped = meter.wrap(getattr(triallog, name))
        setattr(explore_mod, name, wrapped)
    for name in ("write", "flush", "log", "close"):
        setattr(TrialLogWriter, name, meter.wrap(getattr(TrialLogWriter, name)))
    status = LiveStatus()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        c0 = time.process_time()
        result = explore(site, lambda s: SimRig(site, s), args.trials, args.seed, Path(tmp),
                         status=status, sim=True)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        last = load_weights(result.session / f"trial-{args.trials:04d}.weights.npz")
        sim_seconds = float(last.provenance["sim"]["t"])
        log_bytes = sum(p.stat().st_size for p in result.session.glob("*.mcap"))
        # unwrap the meters: the live-view measurement times the plain writer itself
        for name in ("write", "flush", "log", "close"):
            setattr(TrialLogWriter, name, getattr(TrialLogWriter, name).__wrapped__)
        live = live_cost(result.session / "trial-0001.mcap", Path(tmp), args.live_speed,
                         tuple(site.params.costs.maps))
    renders = 200
    r0 = time.thread_time()
    for _ in range(renders):
        from rich.console import Console

        Console(file=open("/dev/null", "w"), width=100).print(render(status))  # noqa: SIM115
    render_s = (time.thread_time() - r0) / renders
    out = {
        "benchmark": "explore",
        "site": site.name,
        "trials": args.trials,
        "completed": result.completed,
        "ended_early": result.ended_early,
        "wall_s": wall,
        "process_cpu_s": cpu,
        "simulated_s": sim_seconds,
        "x_real_time": sim_seconds / wall,
        "wall_s_per_trial": wall / args.trials,
        "extrapolated_100_trials_min": wall / args.trials * 100 / 60,
        "logging_cpu_s": meter.seconds,
        "logging_fraction_of_one_core_at_real_time": meter.seconds / sim_seconds,
        "display_render_ms": render_s * 1e3,
        "display_fraction_of_one_core_at_4_hz": render_s * 4,
        "log_mb_per_trial": log_bytes / args.trials / 1e6,
        **live,
        "targets": {"100_trials_min": 10, "display_plus_logging_fraction": 0.15,
                    "live_fraction": 0.05},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
