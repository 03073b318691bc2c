"""``fieldnav export ros2``: trial logs as rosbag2 bags (MCAP storage, CDR) for ROS 2 tools."""

from __future__ import annotations

import json
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console

from fieldnav.core.errors import FieldnavError

if TYPE_CHECKING:
    from fieldnav.log.ros2 import BagResult

err = Console(stderr=True, soft_wrap=True)  # a line is never broken inside a path

export_app = typer.Typer(help="Convert trial logs for other tools.", no_args_is_help=True)


@export_app.command("ros2")
def ros2_cmd(
    sources: Annotated[list[Path], typer.Argument(help="A session directory, or trial logs.")],
    out: Annotated[Path, typer.Option(help="Directory for the bags (one per trial log).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Export trial logs to rosbag2 (MCAP storage, CDR): standard ROS 2 types where one fits,
    fieldnav/msg/* types (defined in the bag) for the rest.

    Example: fieldnav export ros2 runs/aldrich-park/SESSION --out bags/
    """
    from fieldnav.log.ros2 import export_ros2  # rosbags loads only when exporting
    from fieldnav.trial.session import refuse_running

    for src in sources:
        refuse_running(src, "export")
    with err.status("exporting ...", spinner="dots") if not as_json else nullcontext():
        results = export_ros2(sources, out)
    failed = [r for r in results if r.error]
    if as_json:
        typer.echo(json.dumps({"bags": [
            {"log": str(r.log), "bag": None if r.error else str(r.bag),
             "messages": dict(r.messages), "skipped": dict(r.skipped), "note": r.note,
             "error": r.error or None} for r in results]}))
    else:
        _print(results)
    if failed and len(results) == 1:  # its one failure, said once (it was printed above too)
        if as_json:
            raise FieldnavError(failed[0].error, exit_code=1)
        raise typer.Exit(1)
    if failed:
        others = " (the others were exported)" if len(failed) < len(results) else ""
        raise FieldnavError(f"{len(failed)} of {len(results)} trial logs made no bag{others}; "
                            f"first: {failed[0].error}", exit_code=1)


def _print(results: list[BagResult]) -> None:
    for r in results:
        if r.error:
            err.print(f"failed: {r.error}", highlight=False, markup=False)
            continue
        total = sum(r.messages.values())
        err.print(f"{r.bag}: {total} messages, {len(r.messages)} types"
                  + (f"; skipped {sum(r.skipped.values())}" if r.skipped else ""), highlight=False,
                  markup=False)
        if r.note:
            err.print(f"note: {r.note}", highlight=False, markup=False)
        for what, n in r.skipped.items():
            err.print(f"  skipped {n} on {what}", highlight=False, markup=False)


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
