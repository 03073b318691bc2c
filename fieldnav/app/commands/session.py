"""Session commands: ``explore`` (field trials), and the log-based ``replay`` and ``retrain``."""

from __future__ import annotations

import json
import re
import signal
from contextlib import nullcontext
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.live import Live
from rich.markup import escape

from fieldnav.core.errors import FieldnavError, Terminated
from fieldnav.core.text import plural
from fieldnav.trial.interrupts import raise_or_defer

err = Console(stderr=True, soft_wrap=True)  # a line is never broken inside a path


def explore_cmd(
    site_file: Annotated[Path, typer.Argument(help="Site file (sites/NAME.yaml).")],
    sim: Annotated[bool, typer.Option("--sim", help="Run against the built-in simulator.")] = False,
    sim_transport: Annotated[str | None, typer.Option(
        "--sim-transport", metavar="in-process|os",
        help="With --sim: how the emulators' bytes reach the drivers; 'os' uses pseudo-terminals "
             "and a loopback TCP socket (slower; same results). \\[default: in-process]")] = None,
    trials: Annotated[int | None, typer.Option(
        help="Trials in the session \\[default: 20; with --resume: the session's own total].",
        show_default=False)] = None,
    seed: Annotated[int | None, typer.Option(
        help="Seed of the session's random generator \\[default: 0; with --resume: the "
             "session's own].", show_default=False)] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue this session directory.")] = None,
    runs: Annotated[Path, typer.Option(help="Where sessions are written.")] = Path("runs"),
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object at the end.")] = False,
    live_view: Annotated[str | None, typer.Option(
        "--live", metavar="[HOST:]PORT",
        help="Stream every log channel to Foxglove over WebSocket (e.g. 8765; host 127.0.0.1).")
    ] = None,
) -> None:
    """Explore a site trial after trial, learning its cost maps (on the robot or in --sim).

    Example: fieldnav explore sites/aldrich-park.yaml --sim --trials 20 --seed 1 --live 8765
    """
    from fieldnav.app.display import KeyReader, render
    from fieldnav.core.site import load_site
    from fieldnav.trial.explore import STOPPED_BY_SIGTERM, Controls, LiveStatus, explore

    if trials is not None and trials < 1:
        raise FieldnavError(f"--trials must be at least 1, got {trials}")
    if runs.exists() and not runs.is_dir():
        raise FieldnavError(f"--runs {runs}: is a file; it must name a directory for sessions")
    if seed is not None and seed < 0:
        raise FieldnavError(f"--seed must be >= 0, got {seed}")
    if sim_transport is not None and not sim:
        raise FieldnavError("--sim-transport only applies with --sim (the robot uses its ports)")
    transport = ""
    if sim:
        from fieldnav.sim.harness import check_transport

        transport = check_transport(sim_transport)  # before anything is written
    site = load_site(site_file)
    if resume is None:  # a resumed session keeps the maps it recorded (and was warned of)
        from fieldnav.trial.costs import unmeasured_maps

        unmeasured, measured = unmeasured_maps(site.params.costs.maps)
        if unmeasured:
            one = len(unmeasured) == 1
            err.print(f"warning: {site.source}: costs.maps lists {', '.join(unmeasured)}, which "
                      f"nothing on the robot measures: trials planned on {'it' if one else 'them'} "
                      f"learn nothing for {'it' if one else 'them'} (measured: "
                      f"{', '.join(measured)})", highlight=False, soft_wrap=True, markup=False)
    if sim:
        from fieldnav.core.site import require_sim_world
        from fieldnav.sim.harness import SimRig, check_sim_site

        require_sim_world(site)
        check_sim_site(site)

        def rig_factory(s: int) -> Any:
            return SimRig(site, s, transport=transport)
    else:
        from fieldnav.rig.robot import site_devices
        from fieldnav.trial.explore import HardwareRig

        devices = site_devices(site.devices, site.source)

        def rig_factory(s: int) -> Any:
            return HardwareRig(devices)

    address = None
    if live_view is not None:
        from fieldnav.devices.registry import NAMES as DEVICE_NAMES
        from fieldnav.log.live import LiveView, parse_address

        address = parse_address(live_view)  # a bad value fails before anything starts
    status = LiveStatus()
    controls = Controls()
    if not err.is_terminal:  # piped (nohup, CI): no live display, so one line per trial instead
        status.on_trial_end = lambda outcome, st: err.print(
            trial_line(outcome, st), soft_wrap=True, highlight=False, markup=False)
    # Ctrl-C reaches the trial loop as KeyboardInterrupt (it stops the robot and closes the log),
    # and so does SIGTERM, as Terminated (a service stopped, `timeout`); both wait while a
    # trial's log is being opened or its end written down (see fieldnav.trial.interrupts). The
    # exit code is that of the one that stopped the session (a Ctrl-C that forces a waiting
    # SIGTERM's stop: 130, as its log says)
    def on_sigint(_signum: int, _frame: object) -> None:
        raise_or_defer(KeyboardInterrupt())

    def on_sigterm(_signum: int, _frame: object) -> None:
        raise_or_defer(Terminated())

    signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigterm)
    live = Live(get_renderable=lambda: render(status), console=err, refresh_per_second=4,
                transient=False) if err.is_terminal else None
    # the server last, so nothing can fail between its start and the `finally` that stops it
    view = None
    if address is not None:
        view = LiveView(*address, maps=site.params.costs.maps,
                        devices=DEVICE_NAMES)
        err.print(f"live view on {view.url}: in Foxglove, Open connection -> Foxglove WebSocket",
                  highlight=False)
    try:
        with KeyReader(controls, status):
            if live is not None:
                live.start()
            try:
                result = explore(site, rig_factory, trials, seed, runs, resume, status, controls,
                                 sim=sim, log_sinks=[view] if view is not None else [],
                                 warn=lambda text: err.print(
                                     f"warning: {text}", highlight=False, markup=False))
            finally:
                if live is not None:
                    live.stop()
    except KeyboardInterrupt as stop:  # before the first trial began (explore says so), or
        # a second Ctrl-C as the session's end is being said
        terminated = isinstance(stop, Terminated)
        word = "terminated" if terminated else "interrupted"
        err.print(f"{word}: {stop}" if str(stop) else word, style="yellow", highlight=False,
                  markup=False, soft_wrap=True)
        raise typer.Exit(143 if terminated else 130) from None
    finally:
        if view is not None:
            view.close()
    if as_json:
        typer.echo(json.dumps(result.as_json()))
    else:
        for line in end_summary(result, site_file, sim, resume is not None):
            err.print(line, soft_wrap=True, highlight=False, markup=False)
    if result.interrupted:
        raise typer.Exit(143 if result.stopped_by == STOPPED_BY_SIGTERM else 130)


def trial_line(outcome: Any, st: Any) -> str:
    """One line per finished trial, for logs and pipes (never wrapped: paths stay whole)."""
    reached = len(outcome.reached) - 1
    what = ("reached the goal" if outcome.status == "completed"
            else f"ended early ({outcome.reason})" if outcome.reason else "ended early")
    return (f"trial {outcome.trial}/{st.trials}: {st.start} -> {st.goal} on the {st.cost_map} map, "
            f"{reached}/{plural(outcome.waypoints, 'waypoint')}, {what}; robot time "
            f"{st.sim_time:.1f} s")


def end_summary(result: Any, site_file: Path, sim: bool, resumed: bool) -> list[str]:
    """What a session ended with, and what to do next: analyse it, or resume it."""
    total = result.completed + result.ended_early
    if result.ran == 0 and resumed and not result.interrupted:
        head = (f"nothing to run: {result.session} already has all its "
                f"{plural(result.trials, 'trial')}; give --trials N (a larger total) to extend it")
    else:
        word = "interrupted" if result.interrupted else "finished"
        head = (f"session {word}: {total} of {plural(result.trials, 'trial')} done, "
                f"{result.completed} reached the goal and {result.ended_early} ended early")
    lines = [head, f"session: {result.session}"]
    for p in result.set_aside:  # the unfinished trials ran again; their logs are kept
        lines.append(f"kept:    {p} (the log of an unfinished trial that ran again; replay and "
                     "retrain leave it out)")
    if result.weights is not None:
        lines.append(f"weights: {result.weights}")
        lines.append(f"analyse: fieldnav analyze {result.session} --out figures")
    lines.append(f"logs:    {result.session}/trial-*.mcap (open them in Foxglove)")
    if total < result.trials:
        lines.append(f"resume:  fieldnav explore {site_file}{' --sim' if sim else ''} "
                     f"--resume {result.session}")
    return lines


def sessions_cmd(
    site: Annotated[str | None, typer.Argument(
        help="A site name or site file (default: every site).", show_default=False)] = None,
    runs_given: Annotated[Path | None, typer.Option(
        "--runs", help="Where sessions are written \\[default: runs].", show_default=False)] = None,
    latest: Annotated[bool, typer.Option(
        "--latest", help="Print only the newest session's directory (for scripts; with "
        "--json, its record).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """List sessions: status, trials done/planned, seed, site, start time, last checkpoint.

    Example: fieldnav sessions aldrich-park
    """
    from fieldnav.trial.session import UNREADABLE, list_sessions

    runs = runs_given or Path("runs")  # the default may not exist yet; a path given must
    if runs_given is not None and not runs_given.exists():
        raise FieldnavError(f"--runs {runs_given}: no such directory")
    name = site
    if site is not None and site.endswith((".yaml", ".yml")):
        from fieldnav.core.site import load_site

        name = load_site(Path(site)).name
    found = list_sessions(runs, name)
    hint = ""  # a site name that is a near miss of one with sessions (a typo listed nothing)
    if not found and name is not None and name == site and runs.is_dir():
        import difflib

        known = sorted(p.name for p in runs.iterdir() if p.is_dir() and p.name != name)
        near = difflib.get_close_matches(name, known, n=1)
        hint = f"; did you mean {near[0]}?" if near else ""
    if latest:
        if not found:
            raise FieldnavError(f"{runs}: holds no session" + (f" of site {name}" if name else "")
                                + hint)
        if as_json:
            typer.echo(json.dumps({"runs": str(runs), "site": name,
                                   "latest": found[-1].as_json()}))
        else:
            typer.echo(str(found[-1].path))
        return
    if as_json:
        if hint:
            err.print(f"note: no sessions in {runs} for site {name}{hint}", highlight=False,
                      soft_wrap=True, markup=False)
        typer.echo(json.dumps({"runs": str(runs), "site": name,
                               "sessions": [i.as_json() for i in found]}))
        return
    console = Console(soft_wrap=True)
    if not found:
        console.print(f"no sessions in {runs}" + (f" for site {name}" if name else "") + hint,
                      highlight=False, soft_wrap=True, markup=False)
        return
    # plain aligned columns, never wrapped or folded (a session name must stay whole to be pasted)
    rows = [("session", "site", "status", "trials", "seed", "started", "last checkpoint")]
    rows += [(str(i.path), i.site, i.status,  # an unreadable record plans nothing known: "?"
              f"{i.done}/{'?' if i.status == UNREADABLE else i.planned}",
              "-" if i.seed is None else str(i.seed), i.started or "-",
              i.last_checkpoint.name if i.last_checkpoint else "-") for i in found]
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    for r in rows:
        console.print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip(),
                      highlight=False, soft_wrap=True, markup=False)
    for i in found:
        if i.error:
            console.print(f"{i.path.name}: {i.error}", highlight=False, soft_wrap=True,
                          markup=False)


def replay_cmd(
    sources: Annotated[list[Path], typer.Argument(help="A session directory, or trial logs of one.")],
    from_raw: Annotated[bool, typer.Option("--from-raw", help="Decode the raw device bytes again.")] = False,
    timeline: Annotated[bool, typer.Option(help="Also print each trial's path, costs and events.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Verify a session from its logs: start weights, wave, costs and checkpoint, bit for bit.

    Example: fieldnav replay runs/aldrich-park/20261214-101500-seed1
    """
    from rich.table import Table

    from fieldnav.trial.replay import CHECKED_PARTS, replay

    console = Console(soft_wrap=True)
    for p in sources:
        if not p.exists():
            raise FieldnavError(f"{p}: no such file or directory (give a session directory or "
                                "its trial-NNNN.mcap logs)")
        if not (p.is_dir() or p.is_file()):
            raise FieldnavError(f"{p}: is not a regular file (a device, pipe or socket); give a "
                                "session directory or its trial-NNNN.mcap logs")
    dirs = [p for p in sources if p.is_dir()]
    if len(dirs) > 1:
        raise FieldnavError(f"give one session directory (got {len(dirs)}: {dirs[0]}, "
                            f"{dirs[1]}{', ...' if len(dirs) > 2 else ''}); replay them one by one")
    if len(sources) > 1 and dirs:
        raise FieldnavError("give either one session directory or trial log files, not both")
    first = sources[0]
    logs = [p for p in sources if p.is_file()] if not (len(sources) == 1 and first.is_dir()) else None
    if logs is not None and len(logs) != len(sources):
        raise FieldnavError("give either one session directory or trial log files, not both")
    if logs is None:
        from fieldnav.trial.session import refuse_running

        refuse_running(first, "replay")
    checks = []
    with err.status("replaying ...", spinner="dots") if not as_json else nullcontext():
        for chk in replay(first if logs is None else logs[0], logs, from_raw):
            checks.append(chk)
    mismatches = [m for c in checks for m in c.mismatches]
    verified = sum(1 for c in checks if c.verified)
    if as_json:
        typer.echo(json.dumps({"trials": len(checks), "verified": verified,
                               "mismatches": mismatches,
                               "per_trial": [c.to_json() for c in checks]}))
    else:
        table = Table(title=f"replay{' from raw bytes' if from_raw else ''}: {verified}/"
                      f"{plural(len(checks), 'trial')} verified")
        for col in ("trial", *CHECKED_PARTS, "verified", "ended early"):
            table.add_column(col)
        mark = {True: "[green]match[/]", False: "[red]differ[/]", None: "[dim]not checked[/]"}
        for c in checks:
            table.add_row(str(c.trial), *(mark[ok] for ok in c.parts.values()),
                          "[green]yes[/]" if c.verified else "[red]no[/]" if c.mismatches
                          else "[dim]no[/]", "yes" if c.ended_early else "")
        console.print(table)
        for c in checks:
            for note in c.notes:
                console.print(f"note: {note}", soft_wrap=True, highlight=False, markup=False)
        if timeline:
            for c in checks:
                console.print(f"[bold]trial {c.trial}[/]: " + " -> ".join(map(str, c.path)))
                for k, sc in enumerate(c.segment_costs, 1):
                    console.print(f"  segment {k}: " + ", ".join(f"{m} {v:.3f}" for m, v in sc.items()),
                                  markup=False)
                for e in c.events:
                    console.print(f"  [dim]{escape(e)}[/]")
        for m in mismatches[:10]:
            err.print(f"[red]mismatch:[/] {escape(m)}")
    if mismatches:
        differing = sum(1 for c in checks if c.mismatches)  # not those with nothing to verify
        verb = "does not match its log" if differing == 1 else "do not match their logs"
        raise FieldnavError(f"{differing} of {plural(len(checks), 'trial')} {verb}; first: "
                            f"{mismatches[0]}", exit_code=1)


def retrain_cmd(
    sessions: Annotated[list[Path], typer.Argument(
        metavar="SESSION...", help="A session directory (several: a retrain sweep).")],
    set_: Annotated[
        list[str] | None, typer.Option("--set", metavar="KEY=VALUE[,VALUE...]",
                                   help="A parameter to change (repeatable), e.g. learning.rate=0.3; "
                                        "several values (learning.tau=10,25,50) make a retrain sweep")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Weights file to write (default: SESSION/retrained.weights.npz); "
                                       "for a retrain sweep, its directory.")
    ] = None,
    from_raw: Annotated[bool, typer.Option("--from-raw", help="Decode the raw device bytes again.")] = False,
    no_cache: Annotated[bool, typer.Option(
        "--no-cache", help="Read every log again; neither use nor write SESSION/.cache.")] = False,
    workers: Annotated[int | None, typer.Option(
        help="Retrain sweep on a local Dask cluster of N worker processes (default: one per CPU).")
    ] = None,
    scheduler: Annotated[str | None, typer.Option(
        help="Retrain sweep on the Dask cluster of this scheduler.")] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Overwrite an existing weights file (one retrain).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    r"""Learn a session again from its logs with other parameters (or many: a retrain sweep).

    Example: fieldnav retrain runs/aldrich-park/SESSION --set learning.tau=10
    --set 'costs.maps=\[current, obstacle, roughness]' --out tau10.weights.npz

    Sweep: fieldnav retrain SESSION1 SESSION2 --set learning.tau=10,25,50 --out DIR
    """
    from fieldnav.core.weights import save_weights
    from fieldnav.sweep.spec import check_axis, set_items
    from fieldnav.trial.replay import check_measurable, retrain

    for source in sessions:  # a file is named as one (a parent directory was blamed)
        if source.is_file() or (source.exists() and not source.is_dir()):
            hint = (f"; retrain takes its session directory, {source.parent}"
                    if _SESSION_OWN.fullmatch(source.name) else "")
            what = "a file" if source.is_file() else "not a directory"
            raise FieldnavError(f"{source}: is {what}, not a session directory{hint}")
    sets = set_items(list(set_ or []), _set_values)
    for key, values in sets.items():
        check_axis(key, values, "--set")
    if len(sessions) > 1 or workers is not None or scheduler is not None or any(
            len(v) > 1 for v in sets.values()):
        if out is None:
            raise FieldnavError("a retrain sweep (several sessions or values, or --workers / "
                                "--scheduler) needs --out DIR for its results")
        if from_raw or no_cache or force:
            flag = "--from-raw" if from_raw else "--no-cache" if no_cache else "--force"
            hint = " (a sweep keeps its finished points and runs only the others)" if force else ""
            raise FieldnavError(f"{flag} is for one retrain, not a retrain sweep{hint}")
        from fieldnav.app.commands.sweep import retrain_grid

        retrain_grid(sessions, sets, out, workers, scheduler, as_json)
        return
    session = sessions[0]
    target = out or session / "retrained.weights.npz"
    _check_retrain_target(target, session, force)  # before minutes of work, not after
    overrides = {k: v[0] for k, v in sets.items()}
    if "costs.maps" in overrides:
        check_measurable(overrides["costs.maps"])
    result = retrain(session, overrides, from_raw, cache=not no_cache)
    if target.exists() and not force:  # another retrain wrote it in the meantime
        raise FieldnavError(f"{target}: appeared while retraining (another retrain?); use "
                            "--force to overwrite it, or --out to name another file")
    save_weights(result.weights, target)
    for note in result.notes:
        err.print(f"note: {note}", highlight=False, markup=False)
    if as_json:
        typer.echo(json.dumps({"trials": result.trials, "weights": str(target),
                               "changed": result.changed, "notes": result.notes}))
    else:
        changed = ", ".join(f"{k}={v}" for k, v in result.changed.items()) or "the session's parameters"
        Console().print(f"retrained {plural(result.trials, 'trial')} with {changed}: wrote {target}",
                        highlight=False, soft_wrap=True, markup=False)


_SESSION_OWN = re.compile(r"(trial-\d+\.(mcap|weights\.npz)(\.partial)?|session\.yaml|\..*)")


def _check_retrain_target(target: Path, session: Path, force: bool) -> None:
    """Retrain writes a weights file: never over one of a session's own files (its logs,
    checkpoints and record are the only copies; this session's or any other's), nor over a file
    that is not a weights file, nor over an earlier result without --force (as site-init and
    import-legacy: a retrain with other parameters is easily aimed at the last one's file)."""
    parent = target.parent.resolve()
    in_a_session = parent == session.resolve() or (parent / "session.yaml").exists()
    if in_a_session and _SESSION_OWN.fullmatch(target.name):  # this session's or another's
        raise FieldnavError(f"--out {target}: is one of a session's own files (a log, a "
                            "checkpoint or its record, never overwritten); name another file")
    if target.exists() and (not target.is_file() or not target.name.endswith(".npz")):
        raise FieldnavError(f"--out {target}: exists and is not a weights file (.npz); "
                            "retrain will not write over it")
    if not target.name.endswith(".npz"):  # plan, analyze and retrain know weights by the name
        raise FieldnavError(f"--out {target}: a weights file's name ends in .npz (plan and "
                            f"analyze read it by that), e.g. --out {target}.weights.npz")
    if target.exists() and not force:
        raise FieldnavError(f"{target}: already exists (use --force to overwrite, or --out "
                            "to name another file)")


def _set_values(item: str) -> tuple[str, list[Any]]:
    """``KEY=VALUE`` (one YAML value, as always) or ``KEY=V1,V2,...`` (a grid axis, parsed as
    ``fieldnav sweep`` parses it: a YAML flow list); bounded, so an alias bomb is refused."""
    from fieldnav.core.config import clip, load_yaml_text, quote

    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise FieldnavError(f"--set must be KEY=VALUE, got {quote(item)}")
    key = key.strip()
    source = f"--set {clip(key)}"
    if not value.strip():  # YAML would read it as null: "learning.tau=None" is nobody's intent
        raise FieldnavError(f"{source}=: no value after '='")
    try:
        many = load_yaml_text(f"[{value}]", source)
    except FieldnavError:
        many = None
    if isinstance(many, list) and len(many) > 1:
        return key, many
    return key, [load_yaml_text(value, source)]


def register(app: typer.Typer) -> None:
    app.command("explore")(explore_cmd)
    app.command("sessions")(sessions_cmd)
    app.command("replay")(replay_cmd)
    app.command("retrain")(retrain_cmd)
