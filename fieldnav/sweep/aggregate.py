"""Results across seeds: for each site x parameter set, the median and a 95% interval over seeds
of every Table I/II cell, how often learning beat the naive planner significantly, and learning
curves.

**The interval** is the distribution-free confidence interval of the median from order
statistics: the k-th smallest and k-th largest of n seeds, with the largest k whose coverage
``1 - 2 P(Binomial(n, 1/2) <= k - 1)`` is still >= 95%.  It assumes nothing about how the seeds'
values are distributed (p-values over many orders of magnitude, lengths that are integers).
Below 6 seeds no pair of order statistics reaches 95%; the interval is then the range, and its
``coverage`` (93.8% for 5 seeds, 87.5% for 4) is reported with it rather than hidden.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binom

from fieldnav.core.files import atomic_write_text
from fieldnav.core.text import plural
from fieldnav.sweep.point import MEASURES, PERCENTILES, PLANNERS, read_result
from fieldnav.sweep.spec import Point, set_label

SIGNIFICANCE = 1e-3


def median_interval(values: list[float], level: float = 0.95) -> dict[str, Any]:
    """Median of the finite values and the order-statistic interval described above."""
    x = np.sort(np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float))
    n = int(x.size)
    if n == 0:
        return {"n": 0, "median": None, "lo": None, "hi": None, "coverage": None}
    k_best = 1
    for k in range(1, n // 2 + 1):
        if 1.0 - 2.0 * float(binom.cdf(k - 1, n, 0.5)) >= level:
            k_best = k
        else:
            break
    coverage = max(0.0, 1.0 - 2.0 * float(binom.cdf(k_best - 1, n, 0.5)))
    return {"n": n, "median": float(np.median(x)), "lo": float(x[k_best - 1]),
            "hi": float(x[n - k_best]), "coverage": coverage}


def _group_key(pt: Point) -> tuple[str, str]:
    return pt.site, pt.set_label


def aggregate(points: list[Point], out: Path) -> dict[str, Any]:
    """Read every finished point's ``result.json`` and summarise each site x parameter set."""
    groups: dict[tuple[str, str], list[tuple[Point, dict[str, Any]]]] = {}
    order: list[tuple[str, str]] = []
    missing: dict[tuple[str, str], list[int]] = {}
    for pt in points:
        key = _group_key(pt)
        if key not in groups:
            groups[key] = []
            missing[key] = []
            order.append(key)
        res = read_result(out / pt.relpath)
        if res is None:
            missing[key].append(pt.seed)
        else:
            groups[key].append((pt, res))
    summary_groups = []
    for key in order:
        members = groups[key]
        first = next((p for p, _ in members), None) or next(p for p in points if _group_key(p) == key)
        summary_groups.append(_summarise(first, members, missing[key]))
    return {"out": str(out), "points": len(points),
            "completed": sum(len(g) for g in groups.values()),
            "interval": "order-statistic 95% confidence interval of the median over seeds "
                        "(the range, with its coverage, below 6 seeds)",
            "significance": SIGNIFICANCE, "groups": summary_groups}


def _summarise(pt: Point, members: list[tuple[Point, dict[str, Any]]],
               missing: list[int]) -> dict[str, Any]:
    results = [r for _, r in members]
    maps: dict[str, Any] = {}
    names: list[str] = []
    for r in results:
        for m in r["analysis"]["maps"]:
            if m not in names:
                names.append(m)
    for m in names:
        per_seed = [r["analysis"]["maps"][m] for r in results if m in r["analysis"]["maps"]]
        cell: dict[str, Any] = {"pairs": median_interval([s["pairs"] for s in per_seed])}
        for planner in PLANNERS:
            cell[planner] = {meas: [median_interval([s[planner][meas][i] for s in per_seed])
                                    for i in range(len(PERCENTILES))] for meas in MEASURES}
        cell["ks_p"] = {meas: median_interval([s["ks_p"][meas] for s in per_seed])
                        for meas in MEASURES}
        wins = [s["learned"]["cost"][1] < s["naive"]["cost"][1]
                and s["ks_p"]["cost"] is not None and s["ks_p"]["cost"] < SIGNIFICANCE
                for s in per_seed]
        cell["significant_seeds"] = int(sum(wins))
        cell["significant_fraction"] = (sum(wins) / len(wins)) if wins else None
        maps[m] = cell
    return {
        "site": pt.site, "set": dict(pt.overrides), "label": set_label(dict(pt.overrides)),
        "seeds": sorted(p.seed for p, _ in members), "missing_seeds": sorted(missing),
        "trials": pt.trials,
        "ended_early": median_interval([r["ended_early"] for r in results]),
        "maps": maps, "curves": _curves(results, names, pt.trials),
    }


def _curves(results: list[dict[str, Any]], maps: list[str], trials: int) -> dict[str, Any]:
    """Per map, per trial: the median (and interval) over seeds of the driven route's measured
    cost under that map (both maps are measured on every segment, whichever planned it)."""
    out: dict[str, Any] = {}
    for m in maps:
        rows = []
        for n in range(1, trials + 1):
            vals = []
            for r in results:
                curve = r.get("curve") or []
                if n <= len(curve) and m in curve[n - 1]["cost"]:
                    vals.append(float(curve[n - 1]["cost"][m]))
            rows.append(median_interval(vals))
        out[m] = {"trial": list(range(1, trials + 1)),
                  "median": [r["median"] for r in rows], "lo": [r["lo"] for r in rows],
                  "hi": [r["hi"] for r in rows], "n": [r["n"] for r in rows]}
    return out


# ---------------------------------------------------------------------- tables
def _fmt(s: dict[str, Any], p_value: bool = False) -> str:
    if s["median"] is None:
        return "-"
    spec = ".3g" if p_value else ".2f"
    return f"{s['median']:{spec}} [{s['lo']:{spec}}, {s['hi']:{spec}}]"


def markdown(summary: dict[str, Any]) -> str:
    """The paper's table layout, each cell ``median [lo, hi]`` over seeds."""
    lines = [f"# Sweep {summary['out']}", "",
             f"{summary['completed']} of {summary['points']} points finished. Each cell: the median "
             "over seeds [95% interval: the order-statistic confidence interval of the median; "
             "the range, with its coverage, below 6 seeds].", ""]
    for g in summary["groups"]:
        seeds = g["seeds"]
        cov = next((c["pairs"]["coverage"] for c in g["maps"].values()), None)
        cov_text = f", interval coverage {cov:.1%}" if cov is not None else ""
        lines += [f"## {g['site']}: {g['label']}", "",
                  f"{plural(len(seeds), 'seed')} ({', '.join(map(str, seeds)) or 'none'})"
                  f"{cov_text}, {plural(g['trials'], 'trial')} each"
                  + (f"; not finished: seeds {', '.join(map(str, g['missing_seeds']))}"
                     if g["missing_seeds"] else "") + ".", ""]
        if not seeds:
            continue
        lines += ["| Percentile | 25th | 50th | 75th | p < |", "|---|---|---|---|---|"]
        for meas in MEASURES:
            for m, c in g["maps"].items():
                title = m.replace("_", " ").title()
                lines.append(f"| {title} {meas.title()} | "
                             + " | ".join(_fmt(s) for s in c["learned"][meas]) + " | |")
                lines.append(f"| Naive-{title} {meas.title()} | "
                             + " | ".join(_fmt(s) for s in c["naive"][meas])
                             + f" | {_fmt(c['ks_p'][meas], p_value=True)} |")
        lines.append("")
        for m, c in g["maps"].items():
            lines.append(f"- {m}: learned routes cheaper than naive (median cost, KS p < "
                         f"{SIGNIFICANCE:g}) in {c['significant_seeds']} of "
                         f"{plural(len(seeds), 'seed')}")
        lines.append("")
    return "\n".join(lines)


def csv_text(summary: dict[str, Any]) -> str:
    """One row per (site, set, map, planner, measure, percentile) cell, plus the KS rows."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["site", "set", "map", "row", "percentile", "n", "median", "lo", "hi", "coverage"])
    for g in summary["groups"]:
        for m, c in g["maps"].items():
            for planner in PLANNERS:
                for meas in MEASURES:
                    for pct, s in zip(PERCENTILES, c[planner][meas], strict=True):
                        w.writerow([g["site"], g["label"], m, f"{planner}_{meas}", pct, s["n"],
                                    s["median"], s["lo"], s["hi"], s["coverage"]])
            for meas in MEASURES:
                s = c["ks_p"][meas]
                w.writerow([g["site"], g["label"], m, f"ks_p_{meas}", "", s["n"], s["median"],
                            s["lo"], s["hi"], s["coverage"]])
            w.writerow([g["site"], g["label"], m, "significant_fraction", "",
                        len(g["seeds"]), c["significant_fraction"], "", "", ""])
    return buf.getvalue()


def write_summary(points: list[Point], out: Path, figures: bool = True) -> tuple[Path, dict[str, Any]]:
    """``summary.json``, ``summary.md``, ``summary.csv`` and ``figures/`` under the sweep dir."""
    summary = aggregate(points, out)
    path = out / "summary.json"
    atomic_write_text(path, json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out / "summary.md", markdown(summary))
    atomic_write_text(out / "summary.csv", csv_text(summary))
    if figures and summary["completed"]:
        from fieldnav.sweep.figures import write_figures

        write_figures(summary, out / "figures")
    return path, summary
