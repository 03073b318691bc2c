"""``fieldnav sweep``: many simulated campaigns (sites x parameter sets x seeds) on Dask."""

from __future__ import annotations

import json
import signal
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

from fieldnav.core.errors import FieldnavError, Terminated
from fieldnav.core.text import plural

if TYPE_CHECKING:  # the engine (Dask) is imported when a sweep runs, not with the CLI
    from fieldnav.sweep.engine import SweepOutcome

err = Console(stderr=True, soft_wrap=True)  # a line is never broken inside a path


def _eta(seconds: float | None) -> str:
    if seconds is None:
        return "ETA -"
    m, s = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"ETA {h}:{m:02d}:{s:02d}" if h else f"ETA {m}:{s:02d}"


def sweep_cmd(
    sources: Annotated[list[Path], typer.Argument(
        metavar="SITE", help="Site files, or one sweep file (YAML with sites:).")],
    out: Annotated[Path, typer.Option(help="The sweep directory (reused: finished points are skipped).")],
    seeds: Annotated[str | None, typer.Option(help="Seeds: 1-5, 1,2,7 or 1-3,10 (default 1).")] = None,
    trials: Annotated[int | None, typer.Option(help="Trials per campaign (default 100).")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="KEY=V1,V2,... (repeatable): a grid axis, e.g. learning.tau=10,25,50"),
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Local worker processes (default: one per CPU).")
    ] = None,
    scheduler: Annotated[str | None, typer.Option(help="Address of a running Dask scheduler.")] = None,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object at the end.")] = False,
) -> None:
    """Run a grid of simulated campaigns on Dask and summarise them across seeds.

    Example: fieldnav sweep sites/aldrich-park.yaml --seeds 1-5 --set learning.tau=10,25,50
    --trials 100 --out sweeps/tau
    """
    from fieldnav.sweep.aggregate import write_summary
    from fieldnav.sweep.engine import SWEEP_FILE, run_sweep
    from fieldnav.sweep.point import earlier_points
    from fieldnav.sweep.spec import build_spec

    check_cluster_options(workers, scheduler, out)
    spec = build_spec(sources, seeds, trials, set_ or [])
    points = spec.points()
    if not as_json:
        err.print(f"sweep: {plural(len(spec.sites), 'site')} x "
                  f"{plural(len(spec.parameter_sets()), 'parameter set')} x "
                  f"{plural(len(spec.seeds), 'seed')} = {plural(len(points), 'campaign')} of "
                  f"{plural(spec.trials, 'trial')} into {out}", markup=False, highlight=False)
    outcome = with_progress(len(points), as_json,
                            lambda prog, on_update, on_dashboard: run_sweep(
                                spec, out, workers, scheduler, prog, on_update, on_dashboard))
    summary_path, _ = write_summary(points, out, figures=not no_figures)
    report_outcome(outcome, out, summary_path, as_json, "point",
                   "(also summary.md, summary.csv)" if no_figures
                   else "(also summary.md, summary.csv, figures/)",
                   earlier_points(out / SWEEP_FILE, [pt.definition() for pt in points]),
                   SWEEP_FILE)


def report_outcome(outcome: SweepOutcome, out: Path, summary_path: Path, as_json: bool,
                   noun: str, also: str, earlier: int = 0, record: str = "") -> None:
    """What a sweep or a retrain sweep did: one JSON object, or two lines (and a note of the
    points earlier commands left in ``out``, outside this summary); then its failures."""
    if as_json:
        typer.echo(json.dumps({"out": str(out), "points": outcome.points,
                               "completed": outcome.completed, "failed": outcome.failed,
                               "summary": str(summary_path), "earlier_points": earlier}))
    else:
        err.print(f"{outcome.completed} of {plural(outcome.points, noun)} finished ({outcome.skipped} "
                  f"from an earlier run), {outcome.failed} failed, in {outcome.seconds:.0f} s",
                  highlight=False)
        err.print(f"summary: {summary_path} {also}", markup=False, highlight=False)
        if earlier:
            err.print(f"note: {out} also holds {plural(earlier, 'point')} of earlier commands "
                      f"that this one did not ask for: they are not in this summary, and "
                      f"{record} lists every point the directory has held (sweep into a new "
                      f"--out to keep sweeps apart)", markup=False, highlight=False,
                      soft_wrap=True)
    report_failures(outcome)


def check_cluster_options(workers: int | None, scheduler: str | None, out: Path) -> None:
    if workers is not None and workers < 1:
        raise FieldnavError(f"--workers must be at least 1, got {workers}")
    if workers is not None and scheduler is not None:
        raise FieldnavError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    if out.exists() and not out.is_dir():
        raise FieldnavError(f"--out {out}: exists and is not a directory")


def with_progress(total: int, as_json: bool,
                  run: Callable[[Any, Callable[[Any], None], Callable[[str | None], None]], Any]) -> Any:
    """Run a sweep under a progress bar (points done/running/failed, ETA) on stderr, printing
    the Dask dashboard's address; Ctrl-C stops it (finished points stay)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from fieldnav.sweep.engine import Progress as SweepProgress

    bar = Progress(TextColumn("points"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[detail]}"), TimeElapsedColumn(),
                   console=err, disable=as_json or not err.is_terminal, transient=False)
    task = bar.add_task("sweep", total=total, detail="")
    prog = SweepProgress()
    said = [0]  # piped (a log file, CI): one line each time a point ends, not a bar

    def on_update(p: SweepProgress) -> None:
        ended = p.skipped + p.done + p.failed
        bar.update(task, completed=ended,
                   detail=f"done {p.done + p.skipped} · running {p.running} · failed {p.failed} · "
                          f"{_eta(p.eta_seconds())}")
        if not as_json and not err.is_terminal and ended != said[0]:
            said[0] = ended
            eta = "" if ended == total else f", {_eta(p.eta_seconds())}"
            err.print(f"points: {ended}/{total} ended (done {p.done + p.skipped}, failed "
                      f"{p.failed}, running {p.running}){eta}", markup=False, highlight=False)

    def on_dashboard(link: str | None) -> None:
        if not as_json:
            err.print(f"Dask dashboard: {link}" if link else "Dask dashboard: not available "
                      "(install bokeh)")

    # Ctrl-C stops the sweep (even when started in the background with SIGINT ignored), and so
    # does SIGTERM (`timeout`, a batch system's end of time): the cluster is closed and its
    # workers end; finished points stay, cut-short ones resume next time
    from fieldnav.sweep.engine import clear_stop, request_stop

    def on_signal(signum: int, frame: Any) -> None:
        request_stop(Terminated() if signum == signal.SIGTERM else KeyboardInterrupt())

    clear_stop()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        with bar:
            outcome = run(prog, on_update, on_dashboard)
            on_update(prog)
    except KeyboardInterrupt as exc:
        by = "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"
        err.print(f"stopped by {by}: {prog.done + prog.skipped} of {plural(total, 'point')} "
                  f"finished, {prog.failed} failed; run the same command again to go on "
                  f"(finished points are skipped, cut-short ones resume)", highlight=False,
                  markup=False, soft_wrap=True)
        raise typer.Exit(143 if by == "SIGTERM" else 130) from None
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return outcome


def report_failures(outcome: Any) -> None:
    for name, error in outcome.failures:  # on stderr even with --json
        err.print(f"[red]failed:[/] {escape(f'{name}: {error}')}", highlight=False, soft_wrap=True)
    if outcome.failed:
        raise typer.Exit(1)


def retrain_grid(sessions: list[Path], sets: dict[str, list[Any]], out: Path,
                 workers: int | None, scheduler: str | None, as_json: bool) -> None:
    """``fieldnav retrain SESSION... --set KEY=V1,V2 --out DIR``: sessions x parameter sets."""
    from fieldnav.sweep.point import earlier_points
    from fieldnav.sweep.retrain import (
        RETRAIN_FILE,
        build_retrain_grid,
        run_retrain_grid,
        write_retrain_summary,
    )

    check_cluster_options(workers, scheduler, out)
    grid = build_retrain_grid(sessions, sets)
    points = grid.points()
    if not as_json:
        err.print(f"retrain sweep: {plural(len(grid.chains), 'session')} x "
                  f"{plural(len(grid.parameter_sets()), 'parameter set')} = "
                  f"{plural(len(points), 'retrain')} into {out}", markup=False, highlight=False)
    outcome = with_progress(len(points), as_json,
                            lambda prog, on_update, on_dashboard: run_retrain_grid(
                                grid, out, workers, scheduler, prog, on_update, on_dashboard))
    summary_path, _ = write_retrain_summary(points, out)
    report_outcome(outcome, out, summary_path, as_json, "retrain",
                   f"(also summary.md); weights: {out}/points/*/*/*/weights.npz",
                   earlier_points(out / RETRAIN_FILE, [pt.definition() for pt in points]),
                   RETRAIN_FILE)


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep_cmd)
