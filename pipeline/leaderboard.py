"""Leaderboard rows from the catalog's KPI rows, ranked by the leaderboard query of ``wavebench.pipeline.kpis``."""

from __future__ import annotations

import duckdb
import pyarrow as pa

from wavebench.pipeline.kpis import leaderboard

#: Columns every ``run_kpis`` table has, with their types: the leaderboard query needs them even
#: when a KPI could not be computed (throughput on a ring), and the ``run_kpis`` Glue table of
#: ``infra/template.yaml`` declares exactly these. Further summary scalars are appended, typed
#: from their values.
BASE_COLUMNS: dict[str, pa.DataType] = {
    "run_id": pa.string(), "scenario_id": pa.string(), "distribution_id": pa.string(),
    "controller": pa.string(), "is_baseline": pa.bool_(), "penetration": pa.float64(),
    "engine": pa.string(), "submitter": pa.string(), "submitted_at": pa.string(),
    "energy_version": pa.string(), "query_version": pa.string(),
    "fuel_economy_mpg": pa.float64(), "local_fuel_economy_mpg": pa.float64(),
    "percent_infeasible": pa.float64(), "throughput_veh_per_hour": pa.float64(),
    "avg_speed_m_per_s": pa.float64(), "distance_weighted_speed_m_per_s": pa.float64(),
    "vmt_miles": pa.float64(), "safety_rate_pct": pa.float64(), "worst_safety_value_m": pa.float64(),
    "lane_changes_per_100_veh": pa.float64(), "vehicles_counted": pa.int64(), "vehicles_entered": pa.int64(),
    "n_rows": pa.int64(), "n_vehicles": pa.int64(), "profile_distribution_id": pa.string(),
}


def rows_to_table(rows: list[dict]) -> pa.Table:
    """``run_kpis`` rows as an Arrow table; numbers as float64 so a column of None stays numeric."""
    names = list(BASE_COLUMNS) + sorted({k for r in rows for k in r} - set(BASE_COLUMNS))
    columns = {}
    for name in names:
        values = [r.get(name) for r in rows]
        kind = BASE_COLUMNS.get(name)
        if kind is None:
            present = [v for v in values if v is not None]
            if all(isinstance(v, bool) for v in present) and present:
                kind = pa.bool_()
            elif present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
                kind = pa.int64()
            elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
                kind = pa.float64()
            else:
                kind, values = pa.string(), [None if v is None else str(v) for v in values]
        columns[name] = pa.array(values, type=kind)
    return pa.table(columns)


def run_kpis_table(catalog, scenario_id: str, distribution_id: str) -> pa.Table:
    """The ``run_kpis`` relation (one row per done run) of one scenario and distribution."""
    return rows_to_table(catalog.kpi_rows(scenario_id, distribution_id))


def leaderboard_rows(catalog, scenario_id: str, distribution_id: str) -> list[dict]:
    """Ranked leaderboard rows as dicts, each with ``stale`` from the catalog."""

    table = run_kpis_table(catalog, scenario_id, distribution_id)
    stale = dict(zip(table.column("run_id").to_pylist(), table.column("stale").to_pylist(), strict=True)) \
        if "stale" in table.column_names else {}
    con = duckdb.connect()
    try:
        out = leaderboard(con, table, scenario_id, distribution_id).to_pylist()
    finally:
        con.close()
    for row in out:
        row.setdefault("stale", stale.get(row.get("run_id"), False))
    return out
