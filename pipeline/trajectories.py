"""The per-sample result: the converted trajectory with its energy columns, written as Parquet.

It is the ``trajectories`` table Athena queries across runs (``infra/template.yaml``); the KPI
tables are aggregates, this one keeps every sample. Written in record batches so a large run is
never held in memory at once. ``compact=True`` writes the compact form (``wavebench.core.compact``),
with the energy columns at the precisions of :data:`ENERGY_DECIMALS`.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core import compact as compact_form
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

#: Declared precisions of the energy columns (decimals in their unit), as
#: ``wavebench.core.trajectory.Column.decimals`` declares the contract's: fuel rate to
#: 0.1 mg/s (1e-4 g/s), power to 0.1 W.
ENERGY_DECIMALS: dict[str, int] = {"fuel_rate_gps": 4, "power_w": 1}

#: The compact form of :data:`TRAJECTORY_ENERGY_SCHEMA` and its Parquet settings.
COMPACT_ENERGY_SCHEMA = compact_form.compact_schema(TRAJECTORY_ENERGY_SCHEMA, ENERGY_DECIMALS)
COMPACT_ENERGY_OPTIONS: dict = compact_form.parquet_options(COMPACT_ENERGY_SCHEMA)

_BATCH_ROWS = 256_000

#: The export query; part of the query version (``wavebench.pipeline.kpis.QUERY_VERSION``).
EXPORT_ORDER: tuple[Step, ...] = (Step("export", "trajectory_energy"),)


def write_trajectory_energy(con: duckdb.DuckDBPyConnection, dst: Path, *, distribution_id: str = DISTRIBUTION,
                            sql_dir: Path = sqlrun.SQL_DIR, compact: bool = False) -> int:
    """Write the trajectory with energy columns from a connection ``compute_kpis`` ran on.

    Args:
        con: the connection.
        dst: the Parquet file.
        distribution_id: the vehicle distribution whose models the energy columns use.
        sql_dir: folder holding the queries.
        compact: the compact form (rows by vehicle within each batch of ``_BATCH_ROWS``);
            plain float64 when False.

    Returns:
        Number of rows written.

    Raises:
        wavebench.core.compact.OutOfRange: ``compact`` and a value too large for its integer.
    """
    sql = sqlrun.load(EXPORT_ORDER[0], sql_dir)
    try:
        reader = con.sql(sql.body, params=sql.bind({"distribution_id": distribution_id})).to_arrow_reader(_BATCH_ROWS)
    except duckdb.Error as exc:
        raise type(exc)(f"{sql.step.path}: {exc}") from exc
    rows = 0
    schema, options = ((COMPACT_ENERGY_SCHEMA, COMPACT_ENERGY_OPTIONS) if compact else (TRAJECTORY_ENERGY_SCHEMA, {}))
    with pq.ParquetWriter(dst, schema, **options) as writer:
        for batch in reader:
            table = pa.Table.from_batches([batch]).select(TRAJECTORY_ENERGY_SCHEMA.names).cast(TRAJECTORY_ENERGY_SCHEMA)
            if compact:
                table = compact_form.encode(table, ENERGY_DECIMALS)
            writer.write_table(table)
            rows += batch.num_rows
        if compact:
            writer.add_key_value_metadata(compact_form.footer_metadata(TRAJECTORY_ENERGY_SCHEMA, ENERGY_DECIMALS))
    return rows
