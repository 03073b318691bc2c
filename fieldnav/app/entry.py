"""The ``fieldnav`` script's entry point, light on purpose: the command line takes about a second
to load (typer, rich, numpy, numba), and a Ctrl-C in that second ends as it does later, with
"interrupted" and exit 130, not with a traceback out of some import."""

from __future__ import annotations

import sys


def main() -> None:
    """Load the command line, then run it (see :func:`fieldnav.app.cli.main`)."""
    try:
        from fieldnav.app.cli import main as run
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.exit(130)
    run()


if __name__ == "__main__":
    main()
