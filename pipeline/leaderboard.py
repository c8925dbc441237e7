"""The leaderboard, assembled in one place: catalog rows -> ranked rows -> the answer a page reads.

The ranking and the comparison with the baseline are the query ``sql/leaderboard/leaderboard.sql``
over the ``run_kpis`` relation (:data:`wavebench.pipeline.kpi_columns.RUN_KPIS_SCHEMA`), built
from the catalog's rows of one scenario and distribution. The web app, the paper study and the
benchmarks all rank through :func:`rank` (rows in memory) or :func:`leaderboard` (from the catalog).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa

from wavebench.core.errors import InvalidInput, Problem
from wavebench.pipeline import sqlrun
from wavebench.pipeline.kpi_columns import COLUMNS, rows_to_table
from wavebench.pipeline.sqlrun import Step

#: The leaderboard layer: reads ``run_kpis`` (stored results of many runs), not one trajectory.
LEADERBOARD_ORDER: tuple[Step, ...] = (Step("leaderboard", "leaderboard"),)

#: [%] a drop of inflow or network speed against the baseline larger than this flags a run: it
#: bought fuel with mobility (the seed paper's 10 %). The query, the JSON and the page's legend
#: all take it from here.
DROP_THRESHOLD_PCT = 10.0

#: The columns the leaderboard query reads (its header's Inputs); further columns pass through.
QUERY_INPUTS: tuple[str, ...] = (
    "run_id", "scenario_id", "distribution_id", "controller", "is_baseline",
    "fuel_economy_mpg", "throughput_veh_per_hour", "avg_speed_m_per_s",
)


def rank(con: duckdb.DuckDBPyConnection, run_kpis: pa.Table | duckdb.DuckDBPyRelation, scenario_id: str,
         distribution_id: str, *,
         drop_threshold_pct: float = DROP_THRESHOLD_PCT, sql_dir: Path = sqlrun.SQL_DIR) -> pa.Table:
    """Rank the runs of one scenario and distribution against the scenario's baseline.

    Args:
        con: DuckDB connection (``run_kpis`` is registered on it for the query's duration).
        run_kpis: rows with at least :data:`QUERY_INPUTS`, usually in
            :data:`wavebench.pipeline.kpi_columns.RUN_KPIS_SCHEMA` (build them with
            :func:`wavebench.pipeline.kpi_columns.rows_to_table`).
        scenario_id: scenario to rank.
        distribution_id: vehicle distribution to rank by.
        drop_threshold_pct: [%] inflow or speed drop against the baseline that sets the flags.
        sql_dir: folder holding the queries (tests point it at modified copies).

    Returns:
        The runs, best mpg first: every ``run_kpis`` column and the leaderboard's own
        (:data:`wavebench.pipeline.kpi_columns.LEADERBOARD_COLUMNS`).

    Raises:
        InvalidInput: ``run_kpis`` lacks a column the query reads.
    """
    columns = run_kpis.column_names if isinstance(run_kpis, pa.Table) else list(run_kpis.columns)
    missing = [c for c in QUERY_INPUTS if c not in columns]
    if missing:
        raise InvalidInput("run_kpis lacks columns needed for the leaderboard",
                           [Problem(f"missing column {c!r}", column=c) for c in missing])
    con.register("run_kpis", run_kpis)
    try:
        values = {"scenario_id": scenario_id, "distribution_id": distribution_id,
                  "drop_threshold_pct": float(drop_threshold_pct)}
        return sqlrun.select(con, sqlrun.load(LEADERBOARD_ORDER[0], sql_dir), values)
    finally:
        con.unregister("run_kpis")


def leaderboard(catalog, scenario_id: str, distribution_id: str, *,
                drop_threshold_pct: float = DROP_THRESHOLD_PCT) -> list[dict[str, Any]]:
    """Ranked rows of the done runs of a scenario, as dicts.

    Each row holds the registry's columns, the run's controller ``params`` and ``stale``
    (computed with older energy or query versions), all from one catalog query.
    """
    stored = catalog.kpi_rows(scenario_id, distribution_id)
    extra = {r["run_id"]: {"params": r.get("params") or {}, "stale": bool(r.get("stale"))} for r in stored}
    con = duckdb.connect()
    try:
        ranked = rank(con, rows_to_table(stored), scenario_id, distribution_id,
                      drop_threshold_pct=drop_threshold_pct).to_pylist()
    finally:
        con.close()
    names = [c.name for c in COLUMNS]
    return [{**{n: row.get(n) for n in names}, **extra.get(row["run_id"], {"params": {}, "stale": False})}
            for row in ranked]
