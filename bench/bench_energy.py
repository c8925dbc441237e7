"""Throughput of the energy functions, against a plain arithmetic baseline measured in the same run.

Comparisons over the same 5 M synthetic samples (speeds 0-35 m/s, accelerations -3..3 m/s^2,
model ids in runs of 1000 rows per vehicle, seven models):

1. DuckDB: ``sum(wb_fuel_rate_gps(model_id, v, a))`` (and the power, infeasible and all-model
   functions, native macros generated from ``wavebench.energy.formula``) against
   ``sum(<a cubic in v and a written in SQL>)`` over the same table, and, for scale, the same
   fuel rate through a Python Arrow function calling ``wavebench.energy.fuel_models`` (what a Python UDF costs);
2. Python: ``wavebench.energy.fuel_models.fuel_rate_by_model`` against the same cubic in numpy.

Run: ``.venv/bin/python bench/bench_energy.py [--rows N]``.
"""

from __future__ import annotations

import argparse
import time

import duckdb
import numpy as np
import pyarrow as pa

from wavebench.energy.duckdb import register
from wavebench.energy.fuel_models import ENERGY_MODEL_IDS, fuel_rate_by_model

# A cubic of the same shape as the fuel polynomial with made-up weights: the cost of plain SQL
# arithmetic over the rows, without any function call.
BASELINE_SQL = "SELECT sum(1.5 + v * (0.5 + v * (0.25 + v * 0.125)) + a * (0.5 + v * 0.25) + greatest(a, 0) * a) FROM samples"
QUERIES = {
    "wb_fuel_rate_gps": "SELECT sum(wb_fuel_rate_gps(model_id, v, a)) FROM samples",
    "wb_power_w": "SELECT sum(wb_power_w(model_id, v, a)) FROM samples",
    "wb_infeasible": "SELECT count(*) FILTER (WHERE wb_infeasible(model_id, v, a)) FROM samples",
    # Every registered model per sample: the rate is per sample, so divide by their number for one.
    f"wb_sample_energy (x{len(ENERGY_MODEL_IDS)})":
        "SELECT sum(COLUMNS(e.*).fuel_rate_gps), count_if(COLUMNS(e.*).infeasible) "
        "FROM (SELECT wb_sample_energy(v, a, g) AS e FROM samples)",
    # As sql/kpi/vehicle_energy.sql runs it: the 2023 form's a_max in a projection of its own.
    f"wb_sample_energy staged (x{len(ENERGY_MODEL_IDS)})":
        "SELECT sum(COLUMNS(e.*).fuel_rate_gps), count_if(COLUMNS(e.*).infeasible) FROM (SELECT "
        "wb_sample_energy(v, a, g, amax) AS e FROM (SELECT v, a, g, wb_sample_max_accel(v, g) AS amax FROM samples))",
    "python arrow udf": "SELECT sum(bench_fuel_rate_udf(model_id, v, a)) FROM samples",
}


def _python_fuel_rate(model_id: pa.ChunkedArray, v: pa.ChunkedArray, a: pa.ChunkedArray) -> pa.Array:
    return pa.array(fuel_rate_by_model(model_id, v.to_numpy(), a.to_numpy()), type=pa.float64())


def samples(rows: int, seed: int = 0) -> pa.Table:
    """Synthetic samples: each vehicle keeps its model for 1000 consecutive rows, as in a run."""
    rng = np.random.default_rng(seed)
    vehicles = rng.integers(0, len(ENERGY_MODEL_IDS), size=rows // 1000 + 1)
    model_index = np.repeat(vehicles, 1000)[:rows]
    return pa.table({
        "model_id": pa.array(np.array(ENERGY_MODEL_IDS, dtype=object)[model_index], pa.string()),
        "v": rng.uniform(0.0, 35.0, rows),
        "a": rng.uniform(-3.0, 3.0, rows),
        "g": rng.uniform(-0.04, 0.04, rows),  # [rad] road grade
    })


def best_of(fn, repeats: int = 3) -> float:
    """Fastest wall time [s] of ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=5_000_000)
    rows = parser.parse_args().rows

    table = samples(rows)
    con = duckdb.connect()
    register(con)
    double = duckdb.sqltypes.DOUBLE
    con.create_function("bench_fuel_rate_udf", _python_fuel_rate, [duckdb.sqltypes.VARCHAR, double, double],
                        double, type="arrow")
    con.register("samples_arrow", table)
    con.execute("CREATE TABLE samples AS SELECT * FROM samples_arrow")
    con.unregister("samples_arrow")

    base = best_of(lambda: con.execute(BASELINE_SQL).fetchall())
    print(f"rows: {rows:,}")
    print(f"duckdb  plain SQL cubic        {rows / base / 1e6:6.1f} M rows/s  ({base:.3f} s)")
    for name, query in QUERIES.items():
        t = best_of(lambda q=query: con.execute(q).fetchall())
        print(f"duckdb  {name:22s} {rows / t / 1e6:6.1f} M rows/s  ({t:.3f} s)  ratio to plain SQL: {t / base:5.1f}x")

    v = table.column("v").to_numpy()
    a = table.column("a").to_numpy()
    ids = table.column("model_id")

    def numpy_cubic() -> np.ndarray:
        return 1.5 + v * (0.5 + v * (0.25 + v * 0.125)) + a * (0.5 + v * 0.25) + np.maximum(a, 0) * a

    np_base = best_of(numpy_cubic)
    np_fuel = best_of(lambda: fuel_rate_by_model(ids, v, a))
    print(f"numpy   plain cubic          {rows / np_base / 1e6:8.1f} M rows/s  ({np_base:.3f} s)")
    print(f"numpy   fuel_rate_by_model   {rows / np_fuel / 1e6:8.1f} M rows/s  ({np_fuel:.3f} s)  "
          f"ratio to plain numpy: {np_fuel / np_base:5.1f}x")
    con.close()


if __name__ == "__main__":
    main()
