"""A simulation's threads run on one CPU while it lives, and get their affinity back after."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from fieldnav.core.site import load_site
from fieldnav.sim import affinity
from fieldnav.sim.runtime import SimRuntime

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.skipif(
    not affinity.supported() or len(os.sched_getaffinity(0)) < 2,
    reason="needs Linux thread affinity and at least two CPUs",
)


def _mask(tid: int) -> set[int]:
    return set(os.sched_getaffinity(tid))


class _Parked:
    """A thread that waits until told to end (its native id is known once it runs)."""

    def __init__(self) -> None:
        self.go = threading.Event()
        self.started = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.started.wait(5)

    def _run(self) -> None:
        self.started.set()
        self.go.wait(10)

    @property
    def tid(self) -> int:
        assert self.thread.native_id is not None
        return self.thread.native_id

    def end(self) -> None:
        self.go.set()
        self.thread.join(5)


@pytest.fixture
def all_cpus() -> Iterator[set[int]]:
    before = _mask(0)
    yield before
    while affinity.pinned_cpu() is not None:  # a failed test must not leave the process pinned
        affinity.unpin()
    os.sched_setaffinity(0, before)


def test_pin_moves_every_thread_and_unpin_gives_each_its_own_back(all_cpus: set[int]) -> None:
    narrow = _Parked()
    own = {min(all_cpus)}
    os.sched_setaffinity(narrow.tid, own)  # a thread with an affinity of its own
    cpu = affinity.pin()
    try:
        assert cpu in all_cpus
        assert affinity.pinned_cpu() == cpu
        assert _mask(0) == {cpu}
        assert _mask(narrow.tid) == {cpu}
        born = _Parked()  # started while pinned: inherits the one CPU
        assert _mask(born.tid) == {cpu}
    finally:
        affinity.unpin()
    assert affinity.pinned_cpu() is None
    assert _mask(0) == all_cpus
    assert _mask(narrow.tid) == own
    assert _mask(born.tid) == all_cpus  # the process's former affinity, not the pin
    narrow.end()
    born.end()


def test_pins_are_counted(all_cpus: set[int]) -> None:
    cpu = affinity.pin()
    assert affinity.pin() == cpu
    affinity.unpin()
    assert _mask(0) == {cpu}  # one simulation still runs
    affinity.unpin()
    assert _mask(0) == all_cpus
    affinity.unpin()  # one too many: harmless
    assert _mask(0) == all_cpus


def test_sim_runtime_runs_on_one_cpu_until_closed(all_cpus: set[int]) -> None:
    site = load_site(ROOT / "sites" / "aldrich-park.yaml")
    with SimRuntime(site, 1, participant=False) as rt:
        assert rt.cpu is not None
        runtime_tid = rt._thread.native_id
        assert runtime_tid is not None
        assert _mask(runtime_tid) == {rt.cpu}
        assert _mask(0) == {rt.cpu}
    assert _mask(0) == all_cpus
    with SimRuntime(site, 1, participant=False, one_cpu=False) as rt:
        assert rt.cpu is None
        assert _mask(0) == all_cpus
