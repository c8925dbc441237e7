"""The synthetic cycles the fit samples FASTSim with, and one comparison on a drive cycle.

FASTSim steps through a speed trace and keeps drivetrain state between steps: its engine's
output may rise by at most ``fc_max_kw / fc_sec_to_peak_pwr`` per second (6 s from idle to full
power in the shipped vehicles), and the speed it achieves at one step is where the next starts.
A grid of isolated steady points (jump to a speed and acceleration in one step) would mostly
measure that ramp limit, so the fit drives FASTSim the way the validation cycles do, at 1 s
steps, over four kinds of synthetic cycle per grade (docs/energy-models.md, "Sampling"):

- **ramps**: a constant acceleration ``a`` over the whole speed range, after a warm-up hold (at
  rest before an acceleration, at top speed before a deceleration): each step is a sample
  ``(v, a)`` at a new speed, and the engine's output changes by only ``m a^2`` per second, well
  inside its ramp limit;
- **a staircase of cruises**: every speed of the grid held for a while (a = 0), reached at 0.5 m/s^2;
- **full throttle**: a target far above what the vehicle can reach, from rest: FASTSim then
  delivers the most it can at every speed, which is the acceleration limit a_max(v, g);
- **random driving** (``trip_cycle``): microtrips of accelerating, cruising, braking and stopping,
  so that the mixture of samples resembles driving (mostly gentle accelerations and cruising).

Every sample is read from the *achieved* trace (``CycleRun.samples``), so a step the vehicle could
not follow is still a true (v, a, g, fuel) point of FASTSim, just at a lower acceleration.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from wavebench.energy.fit.fastsim_runner import (
    DriveCycle,
    FastsimVehicle,
    load_cycle,
    run_cycle,
    step_samples,
)

#: The drive cycles of the validation (seed paper, Table 1: EPA cycles and the WLTC).
VALIDATION_CYCLES = ("udds", "hwfet", "us06", "wltc")


@dataclass(frozen=True)
class Grid:
    """What the fit drives FASTSim over.

    Attributes:
        name: ``coarse`` or ``fine``.
        accels: [m/s^2] accelerations of the ramps (each also run as a deceleration).
        grades: [rad] road grades; every kind of cycle is run on each.
        v_max: [m/s] top speed of the ramps and the staircase (the validation cycles stay below 37).
        cruise_step: [m/s] spacing of the staircase's speeds.
        hold_s: [s] warm-up hold before a ramp, and the time each cruise speed is held.
        full_throttle_s: [s] length of the full-throttle run.
        trip_s: [s] of random driving per grade (``trip_cycle``); 0 for none.
        trip_v_max: [m/s] fastest cruise of the random driving.
        trip_accel: [m/s^2] mean of the exponential part of its accelerations.
        trip_urban: share of its legs that go to an urban speed (2 .. 15 m/s) rather than 2 .. trip_v_max.
        seed: of the random driving (grade k uses seed + k).
        max_specific_power: [W/kg] the polynomial is fitted to the steps whose specific tractive
            power ``(a + 9.81 sin g) v`` is at most this (drive cycles stay below: US06 peaks at 47);
            beyond, FASTSim's fuel grows faster than the form can follow and would pull the fit
            away from where vehicles drive.
    """

    name: str
    accels: tuple[float, ...]
    grades: tuple[float, ...]
    v_max: float = 40.0
    cruise_step: float = 1.0
    hold_s: int = 10
    full_throttle_s: int = 90
    max_specific_power: float = 50.0
    trip_s: int = 0
    trip_v_max: float = 36.0
    trip_accel: float = 0.6
    trip_urban: float = 0.5
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


GRIDS: dict[str, Grid] = {
    "coarse": Grid("coarse", accels=(0.2, 0.5, 1.0, 2.0), grades=(-0.04, 0.0, 0.04), cruise_step=2.0, hold_s=6,
                   full_throttle_s=60, trip_s=3000),
    "fine": Grid("fine", accels=(0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.25, 1.5, 1.75, 2.0),
                 grades=(-0.04, -0.02, 0.0, 0.02, 0.04), trip_s=10000),
}


def get_grid(name: str) -> Grid:
    """The grid called ``name``.

    Raises:
        KeyError: unknown grid; the message lists the known ones.
    """
    try:
        return GRIDS[name]
    except KeyError:
        raise KeyError(f"unknown grid {name!r}; known: {', '.join(GRIDS)}") from None


def _cycle(name: str, v: list[float] | np.ndarray, grade_rad: float) -> DriveCycle:
    v = np.asarray(v, dtype=float)
    return DriveCycle(name, np.arange(len(v), dtype=float), v, np.full(len(v), math.tan(grade_rad)))


def ramp_cycle(a: float, grade_rad: float, grid: Grid) -> DriveCycle:
    """A constant acceleration ``a`` [m/s^2] across 0 .. v_max after a warm-up hold (1 s steps).

    ``a > 0``: at rest for ``hold_s``, then up to ``v_max``. ``a < 0``: at ``v_max`` for ``hold_s``,
    then down to rest, then 2 s at rest.
    """
    n = int(math.ceil(grid.v_max / abs(a)))
    up = np.minimum(abs(a) * np.arange(n + 1), grid.v_max)
    hold = grid.hold_s
    if a > 0:
        v = np.concatenate([np.zeros(hold), up])
    else:
        v = np.concatenate([np.full(hold, grid.v_max), up[::-1], np.zeros(2)])
    return _cycle(f"ramp a={a:+g} g={grade_rad:+g}", v, grade_rad)


def cruise_cycle(grade_rad: float, grid: Grid) -> DriveCycle:
    """Each speed 0, cruise_step, ... v_max held for ``hold_s`` (a = 0), reached at 0.5 m/s^2 from the previous one.

    The gentle change keeps the engine inside its ramp limit, so the first step of a cruise starts
    from the state a vehicle has after a smooth acceleration.
    """
    speeds = np.arange(0.0, grid.v_max + 1e-9, grid.cruise_step)
    v: list[float] = []
    for k, speed in enumerate(speeds):
        if k:
            v.extend(np.arange(speeds[k - 1] + 0.5, speed, 0.5))
        v.extend([speed] * grid.hold_s)
    return _cycle(f"cruise g={grade_rad:+g}", v, grade_rad)


def full_throttle_cycle(grade_rad: float, grid: Grid) -> DriveCycle:
    """At rest for ``hold_s``, then a target 10 m/s above the last (unreachable): FASTSim's a_max(v, g)."""
    k = np.arange(grid.full_throttle_s)
    v = np.concatenate([np.zeros(grid.hold_s), np.minimum(10.0 * (k + 1), grid.v_max + 10.0)])
    return _cycle(f"full throttle g={grade_rad:+g}", v, grade_rad)


def trip_cycle(grade_rad: float, grid: Grid, seed: int) -> DriveCycle:
    """Random driving: microtrips of accelerating, cruising, braking and stopping (1 s steps).

    Each leg drives to a new speed (a stop with probability 1/4; else, with probability
    ``trip_urban``, uniform in 2 .. 15 m/s, or uniform in 2 .. trip_v_max) at an acceleration drawn
    from ``0.1 + Exp(mean trip_accel)`` (at most 3.5 m/s^2), then holds it for 3 to 40 s with a small
    random walk (0.15 m/s per step), or stands for 2 to 20 s after a stop. Deterministic for a
    seed; the mixture of steps resembles drive cycles' (mostly gentle accelerations, cruising,
    stops) without being any of them.
    """
    rng = np.random.default_rng(seed)
    n = grid.trip_s
    v: list[float] = [0.0] * 3
    while len(v) < n:
        stop = rng.random() < 0.25
        if stop:
            target = 0.0
        elif rng.random() < grid.trip_urban:
            target = float(rng.uniform(2.0, 15.0))
        else:
            target = float(rng.uniform(2.0, grid.trip_v_max))
        accel = min(0.1 + float(rng.exponential(grid.trip_accel)), 3.5)
        cur = v[-1]
        steps = max(1, int(math.ceil(abs(target - cur) / accel)))
        v.extend(np.linspace(cur, target, steps + 1)[1:].tolist())
        if stop:
            v.extend([0.0] * int(rng.integers(2, 21)))
        else:
            walk = np.cumsum(rng.normal(0.0, 0.15, int(rng.integers(3, 41))))
            v.extend(np.maximum(target + walk, 0.5).tolist())
    return _cycle(f"trips g={grade_rad:+g} seed={seed}", v[:n], grade_rad)


def synthetic_cycles(grid: Grid) -> list[tuple[str, DriveCycle]]:
    """``(kind, cycle)`` for every cycle of the grid; kind is ``ramp``, ``cruise``, ``full-throttle`` or ``trips``."""
    out: list[tuple[str, DriveCycle]] = []
    for k, g in enumerate(grid.grades):
        out.append(("cruise", cruise_cycle(g, grid)))
        for a in grid.accels:
            out.append(("ramp", ramp_cycle(a, g, grid)))
            out.append(("ramp", ramp_cycle(-a, g, grid)))
        out.append(("full-throttle", full_throttle_cycle(g, grid)))
        if grid.trip_s:
            out.append(("trips", trip_cycle(g, grid, seed=grid.seed + k)))
    return out


@dataclass(frozen=True)
class Samples:
    """FASTSim's steps, one row each: mean speed [m/s], acceleration [m/s^2], grade [rad], fuel [g/s].

    ``limited`` marks steps whose achieved speed fell short of the target by more than 0.01 m/s
    (the vehicle was at its limit); ``kind`` the cycle kind they come from.
    """

    v: np.ndarray
    a: np.ndarray
    g: np.ndarray
    fuel: np.ndarray
    limited: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return len(self.v)

    def where(self, mask: np.ndarray) -> Samples:
        return Samples(*(getattr(self, n)[mask] for n in ("v", "a", "g", "fuel", "limited", "kind")))


def sample_vehicle(vehicle: FastsimVehicle, grid: Grid,
                   progress: Callable[[int, int], None] | None = None) -> Samples:
    """Run every synthetic cycle of ``grid`` and gather the steps (see the module docstring)."""
    cycles = synthetic_cycles(grid)
    parts: dict[str, list[np.ndarray]] = {n: [] for n in ("v", "a", "g", "fuel", "limited", "kind")}
    for k, (kind, cycle) in enumerate(cycles):
        run = run_cycle(vehicle, cycle)
        _, v_mean, a, slope = run.samples(achieved=True)
        shortfall = (cycle.v - run.v_achieved)[1:]
        parts["v"].append(v_mean)
        parts["a"].append(a)
        parts["g"].append(np.arctan(slope))
        parts["fuel"].append(run.fuel_gps[1:])
        parts["limited"].append(shortfall > 0.01)
        parts["kind"].append(np.full(len(a), kind, dtype=object))
        if progress is not None:
            progress(k + 1, len(cycles))
    return Samples(*(np.concatenate(parts[n]) for n in ("v", "a", "g", "fuel", "limited", "kind")))


def compare_on_cycle(vehicle: FastsimVehicle, cycle: DriveCycle | str,
                     fuel_rate: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]) -> dict[str, Any]:
    """FASTSim's fuel and a reduced model's over one drive cycle.

    The model is evaluated on the cycle's target trace with FASTSim's finite difference
    (``step_samples``: mean speed and backward-difference acceleration of each 1 s step) and the
    cycle's grade (converted from slope to an angle), and integrated over the steps.

    Returns:
        ``cycle``, ``fastsim_g``, ``model_g``, ``error_pct`` (model vs FASTSim), ``distance_km``,
        ``trace_miss_mps`` (FASTSim's largest shortfall below the trace).
    """
    if isinstance(cycle, str):
        cycle = load_cycle(cycle)
    run = run_cycle(vehicle, cycle)
    dt, v_mean, a, slope = step_samples(cycle.t, cycle.v, cycle.grade)
    model_g = float(np.sum(np.asarray(fuel_rate(v_mean, a, np.arctan(slope)), dtype=float) * dt))
    fastsim_g = run.fuel_g
    return {"cycle": cycle.name, "fastsim_g": fastsim_g, "model_g": model_g,
            "error_pct": 100.0 * (model_g - fastsim_g) / fastsim_g if fastsim_g > 0 else math.nan,
            "distance_km": cycle.distance_m / 1000.0, "trace_miss_mps": run.trace_miss_mps}
