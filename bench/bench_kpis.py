"""Benchmark: every KPI of an I-210-sized run against a plain DuckDB scan of the same file.

Generates a synthetic run shaped like the seed paper's I-210 case (5 lanes, 2581 m of road,
1920 s at 0.4 s, about 5 M rows, 5 % CAVs) as Parquet in the trajectory schema, then times

- the baseline: DuckDB summing a few columns of the file (what just reading it costs),
- a second baseline: DuckDB decoding every column the KPIs read (sum or byte length of each),
- a third: the same for every column of the file, and
- ``compute_kpis`` on it with the ``i210-5lane-v1`` scenario (all relations, all distributions),

and prints the wall times and the ratios. It also times two parts that any chain computing all
the KPIs must contain, each alone and straight from the file (``floor_seconds``): the per-vehicle
fuel under every registered energy model and the per-vehicle time order; their sum less one scan is a lower
bound of the whole chain, printed against the baselines.

The traffic is kinematically consistent per vehicle (speed oscillating around a congested mean,
positions its integral) but not a simulation: the benchmark measures the queries, not the physics.

Per-relation wall times of the best repetition are printed too (``KpiResult.timings_s``).

Run: ``.venv/bin/python bench/bench_kpis.py [--rows 5000000] [--repeat 1] [--file PATH]
[--compare-sql DIR]`` (``--file`` keeps the generated run at PATH and reuses it when it exists;
``--compare-sql`` also times a modified copy of ``sql/``, alternating with the checked-in queries
in the same process: on a shared machine that is the only fair comparison of two versions).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core.scenarios import get_scenario
from wavebench.core.trajectory import SCHEMA
from wavebench.energy.duckdb import register as register_energy
from wavebench.energy.fuel_models import ENERGY_MODEL_IDS
from wavebench.pipeline.kpis import KpiParams, compute_kpis

SCENARIO_ID = "i210-5lane-v1"
CAV_EVERY = 20  # one vehicle in 20 is a CAV (5 % penetration, the paper's lower end)
VEHICLE_LENGTH_M = 5.0  # [m]


def _lane_block(lane: int, scenario, mean_speed: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Samples of one lane: vehicles entering every 3600/inflow s, speed oscillating in time."""
    dt, duration, length = scenario.dt, scenario.duration, scenario.length
    steps = np.arange(int(round(duration / dt))) * dt
    headway_s = 3600.0 / scenario.inflow_veh_per_hour_per_lane
    entries = np.arange(0.0, duration, headway_s)
    amplitude, omega = 0.6 * mean_speed, 2 * np.pi / 60.0  # [m/s], [rad/s]: one wave a minute
    phase = np.arange(entries.size) * 0.35 + rng.uniform(0, 0.1, entries.size)
    tau = steps[:, None] - entries[None, :]  # [s] time since entry, (steps, vehicles)
    x = mean_speed * tau + amplitude / omega * (np.cos(phase) - np.cos(omega * tau + phase))
    v = mean_speed + amplitude * np.sin(omega * tau + phase)
    a = amplitude * omega * np.cos(omega * tau + phase)
    inside = (tau >= 0) & (x <= length)
    leader_x = np.concatenate([np.full((steps.size, 1), np.nan), x[:, :-1]], axis=1)
    leader_in = np.concatenate([np.zeros((steps.size, 1), bool), inside[:, :-1]], axis=1)
    leader_v = np.concatenate([np.full((steps.size, 1), np.nan), v[:, :-1]], axis=1)
    ti, vi = np.nonzero(inside)  # row-major: ordered by time, then by vehicle
    has_leader = leader_in[ti, vi]
    k = np.arange(entries.size)
    names = pa.array([f"{'av' if j % CAV_EVERY == 0 else 'human'}_{lane}_{j}" for j in k], pa.string())
    noise = rng.normal(0.0, 0.1, ti.size)
    leader_index = pa.array(np.maximum(vi - 1, 0), mask=~has_leader)
    return {
        "time_step": np.round(steps[ti], 2),
        "id": pa.DictionaryArray.from_arrays(pa.array(vi), names).cast(pa.string()),
        "x": x[ti, vi],
        "y": np.full(ti.size, 3.2 * lane),
        "speed": v[ti, vi],
        "headway": np.where(has_leader, leader_x[ti, vi] - x[ti, vi] - VEHICLE_LENGTH_M, np.nan),
        "leader_id": pa.DictionaryArray.from_arrays(leader_index, names).cast(pa.string()),
        "leader_rel_speed": np.where(has_leader, leader_v[ti, vi] - v[ti, vi], np.nan),
        "target_accel_no_noise_with_failsafe": a[ti, vi],
        "target_accel_with_noise_with_failsafe": a[ti, vi] + noise,
        "realized_accel": a[ti, vi] + noise,
        "lane_id": np.full(ti.size, lane, np.int32),
        "distance": x[ti, vi],
        "vehicle_type": _labels(vi % CAV_EVERY == 0, "av", "human"),
    }


def _labels(condition: np.ndarray, yes: str, no: str) -> pa.Array:
    """A string column of two values without building Python strings per row."""
    return pa.DictionaryArray.from_arrays(pa.array(np.where(condition, 0, 1).astype(np.int8)),
                                          pa.array([yes, no])).cast(pa.string())


def make_run(path: Path, rows: int, seed: int = 0) -> int:
    """Write a synthetic I-210-sized run of about ``rows`` rows to ``path``; returns the row count."""
    scenario = get_scenario(SCENARIO_ID)
    rng = np.random.default_rng(seed)
    # Rows ~ lanes * inflow * duration * (length / mean speed) / dt: pick the mean speed for `rows`
    # (0.9: vehicles still on the road at the end contribute only part of their trip).
    vehicles = scenario.lanes * scenario.inflow_veh_per_hour_per_lane * scenario.duration / 3600.0
    mean_speed = min(25.0, 0.9 * vehicles * scenario.length / scenario.dt / rows)
    starts = np.array(scenario.segment_starts())
    edge_names = [s.id for s in scenario.segments]
    writer = pq.ParquetWriter(path, SCHEMA)
    total = 0
    try:
        for lane in range(scenario.lanes):
            block = _lane_block(lane, scenario, mean_speed, rng)
            n = block["x"].size
            edge = np.clip(np.searchsorted(starts, block["x"], side="right") - 1, 0, len(starts) - 1)
            block["edge_id"] = pa.DictionaryArray.from_arrays(
                pa.array(edge.astype(np.int8)), pa.array(edge_names)).cast(pa.string())
            block["relative_position"] = block["x"] - starts[edge]
            block["road_grade"] = np.zeros(n)
            block["source_id"] = _labels(np.ones(n, bool), "bench", "")
            block["run_id"] = _labels(np.ones(n, bool), "bench-0", "")
            columns = {}
            for f in SCHEMA:
                values = block.get(f.name)
                if values is None:
                    columns[f.name] = pa.nulls(n, f.type)
                elif isinstance(values, pa.Array):
                    columns[f.name] = values
                elif values.dtype.kind == "f":
                    columns[f.name] = pa.array(values, f.type, mask=np.isnan(values))
                else:
                    columns[f.name] = pa.array(values, f.type)
            writer.write_table(pa.table(columns, schema=SCHEMA), row_group_size=256 * 1024)
            total += n
    finally:
        writer.close()
    return total


def _timed_query(path: Path, sql: str, params: dict | None = None) -> tuple[float, float]:
    """Wall and CPU time [s] of one query over the file (bound as ``$p``, with ``params``) on a fresh
    connection with the energy functions registered."""
    con = duckdb.connect()
    register_energy(con)
    try:
        start, cpu = time.perf_counter(), time.process_time()
        con.sql(sql, params={"p": str(path), **(params or {})}).fetchall()
        return time.perf_counter() - start, time.process_time() - cpu
    finally:
        con.close()


def scan_seconds(path: Path) -> tuple[float, float]:
    """Wall and CPU time [s] of DuckDB summing a few columns of the file: the cost of reading it."""
    return _timed_query(path, "SELECT count(*), sum(time_step), sum(x), sum(speed), count(DISTINCT id) "
                              "FROM read_parquet($p)")


#: The columns of the file that the KPI queries read (``sql/staging``): what a scan must decode at
#: the least to compute them.
KPI_COLUMNS = ("time_step", "id", "x", "speed", "headway", "leader_id", "leader_rel_speed",
               "target_accel_no_noise_with_failsafe", "target_accel_no_noise_no_failsafe", "realized_accel",
               "lane_id", "edge_id", "distance", "vehicle_type")


def scan_columns_seconds(path: Path, columns: tuple[str, ...] = KPI_COLUMNS) -> tuple[float, float]:
    """Wall and CPU time [s] of DuckDB decoding ``columns`` of the file (by default every column the
    KPIs read): the sum of each number and the total byte length of each string, which decode every
    value (a bare count or max would be answered from the Parquet statistics)."""
    strings = {f.name for f in SCHEMA if pa.types.is_string(f.type)}
    aggregates = ", ".join(f"sum(strlen({c}))" if c in strings else f"sum({c})" for c in columns)
    return _timed_query(path, f"SELECT {aggregates} FROM read_parquet($p)")


#: The measured samples of the scenario's window, straight from the file, as ``measured_samples``
#: selects them (same filter, same denoised acceleration).
_MEASURED = ("FROM read_parquet($p) WHERE time_step >= $warmup_s AND time_step <= $t_max_s "
             "AND x >= $x_min_m AND x <= $x_max_m")
_ACCEL = "coalesce(target_accel_no_noise_with_failsafe, target_accel_no_noise_no_failsafe, realized_accel)"


def floor_seconds(path: Path, scenario) -> dict[str, tuple[float, float]]:
    """Wall and CPU time [s] of two parts that every chain computing all the KPIs contains, each
    alone and straight from the file:

    - ``fuel``: each measured vehicle's fuel under each registered energy model (the input of the
      headline KPI, network fuel economy per distribution): read, filter, the models, one sum per
      model and vehicle. The models are evaluated by the fastest means we have, the one
      ``compute_kpis`` uses: every model at once per sample (``wb_sample_energy``, with the
      maximum accelerations staged once, ``wb_sample_max_accel``). Nothing else: no distance, no
      infeasibility, no last-sample correction. (Evaluating each model through the dispatching
      ``wb_fuel_rate_gps(model, v, a)`` instead, as this floor once did, takes longer than all the
      KPIs: it was no floor.)
    - ``order``: each vehicle's measured samples in time order (a row number per vehicle), which
      cumulative energy and the lane-change count need: read, filter, partition, sort.

    Both include reading the file; their sum minus one scan is a lower bound of the whole chain.
    """
    window = KpiParams.for_scenario(scenario)
    bind = {"warmup_s": window.warmup_s, "t_max_s": window.t_max_s,
            "x_min_m": window.x_min_m, "x_max_m": window.x_max_m}
    samples = (f"SELECT hash(id) AS k, speed AS v, {_ACCEL} AS a, atan(coalesce(road_grade, 0.0)) AS g "
               f"{_MEASURED}")
    return {
        # The measured samples materialised first, as compute_kpis stages them (measured_samples).
        "fuel": _timed_query(path, f"WITH s AS MATERIALIZED ({samples}), "
                                   "m AS (SELECT *, wb_sample_max_accel(v, g) AS amax FROM s), "
                                   "se AS (SELECT k, wb_sample_energy(v, a, g, amax) AS e FROM m), "
                                   "f AS (SELECT k, sum(COLUMNS(e.*).fuel_rate_gps) FROM se GROUP BY k) "
                                   "SELECT count(*), sum(COLUMNS(* EXCLUDE (k))) FROM f", bind),
        "order": _timed_query(path, "SELECT count(*), sum(r) FROM (SELECT row_number() OVER "
                                    f"(PARTITION BY hash(id) ORDER BY time_step) AS r {_MEASURED})", bind),
    }


def _timed_other(path: Path, scenario, sql_dir: Path) -> tuple[float, float, float]:
    """Wall and CPU time [s] of ``compute_kpis`` with the queries of ``sql_dir``, and its mpg."""
    start, cpu = time.perf_counter(), time.process_time()
    result = compute_kpis(path, scenario, sql_dir=sql_dir)
    return time.perf_counter() - start, time.process_time() - cpu, result.summary["fuel_economy_mpg"]["fleet-mix-v1"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=5_000_000, help="approximate number of rows")
    parser.add_argument("--repeat", type=int, default=1, help="timed repetitions (best is reported)")
    parser.add_argument("--file", type=Path, help="keep the generated run here; reuse it if it exists")
    parser.add_argument("--compare-sql", type=Path, help="also time this copy of sql/, alternating with it")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.file or Path(tmp) / "i210-synthetic.parquet"
        if path.exists():
            n = pq.read_metadata(path).num_rows
            print(f"reusing {path} ({n:,} rows, {path.stat().st_size / 1e6:.0f} MB)")
        else:
            start = time.perf_counter()
            n = make_run(path, args.rows)
            print(f"generated {n:,} rows ({path.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - start:.1f} s")
        scenario = get_scenario(SCENARIO_ID)
        scan_seconds(path)  # warm the page cache so both timings read from memory
        # One-time costs of a process (pyarrow's first array imports pandas, about a second here)
        # are paid once by a long-running worker: pay them on an empty run before timing.
        empty = Path(tmp) / "empty.parquet"
        pq.write_table(SCHEMA.empty_table(), empty)
        compute_kpis(empty, scenario)
        scans, column_scans, full_scans, kpis, others, floors = [], [], [], [], [], []
        for _ in range(max(1, args.repeat)):
            scans.append(scan_seconds(path))
            column_scans.append(scan_columns_seconds(path))
            full_scans.append(scan_columns_seconds(path, tuple(SCHEMA.names)))
            floors.append(floor_seconds(path, scenario))
            start, cpu = time.perf_counter(), time.process_time()
            result = compute_kpis(path, scenario)
            kpis.append((time.perf_counter() - start, time.process_time() - cpu, result.timings_s))
            if args.compare_sql:
                others.append(_timed_other(path, scenario, args.compare_sql))
        scan = min(scans)
        column_scan = min(column_scans)
        full_scan = min(full_scans)
        kpi = min(kpis, key=lambda k: k[0])
        print("per relation (wall s, best run; views are paid by their readers):")
        for relation, seconds in sorted(kpi[2].items(), key=lambda item: -item[1]):
            print(f"  {relation:26s} {seconds:6.2f}")
        print(f"  {'(outside the steps)':26s} {kpi[0] - sum(kpi[2].values()):6.2f}")
        # CPU time is printed too: on a shared machine wall time also measures the neighbours.
        load = os.getloadavg()[0]
        print(f"machine: {os.cpu_count()} cores, load average {load:.1f} over the last minute")
        print(f"baseline scan (count, sums, distinct ids): {scan[0]:.2f} s wall, {scan[1]:.2f} s CPU")
        print(f"scan of the {len(KPI_COLUMNS)} columns the KPIs read: {column_scan[0]:.2f} s wall, "
              f"{column_scan[1]:.2f} s CPU")
        print(f"compute_kpis, all relations, {len(result.summary['fuel_economy_mpg'])} distributions: "
              f"{kpi[0]:.2f} s wall, {kpi[1]:.2f} s CPU")
        print(f"ratio compute_kpis / scan: {kpi[0] / scan[0]:.1f}x wall, {kpi[1] / scan[1]:.1f}x CPU"
              "   (goal: < 10 s and < 3x)")
        print(f"scan of all {len(SCHEMA)} columns of the file: {full_scan[0]:.2f} s wall, {full_scan[1]:.2f} s CPU")
        print(f"ratio compute_kpis / scan of the KPI columns: {kpi[0] / column_scan[0]:.1f}x wall, "
              f"{kpi[1] / column_scan[1]:.1f}x CPU; / scan of all columns: {kpi[0] / full_scan[0]:.1f}x wall")
        print(f"fleet-mix-v1 network mpg {result.summary['fuel_economy_mpg']['fleet-mix-v1']:.2f}, "
              f"throughput {result.summary['throughput_veh_per_hour']:.0f} veh/h, "
              f"vehicles counted {result.summary['vehicles_counted']}")
        fuel = min(f["fuel"] for f in floors)
        order = min(f["order"] for f in floors)
        bound = fuel[0] + order[0] - scan[0]
        print(f"floor, parts every complete chain contains (best of {len(floors)}):")
        print(f"  per-vehicle fuel under {len(ENERGY_MODEL_IDS)} models: {fuel[0]:.2f} s wall = "
              f"{fuel[0] / scan[0]:.1f}x scan, {fuel[0] / column_scan[0]:.1f}x column scan")
        print(f"  per-vehicle time order: {order[0]:.2f} s wall = {order[0] / scan[0]:.1f}x scan, "
              f"{order[0] / column_scan[0]:.1f}x column scan")
        print(f"  both, reading the file once (fuel + order - scan): {bound:.2f} s = {bound / scan[0]:.1f}x scan, "
              f"{bound / column_scan[0]:.1f}x column scan, {bound / full_scan[0]:.1f}x scan of all columns; "
              f"compute_kpis is {kpi[0] / bound:.1f}x this bound")
        if others:
            wall, cpu, mpg = min(o[0] for o in others), min(o[1] for o in others), others[0][2]
            print(f"queries in {args.compare_sql}: {wall:.2f} s wall, {cpu:.2f} s CPU = "
                  f"{wall / kpi[0]:.2f}x wall, {cpu / min(k[1] for k in kpis):.2f}x CPU of the checked-in ones "
                  f"(best of {len(others)}; fleet-mix-v1 mpg {mpg:.6f})")


if __name__ == "__main__":
    main()
