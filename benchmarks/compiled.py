"""What compiling the robot's device code would buy: this checkout against a mypyc build of it.

Issue 17's seventh round left one lever for 40x and two minutes: less Python per message on the
robot's own paths, i.e. compiled codecs and delivery. This measures that lever instead of
estimating it. The checkout's ``fieldnav``, ``benchmarks``, ``sites`` and ``pyproject.toml`` are
copied into a temporary directory and the device layer there (codecs, drivers, transports: every
module of ``fieldnav/devices`` but the packages' ``__init__``, the kind tables and registry, whose
import cycle mypyc cannot type, and the stock Jackal's MCU link, whose compiled dataclasses fail
to import: Aldrich Park drives over CAN, and ``decode``'s reader of vendor CAN logs, whose
``logging.Handler`` subclass mypyc refuses: no drive reads it) plus the simulated clock is
compiled with mypyc, the compiler for type-annotated Python that ships with mypy (the package
passes ``mypy --strict``, so no source changes). The compiled modules sit beside their
sources and are imported instead of them. Then ``benchmarks/sim_ab.py``'s drives and sessions
run in turns, the compiled copy against this checkout, with the same checks: the same bytes on
every drive, the same sessions.

Not compiled, and why: the simulator's emulators (the IMU's holds numba kernels, which numba
cannot compile from a compiled function, and the others subclass its base class, and a class
mypyc compiles cannot have interpreted subclasses), the world models and the physics (numba
kernels already), the trial loop and the log (built on libraries' classes).

Prints one JSON object: the build's seconds and modules, then sim_ab's figures with ``before``
this checkout and ``after`` the compiled copy, so ``speedup`` is what compiling gives.

    python benchmarks/compiled.py [--pairs 3] [--seconds 60] [--sessions 2] [--trials 20]

Needs mypy (the ``test`` extra) and a C compiler.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim_ab import ROOT, SITE, compare

# the device layer but its kind tables, its registry, the stock Jackal's MCU link and the vendor
# CAN-log reader (see the module docstring), and the clock
COMPILED = [*sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "fieldnav" / "devices").rglob("*.py")
    if p.name not in ("__init__.py", "kind.py", "registry.py", "canlog.py")
    and "jackal_mcu" not in p.parts), "fieldnav/sim/clock.py"]


def build(into: Path) -> float:
    """A copy of this checkout in ``into`` with :data:`COMPILED` compiled; the build's seconds."""
    for part in ("fieldnav", "benchmarks", "sites"):
        shutil.copytree(ROOT / part, into / part,
                        ignore=shutil.ignore_patterns("__pycache__", "*.so", "build"))
    shutil.copy2(ROOT / "pyproject.toml", into)  # mypy's settings: untyped libraries' imports
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "mypyc", *COMPILED], cwd=into,
                       capture_output=True, text=True, check=False)
    if r.returncode != 0:
        last = (r.stderr.strip() or r.stdout.strip()).splitlines()[-1:] or ["no output"]
        raise SystemExit(f"mypyc could not compile the device layer: {last[0]}")
    built = len(list((into / "fieldnav").rglob("*.so")))
    if built < len(COMPILED):
        raise SystemExit(f"mypyc built {built} of {len(COMPILED)} modules")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3, help="drives of each version")
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per drive")
    ap.add_argument("--sessions", type=int, default=2, help="sessions of each version")
    ap.add_argument("--trials", type=int, default=20, help="trials per session")
    args = ap.parse_args()
    if shutil.which(os.environ.get("CC", "cc")) is None:
        raise SystemExit("no C compiler (cc) on PATH: mypyc needs one")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        build_s = build(Path(tmp) / "compiled")
        versions = {"before": ROOT, "after": Path(tmp) / "compiled"}
        figures = compare(versions, args.pairs, args.seconds, args.sessions, args.trials)
    print(json.dumps({
        "benchmark": "compiled", "before": "this checkout", "after": "its mypyc build",
        "site": SITE, "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "build": {"seconds": round(build_s, 1), "modules": COMPILED}, **figures,
    }, indent=2))


if __name__ == "__main__":
    main()
