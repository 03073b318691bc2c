"""The paper's Tables I and II against the 5-seed medians of simulated sweeps, as Markdown.

Reads the `summary.json` of one `fieldnav sweep` per site and prints, for every cost map and
percentile, the paper's value, the median over seeds with its interval, the deviation and whether
it is within the calibration goal (issue 14: 25 % for costs, one waypoint for lengths), and in how
many seeds learned routes were cheaper than naive ones at KS p < 1e-3.

    python benchmarks/paper_vs_sim.py /tmp/calib/final-ap/summary.json \\
        /tmp/calib/final-uh/summary.json > docs/results/paper-vs-simulation.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

# Tables I and II of the paper (../shared/docs/paper.txt): 25th/50th/75th percentiles
PAPER: dict[str, dict[str, dict[str, list[float]]]] = {
    "aldrich-park": {
        "current": {"learned_cost": [5.0654, 5.9006, 6.8691], "naive_cost": [5.5796, 6.6699, 8.0526],
                    "learned_length": [5, 6, 6], "naive_length": [5, 6, 6]},
        "obstacle": {"learned_cost": [4.0, 5.0, 6.0], "naive_cost": [8.0, 9.0, 12.0],
                     "learned_length": [5, 6, 6], "naive_length": [5, 6, 6]},
    },
    "university-hills": {
        "current": {"learned_cost": [4.67, 5.6921, 9.064], "naive_cost": [5.715, 11.2681, 49.4592],
                    "learned_length": [5, 5, 6], "naive_length": [5, 5, 6]},
        "obstacle": {"learned_cost": [6.2869, 7.3596, 8.6272],
                     "naive_cost": [6.7998, 8.2976, 9.9473],
                     "learned_length": [5, 5, 6], "naive_length": [5, 5, 6]},
    },
}
COST_TOLERANCE = 0.25
LENGTH_TOLERANCE = 1.0


def rows(summary: dict[str, Any]) -> tuple[list[str], int, int]:
    out: list[str] = []
    met = total = 0
    for g in summary["groups"]:
        site = g["site"]
        paper = PAPER[site]
        seeds = len(g["seeds"])
        for m in ("current", "obstacle"):
            cell = g["maps"][m]
            for planner in ("learned", "naive"):
                for meas in ("cost", "length"):
                    ref = paper[m][f"{planner}_{meas}"]
                    for i, pct in enumerate((25, 50, 75)):
                        s = cell[planner][meas][i]
                        med = s["median"]
                        if meas == "cost":
                            dev = (med - ref[i]) / ref[i]
                            ok = abs(dev) <= COST_TOLERANCE
                            dev_s = f"{dev:+.0%}"
                        else:
                            ok = abs(med - ref[i]) <= LENGTH_TOLERANCE
                            dev_s = f"{med - ref[i]:+g}"
                        met += ok
                        total += 1
                        out.append(f"| {site} | {m} | {planner} {meas} | {pct}th | {ref[i]:g} | "
                                   f"{med:.2f} [{s['lo']:.2f}, {s['hi']:.2f}] | {dev_s} | "
                                   f"{'yes' if ok else '**no**'} |")
            out.append(f"| {site} | {m} | learned < naive, KS p < 1e-3 | | | "
                       f"{cell['significant_seeds']} of {seeds} seeds | | "
                       f"{'yes' if cell['significant_seeds'] >= 4 else '**no**'} |")
    return out, met, total


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit("usage: paper_vs_sim.py SUMMARY.json [SUMMARY.json ...]")
    lines = ["| site | map | row | percentile | paper | simulation: median over seeds [interval] "
             "| deviation | within goal |", "|---|---|---|---|---|---|---|---|"]
    met = total = 0
    for path in sys.argv[1:]:
        summary = json.loads(Path(path).read_text())
        r, m, t = rows(summary)
        lines += r
        met, total = met + m, total + t
    print("\n".join(lines))
    print(f"\n{met} of {total} percentile cells within the goal (costs 25 %, lengths one waypoint).")


if __name__ == "__main__":
    main()
