"""A field site: datum, waypoint grid, parameters, devices and (optionally) its simulated world.

Sites are YAML files (``sites/<name>.yaml``).  Loading validates every field and names the file
and field of the first problem; nothing downstream needs to re-check them.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fieldnav.core.config import Section, dump_yaml, load_yaml_mapping, quote
from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import MAX_EDGE_M, Grid
from fieldnav.core.params import Parameters, parse_parameters

NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


@dataclass(frozen=True, eq=False)
class Site:
    name: str
    grid: Grid
    params: Parameters
    heading_offset_deg: float = 0.0
    devices: dict[str, Any] = field(default_factory=dict)  # validated by the device layer
    sim: dict[str, Any] | None = None  # an inline simulated world, validated by fieldnav.sim
    path: Path | None = None
    sim_file: Path | None = None  # the world's own file when `sim:` names one (read on demand)

    @property
    def source(self) -> str:
        return str(self.path) if self.path else self.name


def _cell_pair(sec: Section, key: str, value: Any) -> tuple[int, int]:
    if (
        not isinstance(value, list | tuple)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise sec.fail(key, f"entries must be [row, col] pairs of whole numbers, got {quote(value)}")
    return int(value[0]), int(value[1])


def parse_grid(root: Section) -> Grid:
    datum_sec = root.section("datum", required=True)
    lat = datum_sec.number("lat", minimum=-90, maximum=90)
    lon = datum_sec.number("lon", minimum=-180, maximum=180)
    datum_sec.reject_unknown()
    g = root.section("grid", required=True)
    rows = g.integer("rows", minimum=1, maximum=4096)
    cols = g.integer("cols", minimum=1, maximum=4096)
    spacing = g.number("spacing_m", minimum=0.0, exclusive_minimum=True)
    rotation = g.number("rotation_deg", 0.0, minimum=-360, maximum=360)
    exclude = [_cell_pair(g, "exclude", v) for v in g.sequence("exclude", [])]
    for r, c in exclude:
        if not (0 <= r < rows and 0 <= c < cols):
            raise g.fail("exclude", f"names cell ({r}, {c}) outside the {rows} x {cols} grid")
    surveyed: dict[tuple[int, int], tuple[float, float]] = {}
    for entry in g.sequence("surveyed", []):
        if (
            not isinstance(entry, list)
            or len(entry) != 4
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in entry)
        ):
            raise g.fail("surveyed", f"entries must be [row, col, lat, lon], got {quote(entry)}")
        r, c = int(entry[0]), int(entry[1])
        if r != entry[0] or c != entry[1]:
            raise g.fail("surveyed", f"entries must be [row, col, lat, lon] with whole row and "
                                     f"col, got {quote(entry)}")
        if not (0 <= r < rows and 0 <= c < cols):
            raise g.fail("surveyed", f"names cell ({r}, {c}) outside the {rows} x {cols} grid")
        la, lo = float(entry[2]), float(entry[3])
        if not (-90.0 <= la <= 90.0 and -180.0 <= lo <= 180.0):  # NaN fails both
            raise g.fail("surveyed", f"cell ({r}, {c}) is surveyed at latitude {la:g}, "
                                     f"longitude {lo:g}: not a place on Earth")
        if (r, c) in surveyed:
            raise g.fail("surveyed", f"names cell ({r}, {c}) twice (only one survey can hold)")
        surveyed[(r, c)] = (la, lo)
    g.reject_unknown()
    # refused here, not by the first plan; from the spacing, as building a 4096 x 4096 grid's
    # edges to measure them would need gigabytes (surveyed cells are checked when planned)
    longest = spacing * (math.sqrt(2.0) if rows > 1 and cols > 1 else 1.0)
    if longest >= MAX_EDGE_M:
        raise g.fail("spacing_m", f"{spacing:g} puts neighbouring waypoints up to "
                                  f"{longest / 1000:,.0f} km apart; the planner takes edges "
                                  f"shorter than {MAX_EDGE_M / 1000:,.0f} km")
    grid = Grid.create(rows, cols, spacing, rotation, (lat, lon), exclude, surveyed or None)
    if int(grid.active.sum()) < 2:
        if not exclude:
            raise g.fail("rows", f"{rows} and {g.name('cols')} {cols} make a single waypoint; "
                                 "a site needs at least two")
        raise g.fail("exclude", "leaves fewer than two active cells")
    from scipy import ndimage  # here: most commands never load a site

    parts, count = ndimage.label(grid.active.reshape(rows, cols), structure=np.ones((3, 3)))
    if count > 1:  # the planner's edges join active cells at Chebyshev distance 1, as here
        firsts = [np.argmax(parts.ravel() == k) for k in (1, 2)]
        a, b = (grid.cell(int(i)) for i in firsts)
        raise g.fail("exclude", f"splits the grid into {count} parts that no waypoint joins "
                                f"(e.g. {a} and {b}): the robot could never drive between them")
    return grid


def parse_site(data: dict[str, Any], source: str, path: Path | None = None) -> Site:
    root = Section(data, source)
    name = root.string("name")
    if not NAME_RE.match(name):
        raise root.fail("name", f"must be lower-case letters, digits, '-' or '_', got {quote(name)}")
    grid = parse_grid(root)
    params = parse_parameters(root)
    heading_offset = root.number("heading_offset_deg", 0.0, minimum=-360, maximum=360)
    devices = root.section("devices")
    sim_raw = root.raw("sim", None)
    sim_file: Path | None = None
    if isinstance(sim_raw, str) and sim_raw.strip():
        # The world lives in its own file, relative to the site file. It is read only by what
        # simulates: a site file copied to the robot without it still drives the robot.
        sim_file = Path(sim_raw)
        if not sim_file.is_absolute() and path is not None:
            sim_file = path.parent / sim_file
        sim_raw = None
    elif sim_raw is not None and not isinstance(sim_raw, dict):
        raise root.fail("sim", "must be a mapping describing the simulated world, or a file name")
    root.reject_unknown()
    return Site(name, grid, params, heading_offset, dict(devices.data), sim_raw, path, sim_file)


def sim_path_for(site_file: Path) -> Path:
    """Where a site's own world lives: ``NAME.sim.yaml`` beside ``NAME.yaml``."""
    return site_file.with_name(f"{site_file.stem}.sim.yaml")


def sim_world_file(site: Site) -> Path | None:
    """The file the simulated world is read from: the one `sim:` names (one sentence if it is
    not there), else ``NAME.sim.yaml`` beside the site file if there is one; None for an inline
    world or none."""
    if site.sim is not None:
        return None
    if site.sim_file is not None:
        if not site.sim_file.is_file():
            what = ("is a directory" if site.sim_file.is_dir() else "is not a regular file"
                    if site.sim_file.exists() else "does not exist")
            raise FieldnavError(
                f"{site.source}: sim names {site.sim_file}, which {what}; give the simulated "
                "world's file (relative to the site file) or a mapping, or write one there with "
                f"`fieldnav sim init {site.source}`")
        return site.sim_file
    side = sim_path_for(site.path) if site.path is not None else None
    return side if side is not None and side.exists() else None


def sim_world_mapping(site: Site) -> tuple[dict[str, Any], str] | None:
    """The site's simulated world as a mapping, with the file it is in: the inline `sim:`, the
    file `sim:` names, else ``<name>.sim.yaml`` beside the site file; None if it has none."""
    if site.sim is not None:
        return site.sim, site.source
    world_file = sim_world_file(site)
    return None if world_file is None else (load_yaml_mapping(world_file), str(world_file))


def load_site(path: Path) -> Site:
    """Load and validate a site file; every problem is one sentence naming file and field."""
    return parse_site(load_yaml_mapping(path), str(path), path)


def _flow(values: list[Any]) -> str:
    return "[" + ", ".join(_flow(v) if isinstance(v, list) else str(v) for v in values) + "]"


def _align_comments(lines: list[str], column: int = 34) -> list[str]:
    """Line up trailing comments so the file reads like a hand-written one."""
    out = []
    for line in lines:
        body, sep, comment = line.partition(" # ")
        if sep and body.strip() and not body.lstrip().startswith("#"):
            out.append(f"{body.rstrip():<{column - 1}} # {comment.strip()}")  # never glued on
        else:
            out.append(line)
    return out


def exact_float(x: float) -> str:
    """A float as YAML that reads back as the same double: the shortest form (``5`` stays
    ``5``), else ``repr`` with the mantissa dot and exponent sign YAML 1.1 needs to see a float.

    Coordinates must survive a site file bit for bit (SPEC 3): nine decimals of a degree move a
    cell by up to 0.1 mm, enough to change which route wins a tie.
    """
    x = float(x)
    short = f"{x:g}"
    if float(short) == x and "e" not in short:
        return short
    text = repr(x)
    if "e" in text:
        mantissa, exponent = text.split("e")
        if "." not in mantissa:
            mantissa += ".0"
        if exponent[0] not in "+-":
            exponent = "+" + exponent
        text = f"{mantissa}e{exponent}"
    return text


def render_site_yaml(
    name: str,
    lat: float,
    lon: float,
    rows: int,
    cols: int,
    spacing_m: float,
    rotation_deg: float = 0.0,
    exclude: list[tuple[int, int]] | None = None,
    surveyed: list[tuple[int, int, float, float]] | None = None,
    obstacle_avoidance: bool = True,
    heading_offset_deg: float = 0.0,
    maps: tuple[str, ...] = ("current", "obstacle"),
    header: str = "",
    sim_file: str | None = None,
) -> str:
    """A commented site file with every parameter at its SPEC default, ready to edit."""
    p = Parameters()
    ex = _flow([[r, c] for r, c in (exclude or [])])
    lines = [
        f"# fieldnav site file: {name}",
        *(f"# {h}" for h in header.splitlines() if h),
        "# Cells are (row, col); row 0 is the southern edge, col 0 the western edge before rotation.",
        "# Every parameter below is at its SPEC default unless noted; see README for their meaning.",
        dump_yaml({"name": name}).rstrip("\n"),  # quoted if it would read back as a number
        "",
        "# Latitude/longitude (WGS-84, degrees) of cell (0, 0).",
        "datum:",
        f"  lat: {exact_float(lat)}",
        f"  lon: {exact_float(lon)}",
        "",
        "# Added to the IMU's yaw to get a compass heading (magnetic declination + mounting).",
        f"heading_offset_deg: {heading_offset_deg:g}",
        "",
        "grid:",
        f"  rows: {rows}",
        f"  cols: {cols}",
        f"  spacing_m: {exact_float(spacing_m)}          # distance between neighbouring waypoints",
        f"  rotation_deg: {exact_float(rotation_deg)}       # counter-clockwise from east, about cell (0, 0)",
        f"  exclude: {ex}           # [row, col] cells that cannot be visited (buildings, ponds)",
    ]
    if surveyed:
        lines.append("  # Surveyed positions win over the computed ones: [row, col, lat, lon].")
        lines.append("  surveyed:")
        lines += [f"    - [{r}, {c}, {exact_float(la)}, {exact_float(lo)}]" for r, c, la, lo in surveyed]
    lines += [
        "",
        "costs:",
        f"  maps: {_flow(list(maps))}   # cost maps learned; one is chosen at random per trial",
        "  current:",
        f"    scale: {p.costs.current.scale:g}            # eq. 7: (mean(min(I_left, I_right)) * scale)^2",
        "  obstacle:                # eq. 8: 4 * (time with an obstacle / segment time) + 1",
        f"    fov_deg: {p.costs.obstacle.fov_deg:g}         # front field of view, centred ahead",
        f"    min_consecutive: {p.costs.obstacle.min_consecutive}   # beams in a row that make an obstacle",
        f"    min_range: {p.costs.obstacle.min_range:g}",
        f"    max_range: {p.costs.obstacle.max_range:g}         # metres",
        "",
        "learning:",
        f"  rate: {p.learning.rate:g}               # delta of the E-Prop rule (eq. 5)",
        f"  tau: {p.learning.tau:g}                # eligibility time constant in steps (eq. 6)",
        f"  eligibility: {p.learning.eligibility}      # target (e of the entered cell, eq. 5) or source",
        f"  initial_weight: {p.learning.initial_weight:g}",
        "",
        "exploration:               # Lévy-flight destinations (Mantegna)",
        f"  beta: {p.exploration.beta:g}",
        f"  step_scale: {p.exploration.step_scale:g}          # cells",
        f"  max_draws: {p.exploration.max_draws}",
        "",
        "navigation:",
        f"  obstacle_avoidance: {'true' if obstacle_avoidance else 'false'}",
        f"  speed: {p.navigation.speed:g}              # m/s",
        f"  turn_rate: {p.navigation.turn_rate:g}         # rad/s, rotating in place",
        f"  steer_rate: {p.navigation.steer_rate:g}        # rad/s while driving",
        f"  arrival_radius: {p.navigation.arrival_radius:g}      # m",
        f"  waypoint_timeout: {p.navigation.waypoint_timeout:g}     # s; the trial ends early",
        f"  stale_after: {p.navigation.stale_after:g}        # s without fresh data stops the robot",
        "  require_lidar: true             # a LiDAR silent for stale_after stops the robot too",
        "",
        "analysis:",
        f"  min_separation: {p.analysis.min_separation}       # Chebyshev distance of analysed pairs",
        "",
        "# The robot's devices (used by explore and doctor; explore --sim replaces the endpoints).",
        "devices:",
        "  gnss:                           # NovAtel receiver, NMEA 0183",
        "    port: /dev/ttyUSB0",
        "    baud: 115200",
        "    setup: [unlogall thisport_all, log gpgga ontime 0.1, log gprmc ontime 0.1]",
        "    expected_hz: 10",
        "  imu:                            # MicroStrain 3DM-GX5, MIP",
        "    port: /dev/ttyACM0",
        "    baud: 115200",
        "    rate_hz: 100",
        "    expected_hz: 100",
        "  lidar:                          # SICK LMS111",
        "    host: 192.168.131.20",
        "    port: 2111",
        "    cola: b                       # a (ASCII) or b (binary)",
        "    mount_yaw_deg: 0              # yaw of the sensor's 90-degree beam from robot forward",
        "    expected_hz: 50",
        "  motors:                         # CAN motor controllers",
        "    interface: socketcan          # python-can interface: socketcan, pcan, virtual, ...",
        "    channel: can0",
        "    protocol: puma                # puma (built in) or dbc (with a dbc: section)",
        "    left_device: 1",
        "    right_device: 2",
        "    gear_ratio: 1                 # motor revolutions per wheel revolution",
        "    encoder_cpr: 1024             # puma: the encoder's counts per revolution",
        "    speed_gains: {p: 0.1, i: 0.01, d: 0.0}  # puma: the speed loop's gains",
        "    expected_hz: 50",
        "",
        "# The simulated world (fieldnav explore --sim, fieldnav sim show): a file beside this one",
        "# or the mapping itself (format: fieldnav/sim/world.py).",
        f"sim: {sim_file}" if sim_file else
        "# sim: NAME.sim.yaml      (make one: fieldnav sim init THIS-FILE --template flat)",
        "",
    ]
    return "\n".join(_align_comments(lines))


def require_sim_world(site: Site) -> None:
    """The one message for a site without a simulated world, saying how to make one."""
    if site.sim is not None or sim_world_file(site) is not None:
        return  # sim_world_file has said so if the file sim: names is not there
    side = sim_path_for(site.path).name if site.path else "NAME.sim.yaml"
    raise FieldnavError(
        f"{site.source}: has no simulated world (no sim: section, no {side} beside it); make "
        f"one with `fieldnav sim init {site.source} --template flat` (or aldrich-park, "
        "university-hills), or start a new site with `fieldnav site-init ... --sim-template flat`")
