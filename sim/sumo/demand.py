"""SUMO demand for a scenario: vehicle types, routes, every vehicle, and the names they get on entry.

- Road: per lane a vehicle every ``3600 / q`` s on average, lane ``l`` starting at ``l / lanes``
  of that headway, each headway stretched by a uniform factor in ``[1 - j, 1 + j]``: the arrival
  process of :mod:`wavebench.sim.inflow`, with ``j`` = ``EngineParams.inflow_jitter`` and the
  stretches drawn first from the run's generator. Vehicles enter at the scenario's entry speed in
  their lane. SUMO inserts a vehicle only when it is safe under the vehicle type's car-following
  model (here SUMO's IDM with the human parameters) and otherwise keeps it waiting;
  ``--eager-insert`` lets the other lanes go on inserting meanwhile.
- Ring: the vehicles start evenly spaced (each shifted by a small jitter) at the equilibrium speed
  of that spacing, as in the numpy engine, each on a route that starts on its edge and goes
  around the circuit ``repeat`` times, more than it can drive in the run at the speed limit.

Which vehicles are CAVs is decided when they enter, as the numpy engine decides it: the ``n``-th
vehicle to enter (over all lanes, in the order SUMO inserts them, by schedule within a step) is a CAV when
:func:`wavebench.sim.penetration.cav_mask` says so for ``n``, so exactly ``round(n p)`` of the
first ``n`` inserted vehicles are CAVs whatever queues form at the entrance. Deciding in the
routes file instead, in schedule order, puts the CAVs where the schedule's lane cycle puts them:
at 5 and 10 % every CAV of a five-lane road fell in lane 4, whose entrance then jammed behind them
and took almost no vehicles (``docs/sumo.md``, "Penetration"). SUMO's ids are therefore neutral
(``veh_<k>``, ``k`` the schedule index) and :class:`EntryNames` gives each vehicle its contract
name (``human_12``, ``av_3``, counted per type) on entry; a CAV is switched to the ``av`` vehicle
type, identical to ``human`` but red in sumo-gui.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wavebench.core.scenarios import Scenario
from wavebench.sim.car_following import IDMParams
from wavebench.sim.penetration import cav_mask
from wavebench.sim.sumo.network import RING_EDGES, Network

HUMAN_PREFIX = "human"
CAV_PREFIX = "av"
#: Prefix of SUMO's own vehicle ids (the contract name is given on entry).
SUMO_PREFIX = "veh"

#: [m/s^2] the emergency deceleration SUMO may assume for a vehicle (its passenger default).
EMERGENCY_DECEL = 9.0
#: [m/s] a vehicle type's top speed: above every scenario speed limit and the IDM's v0.
MAX_SPEED = 40.0

#: SUMO colours: humans white, CAVs red, so CAVs stand out in sumo-gui.
_COLORS = {HUMAN_PREFIX: "1,1,1", CAV_PREFIX: "1,0,0"}


@dataclass(frozen=True)
class Demand:
    """The routes file and what the backend needs to know about the vehicles in it.

    Attributes:
        path: the ``.rou.xml`` file.
        ids: every vehicle's SUMO id in schedule order (a road's whole schedule, a ring's fleet);
            the index of an id in it is the vehicle's schedule index.
    """

    path: Path
    ids: tuple[str, ...]


@dataclass
class EntryNames:
    """Contract names and CAV flags, given to vehicles in the order they enter.

    Attributes:
        penetration: [-] share of CAVs in [0, 1].
        entered: vehicles named so far.
    """

    penetration: float
    entered: int = 0
    _counts: dict[str, int] = field(default_factory=lambda: {HUMAN_PREFIX: 0, CAV_PREFIX: 0})

    def __post_init__(self) -> None:
        cav_mask(1, self.penetration)  # validates the range before anything runs

    def name(self, n: int) -> tuple[list[str], np.ndarray]:
        """Names and CAV flags of the next ``n`` vehicles to enter, in their entry order."""
        cav = cav_mask(np.arange(self.entered, self.entered + n), self.penetration)
        self.entered += n
        names = []
        for is_cav in cav.tolist():
            prefix = CAV_PREFIX if is_cav else HUMAN_PREFIX
            names.append(f"{prefix}_{self._counts[prefix]}")
            self._counts[prefix] += 1
        return names, cav


def _vtypes(human: IDMParams, length: float) -> str:
    lines = []
    for prefix, color in _COLORS.items():
        # SUMO's own IDM with the human parameters only judges whether an insertion or a lane
        # change is safe; every speed is set from our side each step.
        lines.append(
            f'  <vType id="{prefix}" carFollowModel="IDM" accel="{human.a}" decel="{human.b}" '
            f'emergencyDecel="{EMERGENCY_DECEL}" tau="{human.T}" minGap="{human.s0}" delta="{human.delta}" '
            f'length="{length}" maxSpeed="{MAX_SPEED}" speedFactor="1" speedDev="0" color="{color}"/>'
        )
    return "\n".join(lines)


def _vehicle(k: int, attrs: str) -> str:
    return f'  <vehicle id="{SUMO_PREFIX}_{k}" type="{HUMAN_PREFIX}" {attrs}/>'


def arrivals(lanes: int, rate: float, duration: float, jitter: float,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Arrival times and lanes of a road's demand before ``duration``, sorted by (time, lane).

    The process of :class:`wavebench.sim.inflow.Inflow`: lane ``l`` first at ``l / lanes`` of the
    mean headway ``3600 / rate``, then headways stretched by ``1 + jitter U(-1, 1)``.

    Args:
        lanes: number of lanes.
        rate: [veh/h/lane] mean demand.
        duration: [s] arrivals at or after this time are left out.
        jitter: [-] relative spread of the headways, in [0, 1).
        rng: generator the stretches are drawn from (one per headway, headway by headway,
            lane by lane within a headway).

    Returns:
        ``(t, lane)``: [s] arrival times and lane indices.
    """
    if not 0.0 <= jitter < 1.0:
        raise ValueError(f"inflow jitter must lie in [0, 1), got {jitter!r}")
    headway = 3600.0 / rate  # [s]
    # Enough headways per lane to pass ``duration`` even if every one were as short as allowed.
    count = int(math.ceil(duration / (headway * (1.0 - jitter)))) + 1
    stretch = 1.0 + jitter * rng.uniform(-1.0, 1.0, (count - 1, lanes))
    first = np.arange(lanes) / lanes * headway
    times = np.vstack((first, first + np.cumsum(headway * stretch, axis=0)))
    lane = np.broadcast_to(np.arange(lanes), times.shape)
    keep = times < duration
    t, lane = times[keep], lane[keep]
    order = np.lexsort((lane, t))
    return t[order], lane[order]


def _road(scenario: Scenario, network: Network, duration: float, jitter: float,
          rng: np.random.Generator) -> tuple[int, list[str]]:
    t, lane = arrivals(scenario.lanes, scenario.inflow_veh_per_hour_per_lane, duration, jitter, rng)
    lines = [f'  <route id="main" edges="{" ".join(network.edges)}"/>']
    for k, (tk, lk) in enumerate(zip(t.tolist(), lane.tolist(), strict=True)):
        lines.append(_vehicle(k, f'route="main" depart="{tk:.3f}" departLane="{lk}" '
                                 f'departPos="base" departSpeed="{scenario.entry_speed}"'))
    return len(t), lines


def _ring(scenario: Scenario, network: Network, duration: float, jitter: np.ndarray,
          speed: float) -> tuple[int, list[str]]:
    length = scenario.length
    edge_len = length / RING_EDGES
    loops = int(math.ceil(duration * MAX_SPEED / length)) + 2
    lines = []
    for k in range(RING_EDGES):
        order = [network.edges[(k + j) % RING_EDGES] for j in range(RING_EDGES)]
        lines.append(f'  <route id="loop_{k}" edges="{" ".join(order)}" repeat="{loops}"/>')
    spacing = length / scenario.n_vehicles
    for i in range(scenario.n_vehicles):
        # Fronts one vehicle length past each (jittered) slot start, so no rear hangs over the
        # start of the first edge. SUMO's insertion checks are off: its IDM would refuse the
        # equilibrium speed at this spacing (it wants s0 + vT), which our fail-safe accepts.
        s = (i * spacing + jitter[i] + scenario.vehicle_length) % length
        edge = min(int(s // edge_len), RING_EDGES - 1)
        lines.append(_vehicle(i, f'route="loop_{edge}" depart="0" departPos="{s - edge * edge_len:.4f}" '
                                 f'departSpeed="{speed:.6f}" departLane="0" insertionChecks="none"'))
    return scenario.n_vehicles, lines


def write_demand(scenario: Scenario, network: Network, workdir: Path, *, duration: float,
                 human: IDMParams, rng: np.random.Generator | None = None, inflow_jitter: float = 0.0,
                 ring_jitter: np.ndarray | None = None, ring_speed: float = 0.0) -> Demand:
    """Write the routes file for ``scenario`` on ``network``.

    Args:
        scenario: the scenario (demand, entry speed, fleet size, vehicle length).
        network: the network built for it by :func:`wavebench.sim.sumo.network.build_network`.
        workdir: directory for ``demand.rou.xml``.
        duration: [s] simulated time; a road schedules arrivals up to it.
        human: the human drivers' IDM parameters (SUMO's insertion and lane-change safety).
        rng: the run's generator, for a road's headway stretches; a road needs it when
            ``inflow_jitter`` > 0.
        inflow_jitter: [-] relative spread of a road's headways, in [0, 1).
        ring_jitter: [m] shift of each ring vehicle from its even slot; none when None.
        ring_speed: [m/s] initial speed of the ring vehicles.
    """
    if scenario.kind == "ring":
        jitter = np.zeros(scenario.n_vehicles) if ring_jitter is None else np.asarray(ring_jitter, float)
        count, body = _ring(scenario, network, duration, jitter, ring_speed)
    else:
        if rng is None and inflow_jitter > 0:
            raise ValueError("a jittered inflow needs the run's generator (rng)")
        count, body = _road(scenario, network, duration, inflow_jitter, rng or np.random.default_rng(0))
    path = Path(workdir) / "demand.rou.xml"
    path.write_text("<routes>\n" + _vtypes(human, scenario.vehicle_length) + "\n" + "\n".join(body) + "\n</routes>\n")
    return Demand(path=path, ids=tuple(f"{SUMO_PREFIX}_{k}" for k in range(count)))
