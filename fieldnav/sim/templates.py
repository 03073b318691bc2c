"""Simulated worlds to start a site with (``site-init --sim-template``, ``sim init``).

``aldrich-park`` and ``university-hills`` are the shipped worlds (copies of ``sites/*.sim.yaml``
kept inside the package so an installed fieldnav has them; a test keeps the copies equal);
``flat`` is bare grass over the site's grid, a world to edit.
"""

from __future__ import annotations

from importlib import resources

from fieldnav.core.errors import FieldnavError
from fieldnav.core.grid import Grid

TEMPLATES = ("flat", "aldrich-park", "university-hills")


def template_names() -> str:
    return ", ".join(TEMPLATES)


def world_text(name: str, grid: Grid, option: str = "--sim-template") -> str:
    """The YAML text of a world to write beside a site file as ``NAME.sim.yaml``; ``option``
    is how the command that asks calls the template (site-init and sim init differ)."""
    if name not in TEMPLATES:
        raise FieldnavError(f"{option} must be one of {template_names()}, got {name!r}")
    if name == "flat":
        xy = grid.xy[grid.active]
        x0, y0 = (float(v) - 15.0 for v in xy.min(axis=0))
        x1, y1 = (float(v) + 15.0 for v in xy.max(axis=0))
        return "\n".join([
            "# Simulated world (fieldnav explore --sim): flat grass over the whole grid, no",
            "# obstacles. Local east/north metres about the datum (cell (0, 0)); add surfaces,",
            "# regions, trees, relief and pedestrians as described in fieldnav/sim/world.py.",
            "surfaces:",
            '  grass: {current_a: 0.115, current_noise_a: 0.02, traversability: free, '
            'lidar_height_m: 0.08, color: "#7fb55a"}',
            "default_surface: grass",
            f"extent: [{x0:.1f}, {y0:.1f}, {x1:.1f}, {y1:.1f}]   # the grid plus 15 m",
            "",
        ])
    text = resources.files("fieldnav.sim").joinpath("worlds", f"{name}.yaml").read_text("utf-8")
    return (f"# Started from fieldnav's {name} world (site-init --sim-template {name}); its\n"
            "# features are placed for that site's grid about the datum: move them to fit yours.\n"
            + text)
