"""`fieldnav sim ...`: look at a site's simulated world."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from fieldnav.app.commands.core import check_grid_options
from fieldnav.core.config import Section, load_yaml_mapping
from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_text
from fieldnav.core.grid import Grid
from fieldnav.core.site import load_site, require_sim_world, sim_path_for, sim_world_mapping

sim_app = typer.Typer(name="sim", help="The simulated world of a site.", no_args_is_help=True)


def grid_cells(grid: Grid) -> dict[tuple[int, int], tuple[float, float]]:
    """(row, col) -> local (x, y) metres of every active cell."""
    xy = grid.xy
    return {grid.cell(k): (float(xy[k, 0]), float(xy[k, 1]))
            for k in range(grid.n) if grid.active[k]}


def _load(path: Path, rows: int | None, cols: int | None, spacing: float | None,
          rotation: float) -> tuple[Any, dict[tuple[int, int], tuple[float, float]]]:
    """A site file (via fieldnav.core.site.load_site) or a bare `sim:` snippet, and its grid."""
    from fieldnav.sim.world import parse_world

    data = load_yaml_mapping(path)
    grid: Grid | None = None
    if "sim" in data or "grid" in data:
        site = load_site(path)
        require_sim_world(site)
        found = sim_world_mapping(site)
        assert found is not None  # require_sim_world said so otherwise
        world = parse_world(Section(found[0], found[1], "sim."))
        grid = site.grid
    elif "surfaces" in data:  # a bare sim snippet such as sites/<name>.sim.yaml
        world = parse_world(Section(data, str(path), "sim."))
    else:
        raise FieldnavError(f"{path}: has no sim section (add `sim:` with the simulated world)")
    if rows is not None or cols is not None or spacing is not None:
        if rows is None or cols is None or spacing is None:
            raise FieldnavError("--rows, --cols and --spacing go together")
        check_grid_options(rows, cols, spacing, rotation)
        grid = Grid.create(rows, cols, spacing, rotation)
    if grid is not None and grid.n > MAX_DRAWN_WAYPOINTS:
        raise FieldnavError(
            f"{'--rows x --cols' if rows is not None else f'{path}: its grid'} is "
            f"{grid.rows} x {grid.cols} = {grid.n:,} waypoints, more than sim show draws "
            f"({MAX_DRAWN_WAYPOINTS:,}); give --rows, --cols and --spacing to draw a part")
    return world, (grid_cells(grid) if grid is not None else {})


MAX_DRAWN_WAYPOINTS = 1024 * 1024  # each a marker and a label: 3000 x 3000 ran out of memory


@sim_app.command("show")
def show(
    site: Annotated[Path, typer.Argument(help="Site file (sites/NAME.yaml) or a sim snippet.")],
    out: Annotated[Path, typer.Option(
        "--out", "-o", help="PNG to write, or a directory for NAME-world.png.")] = Path("world.png"),
    rows: Annotated[int | None, typer.Option(help="Grid rows (overrides the site grid).")] = None,
    cols: Annotated[int | None, typer.Option(help="Grid columns.")] = None,
    spacing: Annotated[float | None, typer.Option(help="Grid spacing (m).")] = None,
    rotation: Annotated[float, typer.Option(help="Grid rotation (deg, anticlockwise).")] = 0.0,
) -> None:
    """Draw a site's simulated world with its waypoint grid.

    Example: fieldnav sim show sites/aldrich-park.yaml --out aldrich.png
    """
    from fieldnav.sim.render import render_world

    name = site.stem.replace(".sim", "")
    if out.is_dir() or not out.suffix:  # a directory (made if missing): never a stray DIR.png
        out = out / f"{name}-world.png"
    elif out.suffix.lower() != ".png":
        raise FieldnavError(f"--out {out}: must name a .png file or a directory")
    world, cells = _load(site, rows, cols, spacing, rotation)
    out.parent.mkdir(parents=True, exist_ok=True)
    render_world(world, cells, out, title=name, times_s=(0.0, 20.0))
    Console().print(f"wrote {out}", highlight=False, soft_wrap=True, markup=False)


@sim_app.command("init")
def init(
    site: Annotated[Path, typer.Argument(help="Site file (sites/NAME.yaml) to give a world.")],
    template: Annotated[str, typer.Option(
        help="flat (bare grass over the grid), aldrich-park or university-hills.")] = "flat",
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing NAME.sim.yaml.")] = False,
) -> None:
    """Write a simulated world beside a site file (NAME.sim.yaml), to run it with --sim.

    Example: fieldnav sim init sites/my-park.yaml --template flat
    """
    import yaml

    from fieldnav.sim.templates import world_text
    from fieldnav.sim.world import parse_world

    s = load_site(site)
    if s.sim is not None:
        raise FieldnavError(f"{site}: already has a simulated world (a sim: mapping in the file)")
    # the file sim: names (a site file copied without its world: write it there), else beside
    target = s.sim_file or sim_path_for(site)
    if target.exists() and not force:
        raise FieldnavError(f"{target}: already exists (use --force to overwrite)")
    if target.is_dir():
        raise FieldnavError(f"{target}: is a directory; sim: in {site} must name a file")
    text = world_text(template, s.grid, "--template")
    parse_world(Section(yaml.safe_load(text), str(target), "sim."))
    atomic_write_text(target, text)
    Console().print(f"wrote {target}: the {template} world; try `fieldnav explore {site} --sim "
                    "--trials 3`", highlight=False, soft_wrap=True, markup=False)


def register(app: typer.Typer) -> None:
    """Add the `sim` sub-app to the CLI."""
    app.add_typer(sim_app, name="sim")
