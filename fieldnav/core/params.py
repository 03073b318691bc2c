"""The model's parameters: one config object, SPEC defaults, loaded from a site file's sections.

Dotted keys (``learning.rate``, ``costs.obstacle.max_range`` ...) name every value the same way in
site files, session records, checkpoints and ``retrain --set``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from fieldnav.core.config import Section, quote
from fieldnav.core.errors import FieldnavError

KNOWN_MAPS = ("current", "obstacle", "roughness", "slope", "gps_accuracy", "wifi", "blocked")


@dataclass(frozen=True)
class LearningParams:
    rate: float = 0.5  # delta of eq. 5
    tau: float = 25.0  # eligibility time constant of eq. 6, in time steps
    eligibility: str = "target"  # SPEC 5: e of the entered cell (target) or of the sender (source)
    initial_weight: float = 1.0
    learn_failed: bool = True  # SPEC 5 (amended): a timed-out attempt teaches the cell it aimed at


@dataclass(frozen=True)
class CurrentCostParams:
    scale: float = 10.0  # eq. 7: cost = (mean(min(I_left, I_right)) * scale) ** 2


@dataclass(frozen=True)
class ObstacleCostParams:
    fov_deg: float = 100.0
    min_consecutive: int = 15
    min_range: float = 0.05
    max_range: float = 0.9


@dataclass(frozen=True)
class RoughnessCostParams:
    scale: float = 10.0  # cost = 1 + scale * RMS(vertical acceleration - its mean), in g


@dataclass(frozen=True)
class CostParams:
    maps: tuple[str, ...] = ("current", "obstacle")
    current: CurrentCostParams = field(default_factory=CurrentCostParams)
    obstacle: ObstacleCostParams = field(default_factory=ObstacleCostParams)
    roughness: RoughnessCostParams = field(default_factory=RoughnessCostParams)


@dataclass(frozen=True)
class ExplorationParams:
    beta: float = 1.5  # Mantegna's Lévy exponent
    step_scale: float = 3.0  # cells
    max_draws: int = 1000


@dataclass(frozen=True)
class NavigationParams:
    turn_rate: float = 0.75  # rad/s, rotation in place
    aligned_rad: float = 0.1  # rotation ends below this heading error
    speed: float = 0.5  # m/s
    steer_rate: float = 0.75  # rad/s
    steer_threshold_rad: float = math.pi / 12
    control_hz: float = 10.0
    arrival_radius: float = 1.0  # m
    waypoint_timeout: float = 45.0  # s
    obstacle_avoidance: bool = True
    avoid_turn_rate: float = 0.5  # rad/s
    stale_after: float = 0.5  # s
    # Not in SPEC 8 (position, heading, motors; so off by default): when on, a robot that cannot
    # see obstacles, nor measure the obstacle cost, stops too until its LiDAR is back.
    # site-init writes it on.
    require_lidar: bool = False


@dataclass(frozen=True)
class AnalysisParams:
    min_separation: int = 4


@dataclass(frozen=True)
class Parameters:
    """Every tunable value of the model, with the SPEC's defaults."""

    learning: LearningParams = field(default_factory=LearningParams)
    costs: CostParams = field(default_factory=CostParams)
    exploration: ExplorationParams = field(default_factory=ExplorationParams)
    navigation: NavigationParams = field(default_factory=NavigationParams)
    analysis: AnalysisParams = field(default_factory=AnalysisParams)

    def as_dict(self) -> dict[str, Any]:
        """Nested plain dict (YAML/JSON-able) of every value."""
        d = dataclasses.asdict(self)
        d["costs"]["maps"] = list(self.costs.maps)
        return d

    def flat(self) -> dict[str, Any]:
        """Dotted key -> value for every leaf."""
        out: dict[str, Any] = {}

        def walk(prefix: str, obj: Any) -> None:
            if dataclasses.is_dataclass(obj):
                for f in dataclasses.fields(obj):
                    walk(f"{prefix}{f.name}.", getattr(obj, f.name))
            else:
                out[prefix[:-1]] = list(obj) if isinstance(obj, tuple) else obj

        walk("", self)
        return out

    def with_overrides(self, overrides: dict[str, Any], source: str = "--set") -> Parameters:
        """A copy with dotted-key values replaced, type-checked like a site file's values."""
        data = self.as_dict()
        for key, value in overrides.items():
            parts = key.split(".")
            node = data
            for p in parts[:-1]:
                if not isinstance(node.get(p), dict):
                    raise FieldnavError(f"{source}: unknown parameter {key!r}")
                node = node[p]
            if parts[-1] not in node or isinstance(node[parts[-1]], dict):
                raise FieldnavError(f"{source}: unknown parameter {key!r}")
            if value is None:  # a site file's missing value means its default: not here
                raise FieldnavError(f"{source}: {key} needs a value, got null")
            node[parts[-1]] = value
        return parse_parameters(Section(data, source))


@dataclass(frozen=True)
class Range:
    """The physically meaningful interval of one numeric parameter, and why it ends there."""

    low: float
    high: float
    low_open: bool = False  # True: ``low`` itself is not allowed
    why: str = ""
    high_open: bool = False  # True: ``high`` itself is not allowed


# Every numeric parameter has a range (tested: no field without one).  Jackal limits: 2.0 m/s,
# 4 rad/s; SICK LMS111: 20 m, 541 beams over 270 deg; sensors deliver at 10-100 Hz.
RANGES: dict[str, Range] = {
    "learning.rate": Range(0.0, 1.0, True),
    "learning.tau": Range(1.0, 1e4, True, "time steps"),
    "learning.initial_weight": Range(1.0, 1e4, False, "a delay in time steps per edge"),
    "costs.current.scale": Range(0.0, 1e3, True),
    "costs.obstacle.fov_deg": Range(0.0, 270.0, True, "the LMS111 sees 270 deg"),
    "costs.obstacle.min_consecutive": Range(1, 541, False, "the LMS111 has 541 beams"),
    "costs.obstacle.min_range": Range(0.0, 20.0, False, "the LMS111 reaches 20 m"),
    "costs.obstacle.max_range": Range(0.0, 20.0, True, "the LMS111 reaches 20 m"),
    "costs.roughness.scale": Range(0.0, 1e3),
    "exploration.beta": Range(0.3, 2.0, True, "Mantegna's method needs 0.3 < beta < 2",
                              high_open=True),
    "exploration.step_scale": Range(0.0, 1e4, True, "cells"),
    "exploration.max_draws": Range(1, 1_000_000),
    "navigation.turn_rate": Range(0.0, 4.0, True, "the Jackal turns at most 4 rad/s"),
    "navigation.aligned_rad": Range(0.01, math.pi / 2, False,
                                    "below 0.01 rad the heading never settles"),
    "navigation.speed": Range(0.0, 2.0, True, "the Jackal drives at most 2 m/s"),
    "navigation.steer_rate": Range(0.0, 4.0, True, "the Jackal turns at most 4 rad/s"),
    "navigation.steer_threshold_rad": Range(0.0, math.pi, True),
    "navigation.control_hz": Range(1.0, 100.0, False, "the fastest sensor delivers 100 Hz"),
    "navigation.arrival_radius": Range(0.0, 100.0, True, "m"),
    "navigation.waypoint_timeout": Range(0.0, 3600.0, True, "s"),
    "navigation.avoid_turn_rate": Range(0.0, 4.0, True, "the Jackal turns at most 4 rad/s"),
    # Safety: a hard ceiling.  Blind for longer than 2 s at 2 m/s is 4 m without a stop.
    "navigation.stale_after": Range(0.05, 2.0, False,
                                    "a safety ceiling: longer without fresh data is unsafe"),
    "analysis.min_separation": Range(1, 10_000, False, "cells (0 would pair a cell with itself)"),
}


def check_range(sec: Section, key: str, value: float) -> None:
    """Refuse a value outside its parameter's :data:`RANGES` entry, naming file and field."""
    r = RANGES.get(sec.name(key))
    if r is None:
        return
    low_ok = value > r.low if r.low_open else value >= r.low
    high_ok = value < r.high if r.high_open else value <= r.high
    if not (low_ok and high_ok):
        lo, hi = "(" if r.low_open else "[", ")" if r.high_open else "]"
        why = f" ({r.why})" if r.why else ""
        raise sec.fail(key, f"must be in {lo}{r.low:g}, {r.high:g}{hi}{why}, got {value:g}")


def _read_dataclass(cls: type[Any], sec: Section) -> Any:
    """Fill a flat parameter dataclass from a section, type-checked against its defaults and
    range-checked against :data:`RANGES`."""
    kwargs: dict[str, Any] = {}
    defaults = cls()
    for f in dataclasses.fields(cls):
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            kwargs[f.name] = sec.boolean(f.name, default)
        elif isinstance(default, int):
            kwargs[f.name] = sec.integer(f.name, default, minimum=0)
            check_range(sec, f.name, kwargs[f.name])
        elif isinstance(default, float):
            kwargs[f.name] = sec.number(f.name, default)
            check_range(sec, f.name, kwargs[f.name])
        elif isinstance(default, str):
            kwargs[f.name] = sec.string(f.name, default)
    sec.reject_unknown()
    return cls(**kwargs)


def parse_parameters(root: Section) -> Parameters:
    """Read the learning/costs/exploration/navigation/analysis sections of a site file."""
    learning = _read_dataclass(LearningParams, root.section("learning"))
    if learning.eligibility not in ("target", "source"):
        raise root.fail("learning.eligibility",
                        f"must be target or source, got {quote(learning.eligibility)}")
    if learning.tau <= 1.0:
        raise root.fail("learning.tau", f"must be > 1 (a decay per step), got {learning.tau:g}")
    if not 0.0 < learning.rate <= 1.0:
        raise root.fail("learning.rate", f"must be in (0, 1], got {learning.rate:g}")
    if learning.initial_weight < 1.0:
        raise root.fail("learning.initial_weight", f"must be >= 1, got {learning.initial_weight:g}")

    costs_sec = root.section("costs")
    maps_raw = costs_sec.sequence("maps", ["current", "obstacle"])
    maps: list[str] = []
    for m in maps_raw:
        if not isinstance(m, str) or m not in KNOWN_MAPS:
            raise costs_sec.fail("maps", f"has unknown cost map {quote(m)} (known: {', '.join(KNOWN_MAPS)})")
        if m in maps:
            raise costs_sec.fail("maps", f"lists {quote(m)} twice")
        maps.append(m)
    if not maps:
        raise costs_sec.fail("maps", "must name at least one cost map")
    costs = CostParams(
        maps=tuple(maps),
        current=_read_dataclass(CurrentCostParams, costs_sec.section("current")),
        obstacle=_read_dataclass(ObstacleCostParams, costs_sec.section("obstacle")),
        roughness=_read_dataclass(RoughnessCostParams, costs_sec.section("roughness")),
    )
    costs_sec.reject_unknown()
    if costs.obstacle.min_consecutive < 1:
        raise costs_sec.fail("obstacle.min_consecutive", "must be >= 1")
    if not 0 < costs.obstacle.fov_deg <= 270:
        raise costs_sec.fail("obstacle.fov_deg", f"must be in (0, 270], got {costs.obstacle.fov_deg:g}")
    if costs.obstacle.min_range >= costs.obstacle.max_range:
        raise costs_sec.fail("obstacle.max_range", "must be greater than obstacle.min_range")

    exploration = _read_dataclass(ExplorationParams, root.section("exploration"))
    if not 0.3 < exploration.beta < 2.0:
        raise root.fail("exploration.beta", f"must be in (0.3, 2), got {exploration.beta:g}")
    navigation = _read_dataclass(NavigationParams, root.section("navigation"))
    for name in ("speed", "turn_rate", "control_hz", "arrival_radius", "waypoint_timeout",
                 "stale_after"):
        if getattr(navigation, name) <= 0:
            raise root.fail(f"navigation.{name}", "must be > 0")
    analysis = _read_dataclass(AnalysisParams, root.section("analysis"))
    return Parameters(learning, costs, exploration, navigation, analysis)


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """Every parameter (key, value in a, value in b) two flat parameter sets disagree on, in key
    order, compared as JSON holds them (a tuple and its list are the same value)."""
    ja, jb = json.loads(json.dumps(a)), json.loads(json.dumps(b))
    return [(key, ja.get(key), jb.get(key)) for key in sorted(set(ja) | set(jb))
            if ja.get(key) != jb.get(key)]


def first_difference(a: dict[str, Any], b: dict[str, Any]) -> tuple[str, Any, Any] | None:
    """The first of ``differences(a, b)``, or None when they agree."""
    found = differences(a, b)
    return found[0] if found else None
