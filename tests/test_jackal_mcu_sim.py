"""A stock Jackal in the simulator: the MCU's rosserial link as the drive (and the GNSS relay),
end to end through explore, replay from messages and from raw bytes, determinism, and the MCU
resetting or falling silent mid-trial."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest
import yaml

from fieldnav.core.site import load_site
from fieldnav.log import read_trial_log
from fieldnav.log.timebase import TimeBase
from fieldnav.sim.load import differences, session_fingerprint
from fieldnav.trial.explore import explore

from .conftest import SITES, run_cli

STOCK = SITES / "jackal-stock.yaml"


def run(runs: Path, seed: int = 1, trials: int = 2, *extra: str) -> Path:
    r = run_cli("explore", str(STOCK), "--sim", "--trials", str(trials), "--seed", str(seed),
                "--runs", str(runs), "--json", *extra, timeout=600)
    assert r.returncode == 0, r.stderr
    return Path(json.loads(r.stdout)["session"])


def test_a_stock_jackal_session_runs_replays_and_repeats(tmp_path: Path) -> None:
    session = run(tmp_path / "a")
    meta = yaml.safe_load((session / "session.yaml").read_text())
    assert meta["devices"]["motors"]["protocol"] == "jackal-mcu"
    assert meta["devices"]["gnss"]["source"] == "jackal-mcu"
    log = read_trial_log(session / "trial-0001.mcap")
    counts = log.topic_counts
    assert counts["/motors/status"] > 100 and counts["/gnss/fix"] > 20  # feedback, relayed NMEA
    for extra in ([], ["--from-raw"]):
        r = run_cli("replay", str(session), "--json", *extra)
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout.strip().splitlines()[-1])
        assert (out["trials"], out["verified"], out["mismatches"]) == (2, 2, [])
    # again, over the pseudo-terminal instead of the in-process line: the same session
    again = run(tmp_path / "b", 1, 2, "--sim-transport", "os")
    assert yaml.safe_load((again / "session.yaml").read_text())["devices"]["motors"][
        "port"].startswith("/dev/pts/")
    assert meta["devices"]["motors"]["port"] == "in-process:jackal_mcu"  # the MCU emulator
    assert differences(session_fingerprint(session), session_fingerprint(again)) == []


class _FaultyMcuRig:
    """The simulated rig with an MCU fault at a fixed simulated time of trial 1."""

    def __init__(self, site: Any, seed: int, at: float, fault: str) -> None:
        from fieldnav.sim.harness import SimRig

        self.inner = SimRig(site, seed)
        self.at, self.fault = at, fault
        self.injected: list[float] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def begin_trial(self, trial: int, restore: Any) -> None:
        self.inner.begin_trial(trial, restore)
        if trial != 1:
            return
        rt = self.inner.runtime
        t0 = rt.clock.now()

        def inject() -> None:
            rt.clock.sleep(t0 + self.at - rt.clock.now())
            now = rt.clock.now()
            if self.fault == "reset":
                rt.emulator("motors").reset(now)
            else:
                rt.emulator("motors").silence(now, 2.0)
            self.injected.append(now)
            rt.clock.release()

        threading.Thread(target=inject, name="mcu-fault", daemon=True).start()


@pytest.mark.parametrize("fault", ["reset", "silence"])
def test_an_mcu_reset_or_silence_stops_the_robot_then_it_goes_on(tmp_path: Path,
                                                                 fault: str) -> None:
    site = load_site(STOCK)
    holder: dict[str, _FaultyMcuRig] = {}

    def factory(seed: int) -> Any:
        holder["rig"] = _FaultyMcuRig(site, seed, 6.0, fault)
        return holder["rig"]

    result = explore(site, factory, 1, 3, tmp_path, sim=True)
    assert result.completed == 1
    (t_fault,) = holder["rig"].injected
    log = read_trial_log(result.session / "trial-0001.mcap")
    t_ns = TimeBase.from_metadata(log.metadata).ns(t_fault)
    cmds = [(m.log_time_ns, m.message) for m in log.messages(topics=["/drive/command"])]
    after = [(t, c) for t, c in cmds if t > t_ns]
    stopped = next(t for t, c in after if c["linear_m_s"] == 0.0 and c["angular_rad_s"] == 0.0)
    assert stopped - t_ns <= 0.5e9 + 0.1e9  # stale_after plus one control tick
    texts = [m.message["message"] for m in log.messages(topics=["/log"])]
    assert any(t.startswith("stale") for t in texts)
    assert any(t.startswith("resumed") for t in texts)
    assert any(c["linear_m_s"] > 0 for t, c in after if t > stopped), "never drove on"
    r = run_cli("replay", str(result.session), "--json", "--from-raw")
    assert r.returncode == 0, r.stderr
