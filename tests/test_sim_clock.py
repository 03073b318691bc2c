"""SimClock: sleeps wake exactly at simulated times; time never moves while a participant works."""

from __future__ import annotations

import itertools
import threading
import time
from typing import Any

import pytest

from fieldnav.sim.clock import SimClock, SimStallError


def drive(clock: SimClock, until: float) -> list[float]:
    """A minimal runtime: settle, jump to the earliest wake time, repeat; returns the times."""
    times: list[float] = []
    while True:
        clock.wait_idle(timeout_s=10.0)
        wake = clock.next_wake()
        if wake is None or wake > until:
            return times
        clock.advance_to(wake)
        times.append(wake)


def test_sleep_wakes_at_exact_simulated_time() -> None:
    clock = SimClock()
    seen: list[float] = []

    def worker() -> None:
        for dt in (0.5, 0.25, 1.0):
            clock.sleep(dt)
            seen.append(clock.now())
        clock.release()

    t = threading.Thread(target=worker)
    t.start()
    assert clock.wait_sleeper(5.0)
    assert drive(clock, 10.0) == [0.5, 0.75, 1.75]
    t.join(5.0)
    assert seen == [0.5, 0.75, 1.75]
    assert clock.now() == 1.75


def test_multiple_threads_interleave_in_time_order() -> None:
    clock = SimClock()
    log: list[tuple[str, float]] = []
    lock = threading.Lock()
    started = threading.Barrier(3)

    def worker(name: str, period: float, n: int) -> None:
        started.wait()
        for _ in range(n):
            clock.sleep(period)
            with lock:
                log.append((name, clock.now()))
        clock.release()

    threads = [threading.Thread(target=worker, args=("a", 0.3, 4)),
               threading.Thread(target=worker, args=("b", 0.5, 3))]
    for t in threads:
        t.start()
    started.wait()
    while clock.sleeping < 2:
        clock.wait_sleeper(0.01)
    drive(clock, 5.0)
    for t in threads:
        t.join(5.0)
    times = [t for _, t in log]
    assert times == sorted(times)
    assert [t for n, t in log if n == "a"] == [0.3, 0.6, 0.9, 1.2]
    assert [t for n, t in log if n == "b"] == [0.5, 1.0, 1.5]


def test_no_advance_while_a_participant_is_busy() -> None:
    clock = SimClock()
    go = threading.Event()
    busy_seen: list[float] = []

    def busy() -> None:
        clock.sleep(0.1)  # registers; then works until told to stop
        go.wait(5.0)
        busy_seen.append(clock.now())
        clock.sleep(0.1)
        clock.release()

    def sleeper() -> None:
        for _ in range(10):
            clock.sleep(0.01)
        clock.release()

    tb = threading.Thread(target=busy)
    tb.start()
    while clock.sleeping < 1:
        clock.wait_sleeper(0.01)
    ts = threading.Thread(target=sleeper)
    ts.start()
    while clock.sleeping < 2:
        clock.wait_sleeper(0.01)
    clock.advance_to(0.1)  # wakes both 'busy' (due at 0.1) and the sleeper (due at 0.01)
    with pytest.raises(SimStallError, match=r"stuck at t=0\.100"):
        clock.wait_idle(timeout_s=0.05)
    assert clock.now() == 0.1  # nothing moved it while 'busy' worked
    go.set()
    drive(clock, 1.0)
    tb.join(5.0)
    ts.join(5.0)
    assert busy_seen == [0.1]
    assert clock.now() == pytest.approx(0.2)


def test_a_stop_event_wakes_its_sleeper_at_once_without_time_moving() -> None:
    """close() of a driver sets its stop event and joins its poll thread: no time must pass."""
    clock = SimClock()
    clock.register()  # this thread is a participant, like the one that builds the drivers
    stop = clock.event()
    woke_at: list[float] = []

    def poll() -> None:
        while not stop.wait(0.02):
            pass
        woke_at.append(clock.now())

    t = threading.Thread(target=poll)
    t.start()
    while clock.sleeping == 0:
        time.sleep(0.001)
    stop.set()
    t.join(5.0)
    assert not t.is_alive()
    assert woke_at == [0.0] and clock.now() == 0.0
    assert stop.wait(1.0)  # set: returns at once, no sleep
    clock.close()


def test_a_stop_event_wait_times_out_in_simulated_time() -> None:
    clock = SimClock()
    stop = clock.event()
    result: list[tuple[bool, float]] = []
    t = threading.Thread(target=lambda: result.append((stop.wait(0.25), clock.now())))
    t.start()
    runner = threading.Thread(target=drive, args=(clock, 1.0))
    runner.start()
    t.join(5.0)
    clock.close()
    runner.join(5.0)
    assert result == [(False, pytest.approx(0.25))]


def test_io_wait_lets_time_move_and_the_thread_is_busy_after() -> None:
    clock = SimClock()
    clock.register()
    release_io = threading.Event()
    seen: list[float] = []

    def reader() -> None:
        clock.sleep(0.01)  # a participant from now on
        with clock.io_wait():
            release_io.wait(5.0)  # "blocked in recv"
        seen.append(clock.now())
        clock.sleep(0.01)

    def ticker() -> None:
        for _ in range(5):
            clock.sleep(0.1)

    t = threading.Thread(target=reader)
    t.start()
    tick = threading.Thread(target=ticker)
    tick.start()
    clock.release()
    runner = threading.Thread(target=drive, args=(clock, 0.5))
    runner.start()
    runner.join(5.0)  # time reached 0.5 while the reader waited on I/O
    tick.join(5.0)
    assert clock.now() == pytest.approx(0.5)
    release_io.set()
    t.join(5.0)
    clock.close()
    assert seen == [pytest.approx(0.5)]


def test_poll_io_times_out_on_the_clock_and_answers_at_once() -> None:
    clock = SimClock()
    out: list[tuple[object, float]] = []

    def worker() -> None:
        out.append((clock.poll_io(lambda block_s: None, 0.02), clock.now()))
        out.append((clock.poll_io(lambda block_s: "reply", 0.02), clock.now()))

    t = threading.Thread(target=worker)
    t.start()
    runner = threading.Thread(target=drive, args=(clock, 1.0))
    runner.start()
    t.join(5.0)
    clock.close()
    runner.join(5.0)
    assert out == [(None, pytest.approx(0.02)), ("reply", pytest.approx(0.02))]


def test_close_wakes_sleepers_and_later_sleeps_return() -> None:
    clock = SimClock()
    done = threading.Event()

    def worker() -> None:
        clock.sleep(100.0)
        clock.sleep(100.0)
        done.set()

    t = threading.Thread(target=worker)
    t.start()
    clock.wait_sleeper(5.0)
    clock.close()
    t.join(5.0)
    assert done.is_set()
    assert clock.now() == 0.0


def test_sleep_zero_returns_without_time_passing() -> None:
    clock = SimClock()
    clock.sleep(0.0)
    clock.sleep(-1.0)
    assert clock.now() == 0.0
    assert clock.sleeping == 0


def test_a_stall_on_a_machine_with_idle_cpu_is_called_at_the_timeout(monkeypatch: Any) -> None:
    """Idle CPU while a participant stays busy: stuck, not starved (called at the timeout)."""
    from fieldnav.sim import clock as clock_mod
    idle = iter(float(k) for k in itertools.count(0, 100))  # the machine idles all the while
    monkeypatch.setattr(clock_mod, "idle_cpu_seconds", lambda: next(idle))
    watch = clock_mod.StallWatch(0.05)
    while not watch.stalled():
        time.sleep(0.005)
    assert time.monotonic() - watch.t0 < 0.05 * clock_mod.STALL_WALL_FACTOR


def test_a_starved_simulation_is_not_called_a_stall_until_the_wall_limit(monkeypatch: Any) -> None:
    """No idle CPU at all (every core busy with other jobs): slow, not stuck, until the limit."""
    from fieldnav.sim import clock as clock_mod
    monkeypatch.setattr(clock_mod, "idle_cpu_seconds", lambda: 1000.0)
    watch = clock_mod.StallWatch(0.02)
    calls = 0
    while not watch.stalled():
        calls += 1
        time.sleep(0.005)
    assert time.monotonic() - watch.t0 >= 0.02 * clock_mod.STALL_WALL_FACTOR
    assert calls > 0


def test_idle_cpu_seconds_reads_the_machine() -> None:
    from fieldnav.sim.clock import idle_cpu_seconds
    a = idle_cpu_seconds()
    time.sleep(0.05)
    b = idle_cpu_seconds()
    assert a is not None and b is not None and 0.0 < a <= b  # Linux: /proc/stat
