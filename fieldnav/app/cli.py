"""The ``fieldnav`` command line: parsing and rendering only; the work lives in the layers below."""

from __future__ import annotations

import os
import sys
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from fieldnav.app.commands import core, devices, export, session, sim
from fieldnav.app.commands import sweep as sweep_commands
from fieldnav.core.errors import FieldnavError, is_interrupt


def _quiet_flags() -> None:
    """Help without ``<bool>`` after every flag.

    Newer typer releases print a type after each option, flags included, where ``--sim <bool>``
    reads as if the flag took a value.  A flag takes none, so it shows no type.  (Only the help
    text changes; typer versions without this hook are left alone.)
    """
    from typer.core import TyperOption

    original = getattr(TyperOption, "display_type_rich", None)
    if original is None:
        return

    def display_type_rich(self: TyperOption, ctx: Any) -> str | None:
        if getattr(self, "is_flag", False) and getattr(self, "metavar", None) is None:
            return None
        result: str | None = original(self, ctx)
        return result

    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_quiet_flags()

app = typer.Typer(
    name="fieldnav",
    help="Field trials of a learning spiking-wavefront navigation system on a Clearpath Jackal.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        from fieldnav import __version__

        typer.echo(f"fieldnav {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """Field trials of a learning spiking-wavefront navigation system on a Clearpath Jackal."""


# One module per group of subcommands; each exposes register(app).
for _commands in (core, devices, session, sim, export, sweep_commands):
    _commands.register(app)

err_console = Console(stderr=True, soft_wrap=True)


def main() -> None:
    """Entry point: user errors become one red sentence and a non-zero exit, never a traceback."""
    if sys.stdout is None:  # started with fd 1 closed (`>&-`): click would print into nothing
        err_console.print("[bold red]error:[/] standard output is closed: send it to a file "
                          "or to /dev/null (`> out.txt`)", highlight=False, soft_wrap=True)
        sys.exit(2)
    stdout, fd1 = sys.stdout, _fd1()
    try:
        app()  # standalone mode: typer handles --help, usage errors and exit codes
    except SystemExit:
        if _reader_gone(stdout, fd1):  # `| head`: exit 1 would read as "nothing decoded";
            sys.exit(141)  # 141 is what a pipe's writer ended by SIGPIPE reports (`yes | head`)
        raise
    except FieldnavError as exc:
        err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except (KeyboardInterrupt, SystemError) as exc:  # inside a numba kernel Ctrl-C is wrapped
        if not is_interrupt(exc):  # in a SystemError; any other SystemError is a bug: shown
            raise
        err_console.print("[yellow]interrupted[/]")
        sys.exit(130)
    except OSError as exc:  # a refusal of the system nobody named more precisely: one sentence
        from pathlib import Path

        from fieldnav.core.files import output_error

        if exc.filename:
            said = str(output_error(Path(str(exc.filename)), exc, "cannot be used"))
        elif _from_stdout(exc):  # /dev/full, a terminal gone: not a path of ours
            said = str(output_error(Path("standard output"), exc, "cannot be written"))
        else:
            said = str(output_error(Path("fieldnav"), exc, "cannot be used"))
        err_console.print(f"[bold red]error:[/] {escape(said)}", highlight=False, soft_wrap=True)
        sys.exit(2)
    except MemoryError:  # an estimate missed (budget.py refuses what it can foresee): one sentence
        err_console.print("[bold red]error:[/] out of memory: the input is larger than this "
                          "machine (or its ulimit / cgroup) can hold; use a smaller grid or "
                          "fewer maps", highlight=False, soft_wrap=True)
        sys.exit(2)


def _fd1() -> os.stat_result | None:
    try:
        return os.fstat(1)
    except OSError:
        return None


def _reader_gone(stdout: object, fd1: os.stat_result | None) -> bool:
    """Whether standard output's reader went away: after a broken pipe click swaps
    ``sys.stdout`` for a wrapper that swallows the flush at exit, and rich points fd 1 at
    /dev/null; both then exit 1 without a word."""
    if sys.stdout is not stdout:
        return True
    now = _fd1()
    return now is not None and fd1 is not None and not os.path.samestat(now, fd1) \
        and os.path.samestat(now, os.stat(os.devnull))


def _from_stdout(exc: OSError) -> bool:
    """Whether ``exc`` came from writing standard output: the innermost frame it passed
    through holds the stream (click's ``echo``, rich's console, a ``print``'s caller)."""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    if tb is None:
        return False
    out = sys.stdout

    def holds(v: object) -> bool:
        try:
            return v is out or getattr(v, "file", None) is out
        except Exception:  # a property that fails: not the stream
            return False

    return any(holds(v) for v in tb.tb_frame.f_locals.values())


if __name__ == "__main__":
    main()
