"""Batch mode: many ring runs (seeds and/or parameter sets) advanced together in one array.

A sweep over seeds or human-driver parameters on a single-lane ring is embarrassingly parallel,
and the per-step Python overhead of one 22-car ring dwarfs its arithmetic. Here ``B`` rings are
stacked into ``(B, n)`` arrays and stepped by the same vectorised code, so the overhead is paid
once per step for all of them.

Each ring ``r`` has its own ``Generator(PCG64(seeds[r]))`` and draws its initial jitter and its
noise in the same order as :class:`wavebench.sim.engine.Engine` does (noise in blocks of steps, which
yields the same stream), so ring ``r`` of a batch reproduces ``Engine(scenario, seed=seeds[r])``
with the same parameters. Vehicles never pass each other on a ring, so each vehicle's leader is
fixed: the next one around the circuit.
"""

from __future__ import annotations

import time
import types
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from wavebench.core.scenarios import Scenario, get_scenario
from wavebench.sim.car_following import get_model
from wavebench.sim.controllers.base import Controller, Observation
from wavebench.sim.engine import EngineParams, equilibrium_speed
from wavebench.sim.failsafe import SafetyBounds, bound_accel, safe_accel
from wavebench.sim.kinematics import ballistic_step
from wavebench.sim.noise import make_rng
from wavebench.sim.penetration import cav_mask

#: Steps of noise drawn per generator call (amortises the per-ring call overhead).
NOISE_BLOCK = 64


@dataclass(frozen=True)
class BatchResult:
    """Per-step summaries of a batch (arrays indexed ``[step, ring]``, step 0 = the start).

    Attributes:
        t: [s] time of each step, shape ``(steps + 1,)``.
        mean_speed: [m/s] mean speed over each ring's vehicles.
        std_speed: [m/s] standard deviation of the speeds across each ring's vehicles.
        min_speed: [m/s] slowest vehicle of each ring.
        min_gap: [m] smallest gap of each ring.
        speeds: [m/s] every vehicle's speed, ``[step, ring, vehicle]``, if requested.
        positions: [m] every vehicle's arc-length position, ``[step, ring, vehicle]``, if requested.
        vehicle_updates: vehicle-steps simulated.
        wall_s: [s] wall-clock time of the stepping.
    """

    t: np.ndarray
    mean_speed: np.ndarray
    std_speed: np.ndarray
    min_speed: np.ndarray
    min_gap: np.ndarray
    speeds: np.ndarray | None
    positions: np.ndarray | None
    vehicle_updates: int
    wall_s: float

    @property
    def updates_per_s(self) -> float:
        """Vehicle-updates per wall-clock second."""
        return self.vehicle_updates / self.wall_s if self.wall_s > 0 else float("inf")


def _stacked(model_params: Sequence[object], b: int) -> types.SimpleNamespace:
    """Parameter sets as one namespace of ``(B, 1)`` arrays (broadcast over each ring's vehicles)."""
    names = [f.name for f in fields(model_params[0])]
    sets = list(model_params) if len(model_params) == b else list(model_params) * b
    return types.SimpleNamespace(**{k: np.array([float(getattr(p, k)) for p in sets])[:, None] for k in names})


def simulate_batch(
    scenario: str | Scenario = "ring-22-v1",
    seeds: Sequence[int] = (0,),
    human_params: Sequence[object] | None = None,
    controller: Controller | None = None,
    penetration: float = 0.0,
    duration: float | None = None,
    human_model: str = "idm",
    params: EngineParams | None = None,
    bounds: SafetyBounds | None = None,
    record: bool = False,
) -> BatchResult:
    """Run ``B = len(seeds)`` rings of ``scenario`` at once.

    Args:
        scenario: a ring scenario (id or object).
        seeds: one seed per ring.
        human_params: one parameter set of ``human_model`` per ring, or a single one for all;
            the model's defaults when None.
        controller: CAV controller shared by all rings (it sees the CAVs of all rings at once;
            ``Observation.vid`` is ``ring * n + index``), or None for all-human rings.
        penetration: [-] CAV share per ring (ignored without a controller).
        duration: [s] simulated time; the scenario's warm-up plus horizon when None.
        human_model: registered car-following model name.
        params: engine settings (noise, initial perturbation).
        bounds: fail-safe bounds.
        record: keep every vehicle's speed and position at every step (memory ``~16 B n steps``).

    Returns:
        Per-step summaries, and the full speeds and positions if ``record``.
    """
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if sc.kind != "ring" or sc.lanes != 1:
        raise ValueError(f"Scenario {sc.id!r}: batch mode runs single-lane rings only")
    params = params or EngineParams()
    bounds = bounds or SafetyBounds()
    model = get_model(human_model)
    sets = list(human_params) if human_params is not None else [model.params()]
    b, n = len(seeds), sc.n_vehicles
    if b == 0:
        raise ValueError("simulate_batch needs at least one seed")
    if len(sets) not in (1, b):
        raise ValueError(f"human_params has {len(sets)} sets for {b} seeds; give 1 or {b}")
    p = _stacked(sets, b)
    limit = float(sc.segments[0].speed_limit)
    if hasattr(p, "v0"):
        p.v0 = np.minimum(p.v0, limit)
    dt, length, ring = float(sc.dt), float(sc.vehicle_length), float(sc.length)
    total = float(sc.duration if duration is None else duration)
    steps = int(round(total / dt))

    spacing = ring / n
    rngs = [make_rng(int(s)) for s in seeds]
    jitter = np.stack([g.uniform(-1.0, 1.0, n) for g in rngs]) * params.ring_perturbation
    x = (np.arange(n) * spacing + jitter) % ring
    v = np.broadcast_to(equilibrium_speed(model, p, np.full((b, 1), spacing - length), limit), (b, n)).copy()
    share = penetration if controller is not None else 0.0
    cav = np.broadcast_to(cav_mask(n, share), (b, n))
    std = np.where(cav, params.cav_noise_std, params.noise_std)
    cav_idx = np.flatnonzero(cav)
    vid = np.arange(b * n).reshape(b, n)
    if controller is not None:
        controller.reset()

    shape = (steps + 1, b)
    mean_v, std_v, min_v, min_g = (np.empty(shape) for _ in range(4))
    speeds = np.empty((steps + 1, b, n)) if record else None
    positions = np.empty((steps + 1, b, n)) if record else None
    noise = np.empty((0, b, n))

    def gaps(x: np.ndarray) -> np.ndarray:
        return (np.roll(x, -1, axis=1) - x) % ring - length

    def summarise(k: int, x: np.ndarray, v: np.ndarray, gap: np.ndarray) -> None:
        mean_v[k] = v.mean(axis=1)
        std_v[k] = v.std(axis=1)
        min_v[k] = v.min(axis=1)
        min_g[k] = gap.min(axis=1)
        if record:
            speeds[k] = v
            positions[k] = x

    gap = gaps(x)
    summarise(0, x, v, gap)
    started = time.perf_counter()
    for k in range(steps):
        if k % NOISE_BLOCK == 0:
            m = min(NOISE_BLOCK, steps - k)
            noise = np.stack([g.standard_normal((m, n)) for g in rngs], axis=1)
        v_lead = np.roll(v, -1, axis=1)
        raw = model.accel(gap, v, v_lead - v, p)
        if cav_idx.size:
            flat = (gap.ravel()[cav_idx], v.ravel()[cav_idx], v_lead.ravel()[cav_idx])
            obs = Observation(t=k * dt, dt=dt, vid=vid.ravel()[cav_idx], gap=flat[0], v=flat[1], v_lead=flat[2],
                              has_leader=np.ones(cav_idx.size, dtype=bool),
                              speed_limit=np.full(cav_idx.size, limit))
            raw.ravel()[cav_idx] = np.asarray(controller.accel(obs), dtype=float)
        noisy = raw + noise[k % NOISE_BLOCK] * std
        a = bound_accel(noisy, safe_accel(gap, v, v_lead, dt, bounds), v, dt, bounds, limit)
        dx, v = ballistic_step(v, a, dt)
        x = (x + dx) % ring
        gap = gaps(x)
        summarise(k + 1, x, v, gap)
    wall = time.perf_counter() - started
    return BatchResult(t=np.arange(steps + 1) * dt, mean_speed=mean_v, std_speed=std_v, min_speed=min_v,
                       min_gap=min_g, speeds=speeds, positions=positions, vehicle_updates=b * n * steps,
                       wall_s=wall)
