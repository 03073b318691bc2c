"""Core commands: site-init, plan, analyze, import-legacy."""

from __future__ import annotations

import json
import math
from contextlib import nullcontext
from pathlib import Path
from typing import Annotated, Any, Final

import numpy as np
import typer
from numpy.typing import NDArray
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_all, atomic_write_text
from fieldnav.core.grid import Grid
from fieldnav.core.site import Site, load_site, parse_site, render_site_yaml, sim_path_for
from fieldnav.core.text import and_list, plural
from fieldnav.core.weights import (
    Weights,
    check_matches_grid,
    load_weights,
    weights_bytes,
)

console = Console(soft_wrap=True)  # a line is never broken inside a path
err = Console(stderr=True, soft_wrap=True)  # a line is never broken inside a path


# ------------------------------------------------------------------------------- helpers
def parse_cell(text: str, option: str) -> tuple[int, int]:
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2 or not all(p.lstrip("-").isdigit() for p in parts):
        raise FieldnavError(f"{option} must be ROW,COL (two whole numbers), got {text!r}")
    return int(parts[0]), int(parts[1])


def parse_latlon(text: str) -> tuple[float, float]:
    parts = text.replace(" ", "").split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise FieldnavError(f"--datum must be LAT,LON in degrees, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180) or not all(map(math.isfinite, (lat, lon))):
        raise FieldnavError(f"--datum {text!r} is not a valid latitude,longitude")
    return lat, lon


def latest_checkpoint(directory: Path) -> Path:
    found = sorted(directory.glob("trial-*.weights.npz"))
    if not found:
        raise FieldnavError(f"{directory}: holds no trial-*.weights.npz checkpoint")
    return found[-1]


def _require_plan_memory(g: Grid, maps: int, source: Path) -> None:
    """Refuse up front a grid whose planning cannot fit in memory (issue 12)."""
    from fieldnav.core.budget import plan_bytes, require

    require(plan_bytes(g.n, maps), f"planning on its {g.rows} x {g.cols} grid", str(source))


def resolve_weights(path: Path) -> tuple[Weights, str, Site | None]:
    """A site file (uniform weights), a weights file, or a session directory (its last checkpoint)."""
    if path.is_dir():
        path = latest_checkpoint(path)
    if path.suffix in (".yaml", ".yml"):
        site = load_site(path)
        p = site.params
        _require_plan_memory(site.grid, len(p.costs.maps), path)
        w = Weights.uniform(site.grid, p.costs.maps, p.learning.initial_weight, site.name)
        return w, f"{site.name} (uniform weights)", site
    if path.suffix == ".npz":
        w = load_weights(path)
        return w, weights_label(w, path), None
    what = "a site file (.yaml), a weights file (.npz) or a session directory"
    if not path.exists():
        raise FieldnavError(f"{path}: no such file or directory (give {what})")
    raise FieldnavError(f"{path}: expected {what}")


def _recorded_min_separation(weights: Weights, site: Site | None) -> tuple[int, str]:
    """What the site file says, else what the checkpoint's parameters recorded, else SPEC's 4;
    and where it came from, for a sentence that names it."""
    if site is not None:
        return site.params.analysis.min_separation, f"{site.source}'s analysis.min_separation"
    recorded = weights.provenance.get("parameters")
    value = recorded.get("analysis.min_separation") if isinstance(recorded, dict) else None
    if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
        return value, "the analysis.min_separation the checkpoint records"
    return 4, "the default"


def require_dir_target(out: Path, option: str = "--out") -> None:
    """An output directory that exists as a file is the user's slip: say so before any work."""
    if out.exists() and not out.is_dir():
        raise FieldnavError(f"{option} {out}: is a file; it must name a directory (it is created "
                            "if missing)")


def weights_label(w: Weights, path: Path) -> str:
    """What a weights file is, for titles: its site, its trial, and what a retrain changed."""
    prov = w.provenance
    trial = prov.get("trial")
    label = f"{w.site or path.stem}"
    if prov.get("source") == "retrain":
        changed = prov.get("overrides") or {}
        label += " retrained" + (" with " + ", ".join(f"{k}={_plain_text(v)}"
                                                      for k, v in changed.items())
                                 if changed else " with its own parameters")
    return label + (f" after trial {trial}" if trial is not None else "")


def _plain_text(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(map(str, v)) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def analysis_record(weights: Weights, source: Path, label: str, results: dict[str, Any],
                    summary: dict[str, Any], site_parameters: Any = None) -> dict[str, Any]:
    """analysis.json: the tables plus what they were computed from, so the file stands alone."""
    prov = weights.provenance
    checkpoint = latest_checkpoint(source) if source.is_dir() else source
    maps = {m: {**s, "ks_statistic": {k: results[m].ks_statistic(k) for k in ("cost", "length")}}
            for m, s in summary["maps"].items()}
    return {
        "label": label, "site": weights.site, "source": str(source),
        "weights": str(checkpoint) if checkpoint.suffix == ".npz" else None,
        "session": prov.get("session"), "trial": prov.get("trial"),
        "retrained": prov.get("overrides") if prov.get("source") == "retrain" else None,
        "parameters": prov.get("parameters", site_parameters),
        "min_separation": summary["min_separation"], "maps": maps,
    }


def print_json(obj: Any) -> None:
    """Exactly one JSON object on stdout, nothing else."""
    typer.echo(json.dumps(obj, allow_nan=True))


# ------------------------------------------------------------------------------ commands
def site_init(
    name: Annotated[str, typer.Argument(help="Site name: lower-case letters, digits, - or _.")],
    datum: Annotated[str, typer.Option(help="LAT,LON of cell (0, 0) in degrees.")],
    rows: Annotated[int, typer.Option(help="Grid rows (south to north).")],
    cols: Annotated[int, typer.Option(help="Grid columns (west to east).")],
    spacing: Annotated[float, typer.Option(help="Metres between neighbouring waypoints.")],
    rotation: Annotated[float, typer.Option(help="Grid rotation, degrees CCW from east.")] = 0.0,
    exclude: Annotated[list[str] | None, typer.Option(
        metavar="R,C", help="A cell to leave out (repeatable).")] = None,
    obstacle_avoidance: Annotated[bool, typer.Option(help="Turn away from LiDAR obstacles.")] = True,
    heading_offset: Annotated[float, typer.Option(help="Degrees added to IMU yaw (compass).")] = 0.0,
    out: Annotated[Path | None, typer.Option(help="Output file (default sites/NAME.yaml).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
    sim_template: Annotated[str | None, typer.Option(
        metavar="TEMPLATE", show_default=False,
        help="Also write a simulated world beside it (NAME.sim.yaml): flat, aldrich-park or "
             "university-hills.")] = None,
) -> None:
    """Write a validated, commented site file (and, with --sim-template, its simulated world).

    Example: fieldnav site-init my-park --datum 33.6459,-117.8427 --rows 7 --cols 7 --spacing 4.7
    --sim-template flat
    """
    from fieldnav.sim.templates import TEMPLATES, template_names, world_text

    lat, lon = parse_latlon(datum)
    cells = [parse_cell(e, "--exclude") for e in exclude or []]
    check_grid_options(rows, cols, spacing, rotation)
    if sim_template is not None and sim_template not in TEMPLATES:
        raise FieldnavError(f"--sim-template must be one of {template_names()}, got {sim_template!r}")
    target = out or Path("sites") / f"{name}.yaml"
    if target.exists() and target.is_dir():
        raise FieldnavError(f"--out {target}: is a directory; name the site file (NAME.yaml)")
    if target.exists() and not force:
        raise FieldnavError(f"{target}: already exists (use --force to overwrite)")
    sim_target = sim_path_for(target) if sim_template is not None else None
    if sim_target is not None and sim_target.exists() and not force:
        raise FieldnavError(f"{sim_target}: already exists (use --force to overwrite)")
    text = render_site_yaml(name, lat, lon, rows, cols, spacing, rotation, cells,
                            obstacle_avoidance=obstacle_avoidance,
                            heading_offset_deg=heading_offset,
                            sim_file=sim_target.name if sim_target is not None else None)
    import yaml

    try:  # validate first; what is wrong is an option, the file does not exist yet
        site = parse_site(yaml.safe_load(text) | {"sim": None}, str(target))
    except FieldnavError as exc:
        raise FieldnavError(_as_option_error(str(exc), str(target))) from None
    world = world_text(sim_template, site.grid) if sim_template is not None else None
    outputs = [(target, text.encode("utf-8"))]
    if world is not None and sim_target is not None:
        _check_world(world, sim_target)
        outputs.insert(0, (sim_target, world.encode("utf-8")))
    atomic_write_all(outputs)  # both or neither: a world without its site refuses the retry
    active = int(site.grid.active.sum())
    console.print(f"wrote [bold]{escape(str(target))}[/]: {rows} x {cols} grid, {spacing:g} m spacing, "
                  f"{active} active cells, {site.grid.n_edges} edges", soft_wrap=True)
    if sim_target is not None:
        console.print(f"wrote [bold]{escape(str(sim_target))}[/]: the {sim_template} world; try "
                      f"`fieldnav explore {escape(str(target))} --sim --trials 3`", soft_wrap=True)


def check_grid_options(rows: int, cols: int, spacing: float, rotation: float) -> None:
    """A grid given by options (site-init, sim show), in the options' words."""
    if not (1 <= rows <= 4096 and 1 <= cols <= 4096):
        raise FieldnavError(f"--rows and --cols must be between 1 and 4096, got {rows} x {cols}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise FieldnavError(f"--spacing must be a positive number of metres, got {spacing}")
    if not (math.isfinite(rotation) and -360 <= rotation <= 360):
        raise FieldnavError(f"--rotation must be a number of degrees in [-360, 360], "
                            f"got {rotation:g}")


# the fields parse_site checks that the options were not checked for already (the datum and
# the grid's size and rotation were, and the spacing's sign: parse_latlon, check_grid_options)
_OPTION_OF_FIELD = {"grid.exclude": "--exclude", "grid.spacing_m": "--spacing", "grid.rows": "--rows",
                    "grid.cols": "--cols",
                    "heading_offset_deg": "--heading-offset", "name": "NAME"}


def _as_option_error(message: str, target: str) -> str:
    """A site-init problem in the words of its options: `--exclude names cell (9, 9) outside
    the 3 x 5 grid`, not the fields of a file that was never written."""
    body = message.removeprefix(f"{target}: ")
    for name, option in _OPTION_OF_FIELD.items():
        if body.startswith((f"{name} ", f"{name}.")):
            rest = body[len(name):]
            for other, other_option in _OPTION_OF_FIELD.items():  # a second field it names
                rest = rest.replace(f" {other} ", f" {other_option} ")
            return option + rest
    return f"the options give no valid site: {body}"


def _check_world(text: str, source: Path) -> None:
    """A template is valid YAML the simulator accepts (checked before anything is written)."""
    import yaml

    from fieldnav.core.config import Section
    from fieldnav.sim.runtime import check_raster_size
    from fieldnav.sim.world import parse_world

    check_raster_size(parse_world(Section(yaml.safe_load(text), str(source), "sim.")), str(source))


def plan_cmd(
    source: Annotated[Path, typer.Argument(help="Site file (uniform weights), weights file or session.")],
    from_: Annotated[str, typer.Option("--from", help="Start cell R,C.")],
    to: Annotated[str, typer.Option("--to", help="Goal cell R,C.")],
    cost: Annotated[str | None, typer.Option(help="Cost map to plan on (default: the first).")] = None,
    engine: Annotated[str, typer.Option(help="event (default) or stepped (the oracle).")] = "event",
    raster: Annotated[Path | None, typer.Option(
        help="Write the wave's spike raster: .csv (step, node, row, col, eligibility at goal "
             "time) or .png (a raster plot).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Plan a route with the spiking wavefront.

    Example: fieldnav plan sites/aldrich-park.yaml --from 0,0 --to 6,6 --json
    """
    from fieldnav.core.planner import plan

    if engine not in ("event", "stepped"):
        raise FieldnavError(f"--engine must be event or stepped, got {engine!r}")
    weights, label, _site = resolve_weights(source)
    _require_plan_memory(weights.grid, len(weights.maps), source)
    name = cost or weights.maps[0]
    w = weights.of(name)
    g = weights.grid
    start = g.require_active(*parse_cell(from_, "--from"), what="start cell")
    goal = g.require_active(*parse_cell(to, "--to"), what="goal cell")
    if raster is not None and raster.suffix not in (".csv", ".png"):
        raise FieldnavError(f"--raster must name a .csv or .png file, got {raster}")
    if raster is not None and not raster.parent.is_dir():  # a typo must not make directories
        raise FieldnavError(f"--raster {raster}: its directory {raster.parent} "
                            + ("is a file" if raster.parent.exists() else "does not exist"))
    p = plan(g, w, start, goal, engine=engine)
    path = [list(g.cell(n)) for n in p.path]
    if raster is not None:
        tau = _site.params.learning.tau if _site is not None else 25.0
        write_raster(g, p, tau, raster, f"{label}, {name} map")
    if as_json:
        print_json({"path": path, "goal_time": p.goal_time, "cost": p.cost, "length": p.length}
                   | ({"raster": str(raster)} if raster is not None else {}))
        return
    console.print(f"[bold]{escape(label)}[/], {escape(name)} map: {g.cell(start)} -> {g.cell(goal)}")
    console.print("path: " + " -> ".join(f"({r},{c})" for r, c in path))
    console.print(f"goal time {plural(p.goal_time, 'step')}, cost {p.cost:.4f}, "
                  f"length {plural(p.length, 'waypoint')}")
    console.print(render_path(g, p.path))
    if raster is not None:
        console.print(f"spike raster written to [bold]{escape(str(raster))}[/]")


def write_raster(g: Grid, p: Any, tau: float, out: Path, title: str) -> None:
    """The spike raster of the planning wave: when each neuron fired (the oracle's view)."""
    import numpy as np

    times = p.wave.times
    fired = np.nonzero(times >= 0)[0]
    fired = fired[np.argsort(times[fired], kind="stable")]
    elig = p.wave.eligibility(tau)
    if out.suffix == ".csv":
        lines = ["step,node,row,col,eligibility"]
        lines += [f"{int(times[n])},{int(n)},{g.cell(int(n))[0]},{g.cell(int(n))[1]},{elig[n]:.17g}"
                  for n in fired]
        atomic_write_text(out, "\n".join(lines) + "\n")
        return
    from fieldnav.app import figures  # selects the Agg backend before pyplot loads

    plt = figures.pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    on_path = np.isin(fired, p.path)
    ax.scatter(times[fired][~on_path], fired[~on_path], s=9, c="0.55", marker="|", label="spike")
    ax.scatter(times[fired][on_path], fired[on_path], s=40, c="tab:red", marker="|",
               label="on the traced path")
    ax.set_xlabel("time step")
    ax.set_ylabel("neuron (row * cols + col)")
    ax.set_title(f"spike raster: {title}, goal at step {p.goal_time}")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    figures.save_figure(fig, out)


def render_path(g: Grid, path: list[int]) -> str:
    """A small text picture of the grid (north up) with the path drawn on it."""
    if g.rows > 40 or g.cols > 40:
        return ""
    on = {n: k for k, n in enumerate(path)}
    lines = []
    for r in reversed(range(g.rows)):
        row = []
        for c in range(g.cols):
            n = g.index(r, c)
            if n == path[0]:
                row.append("[green]S[/]")
            elif n == path[-1]:
                row.append("[yellow]G[/]")
            elif n in on:
                row.append("[cyan]o[/]")
            elif not g.active[n]:
                row.append("[dim]x[/]")
            else:
                row.append("[dim].[/]")
        lines.append(f"{r:>3} " + " ".join(row))
    lines.append("    " + " ".join(str(c % 10) for c in range(g.cols)))
    return "\n".join(lines)


def default_maps(weights: Weights) -> list[str]:
    """Maps that learned something (any weight away from uniform); all maps if none did."""
    learned = [m for m in weights.maps if np.ptp(weights.of(m)) > 0]
    return learned or list(weights.maps)


def analyze_cmd(
    source: Annotated[Path, typer.Argument(help="Weights file, session directory or site file.")],
    cost: Annotated[
        list[str] | None, typer.Option(help="Cost map to analyse (repeatable; default: every learned map).")
    ] = None,
    min_separation: Annotated[int | None, typer.Option(
        help="Minimum Chebyshev distance of a pair. \\[default: the site's or session's "
             "analysis.min_separation, else 4]")] = None,
    as_json: Annotated[bool, typer.Option(
        "--json", help="Print one JSON object: what --out writes to analysis.json.")] = False,
    out: Annotated[Path | None, typer.Option(help="Directory for PNG figures and analysis.json.")] = None,
) -> None:
    """Naive-versus-learned analysis over every pair of cells (the paper's Tables I and II).

    Example: fieldnav analyze runs/aldrich-park/SESSION --out figures/
    """
    from fieldnav.core.analysis import analyze

    if min_separation is not None and not 1 <= min_separation <= 10_000:  # as the site file's
        raise FieldnavError(f"--min-separation must be a whole number of cells in [1, 10000], "
                            f"got {min_separation}")
    if out is not None:
        require_dir_target(out)
    weights, label, site = resolve_weights(source)
    whose = "--min-separation"
    if min_separation is None:
        min_separation, whose = _recorded_min_separation(weights, site)
    maps = cost or default_maps(weights)
    for m in maps:
        weights.map_index(m)
    if twice := sorted({m for m in maps if maps.count(m) > 1}):  # as costs.maps in a site file
        raise FieldnavError(f"--cost {twice[0]} is given twice: each map is analysed once")
    from fieldnav.core.budget import analysis_bytes, require

    g = weights.grid
    require(analysis_bytes(g, min_separation, len(maps)),
            f"analysing every pair of its {g.rows} x {g.cols} grid", str(source))
    with console.status("planning every pair ...", spinner="dots") if not as_json else nullcontext():
        results = analyze(weights, maps, min_separation)
    empty = [m for m, r in results.items() if r.pairs == 0]
    if empty:
        raise FieldnavError(
            f"no pair of cells is {min_separation} or more apart on this grid ({whose}); "
            "give a lower --min-separation")
    summary = {"min_separation": min_separation,
               "maps": {m: r.summary() for m, r in results.items()}}
    record = analysis_record(weights, source, label, results, summary,
                             site.params.flat() if site is not None else None)
    if out is not None:
        from fieldnav.core.visits import entered_cells

        file = latest_checkpoint(source) if source.is_dir() else source
        entered = entered_cells(weights, file if file.suffix == ".npz" else None)
        write_analysis_outputs(weights, label, results, record, out, entered)
    if as_json:
        print_json(record)  # the same object as analysis.json, so a script needs no --out
        return
    console.print(analysis_table(label, summary))
    if len(maps) > 1 and weights.grid.n <= 400:
        from fieldnav.core.analysis import routes_differ

        differ, total = routes_differ(weights, maps, min_separation)
        console.print(f"learned routes differ between the {escape(and_list(maps))} maps for "
                      f"{differ} of {total} pairs")
    if out is not None:
        console.print(f"figures and analysis.json written to [bold]{escape(str(out))}[/]")


def analysis_table(label: str, summary: dict[str, Any]) -> Table:
    """The layout of the paper's Tables I and II."""
    first = next(iter(summary["maps"].values()))
    t = Table(title=f"{escape(label)}: learned vs naive planner "
              f"({first['pairs']} pairs, Chebyshev >= {summary['min_separation']})")
    t.add_column("Percentile")
    for col in ("25th", "50th", "75th", "p <"):
        t.add_column(col, justify="right")
    for measure in ("cost", "length"):
        for m, s in summary["maps"].items():
            title = escape(m.replace("_", " ").title())
            p = s["ks_p"][measure]
            p_text = "< 1e-300" if p == 0.0 else f"{p:.4g}"
            if s["ks_method"][measure] == "asymp":
                p_text += "*"
            t.add_row(f"{title} {measure.title()}", *(f"{v:.4f}" for v in s["learned"][measure]), "")
            t.add_row(f"Naive-{title} {measure.title()}",
                      *(f"{v:.4f}" for v in s["naive"][measure]), p_text,
                      end_section=True)
    methods = {s["ks_method"][m] for s in summary["maps"].values() for m in ("cost", "length")}
    if "asymp" in methods:
        t.caption = ASYMPTOTIC_NOTE + ("; the others exact" if "exact" in methods else "")
    return t


ASYMPTOTIC_NOTE: Final = ("* asymptotic p (Smirnov's limit distribution: over 10,000 pairs, or "
                          "where scipy's exact computation failed)")


def write_analysis_outputs(
    weights: Weights, label: str, results: dict[str, Any], summary: dict[str, Any], out: Path,
    entered: NDArray[np.bool_] | None = None,
) -> None:
    """``entered``: per cell, whether the robot ever entered it (None: not recorded)."""
    from fieldnav.app import figures

    maps = list(results)
    files = [  # in memory first: nothing in --out changes until every file is ready
        (out / "weights.png", figures.png_bytes(figures.weight_map_figure(
            weights, maps, f"{label}: weight maps", entered))),
        (out / "distributions.png", figures.png_bytes(figures.distributions_figure(
            results, f"{label}: learned vs naive"))),
        (out / "example-paths.png", figures.png_bytes(figures.example_paths_figure(
            weights, results, f"{label}: example routes", entered=entered))),
        (out / "analysis.json", (json.dumps(summary, indent=2) + "\n").encode()),
    ]
    marker = out / "INCOMPLETE"

    def replacing() -> None:
        # a kill while the files are renamed into place (after all are on disk) leaves this
        # marker, and no analysis.json, beside a mix of old and new figures
        atomic_write_text(marker, "fieldnav analyze was stopped while it replaced the files "
                                  "of this directory: its figures may come from two different "
                                  "runs; run it again\n")
        (out / "analysis.json").unlink(missing_ok=True)

    atomic_write_all(files, before_rename=replacing)
    marker.unlink()


def import_legacy(
    file: Annotated[Path, typer.Argument(help="A wp_N.pkl checkpoint of the original field code.")],
    out: Annotated[Path, typer.Option(help="Directory for the site file and the weights file.")],
    name: Annotated[str, typer.Option(help="Name of the imported site.")] = "aldrich-park-legacy",
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing files.")] = False,
) -> None:
    """Import a legacy checkpoint (never executes code from the pickle).

    Example: fieldnav import-legacy wp_350.pkl --out imported/
    """
    from fieldnav.core.legacy import LEGACY_MAPS, load_legacy
    from fieldnav.core.site import NAME_RE

    if not NAME_RE.match(name):  # the option's fault, not the file it would name
        raise FieldnavError(f"--name must be lower-case letters, digits, '-' or '_', got "
                            f"{name!r}")
    require_dir_target(out)
    site_path, weights_path = targets = (out / f"{name}.yaml", out / f"{file.stem}.weights.npz")
    for target in targets:  # before either is written, not between; before advising --force
        if target.exists() and not target.is_file():
            raise FieldnavError(f"{target}: is a directory or device, not a file an import can "
                                f"replace")
    for target in targets:
        if target.exists() and not force:  # as site-init: an import never replaces silently
            raise FieldnavError(f"{target}: already exists (use --force to overwrite)")
    ckpt = load_legacy(file)
    g = ckpt.grid
    w = ckpt.weights
    w.site = name
    # the original code's per-cell visit counts: the figures tell cells never entered by them
    w.provenance["visits"] = [ckpt.visitation.get(g.cell(i), 0) for i in range(g.n)]
    surveyed = [(r, c, float(g.surveyed[g.index(r, c), 0]), float(g.surveyed[g.index(r, c), 1]))
                for r in range(g.rows) for c in range(g.cols)
                if g.surveyed is not None and g.active[g.index(r, c)]]
    exclude = [g.cell(int(n)) for n in np.nonzero(~g.active)[0]]
    text = render_site_yaml(
        name, g.datum[0], g.datum[1], g.rows, g.cols, g.spacing_m,
        g.rotation_deg, exclude, surveyed, maps=tuple(LEGACY_MAPS[: len(w.maps)]),
        header=f"Imported from {file.name} (original lab's field code); cell positions surveyed.",
    )
    import yaml

    site = parse_site(yaml.safe_load(text), str(site_path))
    check_matches_grid(w, site.grid, str(file), str(site_path))
    # one output: a disk that fills on the weights leaves no site file to refuse the retry
    atomic_write_all([(site_path, text.encode("utf-8")), (weights_path, weights_bytes(w))])
    trip = f" (trip {ckpt.trip})" if ckpt.trip is not None else ""
    console.print(f"imported {file}{trip}: {g.rows} x {g.cols} grid, "
                  f"{int(g.active.sum())} active cells, {g.n_edges} edges, "
                  f"{plural(len(w.maps), 'cost map')} ({', '.join(w.maps)})", markup=False)
    if ckpt.edges_missing or ckpt.edges_extra:
        console.print(f"[yellow]note:[/] {ckpt.edges_missing} grid edges missing from the file "
                      f"(kept at 1.0), {ckpt.edges_extra} file edges ignored")
    console.print(f"wrote [bold]{escape(str(site_path))}[/] and [bold]{escape(str(weights_path))}[/]")


def register(app: typer.Typer) -> None:
    app.command("site-init")(site_init)
    app.command("plan")(plan_cmd)
    app.command("analyze")(analyze_cmd)
    app.command("import-legacy")(import_legacy)
