"""This checkout under two Python interpreters, in turns: what the interpreter's build gives.

Issue 17's figures are measured under the interpreter that runs the benchmark; on this project's
machine that is pyenv's CPython, built by pyenv's defaults: ``--enable-shared`` (the interpreter
calls into ``libpython3.x.so``) and no profile-guided optimisation. A distribution's CPython
(Debian's, Ubuntu's on the Jackal's computer) is built with PGO and LTO and links the interpreter
statically. This runs ``benchmarks/sim_ab.py``'s drives and sessions of this very checkout under
``--against`` (default: the interpreter running this script) and ``PYTHON`` in turns, with its
checks: the same bytes on every drive, the same sessions (every log message as decoded, and the
checkpoints but for the Python and numpy versions each records), so a speedup is the
interpreter's alone.

Each interpreter needs fieldnav's dependencies: a virtual environment with this checkout
installed (``python3.11 -m venv --without-pip V && .venv/bin/pip --python V/bin/python install
-e .`` for an interpreter without ``ensurepip``, as Debian's). The runs' working directory is this
checkout, so both import its ``fieldnav``.

Prints one JSON object: each interpreter's version and build (whether ``libpython`` is a shared
library in its process, its compiler), then sim_ab's figures with ``before`` the ``--against``
interpreter and ``after`` ``PYTHON``.

    python benchmarks/interpreters.py PYTHON [--against PYTHON] [--pairs 3] [--seconds 60]
        [--sessions 2] [--trials 20]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from sim_ab import ROOT, SITE, compare

BUILD = """
import json, platform, sys
import fieldnav
with open("/proc/self/maps") as f:
    shared = "libpython" in f.read()
print(json.dumps({"python": platform.python_version(), "executable": sys.executable,
                  "prefix": sys.prefix, "libpython_shared": shared,
                  "compiler": platform.python_compiler(), "built": " ".join(platform.python_build()),
                  "fieldnav_from": fieldnav.__file__}))
"""


def build(python: str) -> dict[str, Any]:
    """The interpreter's version and build, and that it imports this checkout's fieldnav."""
    r = subprocess.run([python, "-c", BUILD], cwd=ROOT, capture_output=True, text=True,
                       check=False)
    if r.returncode != 0:
        raise SystemExit(f"{python} cannot run fieldnav (install its dependencies in a venv "
                         f"of it first): {r.stderr.strip()[-300:]}")
    out: dict[str, Any] = json.loads(r.stdout)
    if not Path(out["fieldnav_from"]).resolve().is_relative_to(ROOT):
        raise SystemExit(f"{python} imports fieldnav from {out['fieldnav_from']}, "
                         f"not from this checkout")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("python", help="the interpreter to measure (e.g. a venv of /usr/bin/python3)")
    ap.add_argument("--against", default=sys.executable,
                    help="the interpreter to compare with (default: this one)")
    ap.add_argument("--pairs", type=int, default=3, help="drives under each interpreter")
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per drive")
    ap.add_argument("--sessions", type=int, default=2, help="sessions under each interpreter")
    ap.add_argument("--trials", type=int, default=20, help="trials per session")
    args = ap.parse_args()
    pythons = {"before": args.against, "after": args.python}
    builds = {name: build(py) for name, py in pythons.items()}
    load0 = os.getloadavg()[0]
    figures = compare({"before": ROOT, "after": ROOT}, args.pairs, args.seconds, args.sessions,
                      args.trials, pythons)
    print(json.dumps({
        "benchmark": "interpreters", "site": SITE, "interpreters": builds,
        "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)], **figures,
    }, indent=2))


if __name__ == "__main__":
    main()
