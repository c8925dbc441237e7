"""Running a scenario on the numpy engine: the Python API behind ``wavebench simulate``.

Parameters are given as one flat mapping, the way ``--param K=V`` spells them:

- ``v_des=5`` (no prefix): a parameter of the CAV controller;
- ``human.T=1.2``: a parameter of the human car-following model (``wavebench.sim.car_following``);
- ``lc.politeness=0.5``: MOBIL lane changing (:class:`wavebench.sim.lanechange.MobilParams`);
- ``failsafe.max_decel=6``: fail-safe bounds (:class:`wavebench.sim.failsafe.SafetyBounds`);
- ``engine.noise_std=0.2``: engine settings (:class:`wavebench.sim.engine.EngineParams`).

Unknown names and values that do not convert raise ``ValueError`` naming them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wavebench.core.scenarios import Scenario, get_scenario
from wavebench.core.version import VERSION
from wavebench.sim.car_following import make_model_params
from wavebench.sim.controllers import Controller, make_controller
from wavebench.sim.engine import Engine, EngineParams
from wavebench.sim.failsafe import SafetyBounds
from wavebench.sim.lanechange import MobilParams
from wavebench.sim.params import params_from_overrides
from wavebench.sim.provenance import run_record
from wavebench.sim.recorder import Recorder
from wavebench.sim.trajectory import TrajectoryWriter

#: ``progress(simulated_s, total_s)``, called every few simulated seconds.
Progress = Callable[[float, float], None]

#: Parameter prefixes and what they address.
PREFIXES = ("human", "lc", "failsafe", "engine")


@dataclass(frozen=True)
class RunInfo:
    """What a finished run reports.

    Attributes:
        scenario: scenario id.
        controller: controller name, or None for the all-human baseline.
        penetration: [-] CAV share used.
        seed: random seed.
        duration: [s] simulated time.
        steps: time steps simulated.
        vehicles: distinct vehicles that were on the road.
        cavs: distinct CAVs among them.
        rows: trajectory rows written (0 without an output file).
        vehicle_updates: vehicle-steps simulated.
        wall_s: [s] wall-clock time of the run.
        lane_changes: lane changes made; None when the simulator made them itself (SUMO).
        inserted: vehicles that entered (road scenarios); None when the simulator inserted them.
        delayed: vehicles whose entry was delayed because it was not yet safe; None likewise.
        out: the trajectory file, or None.
        collisions: collisions the simulator detected (0 in a correct run; our fail-safe
            excludes them in the numpy engine, SUMO reports any it sees).
    """

    scenario: str
    controller: str | None
    penetration: float
    seed: int
    duration: float
    steps: int
    vehicles: int
    cavs: int
    rows: int
    vehicle_updates: int
    wall_s: float
    lane_changes: int | None
    inserted: int | None
    delayed: int | None
    out: Path | None
    collisions: int = 0

    @property
    def updates_per_s(self) -> float:
        """Vehicle-updates per wall-clock second."""
        return self.vehicle_updates / self.wall_s if self.wall_s > 0 else float("inf")


def split_params(params: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Group ``--param`` keys by prefix: ``{"controller": {...}, "human": {...}, "lc": ..., ...}``.

    Raises:
        ValueError: for an unknown prefix.
    """
    groups: dict[str, dict[str, Any]] = {"controller": {}, **{p: {} for p in PREFIXES}}
    for key, value in params.items():
        prefix, dot, name = key.partition(".")
        if not dot:
            groups["controller"][key] = value
        elif prefix in PREFIXES:
            groups[prefix][name] = value
        else:
            raise ValueError(f"--param {key}: unknown prefix {prefix!r}; use one of {', '.join(PREFIXES)} "
                             "or no prefix for the controller")
    return groups


def build_engine(
    scenario: str | Scenario,
    controller: str | Controller | None = None,
    penetration: float = 0.05,
    params: Mapping[str, Any] | None = None,
    seed: int = 0,
    human_model: str = "idm",
) -> Engine:
    """An :class:`~wavebench.sim.engine.Engine` set up from the API's arguments (see :func:`simulate`)."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    groups = split_params(params or {})
    if isinstance(controller, str):
        ctrl = make_controller(controller, groups["controller"])
    else:
        if groups["controller"]:
            what = "a controller instance" if controller is not None else "no controller"
            raise ValueError(f"controller parameters {sorted(groups['controller'])} given with {what}")
        ctrl = controller
    return Engine(
        sc,
        human_model=human_model,
        human_params=make_model_params(human_model, groups["human"]),
        controller=ctrl,
        penetration=penetration,
        seed=seed,
        params=params_from_overrides(EngineParams, groups["engine"]),
        bounds=params_from_overrides(SafetyBounds, groups["failsafe"]),
        mobil=params_from_overrides(MobilParams, groups["lc"]),
    )


def simulate(
    scenario: str | Scenario,
    controller: str | Controller | None = None,
    penetration: float = 0.05,
    params: Mapping[str, Any] | None = None,
    seed: int = 0,
    duration: float | None = None,
    out: str | Path | None = None,
    progress: Progress | None = None,
    human_model: str = "idm",
    chunk_rows: int = 200_000,
    compact: bool = False,
) -> RunInfo:
    """Run a scenario on the numpy engine and stream its trajectory to ``out``.

    Args:
        scenario: scenario id (``ring-22-v1``) or a :class:`~wavebench.core.scenarios.Scenario`.
        controller: registered controller name or instance; None runs the all-human baseline.
        penetration: [-] share of CAVs, spread evenly (ignored without a controller).
        params: ``--param`` overrides, see the module docstring.
        seed: random seed; equal seeds give identical trajectory files.
        duration: [s] simulated time; the scenario's warm-up plus horizon when None.
        out: ``.parquet`` or ``.csv`` trajectory file; None simulates without writing.
        progress: called as ``progress(simulated_s, total_s)``.
        human_model: registered car-following model of the human drivers.
        chunk_rows: rows per written chunk (bounds the memory).
        compact: write Parquet in the compact form (``wavebench.core.compact``; the CLI's
            default); plain float64 Parquet when False.

    Returns:
        Counts and timing of the run.
    """
    started = time.perf_counter()
    engine = build_engine(scenario, controller, penetration, params, seed, human_model)
    sc = engine.scenario
    total = float(sc.duration if duration is None else duration)
    if not total > 0:
        raise ValueError(f"duration must be > 0 s, got {total}")
    steps = int(round(total / engine.dt))
    report_every = max(1, int(round(5.0 / engine.dt)))
    updates = 0
    rows = 0

    def loop(recorder: Recorder | None) -> None:
        nonlocal updates
        if recorder is not None:
            recorder.add(engine.t, engine.rows(), engine.names)
        for k in range(1, steps + 1):
            updates += engine.n
            engine.step()
            if recorder is not None:
                recorder.add(engine.t, engine.rows(), engine.names)
            if progress is not None and (k % report_every == 0 or k == steps):
                progress(k * engine.dt, steps * engine.dt)
        if recorder is not None:
            recorder.flush(engine.names)

    if out is None:
        loop(None)
    else:
        record = run_record(scenario=sc, engine="numpy", engine_version=VERSION, controller=engine.controller,
                            penetration=engine.penetration, seed=seed, duration=steps * engine.dt,
                            human_model=human_model, human_params=engine.human_params, lc=engine.mobil,
                            failsafe=engine.bounds, engine_params=engine.params)
        with TrajectoryWriter(out, chunk_rows=chunk_rows, provenance=record, compact=compact) as writer:
            loop(Recorder(writer, engine.road, chunk_rows))
        rows = writer.rows
    inflow = engine.inflow
    name = engine.controller.name if engine.controller is not None else None
    return RunInfo(
        scenario=sc.id,
        controller=name or None,
        penetration=engine.penetration,
        seed=seed,
        duration=steps * engine.dt,
        steps=steps,
        vehicles=len(engine.names),
        cavs=sum(1 for n in engine.names if n.startswith("av_")),
        rows=rows,
        vehicle_updates=updates,
        wall_s=time.perf_counter() - started,
        lane_changes=engine.lane_change_count,
        inserted=inflow.inserted if inflow is not None else 0,
        delayed=inflow.delayed if inflow is not None else 0,
        out=Path(out) if out is not None else None,
    )
