"""The measure-and-learn chain, once: logged samples -> segment costs -> observations -> E-Prop.

Explore feeds it segment by segment as the robot arrives; replay and retrain feed it the logged
segments. Both end in :meth:`TrialObservation.learn`, so a replay that gives the same samples
gives the same checkpoint by construction, not by keeping three copies in step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.learning import EdgeChange, eprop_update
from fieldnav.core.params import CostParams, LearningParams
from fieldnav.core.weights import Weights
from fieldnav.devices.samples import ImuSample, MotorSample, ScanSample
from fieldnav.trial.costs import SegmentCosts, segment_costs


@dataclass
class Samples:
    """The cost meters' inputs, in time order."""

    motors: list[MotorSample] = field(default_factory=list)
    scans: list[ScanSample] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)

    def add(self, sample: object) -> None:
        if isinstance(sample, MotorSample):
            self.motors.append(sample)
        elif isinstance(sample, ScanSample):
            self.scans.append(sample)
        elif isinstance(sample, ImuSample):
            self.imu.append(sample)

    def drop_before(self, t: float) -> None:
        """Forget what a finished segment used (explore keeps memory bounded)."""
        self.motors = [s for s in self.motors if s.t >= t]
        self.scans = [s for s in self.scans if s.t >= t]
        self.imu = [s for s in self.imu if s.t >= t]


@dataclass
class TrialObservation:
    """What one trial taught: the cells reached in order and each map's cost per segment."""

    start: int
    maps: Sequence[str]
    reached: list[int] = field(init=False)
    observed: dict[str, list[float | None]] = field(init=False)

    def __post_init__(self) -> None:
        self.reached = [self.start]
        self.observed = {m: [] for m in self.maps}

    def segment(self, cell: int, samples: Samples, t_start: float, t_end: float,
                params: CostParams) -> SegmentCosts:
        """The robot drove into ``cell`` over ``[t_start, t_end)``: measure and remember it."""
        costs = self.measure(samples, t_start, t_end, params)
        for m in self.maps:
            self.observed[m].append(costs.cost(m))
        self.reached.append(cell)
        return costs

    def attempt(self, cell: int, samples: Samples, t_start: float, t_end: float,
                params: CostParams, learn: bool) -> SegmentCosts:
        """The robot tried to reach ``cell`` over ``[t_start, t_end)`` and timed out: measure
        it, and remember it as if entered when ``learn`` (``learning.learn_failed``, SPEC 5)."""
        if learn:
            return self.segment(cell, samples, t_start, t_end, params)
        return self.measure(samples, t_start, t_end, params)

    def measure(self, samples: Samples, t_start: float, t_end: float,
                params: CostParams) -> SegmentCosts:
        """Every map's cost of ``[t_start, t_end)``, remembering nothing."""
        return segment_costs(samples.motors, samples.scans, samples.imu, t_start, t_end,
                             self.maps, params)

    def learn(self, weights: Weights, eligibility: NDArray[np.float64],
              params: LearningParams) -> tuple[Weights, list[EdgeChange]]:
        """E-Prop over the reached cells with the eligibility of the wave that planned them."""
        return eprop_update(weights, self.reached, self.observed, eligibility, params)
