"""The SUMO backend's step loop: SUMO moves, inserts and changes lanes; we decide every speed.

Each step, for every vehicle in the network (read through libsumo by direct calls, which beat
subscriptions under libsumo):

0. name the vehicles SUMO inserted in this step, in entry order, and choose the CAVs among them
   (:class:`wavebench.sim.sumo.demand.EntryNames`, the numpy engine's rule); CAVs keep their lane
   (lane-change mode 0) unless ``engine.cav_lane_change=1``, as in the numpy engine;
1. read speed, lane index, lane position, edge and odometer (and, on a road with grade, the
   slope, written as ``road_grade`` = tan(slope); it does not enter the dynamics);
2. find leaders and followers ourselves, vectorised: sort by (lane index, reference-line
   position); the next vehicle in the same lane is the leader (wrapping around on a ring). That
   is what SUMO's ``getLeader`` returns on these networks (one lane index across all edges), at a
   fraction of the cost, and it gives followers for free;
3. compute the command: the human IDM (desired speed capped at the edge's speed limit) plus
   Gaussian noise for humans, the named controller for CAVs, then the shared fail-safe of
   :mod:`wavebench.sim.failsafe` with the speed limit as cap;
4. apply it with ``setSpeed(v + a dt)``. Every vehicle runs with speed mode 0, so SUMO's own
   safe-speed, acceleration and speed-limit checks are off and our command is what happens (the
   fail-safe does their job, identically in both engines). SUMO's collision check stays on
   (``--collision.action warn``) and counts any collision into ``RunInfo.collisions`` (:class:`wavebench.sim.run.RunInfo`).

The trajectory carries the run's ``wavebench.run`` provenance record (engine ``sumo``, SUMO's own
version, the controller, human IDM, fail-safe and engine parameters in force).

With ``--step-method.ballistic`` SUMO advances a vehicle by ``(v + v') dt / 2`` when told its next
speed is ``v'``: the same ballistic scheme as the numpy engine.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from wavebench.core.scenarios import Scenario, get_scenario
from wavebench.sim.car_following import IDMParams, get_model, idm_accel
from wavebench.sim.controllers import Controller, Observation, make_controller
from wavebench.sim.engine import EngineParams, equilibrium_speed
from wavebench.sim.failsafe import SafetyBounds, apply_failsafe
from wavebench.sim.noise import accel_noise, make_rng
from wavebench.sim.params import params_from_overrides
from wavebench.sim.provenance import run_record
from wavebench.sim.road import Road
from wavebench.sim.run import RunInfo, split_params
from wavebench.sim.sumo.demand import CAV_PREFIX, HUMAN_PREFIX, Demand, EntryNames, write_demand
from wavebench.sim.sumo.install import require_libsumo
from wavebench.sim.sumo.network import Network, build_network
from wavebench.sim.sumo.trajectory import StepRows
from wavebench.sim.trajectory import TrajectoryWriter

#: [s] SUMO never teleports a vehicle stuck in a jam (its default would after 300 s).
_NO_TELEPORT = "-1"
#: SUMO lane-change mode of a CAV that keeps its lane (``engine.cav_lane_change=0``, as in the
#: numpy engine): no strategic, cooperative, speed-gain or keep-right changes.
_KEEP_LANE = 0
#: ``EngineParams`` fields the SUMO backend does not honour, because SUMO does that job itself:
#: they must keep their defaults (``insert_decel``: SUMO's IDM judges when an insertion is safe).
_NOT_HONOURED = ("insert_decel",)

def sumo_version(ls: Any) -> str:
    """SUMO's own version string as libsumo reports it, e.g. ``"SUMO 1.28.0"``."""
    return str(ls.getVersion()[1])


def _sumo_args(network: Network, routes: Path, scenario: Scenario, seed: int) -> list[str]:
    return [
        "sumo", "--net-file", str(network.path), "--route-files", str(routes),
        "--step-length", f"{scenario.dt}", "--step-method.ballistic", "true",
        "--seed", str(seed), "--eager-insert", "true", "--time-to-teleport", _NO_TELEPORT,
        "--collision.action", "warn", "--collision.check-junctions", "true",
        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
    ]




class _SumoLaneNeighbours:
    """Leaders and followers of all vehicles from one vectorised sort."""

    def __init__(self, lane: np.ndarray, s: np.ndarray, ring_length: float | None) -> None:
        n = len(s)
        order = np.lexsort((s, lane))
        same_next = np.zeros(n, dtype=bool)
        same_next[:-1] = lane[order][1:] == lane[order][:-1]
        leader = np.full(n, -1)
        leader[order[:-1][same_next[:-1]]] = order[1:][same_next[:-1]]
        lead_s = np.full(n, np.inf)
        has = leader >= 0
        lead_s[has] = s[leader[has]]
        if ring_length is not None and n:
            # The front vehicle of each lane follows that lane's rearmost one, a circuit ahead.
            first = np.ones(n, dtype=bool)
            first[1:] = lane[order][1:] != lane[order][:-1]
            last = ~same_next
            heads, tails = order[last], order[first]
            leader[heads] = tails
            lead_s[heads] = s[tails] + ring_length
        follower = np.full(n, -1)
        has = leader >= 0
        follower[leader[has]] = np.flatnonzero(has)
        self.leader, self.follower, self.lead_s = leader, follower, lead_s


def run(
    scenario: Scenario | str,
    *,
    controller: str | Controller | None = None,
    penetration: float = 0.05,
    params: Mapping[str, Any] | None = None,
    seed: int = 0,
    duration: float | None = None,
    out: Path,
    progress: Callable[[float, float], None] | None = None,
    human: IDMParams | None = None,
    bounds: SafetyBounds | None = None,
    workdir: Path | None = None,
    compact: bool = False,
) -> RunInfo:
    """Run ``scenario`` on SUMO with our car-following and controller, writing a trajectory file.

    Args:
        scenario: a scenario or its id (``ring-22-v1``...).
        controller: CAV controller name (``follower-stopper``...) or instance; None means all
            vehicles are human (the baseline), whatever ``penetration`` says.
        penetration: share of CAVs in [0, 1], spread evenly in insertion order.
        params: ``--param K=V`` overrides as in :func:`wavebench.sim.run.simulate`: no prefix for the
            controller, ``human.`` for the human IDM, ``failsafe.`` for the fail-safe bounds,
            ``engine.`` for :class:`~wavebench.sim.engine.EngineParams` (noise, ring perturbation,
            anticipation, CAV lane changes, inflow jitter; ``insert_decel`` only at its default,
            SUMO judges insertions itself). ``lc.`` belongs to the numpy engine's MOBIL and is
            refused (SUMO changes lanes with LC2013).
        seed: seeds our acceleration noise and SUMO's random streams.
        duration: [s] simulated time; the scenario's warm-up plus horizon when None.
        out: trajectory file, ``.parquet`` or ``.csv``, in the contract's schema, with the run's
            ``wavebench.run`` provenance record (:func:`wavebench.sim.provenance.run_record`).
        progress: called as ``progress(simulated_s, total_s)`` every few simulated seconds.
        human: the human drivers' IDM parameters; the seed paper's (with ``human.`` overrides) when None.
        bounds: fail-safe bounds; defaults with ``failsafe.`` overrides when None.
        workdir: directory for the network and routes files; a temporary one when None.
        compact: write Parquet in the compact form (``wavebench.core.compact``); plain when False.

    Returns:
        Counts and timing of the run.

    Raises:
        SumoUnavailable: libsumo is not installed (``pip install wavebench[sumo]``).
        ValueError: bad penetration, duration or parameter.
    """
    started = time.perf_counter()
    ls = require_libsumo()
    scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
    total = float(scenario.duration if duration is None else duration)
    if not total > 0:
        raise ValueError(f"duration must be > 0 s, got {total}")
    groups = split_params(params or {})
    engine = params_from_overrides(EngineParams, groups["engine"])
    unused = sorted([f"lc.{k}" for k in groups["lc"]] +
                    [f"engine.{k}" for k in _NOT_HONOURED if getattr(engine, k) != getattr(EngineParams(), k)])
    if unused:
        raise ValueError(f"--param {', '.join(unused)}: not used by the SUMO backend (SUMO changes lanes "
                         "and inserts vehicles itself)")
    human = human or params_from_overrides(IDMParams, groups["human"])
    bounds = bounds or params_from_overrides(SafetyBounds, groups["failsafe"])
    ctrl = make_controller(controller, groups["controller"]) if isinstance(controller, str) else controller
    if ctrl is not None:
        ctrl.reset()
    share = float(penetration) if ctrl is not None else 0.0
    names = EntryNames(share)

    with tempfile.TemporaryDirectory(prefix="wavebench-sumo-") as tmp:
        work = Path(workdir) if workdir is not None else Path(tmp)
        network = build_network(scenario, work)
        rng = make_rng(seed)
        jitter, v_start = None, 0.0
        if scenario.kind == "ring":
            # The numpy engine's start: even slots shifted by a uniform jitter drawn first from
            # the run's generator, everybody at the equilibrium speed of the even spacing.
            spacing = scenario.length / scenario.n_vehicles
            jitter = rng.uniform(-1.0, 1.0, scenario.n_vehicles) * engine.ring_perturbation
            v_start = equilibrium_speed(get_model("idm"), human, spacing - scenario.vehicle_length,
                                        scenario.segments[0].speed_limit)
        # A road's headway stretches are drawn first from the run's generator instead.
        demand = write_demand(scenario, network, work, duration=total, human=human, rng=rng,
                              inflow_jitter=engine.inflow_jitter, ring_jitter=jitter, ring_speed=v_start)
        ls.start(_sumo_args(network, demand.path, scenario, seed))
        try:
            record = run_record(scenario=scenario, engine="sumo", engine_version=sumo_version(ls), controller=ctrl,
                                penetration=share, seed=seed, duration=int(round(total / scenario.dt)) * scenario.dt,
                                human_model="idm", human_params=human, failsafe=bounds, engine_params=engine)
            with TrajectoryWriter(Path(out), provenance=record, compact=compact) as sink:
                counts = _loop(ls, scenario, network, demand, names, ctrl, human, bounds, engine, rng, total,
                               sink, progress)
        finally:
            ls.close()
    rows, vehicles, cavs, collisions = counts
    return RunInfo(scenario=scenario.id, controller=getattr(ctrl, "name", None) or None, penetration=share,
                   seed=seed, duration=total, steps=int(round(total / scenario.dt)), vehicles=vehicles,
                   cavs=cavs, rows=rows, vehicle_updates=rows, wall_s=time.perf_counter() - started,
                   lane_changes=None, inserted=None, delayed=None, out=Path(out), collisions=collisions)


def _human_accel(gap: np.ndarray, v: np.ndarray, dv: np.ndarray, v0: np.ndarray, p: IDMParams) -> np.ndarray:
    """IDM with a per-vehicle desired speed ``v0`` [m/s] (the anticipated speed limit).

    ``idm_accel`` reads plain attributes, so a namespace carrying the ``v0`` array vectorises it;
    the frozen :class:`IDMParams` (validated once) holds the other fields.
    """
    return idm_accel(gap, v, dv, SimpleNamespace(**{**dataclasses.asdict(p), "v0": np.minimum(p.v0, v0)}))


def _loop(ls: Any, scenario: Scenario, network: Network, demand: Demand, names: EntryNames,
          ctrl: Controller | None, human: IDMParams, bounds: SafetyBounds, engine: EngineParams,
          rng: np.random.Generator, total: float, sink: TrajectoryWriter,
          progress: Callable[[float, float], None] | None) -> tuple[int, int, int, int]:
    veh = ls.vehicle
    dt = scenario.dt
    n_steps = int(round(total / dt))
    ring = network.kind == "ring"
    ring_length = network.length if ring else None
    flat = scenario.grade.flat
    length = scenario.vehicle_length
    lane_y = np.asarray(network.lane_y)
    # Humans anticipate a lower limit downstream exactly as in the numpy engine.
    road = Road.from_scenario(scenario, engine.anticipation_decel)
    segment_of = {e: (0 if ring else k) for k, e in enumerate(network.edges)}
    # Per-vehicle memory indexed by schedule order: the contract name and type given on entry,
    # the previous speed, and the four command stages of the step that ends at the next row
    # (rows carry the commands that brought the vehicle there, as the numpy engine's rows do; a
    # vehicle's first row has none).
    index = {vid: k for k, vid in enumerate(demand.ids)}
    n_all = len(demand.ids)
    prev_speed = np.full(n_all, np.nan)
    last_cmd = np.full((4, n_all), np.nan)
    seen = np.zeros(n_all, dtype=bool)
    name_of = np.empty(n_all, dtype=object)
    cav_of = np.zeros(n_all, dtype=bool)
    cav_std, human_std = engine.cav_noise_std, engine.noise_std
    collisions = rows = 0
    report_every = max(1, int(round(10.0 / dt)))

    for step in range(n_steps):
        ls.simulationStep()
        collisions += ls.simulation.getCollidingVehiclesNumber()
        departed = sorted(ls.simulation.getDepartedIDList(), key=index.__getitem__)
        if departed:
            # Named and typed in entry order, as the numpy engine's inflow does (demand.py).
            new = np.fromiter(map(index.__getitem__, departed), np.int64, len(departed))
            entry_names, entry_cav = names.name(len(departed))
            name_of[new], cav_of[new] = entry_names, entry_cav
            for vid, is_cav in zip(departed, entry_cav.tolist(), strict=True):
                if is_cav:
                    veh.setType(vid, CAV_PREFIX)
                    if not engine.cav_lane_change:
                        veh.setLaneChangeMode(vid, _KEEP_LANE)
                veh.setSpeedMode(vid, 0)
        ids = veh.getIDList()
        n = len(ids)
        t = round(step * dt, 2)  # SUMO's own output stamps this state with the step just executed
        if progress is not None and step % report_every == 0:
            progress(step * dt, total)
        if n == 0:
            continue

        k = np.fromiter(map(index.__getitem__, ids), np.int64, n)
        seen[k] = True
        v = np.fromiter(map(veh.getSpeed, ids), float, n)
        lane = np.fromiter(map(veh.getLaneIndex, ids), np.int64, n)
        pos = np.fromiter(map(veh.getLanePosition, ids), float, n)
        odo = np.fromiter(map(veh.getDistance, ids), float, n)
        edges = list(map(veh.getRoadID, ids))
        # SUMO's slope is the lane geometry's angle in degrees (positive uphill); read only on a
        # road with grade, where the network is laid out in 3-D (network.py).
        grade = None if flat else np.tan(np.radians(np.fromiter(map(veh.getSlope, ids), float, n)))
        s = np.fromiter((network.offsets[e] for e in edges), float, n) + pos
        seg = np.fromiter((segment_of[e] for e in edges), np.int64, n)
        limit = road.limits[seg]
        is_cav = cav_of[k]

        nb = _SumoLaneNeighbours(lane, s, ring_length)
        has_leader = nb.leader >= 0
        gap = nb.lead_s - s - length
        v_lead = np.where(has_leader, v[np.maximum(nb.leader, 0)], v)
        dv = v_lead - v

        sink.write(StepRows(
            t=t, ids=name_of[k].tolist(), x=s, y=np.zeros(n) if ring else lane_y[lane], speed=v,
            gap=np.where(has_leader, gap, np.nan), leader=nb.leader, follower=nb.follower,
            rel_speed=np.where(has_leader, dv, np.nan),
            accel_raw=last_cmd[0, k], accel_noise=last_cmd[1, k], accel_failsafe=last_cmd[2, k],
            accel_noise_failsafe=last_cmd[3, k], realized=(v - prev_speed[k]) / dt,
            edges=edges, lane=lane, distance=odo, lane_pos=pos, is_cav=is_cav, grade=grade,
        ).columns())
        rows += n

        raw = _human_accel(gap, v, dv, road.anticipated_limit(s, seg), human)
        if ctrl is not None and is_cav.any():
            c = np.flatnonzero(is_cav)
            obs = Observation(t=t, dt=dt, vid=k[c], gap=gap[c], v=v[c], v_lead=v_lead[c],
                              has_leader=has_leader[c], speed_limit=limit[c])
            raw[c] = np.asarray(ctrl.accel(obs), dtype=float)
        # Noise is a human trait (seed paper, sec. 2): CAVs execute their command exactly by default.
        noisy = raw + accel_noise(rng, np.where(is_cav, cav_std, human_std), n)
        applied = apply_failsafe(noisy, gap, v, v_lead, dt, bounds, v_cap=limit)
        last_cmd[:, k] = (raw, noisy, apply_failsafe(raw, gap, v, v_lead, dt, bounds, v_cap=limit), applied)
        prev_speed[k] = v
        for vid, u in zip(ids, np.maximum(v + applied * dt, 0.0).tolist(), strict=True):
            veh.setSpeed(vid, u)
    if progress is not None:
        progress(total, total)
    return rows, int(seen.sum()), int((seen & cav_of).sum()), collisions


__all__ = ["HUMAN_PREFIX", "RunInfo", "run", "sumo_version"]
