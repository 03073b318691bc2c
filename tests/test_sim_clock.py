"""SimClock: sleeps wake exactly at simulated times; time never moves while a participant works."""

from __future__ import annotations

import threading
import time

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


def test_a_thread_joining_a_sleeper_does_not_block_time() -> None:
    """close() of a driver joins its poll thread, which needs time to move to see the stop."""
    clock = SimClock()
    clock.register()  # this thread is a participant, like the one that builds the drivers
    stop = threading.Event()

    def poll() -> None:
        while not stop.is_set():
            clock.sleep(0.02)

    t = threading.Thread(target=poll)
    t.start()
    runner = threading.Thread(target=drive, args=(clock, 100.0))
    stop.set()
    runner.start()
    t.join(5.0)  # the joined thread wakes because the joiner counts as idle
    assert not t.is_alive()
    clock.close()
    runner.join(5.0)
    assert not runner.is_alive()


def test_after_the_join_the_joiner_is_in_lockstep_again() -> None:
    clock = SimClock()
    clock.register()
    stop_poll, stop_tick = threading.Event(), threading.Event()

    def loop(stop: threading.Event, period: float) -> None:
        while not stop.is_set():
            clock.sleep(period)

    poll = threading.Thread(target=loop, args=(stop_poll, 0.02))
    ticker = threading.Thread(target=loop, args=(stop_tick, 0.01))
    poll.start()
    ticker.start()
    runner = threading.Thread(target=drive, args=(clock, 1000.0))
    runner.start()
    stop_poll.set()
    poll.join(5.0)
    assert not poll.is_alive()
    t_after = clock.now()
    time.sleep(0.05)  # wall time: the ticker would make simulated time run if it could
    assert clock.now() == t_after
    stop_tick.set()
    clock.close()
    ticker.join(5.0)
    runner.join(5.0)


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
