"""The per-sample result: the converted trajectory with its energy columns, written as Parquet.

It is the ``trajectories`` table Athena queries across runs (``infra/template.yaml``); the KPI
tables are aggregates, this one keeps every sample. Written in record batches so a large run is
never held in memory at once.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core.trajectory import SCHEMA
from wavebench.pipeline import sqlrun
from wavebench.pipeline.sqlrun import Step

#: Distribution whose vehicle-to-model assignment the energy columns use (the paper's fleet mix).
DISTRIBUTION = "fleet-mix-v1"

#: Columns appended to ``wavebench.core.trajectory.SCHEMA``.
ENERGY_FIELDS: tuple[pa.Field, ...] = (
    pa.field("distribution_id", pa.string()),
    pa.field("model_id", pa.string()),
    pa.field("fuel_rate_gps", pa.float64()),  # [g/s]
    pa.field("power_w", pa.float64()),  # [W]
    pa.field("infeasible", pa.bool_()),
)

TRAJECTORY_ENERGY_SCHEMA = pa.schema(list(SCHEMA) + list(ENERGY_FIELDS))

_BATCH_ROWS = 256_000

#: The export query; part of the query version (``wavebench.pipeline.kpis.QUERY_VERSION``).
EXPORT_ORDER: tuple[Step, ...] = (Step("export", "trajectory_energy"),)


def write_trajectory_energy(con: duckdb.DuckDBPyConnection, dst: Path, *, distribution_id: str = DISTRIBUTION,
                            sql_dir: Path = sqlrun.SQL_DIR) -> int:
    """Write the trajectory with energy columns from a connection ``compute_kpis`` ran on.

    Returns:
        Number of rows written.
    """
    sql = sqlrun.load(EXPORT_ORDER[0], sql_dir)
    try:
        reader = con.sql(sql.body, params=sql.bind({"distribution_id": distribution_id})).to_arrow_reader(_BATCH_ROWS)
    except duckdb.Error as exc:
        raise type(exc)(f"{sql.step.path}: {exc}") from exc
    rows = 0
    with pq.ParquetWriter(dst, TRAJECTORY_ENERGY_SCHEMA) as writer:
        for batch in reader:
            table = pa.Table.from_batches([batch]).select(TRAJECTORY_ENERGY_SCHEMA.names)
            writer.write_table(table.cast(TRAJECTORY_ENERGY_SCHEMA))
            rows += batch.num_rows
    return rows
