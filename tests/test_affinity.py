"""A simulation's threads run on one CPU while it lives, and get their affinity back after."""

from __future__ import annotations

import os
import subprocess
import sys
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


# -- simulations in several processes pick their CPUs together ------------------------------
_PINNER = """
import sys
from pathlib import Path
from fieldnav.sim import affinity
affinity.REGISTRY = Path(sys.argv[1])
sys.stdin.readline()  # pin when told
print(affinity.pin(), flush=True)
sys.stdin.readline()  # hold the pin until told
affinity.unpin()
print("released", flush=True)
"""


def _pinner(registry: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", _PINNER, str(registry)], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _tell(proc: subprocess.Popen[str]) -> str:
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write("\n")
    proc.stdin.flush()
    return proc.stdout.readline().strip()


def test_simulations_in_two_processes_take_different_cpus(tmp_path: Path,
                                                          all_cpus: set[int]) -> None:
    """Each process picked cpus[pid % n]: two of a sweep's workers whose pids agreed modulo n
    shared one CPU with another idle. The second process here is one whose pid agrees with the
    first's, so the pid alone would have put both on one CPU."""
    registry = tmp_path / "pins"
    cpus = sorted(all_cpus)
    first = _pinner(registry)
    procs = [first]
    try:
        held = int(_tell(first))
        assert held in cpus and registry.read_text().split() == [
            str(first.pid), affinity._started(first.pid), str(held)]
        for _ in range(60):  # a process whose pid would pick the first one's CPU
            second = _pinner(registry)
            procs.append(second)
            if cpus[second.pid % len(cpus)] == held:
                break
            second.kill()
        else:
            pytest.skip("no process with a colliding pid came up")
        assert int(_tell(second)) != held
        assert _tell(second) == "released" and _tell(first) == "released"
        assert registry.read_text() == ""  # every pin taken back
    finally:
        for p in procs:
            p.kill()
            p.wait(10)


def test_pins_of_processes_that_ended_do_not_count(tmp_path: Path, all_cpus: set[int],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    registry = tmp_path / "pins"
    monkeypatch.setattr(affinity, "REGISTRY", registry)
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    mine = affinity._started(os.getpid())
    expected = sorted(all_cpus)[os.getpid() % len(all_cpus)]  # as if no other pin were left
    registry.write_text(f"{gone.stdout.strip()} 12345 {expected}\n"  # a process that ended
                        f"{os.getppid()} 1 {expected}\n"  # a reused pid: another start time
                        "\x00\xff not a line\n")
    assert affinity.pin() == expected
    assert registry.read_text() == f"{os.getpid()} {mine} {expected}\n"
    affinity.unpin()
    assert registry.read_text() == ""


def test_a_registry_that_cannot_be_used_leaves_the_pid_to_pick(
        tmp_path: Path, all_cpus: set[int], monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """A directory, a file too large to be a registry, a file with a second name (a hard link
    another user made in /tmp to a file of ours) and one another process keeps locked are left
    alone, each said once with why (balancing had been off without a word). Each file names a
    live process pinned to the CPU the pid picks, so a registry that was used would have put
    this process on another CPU."""
    import fcntl

    monkeypatch.setattr(affinity, "_warned", set())

    cpus = sorted(all_cpus)
    expected = cpus[os.getpid() % len(cpus)]
    live = f"{os.getppid()} {affinity._started(os.getppid())} {expected}\n"
    huge = tmp_path / "huge"
    huge.write_text(live + "0 0 0\n" * 20_000)
    linked = tmp_path / "linked"
    linked.write_text(live)
    os.link(linked, tmp_path / "another-name")
    locked = tmp_path / "locked"
    locked.write_text(live)
    holder = os.open(locked, os.O_RDWR)
    fcntl.flock(holder, fcntl.LOCK_EX)  # a holder stopped with the lock: given up after a second
    reasons = {tmp_path: "Is a directory", huge: "it is too large to be one",
               linked: "it has another name, a hard link",
               locked: "another process kept it locked for 1 s"}
    try:
        for registry, why in reasons.items():
            before = registry.read_bytes() if registry.is_file() else None
            monkeypatch.setattr(affinity, "REGISTRY", registry)
            caplog.clear()
            with caplog.at_level("WARNING", logger="fieldnav.sim.affinity"):
                assert affinity.pin() == expected, registry.name
                assert _mask(0) == {expected}
                affinity.unpin()  # the release finds it unusable too: said once
            assert _mask(0) == all_cpus
            assert [r.getMessage() for r in caplog.records] == [
                f"the CPU registry {registry} cannot be used ({why}): simulations in several "
                "processes may share a CPU"]
            if before is not None:
                assert registry.read_bytes() == before, registry.name  # never written
    finally:
        os.close(holder)
    monkeypatch.setattr(affinity, "REGISTRY", locked)  # unlocked now: used
    assert affinity.pin() != expected
    affinity.unpin()


def test_an_interrupted_pin_counts_no_pin(all_cpus: set[int],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C while a pin waited for the registry left the pin counted: every later simulation
    of the process then ran unpinned."""
    def interrupted(_cpus: list[int]) -> int:
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(affinity, "_claim", interrupted)
        with pytest.raises(KeyboardInterrupt):
            affinity.pin()
    assert affinity.pinned_cpu() is None
    cpu = affinity.pin()
    assert cpu is not None and _mask(0) == {cpu}
    affinity.unpin()
    assert _mask(0) == all_cpus
