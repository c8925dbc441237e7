"""Road geometry for the numpy engine: segments, speed limits and lanes along one reference line.

Positions ``x`` are measured along the road from its upstream end (arc length on a ring). Lane 0
is the rightmost; its lateral offset is ``lane * lane_width``.

Speed limits and anticipation: a driver's desired speed is the limit of the segment it is on,
but a lower limit further downstream is anticipated. The *anticipated limit* at ``x`` is

    min over segments k not yet passed of  sqrt(limit_k^2 + 2 b_ant (start_k - x)),

the highest speed from which braking at ``b_ant`` reaches each downstream limit by the start of
its segment. Human drivers use it as their IDM desired speed ``v0``, so they slow down before a
slow segment instead of at its entrance; the queue that forms there backs upstream as a jam.

Grade (:class:`wavebench.core.scenarios.GradeProfile`) is carried for the trajectory's
``road_grade`` only: no car-following model here has a grade term, so it does not change motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wavebench.core.scenarios import FLAT, GradeProfile, Scenario

#: [m] lateral distance between lane centres.
LANE_WIDTH_M = 3.2


@dataclass(frozen=True)
class Road:
    """Arrays describing a scenario's road.

    Attributes:
        length: [m] total length (circumference of a ring).
        ring: whether the road closes on itself.
        lanes: number of lanes.
        starts: [m] upstream end of each segment.
        limits: [m/s] speed limit of each segment.
        edge_ids: segment ids, written as ``edge_id``.
        anticipation_decel: [m/s^2] braking assumed when anticipating a lower downstream limit.
        lane_width: [m] lateral distance between lanes.
        reach_sq: [m^2/s^2] per segment, min over the segments downstream of it of
            ``limit^2 + 2 b_ant start`` (``inf`` for the last one); see :meth:`anticipated_limit`.
        grade: the scenario's grade profile (written as ``road_grade``; not used by the dynamics).
    """

    length: float
    ring: bool
    lanes: int
    starts: np.ndarray
    limits: np.ndarray
    edge_ids: tuple[str, ...]
    reach_sq: np.ndarray
    anticipation_decel: float = 1.0  # [m/s^2] comfortable braking towards a lower limit ahead
    lane_width: float = LANE_WIDTH_M  # [m]
    grade: GradeProfile = FLAT  # [-] rise over run along x

    @classmethod
    def from_scenario(cls, scenario: Scenario, anticipation_decel: float = 1.0) -> Road:
        """The road of ``scenario``; a ring must have one lane."""
        if not anticipation_decel > 0:
            raise ValueError(f"anticipation_decel must be > 0 m/s^2, got {anticipation_decel!r}")
        ring = scenario.kind == "ring"
        if ring and scenario.lanes != 1:
            raise ValueError(f"Scenario {scenario.id!r}: the numpy engine's ring has one lane, not {scenario.lanes}")
        starts = np.asarray(scenario.segment_starts(), dtype=float)
        limits = np.asarray([s.speed_limit for s in scenario.segments], dtype=float)
        terms = limits**2 + 2.0 * anticipation_decel * starts
        reach_sq = np.array([terms[i + 1:].min() if i + 1 < len(terms) else np.inf for i in range(len(terms))])
        return cls(
            length=float(scenario.length),
            ring=ring,
            lanes=int(scenario.lanes),
            starts=starts,
            limits=limits,
            edge_ids=tuple(s.id for s in scenario.segments),
            reach_sq=reach_sq,
            anticipation_decel=float(anticipation_decel),
            grade=scenario.grade,
        )

    def segment_index(self, x: np.ndarray) -> np.ndarray:
        """Index of the segment containing each position ``x`` [m] (int64)."""
        # Positions lie in [0, length): the index is in range without clipping. With the two or
        # three segments of the scenarios, counting the boundaries passed takes half the time of
        # a binary search per vehicle.
        if self.starts.size == 2:
            return (x >= self.starts[1]).astype(np.int64)
        if self.starts.size == 3:
            return np.add(x >= self.starts[1], x >= self.starts[2], dtype=np.int64)
        return np.searchsorted(self.starts, x, side="right") - 1

    def anticipated_limit(self, x: np.ndarray, seg: np.ndarray, limit: np.ndarray | None = None) -> np.ndarray:
        """[m/s] the anticipated limit (module docstring) at ``x``, given its segment index ``seg``.

        ``limit`` is ``limits[seg]`` when the caller has it already.
        """
        if limit is None:
            limit = self.limits[seg]
        if self.ring:
            return limit
        # min_k sqrt(l_k^2 + 2 b (s_k - x)) = sqrt(min_k (l_k^2 + 2 b s_k) - 2 b x): one root per vehicle.
        reach = np.sqrt(np.maximum(self.reach_sq[seg] - 2.0 * self.anticipation_decel * x, 0.0))
        return np.minimum(limit, reach)

