"""The measure-and-learn chain, once: logged samples -> segment costs -> observations -> E-Prop.

Explore feeds it segment by segment as the robot arrives; replay and retrain feed it the logged
segments. Both end in :meth:`TrialObservation.learn`, so a replay that gives the same samples
gives the same checkpoint by construction, not by keeping three copies in step.  The samples come
either whole (:class:`Samples`) or reduced to what the meters use (:class:`ReducedSamples`, the
form retrain's cache keeps); both measure through :func:`~fieldnav.trial.costs.costs_from_reduced`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fieldnav.core.learning import EdgeChange, eprop_update
from fieldnav.core.params import CostParams, LearningParams, ObstacleCostParams
from fieldnav.core.weights import Weights
from fieldnav.devices.samples import ImuSample, MotorSample, ScanSample
from fieldnav.trial.costs import SegmentCosts, costs_from_reduced, scan_state, segment_costs

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class CostInputs(Protocol):
    """What a segment's costs are measured from."""

    def costs(self, t_start: float, t_end: float, maps: Sequence[str],
              params: CostParams) -> SegmentCosts: ...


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

    def costs(self, t_start: float, t_end: float, maps: Sequence[str],
              params: CostParams) -> SegmentCosts:
        return segment_costs(self.motors, self.scans, self.imu, t_start, t_end, maps, params)

    def drop_before(self, t: float) -> None:
        """Forget what a finished segment used (explore keeps memory bounded)."""
        self.motors = [s for s in self.motors if s.t >= t]
        self.scans = [s for s in self.scans if s.t >= t]
        self.imu = [s for s in self.imu if s.t >= t]


@dataclass
class ReducedSamples:
    """A trial's samples as the meters reduce them (see :class:`~fieldnav.trial.costs.SegmentMeter`):
    each motor-status sample is its time and ``motor_value``, each IMU sample its time and
    vertical acceleration, both sorted by time.  A scan's obstacle flag depends on
    ``costs.obstacle``, so scans are kept whole (ranges, and angles shared between scans) and
    flagged on demand, once per scan and parameter set.  Sorting changes no bit of a cost: the
    meters sum with ``math.fsum`` and sort scans themselves.
    """

    motor_t: FloatArray
    motor_v: FloatArray
    imu_t: FloatArray
    imu_z: FloatArray
    scan_t: FloatArray
    scan_offsets: IntArray  # scan k's ranges are ranges[offsets[k]:offsets[k + 1]]
    scan_ranges: FloatArray
    scan_angles: list[FloatArray]  # the distinct angle arrays
    scan_angle_index: IntArray  # scan k's angles are scan_angles[scan_angle_index[k]]
    flags: dict[ObstacleCostParams, NDArray[np.int8]] = field(default_factory=dict)  # -1: not yet

    def scan(self, k: int) -> ScanSample:
        lo, hi = int(self.scan_offsets[k]), int(self.scan_offsets[k + 1])
        return ScanSample(float(self.scan_t[k]), self.scan_ranges[lo:hi],
                          self.scan_angles[int(self.scan_angle_index[k])])

    def scan_flags(self, lo: int, hi: int, params: ObstacleCostParams) -> list[bool]:
        """Obstacle flags of scans ``lo..hi``, computed only for scans some segment uses."""
        memo = self.flags.get(params)
        if memo is None:
            memo = self.flags[params] = np.full(self.scan_t.size, -1, dtype=np.int8)
        for k in range(lo, hi):
            if memo[k] < 0:
                memo[k] = 1 if scan_state(self.scan(k), params) else 0
        return [bool(v) for v in memo[lo:hi].tolist()]

    def costs(self, t_start: float, t_end: float, maps: Sequence[str],
              params: CostParams) -> SegmentCosts:
        """The same floats as :meth:`Samples.costs` on the samples this was reduced from."""
        def window(t: FloatArray) -> tuple[int, int]:  # t_start <= t < t_end
            return (int(np.searchsorted(t, t_start, "left")),
                    int(np.searchsorted(t, t_end, "left")))

        m0, m1 = window(self.motor_t)
        i0, i1 = window(self.imu_t)
        s0, s1 = window(self.scan_t)
        return costs_from_reduced(
            zip(self.motor_t[m0:m1].tolist(), self.motor_v[m0:m1].tolist(), strict=True),
            zip(self.scan_t[s0:s1].tolist(), self.scan_flags(s0, s1, params.obstacle), strict=True),
            zip(self.imu_t[i0:i1].tolist(), self.imu_z[i0:i1].tolist(), strict=True),
            t_start, t_end, maps, params)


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

    @classmethod
    def restore(cls, start: int, maps: Sequence[str], reached: Sequence[int],
                observed: dict[str, list[float | None]]) -> TrialObservation:
        """An observation as it was recorded (retrain's cache of them)."""
        obs = cls(start, maps)
        obs.reached = list(reached)
        obs.observed = {m: list(observed[m]) for m in maps}
        return obs

    def segment(self, cell: int, samples: CostInputs, t_start: float, t_end: float,
                params: CostParams) -> SegmentCosts:
        """The robot drove into ``cell`` over ``[t_start, t_end)``: measure and remember it."""
        costs = self.measure(samples, t_start, t_end, params)
        for m in self.maps:
            self.observed[m].append(costs.cost(m))
        self.reached.append(cell)
        return costs

    def attempt(self, cell: int, samples: CostInputs, t_start: float, t_end: float,
                params: CostParams, learn: bool) -> SegmentCosts:
        """The robot tried to reach ``cell`` over ``[t_start, t_end)`` and timed out: measure
        it, and remember it as if entered when ``learn`` (``learning.learn_failed``, SPEC 5)."""
        if learn:
            return self.segment(cell, samples, t_start, t_end, params)
        return self.measure(samples, t_start, t_end, params)

    def measure(self, samples: CostInputs, t_start: float, t_end: float,
                params: CostParams) -> SegmentCosts:
        """Every map's cost of ``[t_start, t_end)``, remembering nothing."""
        return samples.costs(t_start, t_end, self.maps, params)

    def learn(self, weights: Weights, eligibility: NDArray[np.float64],
              params: LearningParams) -> tuple[Weights, list[EdgeChange]]:
        """E-Prop over the reached cells with the eligibility of the wave that planned them."""
        return eprop_update(weights, self.reached, self.observed, eligibility, params)
