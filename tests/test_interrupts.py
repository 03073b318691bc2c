"""Ctrl-C and SIGTERM wait while a trial's files are made, so none is left half written."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import pytest
import yaml

from fieldnav.core.errors import Terminated
from fieldnav.core.interrupts import hold_interrupts, interrupts_deferred, raise_or_defer
from fieldnav.core.site import load_site

SITES = Path(__file__).resolve().parents[1] / "sites"


def test_outside_a_held_section_an_interrupt_is_raised_at_once() -> None:
    with pytest.raises(KeyboardInterrupt):
        raise_or_defer(KeyboardInterrupt())


def test_a_held_section_runs_to_its_end_then_raises_the_first_interrupt() -> None:
    done = []
    with pytest.raises(Terminated), interrupts_deferred():
        raise_or_defer(Terminated())
        raise_or_defer(KeyboardInterrupt())  # a second one adds nothing
        with interrupts_deferred():  # nested: only the outermost end raises
            done.append("inner")
        done.append("outer")
    assert done == ["inner", "outer"]
    with interrupts_deferred():  # nothing is left pending after it was raised
        pass


def test_an_error_of_the_section_goes_on_and_no_interrupt_is_left_pending() -> None:
    with pytest.raises(OSError, match="disk full"), interrupts_deferred():
        raise_or_defer(KeyboardInterrupt())
        raise OSError("disk full")
    with interrupts_deferred():
        pass


def test_a_signal_as_a_section_ends_is_raised_once_and_leaves_nothing_behind() -> None:
    """Between the section's last step and its pending interrupt being taken, a signal raises at
    once; the held one is that same stop, not one for the next section to raise."""
    from fieldnav.core import interrupts

    hold_interrupts()
    raise_or_defer(Terminated())
    interrupts._state.depth = 0  # as release_interrupts has just lowered it
    with pytest.raises(KeyboardInterrupt):
        raise_or_defer(KeyboardInterrupt())
    with interrupts_deferred():
        pass


def test_a_real_signal_waits_for_the_section(monkeypatch: pytest.MonkeyPatch) -> None:
    """Through a handler as explore installs it, the signal delivered by the kernel."""
    def on_sigterm(_signum: int, _frame: object) -> None:
        raise_or_defer(Terminated())

    old = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        done = []
        with pytest.raises(Terminated), interrupts_deferred():
            signal.raise_signal(signal.SIGTERM)
            done.append("after the signal")
        assert done == ["after the signal"]
    finally:
        signal.signal(signal.SIGTERM, old)


def _explore(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, trial: int,
             exc: BaseException, in_trial: bool) -> Path:
    """A simulated 3-trial session whose `name` in fieldnav.trial.explore, called in trial
    `trial`, has an interrupt arrive (as the signal handler raises it) before it runs."""
    import fieldnav.trial.explore as ex
    from fieldnav.sim.harness import SimRig

    real, calls = getattr(ex, name), []

    def arrives(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        if len(calls) == trial:
            raise_or_defer(exc)
        return real(*args, **kwargs)

    monkeypatch.setattr(ex, name, arrives)
    site = load_site(SITES / "aldrich-park.yaml")
    if in_trial:  # it ends the trial, and the result says so
        assert ex.explore(site, lambda seed: SimRig(site, seed), 3, 1, tmp_path,
                          sim=True).interrupted
    else:  # raised once the trial is complete, as between trials
        with pytest.raises(KeyboardInterrupt):
            ex.explore(site, lambda seed: SimRig(site, seed), 3, 1, tmp_path, sim=True)
    assert len(calls) == trial  # no trial after it ran
    session, = (tmp_path / "aldrich-park").iterdir()
    assert yaml.safe_load((session / "session.yaml").read_text())["status"] == "interrupted"
    return session


def test_sigterm_while_the_log_is_begun_still_ends_it(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The CI race: SIGTERM landed after trial 2's .partial was created and before the drive,
    and the log was left with no end (the session "interrupted", the log silent on why)."""
    from fieldnav.log.reader import read_trial_log
    from fieldnav.log.schemas import Topic

    session = _explore(tmp_path, monkeypatch, "write_start", 2, Terminated(), in_trial=True)
    partial = session / "trial-0002.mcap.partial"
    assert partial.exists() and not (session / "trial-0002.weights.npz").exists()
    log = read_trial_log(partial)
    assert [m.message["trial"] for m in log.messages([Topic.TRIAL_START])] == [2]
    ends = [m.message for m in log.messages([Topic.TRIAL_END])]
    assert [(e["status"], e["reason"]) for e in ends] == [("interrupted", "stopped by SIGTERM")]


def test_sigterm_as_the_drive_ends_ends_the_trial_as_interrupted(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """After the last waypoint and before the trial is written down: the trial is not complete,
    so its log ends "interrupted" (it had been left with no end) and resume runs it again."""
    import fieldnav.trial.explore as ex
    from fieldnav.log.reader import read_trial_log
    from fieldnav.log.schemas import Topic
    from fieldnav.sim.harness import SimRig

    real_follow = ex.SessionRunner._follow

    def follow(self: Any, *args: Any) -> Any:
        out = real_follow(self, *args)
        raise_or_defer(Terminated())  # lands as _follow returns
        return out

    monkeypatch.setattr(ex.SessionRunner, "_follow", follow)
    site = load_site(SITES / "aldrich-park.yaml")
    assert ex.explore(site, lambda seed: SimRig(site, seed), 3, 1, tmp_path, sim=True).interrupted
    session, = (tmp_path / "aldrich-park").iterdir()
    ends = [m.message for m in read_trial_log(session / "trial-0001.mcap.partial").messages(
        [Topic.TRIAL_END])]
    assert [(e["status"], e["reason"]) for e in ends] == [("interrupted", "stopped by SIGTERM")]
    assert not (session / "trial-0001.weights.npz").exists()


def test_ctrl_c_while_a_trial_is_written_down_lets_it_complete(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C after the drive, while trial 1 learned and wrote its end: the log was left a
    .partial whose end said "completed", and no checkpoint; now the trial is complete and the
    session stops after it."""
    session = _explore(tmp_path, monkeypatch, "write_eprop", 1, KeyboardInterrupt(),
                       in_trial=False)
    assert (session / "trial-0001.mcap").exists() and (session / "trial-0001.weights.npz").exists()
    assert not list(session.glob("*.partial")) and not (session / "trial-0002.mcap").exists()
    assert yaml.safe_load((session / "session.yaml").read_text())["completed"] == 1
