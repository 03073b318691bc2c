"""What a sweep is: sites x parameter sets x seeds, expanded into points with stable names.

A point's name is derived from its definition only (site, parameter values, seed), never from
the time or the order of the grid, so a sweep run again into the same directory finds its
finished points and skips them, and a grid extended with more seeds or values reuses the points
it already has.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fieldnav.core.config import load_yaml_mapping, load_yaml_text
from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import Site, load_site, require_sim_world, sim_world_file

MAX_SEEDS = 100_000  # campaigns in one sweep: far past any machine's week (a 100-trial one: ~3 min)


def parse_seeds(text: str, source: str = "--seeds") -> list[int]:
    """``1-5``, ``1,2,7`` or ``1-3,10``: ascending, without duplicates; at most
    :data:`MAX_SEEDS` (``1-100000000`` would fill the memory before anything ran)."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", part)
        if m:
            lo, hi = int(m.group(1)), int(m.group(2))
            if hi < lo:
                raise FieldnavError(f"{source}: range {part!r} runs backwards")
            if hi - lo + 1 > MAX_SEEDS:
                raise FieldnavError(f"{source}: range {part!r} holds {hi - lo + 1:,} seeds, more "
                                    f"than a sweep takes ({MAX_SEEDS:,})")
            seeds.update(range(lo, hi + 1))
        elif re.fullmatch(r"\d+", part):
            seeds.add(int(part))
        else:
            raise FieldnavError(f"{source}: {part!r} is not a seed (>= 0) or a range like 1-5")
        if len(seeds) > MAX_SEEDS:
            raise FieldnavError(f"{source}: more than {MAX_SEEDS:,} seeds, more than a sweep takes")
    if not seeds:
        raise FieldnavError(f"{source}: no seed given")
    return sorted(seeds)


def parse_set(item: str) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,...`` -> (key, values); each value is YAML, so lists work:
    ``costs.maps=[current],[current,obstacle]``."""
    key, sep, rest = item.partition("=")
    key = key.strip()
    if not sep or not key or not rest.strip():
        raise FieldnavError(f"--set must be KEY=V1,V2,..., got {item!r}")
    # bounded like a config file (an alias bomb in a flag is refused too); columns count the [
    values = load_yaml_text(f"[{rest}]", f"--set {key} (read as [{rest}])")
    if not isinstance(values, list) or not values:
        raise FieldnavError(f"--set {key}: no values in {rest!r}")
    return key, values


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _same_value(value: Any) -> str:
    """What makes two values of one axis the same point: 10 and 10.0 are (a parameter is a
    number either way), true and 1 are not."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return _canonical(float(value))
    if isinstance(value, list):
        return "[" + ",".join(_same_value(v) for v in value) + "]"
    return _canonical(value)


def check_axis(key: str, values: list[Any], source: str = "set") -> None:
    """One grid axis: at least one value, none given twice (in any spelling)."""
    if not values:
        raise FieldnavError(f"{source} {key}: no values")
    if len({_same_value(v) for v in values}) != len(values):
        raise FieldnavError(f"{source} {key}: a value is listed twice")


def set_items(items: list[str], parse: Callable[[str], tuple[str, list[Any]]]
              ) -> dict[str, list[Any]]:
    """``--set`` options by key; a key given twice is refused (the last would silently win)."""
    out: dict[str, list[Any]] = {}
    for item in items:
        key, values = parse(item)
        if key in out:
            raise FieldnavError(f"--set {key} is given twice; list its values in one --set "
                                f"({key}=A,B)")
        out[key] = values
    return out


def _value_label(v: Any) -> str:
    """``10``, ``target``, ``current+obstacle`` for a list of names."""
    if isinstance(v, list) and all(isinstance(x, str | int | float) for x in v):
        return "+".join(str(x) for x in v)
    return v if isinstance(v, str) else _canonical(v)


def set_label(overrides: dict[str, Any]) -> str:
    """A directory name for a parameter set: ``learning.tau=10,learning.rate=0.3`` or
    ``defaults``; characters a file system might dislike become ``_``."""
    if not overrides:
        return "defaults"
    text = ",".join(f"{k}={_value_label(v)}" for k, v in sorted(overrides.items()))
    safe = re.sub(r"[^A-Za-z0-9._=,+-]", "_", text)
    if safe != text or len(safe) > 120:  # keep names unique when characters were replaced
        safe = f"{safe[:100]}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"
    return safe


def file_digest(*paths: Path | None) -> str:
    """SHA-256 over the files a site is read from (the site file and its sim file)."""
    h = hashlib.sha256()
    for p in dict.fromkeys(p for p in paths if p is not None):
        h.update(str(p.name).encode() + b"\0")
        try:
            h.update(p.read_bytes())
        except OSError as exc:
            raise FieldnavError(f"{p}: cannot be read ({exc.strerror})") from None
    return h.hexdigest()


@dataclass(frozen=True)
class Point:
    """One simulated campaign: a site with a parameter set, one seed, ``trials`` trials."""

    site: str  # the site's name
    overrides: tuple[tuple[str, Any], ...]  # sorted (key, value)
    seed: int
    trials: int

    @property
    def set_label(self) -> str:
        return set_label(dict(self.overrides))

    @property
    def relpath(self) -> Path:
        """Where the point lives under the sweep directory."""
        return Path("points") / self.site / self.set_label / f"seed-{self.seed}"

    def definition(self) -> dict[str, Any]:
        return {"site": self.site, "overrides": dict(self.overrides), "seed": self.seed,
                "trials": self.trials}


@dataclass
class SweepSpec:
    """The grid to run; ``sites`` maps a site name to its loaded (and parsed) file."""

    sites: dict[str, Site]
    seeds: list[int]
    trials: int
    sets: dict[str, list[Any]]  # key -> values, the axes of the parameter grid
    site_digests: dict[str, str] = dataclasses.field(default_factory=dict)

    def parameter_sets(self) -> list[dict[str, Any]]:
        keys = sorted(self.sets)
        return [dict(zip(keys, combo, strict=True))
                for combo in itertools.product(*(self.sets[k] for k in keys))]

    def points(self) -> list[Point]:
        """Every point, site by site, parameter set by set, seed by seed."""
        return [Point(name, tuple(sorted(ov.items())), seed, self.trials)
                for name in self.sites for ov in self.parameter_sets() for seed in self.seeds]

    def site_for(self, point: Point, source: str = "--set") -> Site:
        """The point's site with its parameter set applied (validated here, before any work);
        ``source`` names where the set was given, for the error."""
        site = self.sites[point.site]
        if not point.overrides:
            return site
        params = site.params.with_overrides(dict(point.overrides), f"{source} ({point.set_label})")
        return dataclasses.replace(site, params=params)

    def as_json(self) -> dict[str, Any]:
        return {"sites": {n: {"path": str(s.path) if s.path else None,
                              "sha256": self.site_digests.get(n)} for n, s in self.sites.items()},
                "seeds": self.seeds, "trials": self.trials, "sets": self.sets}


def _is_spec_file(path: Path) -> bool:
    if path.suffix not in (".yaml", ".yml") or not path.is_file():
        return False
    try:
        data = load_yaml_mapping(path)
    except FieldnavError:
        return False  # load_site reports it properly
    return isinstance(data, dict) and "sites" in data and "grid" not in data


def build_spec(
    sources: list[Path], seeds: str | None, trials: int | None, sets: list[str]
) -> SweepSpec:
    """Sites (or one sweep spec file) plus the command line's flags, which win over the file.

    A spec file looks like::

        sites: [aldrich-park.yaml]          # relative to the spec file
        seeds: 1-5                          # or [1, 2, 7]
        trials: 100
        set:
          learning.tau: [10, 25, 50]
    """
    site_paths: list[Path] = []
    file_seeds: str | None = None
    seeds_source = "--seeds"
    file_trials: int | None = None
    file_sets: dict[str, list[Any]] = {}
    origin: dict[str, str] = {}  # where each key's values were given, for the errors
    for src in sources:
        if not _is_spec_file(src):
            site_paths.append(src)
            continue
        data = load_yaml_mapping(src)
        unknown = set(data) - {"sites", "seeds", "trials", "set"}
        if unknown:
            raise FieldnavError(f"{src}: unknown field {sorted(unknown)[0]!r} "
                                "(a sweep file has sites, seeds, trials, set)")
        listed = data["sites"]
        if isinstance(listed, list) and not listed:
            raise FieldnavError(f"{src}: sites is empty; list at least one site file")
        if not isinstance(listed, list) or not all(isinstance(s, str) for s in listed):
            raise FieldnavError(f"{src}: sites must be a list of site files")
        site_paths += [(src.parent / s) if not Path(s).is_absolute() else Path(s) for s in listed]
        if "seeds" in data:
            raw = data["seeds"]
            if isinstance(raw, list) and not raw:  # had run seed 1 without a word
                raise FieldnavError(f"{src}: seeds is empty; list at least one seed, or give a "
                                    "range such as 1-5")
            file_seeds = ",".join(str(s) for s in raw) if isinstance(raw, list) else str(raw)
            listed_seeds = Counter(str(s) for s in raw) if isinstance(raw, list) else Counter()
            if twice := [v for v, k in listed_seeds.items() if k > 1]:  # as under set: refused
                raise FieldnavError(f"{src}: seeds lists {twice[0]} twice")
            seeds_source = f"{src}: seeds"
        if "trials" in data:
            if not isinstance(data["trials"], int) or isinstance(data["trials"], bool):
                raise FieldnavError(f"{src}: trials must be an integer, got {data['trials']!r}")
            if data["trials"] < 1:
                raise FieldnavError(f"{src}: trials must be at least 1, got {data['trials']}")
            file_trials = data["trials"]
        grid = data.get("set") or {}
        if not isinstance(grid, dict):
            raise FieldnavError(f"{src}: set must map KEY to a list of values")
        for k, v in grid.items():
            file_sets[str(k)] = list(v) if isinstance(v, list) else [v]
            origin[str(k)] = f"{src}: set"
    if not site_paths:
        raise FieldnavError("give at least one site file (or a sweep file listing sites)")
    given = set_items(sets, parse_set)  # --set replaces a key of the file's set:
    file_sets.update(given)
    origin.update({k: "--set" for k in given})
    for k, values in file_sets.items():
        check_axis(k, values, origin[k])
    n_trials = trials if trials is not None else (file_trials if file_trials is not None else 100)
    if n_trials < 1:
        raise FieldnavError(f"--trials must be at least 1, got {n_trials}")
    loaded: dict[str, Site] = {}
    digests: dict[str, str] = {}
    for p in site_paths:
        site = load_site(p)
        if site.name in loaded:
            raise FieldnavError(f"{p}: site {site.name!r} is listed twice")
        loaded[site.name] = site
        require_sim_world(site)  # a missing world file is one sentence naming sim:
        digests[site.name] = file_digest(p, sim_world_file(site))  # NAME.sim.yaml beside, too
    chosen = parse_seeds(seeds, "--seeds") if seeds is not None else \
        parse_seeds(file_seeds or "1", seeds_source)
    spec = SweepSpec(loaded, chosen, n_trials, file_sets, digests)
    from fieldnav.sim.harness import check_sim_site

    for name, site in loaded.items():
        check_sim_site(site)
        for ov in spec.parameter_sets():  # every parameter set must be valid on every site
            source = " and ".join(sorted({origin[k] for k in ov}))
            spec.site_for(Point(name, tuple(sorted(ov.items())), 0, n_trials), source)
    return spec
