"""Every benchmark still loads against this checkout, and each with options parses them.

No test runs the benchmarks (they take minutes and their figures are the machine's), so a
renamed function they import went unnoticed until someone ran them to measure. Each is loaded
as a module (its imports and definitions run, its ``main`` does not); those with options get
``--help``, which builds their parser and exits. ``planner_compare.py`` measures as it is
imported, so it is only compiled.
"""

from __future__ import annotations

import subprocess
import sys

from .conftest import ROOT

CHECK = r"""
import contextlib, io, py_compile, runpy, sys
from pathlib import Path
sys.path.insert(0, "benchmarks")
failed = []
for path in sorted(Path("benchmarks").glob("*.py")):
    try:
        if path.name == "planner_compare.py":  # measures at import
            py_compile.compile(str(path), doraise=True)
            continue
        runpy.run_path(str(path), run_name="loaded")
        if "argparse" in path.read_text():
            sys.argv = [str(path), "--help"]
            with contextlib.redirect_stdout(io.StringIO()):
                try:
                    runpy.run_path(str(path), run_name="__main__")
                except SystemExit as exc:
                    if exc.code not in (0, None):
                        raise
    except BaseException as exc:
        failed.append(f"{path.name}: {type(exc).__name__}: {exc}")
print("\n".join(failed))
"""


def test_every_benchmark_loads_and_parses_its_options() -> None:
    r = subprocess.run([sys.executable, "-c", CHECK], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "", r.stdout
    assert len(list((ROOT / "benchmarks").glob("*.py"))) >= 20
