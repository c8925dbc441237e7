"""Small synthetic trajectories in the contract's schema, for the web tests and the benchmark.

Vehicles drive round the 22-vehicle ring (or along the I-210 lanes) with a speed wave whose
amplitude stands for how well a controller smooths it: amplitude 0 is perfectly smooth traffic.
Positions are the exact integral of the speeds, so the pipeline's derived distances and
accelerations agree with what is written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core.scenarios import get_scenario
from wavebench.core.trajectory import SCHEMA

VEHICLE_LENGTH = 5.0  # [m]


def ring_wave(amplitude: float, mean_speed: float = 6.0, period: float = 40.0, n_av: int = 0,
              scenario_id: str = "ring-22-v1", duration: float | None = None) -> pa.Table:
    """A ring run with a travelling speed wave.

    Args:
        amplitude: [m/s] speed wave amplitude (less than ``mean_speed``).
        mean_speed: [m/s] mean speed of every vehicle.
        period: [s] period of the wave seen by one vehicle.
        n_av: how many vehicles (evenly spread) are automated (ids ``av_*``).
        scenario_id: a ring scenario.
        duration: [s] simulated time; the scenario's warm-up plus horizon when None.
    """
    sc = get_scenario(scenario_id)
    length, n = sc.length, sc.n_vehicles
    duration = sc.duration if duration is None else duration
    t = np.round(np.arange(0.0, duration + 1e-9, sc.dt), 2)
    i = np.arange(n)
    phase = 2 * np.pi * (t[:, None] / period + i[None, :] / n)
    speed = mean_speed + amplitude * np.sin(phase)
    x0 = i * length / n
    x = (x0 + mean_speed * t[:, None] - amplitude * period / (2 * np.pi) * (np.cos(phase) - np.cos(phase[0]))) % length
    leader = (i + 1) % n
    gap = (x[:, leader] - x) % length - VEHICLE_LENGTH
    av = set(np.linspace(0, n, n_av, endpoint=False).astype(int).tolist()) if n_av else set()
    ids = np.array([f"av_{k}" if k in av else f"human_{k}" for k in i])
    rows = t.size * n
    table = {
        "time_step": np.repeat(t, n),
        "id": np.tile(ids, t.size),
        "x": x.ravel(),
        "y": np.zeros(rows),
        "speed": speed.ravel(),
        "headway": gap.ravel(),
        "leader_id": np.tile(ids[leader], t.size),
        "leader_rel_speed": (speed[:, leader] - speed).ravel(),
        "edge_id": np.full(rows, "ring"),
        "lane_id": np.zeros(rows, dtype=np.int32),
    }
    return pa.table({k: pa.array(v, type=SCHEMA.field(k).type) for k, v in table.items()})


def road_wave(scenario_id: str = "i210-5lane-v1", amplitude: float = 4.0, mean_speed: float = 12.0,
              spacing: float = 30.0, duration: float | None = None, period: float = 60.0) -> pa.Table:
    """An open-road run: platoons enter at x = 0 in every lane and leave at the end.

    Vehicles are inserted every ``spacing / mean_speed`` seconds per lane and ride a speed wave
    (amplitude [m/s], period [s]) until they pass the end of the road.
    """
    sc = get_scenario(scenario_id)
    duration = sc.duration if duration is None else duration
    t = np.round(np.arange(0.0, duration + 1e-9, sc.dt), 2)
    headway_s = spacing / mean_speed
    parts = []
    for lane in range(sc.lanes):
        entries = np.arange(lane * headway_s / sc.lanes, duration, headway_s)
        for k, t0 in enumerate(entries):
            tt = t[t >= t0]
            tau = tt - t0
            phase = 2 * np.pi * (tt / period - k / 10.0)
            v = mean_speed + amplitude * np.sin(phase)
            xx = mean_speed * tau - amplitude * period / (2 * np.pi) * (np.cos(phase) - np.cos(phase[0]))
            keep = xx < sc.length
            if keep.sum() < 2:
                continue
            parts.append((tt[keep], f"human_{lane}_{k}", xx[keep], v[keep], lane))
    n = sum(p[0].size for p in parts)
    time_step = np.concatenate([p[0] for p in parts])
    ids = np.concatenate([np.full(p[0].size, p[1]) for p in parts])
    table = {
        "time_step": time_step,
        "id": ids,
        "x": np.concatenate([p[2] for p in parts]),
        "speed": np.concatenate([p[3] for p in parts]),
        "lane_id": np.concatenate([np.full(p[0].size, p[4], dtype=np.int32) for p in parts]),
        "y": np.zeros(n),
    }
    out = pa.table({k: pa.array(v, type=SCHEMA.field(k).type) for k, v in table.items()})
    return out.sort_by([("time_step", "ascending"), ("id", "ascending")])


def write(table: pa.Table, path: Path) -> Path:
    """Write as Parquet (``.parquet``) or CSV (anything else)."""
    path = Path(path)
    if path.suffix == ".parquet":
        pq.write_table(table, path)
    else:
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, path)
    return path
