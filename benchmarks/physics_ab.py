"""The physics step of another revision against this checkout's, float for float.

Both versions step the same scenarios in a fresh process each (the working directory is one
checkout or the other, so each imports its own fieldnav; ``REV`` is exported with
``benchmarks/sim_ab.py``'s ``export``): starts next to the trunks of Aldrich Park, random wheel
commands, so that many steps slide along a trunk or stall against it, the case where a change of
arithmetic shows. Every field of every state and both currents are compared exactly (``repr``).

Prints one JSON object: steps, slides, stalls, and how many steps differ (0: the same physics).

    python benchmarks/physics_ab.py REV [--starts 300] [--steps 150]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from sim_ab import ROOT, SITE, export  # benchmarks/sim_ab.py beside this file

STEPS = """
import json, math
from pathlib import Path
import numpy as np
from fieldnav.core.site import load_site
from fieldnav.sim.physics import JackalModel
from fieldnav.sim.runtime import world_of
world = world_of(load_site(Path("{site}")))
model, pick = JackalModel(), np.random.default_rng(5)
for start in range({starts}):
    tree = world.trees[pick.integers(len(world.trees))]
    around, gap = pick.uniform(0, 2 * math.pi), tree.radius + pick.uniform(0.2, 0.6)
    s = model.initial_state(world, tree.x + gap * math.sin(around),
                            tree.y + gap * math.cos(around), pick.uniform(-math.pi, math.pi))
    noise = np.random.default_rng(start)
    for _ in range({steps}):
        left, right = (float(w) for w in pick.uniform(-25, 25, 2))
        s, c = model.step(s, left, right, 0.01, world, noise)
        print(json.dumps([repr(getattr(s, f)) for f in s.__slots__]
                         + [repr(c.left), repr(c.right), s.stalled, s.blocked > 0]))
"""


def steps(checkout: Path, starts: int, n: int) -> list[list[object]]:
    code = STEPS.format(site=SITE, starts=starts, steps=n)
    r = subprocess.run([sys.executable, "-c", code], cwd=checkout, capture_output=True,
                       text=True, check=False)
    if r.returncode != 0:
        raise SystemExit(f"the steps in {checkout} failed: {r.stderr.strip()[-400:]}")
    return [json.loads(line) for line in r.stdout.splitlines()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", help="the revision to compare with (e.g. d9767e4)")
    ap.add_argument("--starts", type=int, default=300)
    ap.add_argument("--steps", type=int, default=150, help="steps from each start")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        before = steps(export(args.rev, Path(tmp) / "before"), args.starts, args.steps)
    after = steps(ROOT, args.starts, args.steps)
    print(json.dumps({
        "benchmark": "physics_ab", "before": args.rev, "site": SITE, "steps": len(after),
        "stalls": sum(1 for s in after if s[-2]),
        "slides": sum(1 for s in after if s[-1] and not s[-2]),
        "differing_steps": sum(1 for a, b in zip(before, after, strict=True) if a != b),
    }, indent=2))


if __name__ == "__main__":
    main()
