"""sweep_cpus benchmark: which CPUs a sweep's Dask workers pin their simulations to.

    python benchmarks/sweep_cpus.py [--clusters 20] [--workers 2]

Starts ``--clusters`` local Dask clusters the way the sweep engine does (``--workers`` worker
processes, one thread each) and has every worker pin a simulation at once, as a sweep's first
points do. Prints one JSON object: how many clusters had two workers on one CPU with the
registry (``fieldnav/sim/affinity.py``), and, for the same workers' pids in the same run, how
many the baseline rule (``cpus[pid % n]``, the pick before the registry) would have had. A
shared CPU runs both of its workers at about half speed while another CPU idles.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from fieldnav.sim import affinity


def pin_when_told(registry: str, barrier_file: str) -> tuple[int, int | None]:
    """In a worker: wait until every worker is ready, pin, report (pid, cpu), keep the pin."""
    affinity.REGISTRY = Path(registry)
    Path(barrier_file + f".{os.getpid()}").touch()
    while not Path(barrier_file).exists():
        time.sleep(0.005)
    return os.getpid(), affinity.pin()


def unpin_all() -> int:
    while affinity.pinned_cpu() is not None:
        affinity.unpin()
    return os.getpid()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clusters", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    cpus = sorted(os.sched_getaffinity(0))
    shared = shared_baseline = 0
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.clusters):
            registry, barrier = f"{tmp}/pins-{k}", f"{tmp}/go-{k}"
            with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address="127.0.0.1:0",
                              silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
                futures = [client.submit(pin_when_told, registry, barrier, pure=False,
                                         workers=[w]) for w in client.scheduler_info()["workers"]]
                while len(list(Path(tmp).glob(f"go-{k}.*"))) < args.workers:
                    time.sleep(0.01)
                Path(barrier).touch()  # every worker pins at once
                picks = client.gather(futures)
                client.run(unpin_all)
            pinned = [cpu for _, cpu in picks]
            baseline = [cpus[pid % len(cpus)] for pid, _ in picks]
            shared += len(set(pinned)) < len(pinned)
            shared_baseline += len(set(baseline)) < len(baseline)
            runs.append({"pids": [pid for pid, _ in picks], "cpus": pinned,
                         "baseline_cpus": baseline})
    print(json.dumps({
        "benchmark": "sweep_cpus", "cpus": len(cpus), "workers": args.workers,
        "clusters": args.clusters, "clusters_with_a_shared_cpu": shared,
        "baseline_clusters_with_a_shared_cpu": shared_baseline, "runs": runs,
    }, indent=1))


if __name__ == "__main__":
    main()
