"""SUMO demand for a scenario: vehicle types, routes and every vehicle with its id.

Vehicles are written one by one rather than as ``<flow>`` elements because the id carries the
type (``human_12``, ``av_19``: the contract's prefixes) and SUMO cannot rename a flow's vehicles.

- Road: per lane a vehicle every ``3600 / q`` s, lane ``l`` starting at ``l / lanes`` of that
  headway (as in the numpy engine's inflow), entering at the scenario's entry speed in its lane. SUMO inserts a vehicle only when it is safe under the
  vehicle type's car-following model (here SUMO's IDM with the human parameters) and otherwise
  keeps it waiting; ``--eager-insert`` lets the other lanes go on inserting meanwhile.
- Ring: the vehicles start evenly spaced (each shifted by a small jitter) at the equilibrium speed
  of that spacing, as in the numpy engine, each on a route that starts on its edge and goes
  around the circuit ``repeat`` times, more than it can drive in the run at the speed limit.

CAVs are chosen in insertion order by :func:`wavebench.sim.penetration.cav_mask`, as in the numpy engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wavebench.core.scenarios import Scenario
from wavebench.sim.car_following import IDMParams
from wavebench.sim.penetration import cav_mask
from wavebench.sim.sumo.network import RING_EDGES, Network

HUMAN_PREFIX = "human"
CAV_PREFIX = "av"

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
        ids: every vehicle's id in insertion order (a road's whole schedule, a ring's fleet).
    """

    path: Path
    ids: tuple[str, ...]

    @property
    def n_cav(self) -> int:
        """How many of the vehicles are CAVs."""
        return sum(1 for i in self.ids if i.startswith(CAV_PREFIX + "_"))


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


def vehicle_ids(cav: np.ndarray) -> tuple[str, ...]:
    """Ids in insertion order, counted per type as the numpy engine does (``human_0``, ``av_0``)."""
    counts = {HUMAN_PREFIX: 0, CAV_PREFIX: 0}
    ids = []
    for is_cav in cav.tolist():
        prefix = CAV_PREFIX if is_cav else HUMAN_PREFIX
        ids.append(f"{prefix}_{counts[prefix]}")
        counts[prefix] += 1
    return tuple(ids)


def _vehicle(vid: str, attrs: str) -> str:
    return f'  <vehicle id="{vid}" type="{vid.split("_", 1)[0]}" {attrs}/>'


def _road(scenario: Scenario, network: Network, duration: float,
          penetration: float) -> tuple[tuple[str, ...], list[str]]:
    headway = 3600.0 / scenario.inflow_veh_per_hour_per_lane  # [s] between insertions in one lane
    per_lane = int(math.floor(duration / headway)) + 1
    # Lanes offset by a fraction of the headway, as the numpy engine's inflow does, so the lanes
    # do not all insert in the same step.
    offset = headway / scenario.lanes
    departs = sorted((j * headway + lane * offset, lane) for j in range(per_lane)
                     for lane in range(scenario.lanes) if j * headway + lane * offset < duration)
    ids = vehicle_ids(cav_mask(len(departs), penetration))
    lines = [f'  <route id="main" edges="{" ".join(network.edges)}"/>']
    for vid, (t, lane) in zip(ids, departs, strict=True):
        lines.append(_vehicle(vid, f'route="main" depart="{t:.3f}" departLane="{lane}" '
                                   f'departPos="base" departSpeed="{scenario.entry_speed}"'))
    return ids, lines


def _ring(scenario: Scenario, network: Network, duration: float, penetration: float,
          jitter: np.ndarray, speed: float) -> tuple[tuple[str, ...], list[str]]:
    length = scenario.length
    edge_len = length / RING_EDGES
    loops = int(math.ceil(duration * MAX_SPEED / length)) + 2
    lines = []
    for k in range(RING_EDGES):
        order = [network.edges[(k + j) % RING_EDGES] for j in range(RING_EDGES)]
        lines.append(f'  <route id="loop_{k}" edges="{" ".join(order)}" repeat="{loops}"/>')
    ids = vehicle_ids(cav_mask(scenario.n_vehicles, penetration))
    spacing = length / scenario.n_vehicles
    for i, vid in enumerate(ids):
        # Fronts one vehicle length past each (jittered) slot start, so no rear hangs over the
        # start of the first edge. SUMO's insertion checks are off: its IDM would refuse the
        # equilibrium speed at this spacing (it wants s0 + vT), which our fail-safe accepts.
        s = (i * spacing + jitter[i] + scenario.vehicle_length) % length
        edge = min(int(s // edge_len), RING_EDGES - 1)
        lines.append(_vehicle(vid, f'route="loop_{edge}" depart="0" departPos="{s - edge * edge_len:.4f}" '
                                   f'departSpeed="{speed:.6f}" departLane="0" insertionChecks="none"'))
    return ids, lines


def write_demand(scenario: Scenario, network: Network, workdir: Path, *, duration: float,
                 penetration: float, human: IDMParams, ring_jitter: np.ndarray | None = None,
                 ring_speed: float = 0.0) -> Demand:
    """Write the routes file for ``scenario`` on ``network``.

    Args:
        scenario: the scenario (demand, entry speed, fleet size, vehicle length).
        network: the network built for it by :func:`wavebench.sim.sumo.network.build_network`.
        workdir: directory for ``demand.rou.xml``.
        duration: [s] simulated time; a road schedules insertions up to it.
        penetration: share of CAVs in [0, 1].
        human: the human drivers' IDM parameters (SUMO's insertion and lane-change safety).
        ring_jitter: [m] shift of each ring vehicle from its even slot; none when None.
        ring_speed: [m/s] initial speed of the ring vehicles.
    """
    if scenario.kind == "ring":
        jitter = np.zeros(scenario.n_vehicles) if ring_jitter is None else np.asarray(ring_jitter, float)
        ids, body = _ring(scenario, network, duration, penetration, jitter, ring_speed)
    else:
        ids, body = _road(scenario, network, duration, penetration)
    path = Path(workdir) / "demand.rou.xml"
    path.write_text("<routes>\n" + _vtypes(human, scenario.vehicle_length) + "\n" + "\n".join(body) + "\n</routes>\n")
    return Demand(path=path, ids=ids)
