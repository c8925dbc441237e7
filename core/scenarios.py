"""Standard scenarios, with versioned ids.

A scenario is everything a leaderboard compares runs on: the road, the demand, the time step, and
the part of the run the KPIs measure (warm-up, horizon, measured domain). Both engines and the KPI
queries read these definitions; nothing else defines them. A changed number means a new id
(``-v2``) so that old leaderboard rows stay comparable.

A scenario may carry a road grade profile (:class:`GradeProfile`; flat by default). Grade is
written into trajectories (``road_grade``) for energy models that use it; the car-following
dynamics ignore it (the IDM has no grade term).

Sources: Sugiyama et al. 2008 (ring); the seed paper, section 4, and the predecessor's
I-210 and single-lane networks (reference section 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wavebench.core.errors import NotFound

#: [-] largest |grade| a profile may hold: 20 % is far steeper than any motorway (design maxima
#: are about 4-6 %), so a slope given in degrees or percent by mistake (1.72, 3) is refused.
MAX_GRADE = 0.2


@dataclass(frozen=True)
class Segment:
    """A stretch of road with one speed limit.

    Attributes:
        id: edge id written into trajectories (``edge_id``).
        length: [m] length along the reference line.
        speed_limit: [m/s] maximum speed; a low one downstream is a congestion source.
    """

    id: str
    length: float
    speed_limit: float

    def __post_init__(self) -> None:
        if not self.length > 0:
            raise ValueError(f"Segment {self.id!r}: length must be > 0 m, got {self.length}")
        if not self.speed_limit > 0:
            raise ValueError(f"Segment {self.id!r}: speed_limit must be > 0 m/s, got {self.speed_limit}")


@dataclass(frozen=True)
class GradeProfile:
    """Road grade along the reference line, piecewise constant between breakpoints.

    Grade is rise over run (dimensionless, ``0.03`` is 3 %), positive uphill in the direction of
    travel. Breakpoint ``(start_k, grade_k)`` sets the grade on ``start_k <= x < start_{k+1}``
    (the last one up to the road's end); upstream of the first breakpoint the road is flat. The
    elevation is therefore continuous and piecewise linear, with a kink at each breakpoint: no
    vertical curves, which keeps the profile exact and lets SUMO reproduce it with one straight
    3-D line per stretch (SUMO's slope is constant along a straight lane geometry segment).
    No breakpoints (the default) is a flat road.

    Attributes:
        breaks: ((start [m], grade [-]), ...) with strictly increasing starts >= 0 m and
            |grade| <= :data:`MAX_GRADE`.
    """

    breaks: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        starts = [float(s) for s, _ in self.breaks]
        grades = [float(g) for _, g in self.breaks]
        if not all(math.isfinite(s) and s >= 0 for s in starts):
            raise ValueError(f"GradeProfile: starts must be finite and >= 0 m, got {starts}")
        if any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
            raise ValueError(f"GradeProfile: starts must increase strictly, got {starts}")
        if not all(math.isfinite(g) and abs(g) <= MAX_GRADE for g in grades):
            raise ValueError(f"GradeProfile: grades are rise over run with |grade| <= {MAX_GRADE}, got {grades}")

    @property
    def flat(self) -> bool:
        """Whether the grade is 0 everywhere."""
        return all(g == 0 for _, g in self.breaks)

    def starts(self) -> np.ndarray:
        """[m] the breakpoints' positions."""
        return np.asarray([s for s, _ in self.breaks], dtype=float)

    def at(self, x: np.ndarray | float) -> np.ndarray:
        """[-] grade at positions ``x`` [m] (any shape; float64 of the same shape)."""
        x = np.asarray(x, dtype=float)
        if self.flat:
            return np.zeros(x.shape)
        grades = np.asarray([0.0, *(g for _, g in self.breaks)])
        return grades[np.searchsorted(self.starts(), x, side="right")]

    def elevation(self, x: np.ndarray | float) -> np.ndarray:
        """[m] height above the road's upstream end (x = 0) at positions ``x`` [m]: the grade's integral."""
        x = np.asarray(x, dtype=float)
        if self.flat:
            return np.zeros(x.shape)
        starts = self.starts()
        grades = np.asarray([g for _, g in self.breaks])
        # Height at each breakpoint: the rises of the stretches before it.
        base = np.concatenate(([0.0], np.cumsum(grades[:-1] * np.diff(starts))))
        k = np.searchsorted(starts, x, side="right") - 1
        kk = np.maximum(k, 0)
        return np.where(k >= 0, base[kk] + grades[kk] * (x - starts[kk]), 0.0)


#: The default profile: a flat road.
FLAT = GradeProfile()


@dataclass(frozen=True)
class Scenario:
    """One standard scenario.

    Attributes:
        id: versioned id, e.g. ``i210-5lane-v1``.
        title: human-readable name.
        description: what it reproduces and from where.
        kind: ``"ring"`` (closed circuit, fixed vehicles) or ``"road"`` (open, inflow/outflow).
        segments: the road from upstream to downstream; a ring has one segment.
        lanes: number of lanes.
        n_vehicles: vehicles placed at the start (ring only).
        inflow_veh_per_hour_per_lane: [veh/h/lane] demand at the upstream end (road only).
        entry_speed: [m/s] speed of inserted vehicles (road only).
        dt: [s] simulation step.
        warmup: [s] simulated before measuring starts.
        horizon: [s] measured time after the warm-up.
        domain: [m] (x_min, x_max) of the measured domain along the reference line.
        vehicle_length: [m] length of every vehicle.
        grade: road grade along the reference line (:class:`GradeProfile`); flat by default, and a
            ring must be flat. Written into trajectories as ``road_grade``; the dynamics ignore it.
    """

    id: str
    title: str
    description: str
    kind: str
    segments: tuple[Segment, ...]
    lanes: int
    dt: float
    warmup: float
    horizon: float
    domain: tuple[float, float]
    n_vehicles: int = 0
    inflow_veh_per_hour_per_lane: float = 0.0
    entry_speed: float = 0.0
    vehicle_length: float = 5.0
    tags: tuple[str, ...] = field(default_factory=tuple)
    grade: GradeProfile = FLAT

    def __post_init__(self) -> None:
        if self.kind not in ("ring", "road"):
            raise ValueError(f"Scenario {self.id!r}: kind must be 'ring' or 'road', got {self.kind!r}")
        if self.kind == "ring" and (len(self.segments) != 1 or self.n_vehicles < 2):
            raise ValueError(f"Scenario {self.id!r}: a ring has one segment and at least 2 vehicles")
        if self.kind == "road" and self.inflow_veh_per_hour_per_lane <= 0:
            raise ValueError(f"Scenario {self.id!r}: inflow_veh_per_hour_per_lane must be > 0 veh/h")
        if self.lanes < 1:
            raise ValueError(f"Scenario {self.id!r}: lanes must be >= 1, got {self.lanes}")
        if not (self.dt > 0 and self.warmup >= 0 and self.horizon > 0):
            raise ValueError(f"Scenario {self.id!r}: need dt > 0 s, warmup >= 0 s, horizon > 0 s")
        lo, hi = self.domain
        if not (0 <= lo < hi <= self.length + 1e-9):
            raise ValueError(f"Scenario {self.id!r}: domain {self.domain} must lie inside [0, {self.length}] m")
        if not self.grade.flat:
            if self.kind == "ring":
                raise ValueError(f"Scenario {self.id!r}: a ring must be flat (its elevation could not close)")
            if self.grade.breaks[-1][0] >= self.length:
                raise ValueError(f"Scenario {self.id!r}: grade breakpoints must lie before the road's end "
                                 f"({self.length} m)")

    @property
    def length(self) -> float:
        """[m] total length of the road (circumference of a ring)."""
        return sum(s.length for s in self.segments)

    @property
    def duration(self) -> float:
        """[s] warm-up plus horizon: the full simulated time."""
        return self.warmup + self.horizon

    def segment_starts(self) -> tuple[float, ...]:
        """[m] position of the upstream end of each segment."""
        starts, x = [], 0.0
        for s in self.segments:
            starts.append(x)
            x += s.length
        return tuple(starts)


_GHOST = 573.0  # [m] predecessor's upstream ghost edge on I-210
_I210_MAIN = 1808.0  # [m] the stretch between ghost edge and downstream edge
_I210_SLOW = 200.0  # [m] downstream edge capped at 5 m/s: the congestion source

# The hill: highway-1lane-v1's road and demand with its 2500 m at 30 m/s split into stretches
# of one grade each, so SUMO gets one straight 3-D edge per stretch (network.py).
_HILL_FOOT = 600.0  # [m] flat approach before the climb
_HILL_RAMP = 500.0  # [m] length of the climb and of the descent
_HILL_CREST = 200.0  # [m] flat top between them
_HILL_EXIT = 700.0  # [m] flat run-out before the bottleneck
_HILL_GRADE = 0.03  # [-] 3 %: a common motorway grade (design maxima are about 4-6 %)

SCENARIOS: dict[str, Scenario] = {
    s.id: s
    for s in (
        Scenario(
            id="ring-22-v1",
            title="Ring road, 22 vehicles (Sugiyama 2008)",
            description=(
                "22 vehicles on a 230 m single-lane circuit, the experiment of Sugiyama et al. (2008) "
                "in which a jam forms with no bottleneck. Stern et al. (2018) dissipated it with one "
                "automated vehicle."
            ),
            kind="ring",
            segments=(Segment("ring", 230.0, 30.0),),
            lanes=1,
            n_vehicles=22,
            dt=0.4,
            warmup=300.0,
            horizon=600.0,
            domain=(0.0, 230.0),
            tags=("ring",),
        ),
        Scenario(
            id="highway-1lane-v1",
            title="Single-lane highway with a downstream bottleneck",
            description=(
                "The predecessor's straight road: 2500 m at 30 m/s followed by a 300 m boundary cell "
                "at 6 m/s that backs traffic up; 2215 veh/h enter at 24.1 m/s. Measured on "
                "500 m < x < 2300 m."
            ),
            kind="road",
            segments=(Segment("highway", 2500.0, 30.0), Segment("bottleneck", 300.0, 6.0)),
            lanes=1,
            inflow_veh_per_hour_per_lane=2215.0,
            entry_speed=24.1,
            dt=0.4,
            warmup=600.0,
            horizon=900.0,
            domain=(500.0, 2300.0),
            tags=("highway",),
        ),
        Scenario(
            id="hill-1lane-v1",
            title="Single-lane highway over a 3 % hill, with a downstream bottleneck",
            description=(
                "highway-1lane-v1's road and demand over a hill: 600 m flat, 500 m up at 3 % "
                "(15 m rise), a 200 m flat crest, 500 m down at 3 %, 700 m flat, then the 300 m "
                "boundary cell at 6 m/s that backs traffic up; 2215 veh/h enter at 24.1 m/s. "
                "Measured on 500 m < x < 2300 m, which holds both slopes. The dynamics ignore grade, "
                "so the traffic is highway-1lane-v1's and only the written road_grade differs."
            ),
            kind="road",
            segments=(
                Segment("approach", _HILL_FOOT, 30.0),
                Segment("uphill", _HILL_RAMP, 30.0),
                Segment("crest", _HILL_CREST, 30.0),
                Segment("downhill", _HILL_RAMP, 30.0),
                Segment("exit", _HILL_EXIT, 30.0),
                Segment("bottleneck", 300.0, 6.0),
            ),
            lanes=1,
            inflow_veh_per_hour_per_lane=2215.0,
            entry_speed=24.1,
            dt=0.4,
            warmup=600.0,
            horizon=900.0,
            domain=(500.0, 2300.0),
            tags=("highway", "hill"),
            grade=GradeProfile((
                (_HILL_FOOT, _HILL_GRADE),
                (_HILL_FOOT + _HILL_RAMP, 0.0),
                (_HILL_FOOT + _HILL_RAMP + _HILL_CREST, -_HILL_GRADE),
                (_HILL_FOOT + 2 * _HILL_RAMP + _HILL_CREST, 0.0),
            )),
        ),
        Scenario(
            id="i210-5lane-v1",
            title="I-210 westbound, 5 lanes, no ramps (seed paper)",
            description=(
                "The seed paper's case: about one mile of CA I-210 with 5 lanes and no ramps. An "
                "upstream ghost edge (573 m), 1808 m of measured road, and a 200 m downstream edge "
                "capped at 5 m/s that creates the congestion. 2050 veh/h per lane enter at 25.5 m/s. "
                "Warm-up 720 s, then 1200 s measured."
            ),
            kind="road",
            segments=(
                Segment("ghost", _GHOST, 30.0),
                Segment("i210", _I210_MAIN, 30.0),
                Segment("downstream", _I210_SLOW, 5.0),
            ),
            lanes=5,
            inflow_veh_per_hour_per_lane=2050.0,
            entry_speed=25.5,
            dt=0.4,
            warmup=720.0,
            horizon=1200.0,
            domain=(_GHOST + 9.0, _GHOST + _I210_MAIN - 9.0),  # ~1790 m, as the predecessor measured
            tags=("i210", "paper"),
        ),
    )
}


def grade_at(scenario: Scenario, x: np.ndarray | float) -> np.ndarray:
    """[-] road grade (rise over run, positive uphill downstream) of ``scenario`` at positions ``x`` [m].

    Vectorised over numpy arrays of any shape; 0 everywhere on a flat scenario.
    """
    return scenario.grade.at(x)


def elevation_at(scenario: Scenario, x: np.ndarray | float) -> np.ndarray:
    """[m] height of ``scenario``'s road above its upstream end at positions ``x`` [m]."""
    return scenario.grade.elevation(x)


class UnknownScenario(NotFound):
    """A scenario id that is not one of :data:`SCENARIOS` (HTTP 404); the message lists the known ids."""

    def __init__(self, scenario_id: str) -> None:
        super().__init__(f"unknown scenario {scenario_id!r}; known scenarios: {', '.join(sorted(SCENARIOS))}")
        self.scenario_id = scenario_id


def get_scenario(scenario_id: str) -> Scenario:
    """The scenario with this id: the one place that decides whether a scenario is known.

    Raises:
        UnknownScenario: for any other id.
    """
    try:
        return SCENARIOS[scenario_id]
    except (KeyError, TypeError):
        raise UnknownScenario(scenario_id) from None
