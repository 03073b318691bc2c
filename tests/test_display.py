"""The live display's small print (issue 11): no negative ages, no "-0 deg"."""

from __future__ import annotations

import math
from pathlib import Path

from rich.console import Console

from fieldnav.app.display import render
from fieldnav.devices.base import DeviceHealth
from fieldnav.trial.explore import LiveStatus
from fieldnav.trial.navigator import Mode, NavStatus

from .conftest import SITES


def _text(st: LiveStatus) -> str:
    console = Console(record=True, width=120, file=open("/dev/null", "w"))  # noqa: SIM115
    console.print(render(st))
    return console.export_text()


def test_a_message_newer_than_the_tick_has_age_zero_and_small_errors_are_plus_zero() -> None:
    st = LiveStatus(trial=1, trials=2, sim_time=10.0)
    st.nav = NavStatus(Mode.DRIVE, 5, 6, 2.0, math.radians(-0.3), False, 1.0)
    st.health = {"imu": DeviceHealth("imu", True, 10, 100.0, last_message_at=10.004)}
    text = _text(st)
    assert "-0.00 s" not in text and "0.00 s" in text, text
    assert "-0 deg" not in text and "+0 deg" in text, text
    assert "6/6" in text


def test_the_route_event_counts_the_waypoints_the_display_counts(tmp_path: Path) -> None:
    """"waypoint 6/6" beside "7 waypoints" was the start cell counted as a waypoint."""
    from fieldnav.core.site import load_site
    from fieldnav.sim.harness import SimRig
    from fieldnav.trial.explore import explore

    site = load_site(SITES / "aldrich-park.yaml")
    st = LiveStatus()
    seen: list[tuple[int, int]] = []
    st.on_trial_end = lambda outcome, s: seen.append(
        (outcome.waypoints, s.nav.count if s.nav is not None else -1))
    explore(site, lambda seed: SimRig(site, seed), 1, 2, tmp_path, status=st, sim=True)
    (waypoints, shown), = seen
    assert waypoints == shown > 0
    assert any(e.endswith(f"{shown} waypoints") or e.endswith(f"{shown} waypoint")
               for e in st.events if e.startswith("trial 1:")), st.events
