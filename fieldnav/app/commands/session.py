"""Session commands: ``explore`` (field trials), and the log-based ``replay`` and ``retrain``."""

from __future__ import annotations

import json
import signal
from contextlib import nullcontext
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.live import Live

from fieldnav.core.errors import FieldnavError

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
    from fieldnav.app.display import KeyReader, render
    from fieldnav.core.site import load_site
    from fieldnav.trial.explore import Controls, LiveStatus, explore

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
        from fieldnav.rig.robot import site_devices
        from fieldnav.trial.explore import HardwareRig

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


def replay_cmd(
    sources: Annotated[list[Path], typer.Argument(help="A session directory, or trial logs of one.")],
    from_raw: Annotated[bool, typer.Option("--from-raw", help="Decode the raw device bytes again.")] = False,
    timeline: Annotated[bool, typer.Option(help="Also print each trial's path, costs and events.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Verify a session from its logs: costs, wave and weights, bit for bit.

    Example: fieldnav replay runs/aldrich-park/20261214-101500-seed1
    """
    from rich.table import Table

    from fieldnav.trial.replay import replay

    console = Console()
    first = sources[0]
    logs = [p for p in sources if p.is_file()] if not (len(sources) == 1 and first.is_dir()) else None
    if logs is not None and len(logs) != len(sources):
        raise FieldnavError("give either one session directory or trial log files, not both")
    checks = []
    with err.status("replaying ...", spinner="dots") if not as_json else nullcontext():
        for chk in replay(first if logs is None else logs[0], logs, from_raw):
            checks.append(chk)
    mismatches = [m for c in checks for m in c.mismatches]
    verified = sum(1 for c in checks if c.verified)
    if as_json:
        typer.echo(json.dumps({"trials": len(checks), "verified": verified,
                               "mismatches": mismatches}))
    else:
        table = Table(title=f"replay{' from raw bytes' if from_raw else ''}: {verified}/"
                      f"{len(checks)} trials verified")
        for col in ("trial", "costs", "wave", "weights", "ended early"):
            table.add_column(col)
        mark = {True: "[green]match[/]", False: "[red]differ[/]"}
        for c in checks:
            table.add_row(str(c.trial), mark[c.costs_ok], mark[c.wave_ok], mark[c.weights_ok],
                          "yes" if c.ended_early else "")
        console.print(table)
        for c in checks:
            for note in c.notes:
                console.print(f"note: {note}", soft_wrap=True, highlight=False)
        if timeline:
            for c in checks:
                console.print(f"[bold]trial {c.trial}[/]: " + " -> ".join(map(str, c.path)))
                for k, sc in enumerate(c.segment_costs, 1):
                    console.print(f"  segment {k}: " + ", ".join(f"{m} {v:.3f}" for m, v in sc.items()))
                for e in c.events:
                    console.print(f"  [dim]{e}[/]")
        for m in mismatches[:10]:
            err.print(f"[red]mismatch:[/] {m}")
    if mismatches:
        raise FieldnavError(f"{len(checks) - verified} of {len(checks)} trials do not match their "
                            f"logs; first: {mismatches[0]}", exit_code=1)


def retrain_cmd(
    session: Annotated[Path, typer.Argument(help="A session directory.")],
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="KEY=VALUE (repeatable), e.g. learning.rate=0.3")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Weights file to write (default: SESSION/retrained.weights.npz).")
    ] = None,
    from_raw: Annotated[bool, typer.Option("--from-raw", help="Decode the raw device bytes again.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Learn a session again from its logs with other parameters.

    Example: fieldnav retrain runs/aldrich-park/SESSION --set learning.tau=10
    --set costs.maps=[current,obstacle,roughness]
    """
    from fieldnav.core.config import clip, load_yaml_text, quote
    from fieldnav.core.weights import save_weights
    from fieldnav.trial.replay import retrain

    overrides: dict[str, Any] = {}
    for item in set_ or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise FieldnavError(f"--set must be KEY=VALUE, got {quote(item)}")
        # bounded: an alias bomb in a value is refused before it expands
        overrides[key.strip()] = load_yaml_text(value, f"--set {clip(key.strip())}")
    result = retrain(session, overrides, from_raw)
    target = out or session / "retrained.weights.npz"
    save_weights(result.weights, target)
    if as_json:
        typer.echo(json.dumps({"trials": result.trials, "weights": str(target),
                               "changed": result.changed}))
    else:
        Console().print(f"retrained {result.trials} trials with "
                        f"{result.changed or 'the session parameters'}: wrote [bold]{target}[/]")


def register(app: typer.Typer) -> None:
    app.command("explore")(explore_cmd)
    app.command("replay")(replay_cmd)
    app.command("retrain")(retrain_cmd)
