"""Standard scenarios, with versioned ids.

A scenario is everything a leaderboard compares runs on: the road, the demand, the time step, and
the part of the run the KPIs measure (warm-up, horizon, measured domain). Both engines and the KPI
queries read these definitions; nothing else defines them. A changed number means a new id
(``-v2``) so that old leaderboard rows stay comparable.

Sources: Sugiyama et al. 2008 (ring); the seed paper, section 4, and the predecessor's
I-210 and single-lane networks (reference section 5).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from wavebench.core.errors import NotFound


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
