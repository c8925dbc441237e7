"""The KPI column registry agrees with the SQL that computes the columns, both ways."""

from __future__ import annotations

import duckdb
import pyarrow.parquet as pq
import pytest

from wavebench.core.scenarios import get_scenario
from wavebench.core.trajectory import SCHEMA
from wavebench.pipeline.kpi_columns import (
    BY_NAME,
    COLUMNS,
    LEADERBOARD_COLUMNS,
    RUN_KPI_COLUMNS,
    RUN_KPIS_SCHEMA,
    SUMMARY_COLUMNS,
    KpiColumn,
    rows_to_table,
    stored_row,
)
from wavebench.pipeline.kpis import compute_kpis
from wavebench.pipeline.leaderboard import rank


def test_names_are_unique_and_flags_mark_shown_columns() -> None:
    assert len(BY_NAME) == len(COLUMNS)
    for column in COLUMNS:
        if column.leaderboard == "flag":
            assert BY_NAME[column.flags].leaderboard == "show", column.name
    assert [c.name for c in COLUMNS if c.leaderboard == "rank"] == ["fuel_economy_mpg"]


def test_every_column_run_summary_computes_is_registered_and_back(tmp_path) -> None:
    path = tmp_path / "empty.parquet"
    pq.write_table(SCHEMA.empty_table(), path)
    computed = set(compute_kpis(path, get_scenario("ring-22-v1")).tables["run_summary"].column_names)
    assert computed - {"distribution_id"} == {c.name for c in SUMMARY_COLUMNS}


def test_every_leaderboard_column_is_what_the_query_adds() -> None:
    con = duckdb.connect()
    try:
        ranked = rank(con, RUN_KPIS_SCHEMA.empty_table(), "ring-22-v1", "fleet-mix-v1")
    finally:
        con.close()
    added = set(ranked.column_names) - set(RUN_KPIS_SCHEMA.names)
    assert added == {c.name for c in LEADERBOARD_COLUMNS}
    assert set(RUN_KPIS_SCHEMA.names) <= set(ranked.column_names)


def test_a_stored_row_has_exactly_the_registered_columns_with_their_types() -> None:
    row = stored_row({"run_id": 7, "fuel_economy_mpg": "21.5", "vehicles_counted": 12.0, "is_baseline": 1,
                      "throughput_veh_per_hour": float("nan"), "params": {"v_des": 5}, "stale": True})
    assert list(row) == [c.name for c in RUN_KPI_COLUMNS]
    assert row["run_id"] == "7" and row["fuel_economy_mpg"] == 21.5 and row["vehicles_counted"] == 12
    assert row["is_baseline"] is True and row["throughput_veh_per_hour"] is None
    assert rows_to_table([row]).schema == RUN_KPIS_SCHEMA


def test_a_bad_declaration_names_the_column() -> None:
    with pytest.raises(ValueError, match="'x'.*type"):
        KpiColumn("x", "decimal", "", "X", None, "run_summary")
    with pytest.raises(ValueError, match="'y'.*flags"):
        KpiColumn("y", "bool", "", "Y", None, "leaderboard", leaderboard="flag")
