"""Session commands: ``explore`` (field trials), and the log-based ``replay`` and ``retrain``."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.live import Live

from fieldnav.errors import FieldnavError

err = Console(stderr=True)


def explore_cmd(
    site_file: Annotated[Path, typer.Argument(help="Site file (sites/NAME.yaml).")],
    sim: Annotated[bool, typer.Option("--sim", help="Run against the built-in simulator.")] = False,
    trials: Annotated[int, typer.Option(help="Trials to run (with --resume: the new total).")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the session's random generator.")] = 0,
    resume: Annotated[Path | None, typer.Option(help="Continue this session directory.")] = None,
    runs: Annotated[Path, typer.Option(help="Where sessions are written.")] = Path("runs"),
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object at the end.")] = False,
) -> None:
    """Explore a site trial after trial, learning its cost maps (on the robot or in --sim).

    Example: fieldnav explore sites/aldrich-park.yaml --sim --trials 20 --seed 1
    """
    from fieldnav.display import KeyReader, render
    from fieldnav.explore import Controls, LiveStatus, explore
    from fieldnav.site import load_site

    if trials < 1:
        raise FieldnavError(f"--trials must be at least 1, got {trials}")
    if seed < 0:
        raise FieldnavError(f"--seed must be >= 0, got {seed}")
    site = load_site(site_file)
    if sim:
        from fieldnav.sim.harness import SimRig, check_sim_site

        check_sim_site(site)

        def rig_factory(s: int) -> Any:
            return SimRig(site, s)
    else:
        from fieldnav.explore import HardwareRig
        from fieldnav.robot import site_devices

        devices = site_devices(site.devices, site.source)

        def rig_factory(s: int) -> Any:
            return HardwareRig(devices)

    status = LiveStatus()
    controls = Controls()
    # Ctrl-C reaches the trial loop as KeyboardInterrupt (it stops the robot and closes the log)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    live = Live(get_renderable=lambda: render(status), console=err, refresh_per_second=4,
                transient=False) if err.is_terminal else None
    try:
        with KeyReader(controls, status):
            if live is not None:
                live.start()
            try:
                result = explore(site, rig_factory, trials, seed, runs, resume, status, controls,
                                 sim=sim)
            finally:
                if live is not None:
                    live.stop()
    except KeyboardInterrupt:  # a second Ctrl-C outside the trial loop
        err.print("[yellow]interrupted[/]")
        raise typer.Exit(130) from None
    summary = result.as_json()
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        word = "interrupted" if result.interrupted else "finished"
        err.print(f"session {word}: {result.completed} trials completed, {result.ended_early} "
                  f"ended early; final weights {summary['weights']}")
        err.print(f"logs: {result.session}/trial-*.mcap (open them in Foxglove)")
    if result.interrupted:
        raise typer.Exit(130)


def register(app: typer.Typer) -> None:
    app.command("explore")(explore_cmd)
