"""The run KPI columns, declared once: every use of a leaderboard column follows this registry.

A ``run_kpis`` row is one run under one vehicle distribution. Its columns have one name from the
SQL that computes them to the JSON a browser reads: ``sql/kpi/run_summary.sql`` computes the KPI
columns, :func:`wavebench.pipeline.kpis.compute_kpis` puts them in the run's summary, the handler
writes the rows (:func:`run_kpis_row`), the catalog stores and returns them, the leaderboard query
ranks them (``sql/leaderboard/leaderboard.sql`` adds the columns marked ``source="leaderboard"``),
the API's leaderboard model is generated from :data:`COLUMNS`, the page builds its
DataTables columns from the ``columns`` the JSON lists, and the ``run_kpis`` Glue table of
``infra/template.yaml`` is checked against :data:`RUN_KPI_COLUMNS` by a test.

Adding a KPI to the leaderboard: one column in ``sql/kpi/run_summary.sql`` (or in the relation it
reads) and one :class:`KpiColumn` here (``docs/kpis.md``, "Adding a KPI").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import pyarrow as pa

#: Arrow type of each column type.
ARROW_TYPES: dict[str, pa.DataType] = {
    "string": pa.string(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(),
}

#: Glue (Hive) type of each column type, for the ``run_kpis`` table of ``infra/template.yaml``.
GLUE_TYPES: dict[str, str] = {"string": "string", "float64": "double", "int64": "bigint", "bool": "boolean"}

Source = Literal["run", "run_summary", "leaderboard"]
Role = Literal["rank", "show", "flag", "hidden"]


@dataclass(frozen=True)
class KpiColumn:
    """One column of a run's KPI row.

    Attributes:
        name: the column's name everywhere: SQL, summary, catalog, JSON, page.
        type: ``string``, ``float64``, ``int64`` or ``bool``.
        unit: unit as shown (``mpg``, ``veh/h``, ``m/s``, ``%``), "" for none.
        label: what a reader calls it (the page's column header, before the unit).
        better: ``higher`` or ``lower`` when one direction is better, else None.
        source: ``run`` (the run's identity and metadata, set by the pipeline),
            ``run_summary`` (computed by ``sql/kpi/run_summary.sql``) or ``leaderboard``
            (computed by the leaderboard query against the baseline).
        per_distribution: the value depends on the vehicle distribution (fuel figures); the
            run's summary then holds a mapping distribution id -> value.
        leaderboard: ``rank`` (the column the leaderboard is ordered by), ``show`` (a column of
            the table), ``flag`` (a boolean marking the column named by ``flags``), ``hidden``.
        flags: for a flag, the shown column it marks.
        doc: one line for the API schema and the docs.
        decimals: digits the page shows after the decimal point.
        scale: the page shows ``value * scale`` in ``unit`` (a share 0..1 as percent: 100).
        signed: the page shows a sign (a change against the baseline).
    """

    name: str
    type: str
    unit: str
    label: str
    better: Literal["higher", "lower"] | None
    source: Source
    per_distribution: bool = False
    leaderboard: Role = "hidden"
    flags: str | None = None
    doc: str = ""
    decimals: int = 2
    scale: float = 1.0
    signed: bool = False

    def __post_init__(self) -> None:
        if self.type not in ARROW_TYPES:
            raise ValueError(f"KpiColumn {self.name!r}: type must be one of {sorted(ARROW_TYPES)}, got {self.type!r}")
        if (self.leaderboard == "flag") != (self.flags is not None):
            raise ValueError(f"KpiColumn {self.name!r}: a flag names the column it marks (flags=...), nothing else does")
        if self.leaderboard == "flag" and self.type != "bool":
            raise ValueError(f"KpiColumn {self.name!r}: a flag is a bool column")

    @property
    def arrow_type(self) -> pa.DataType:
        """The column's Arrow type."""
        return ARROW_TYPES[self.type]

    @property
    def header(self) -> str:
        """Label with the unit in brackets, as a table header shows it."""
        return f"{self.label} [{self.unit}]" if self.unit else self.label

    def describe(self) -> dict[str, Any]:
        """The JSON description the leaderboard lists for the page and API users."""
        return {"name": self.name, "type": self.type, "unit": self.unit, "label": self.label,
                "header": self.header, "better": self.better, "role": self.leaderboard, "flags": self.flags,
                "doc": self.doc, "decimals": self.decimals, "scale": self.scale, "signed": self.signed}


def _run(name: str, type_: str, label: str, doc: str, role: Role = "hidden") -> KpiColumn:
    return KpiColumn(name, type_, "", label, None, "run", leaderboard=role, doc=doc)


#: Every column, in the order the leaderboard shows them: the columns of a stored ``run_kpis`` row
#: (``source`` ``run`` and ``run_summary``) and the columns the leaderboard query adds.
COLUMNS: tuple[KpiColumn, ...] = (
    KpiColumn("rank", "int64", "", "Rank", "lower", "leaderboard", doc="1 = best fleet fuel economy"),
    _run("run_id", "string", "Run", "the run's id"),
    _run("scenario_id", "string", "Scenario", "the scenario the run belongs to"),
    _run("distribution_id", "string", "Distribution", "the vehicle distribution the fuel figures use"),
    _run("entry_id", "string", "Entry", "the entry (configuration) the run is a seed of"),
    _run("controller", "string", "Controller", "the controller (from the file's provenance when it has one)"),
    _run("seed", "int64", "Seed", "the run's random seed"),
    _run("is_baseline", "bool", "Baseline", "whether the run is its scenario's baseline"),
    _run("engine", "string", "Engine", "the simulator that produced the run"),
    _run("submitter", "string", "Submitter", "who submitted the run", "show"),
    KpiColumn("penetration", "float64", "%", "Penetration", None, "run", leaderboard="show",
              doc="share of automated vehicles requested (stored 0..1, shown in percent)", decimals=1,
              scale=100.0),
    KpiColumn("measured_penetration", "float64", "%", "Penetration (measured)", None, "run_summary",
              leaderboard="show", doc="automated vehicles among the vehicles counted (stored 0..1, shown in percent)",
              decimals=1, scale=100.0),
    KpiColumn("fuel_economy_mpg", "float64", "mpg", "Fleet fuel economy", "higher", "run_summary",
              per_distribution=True, leaderboard="rank",
              doc="total distance / total fuel of the vehicles counted in the measured domain"),
    KpiColumn("mpg_change_pct", "float64", "%", "mpg change", "higher", "leaderboard", leaderboard="show",
              doc="100 (mpg / baseline mpg - 1): change of fleet fuel economy against the baseline", signed=True),
    KpiColumn("fuel_saved_pct", "float64", "%", "Fuel saved", "higher", "leaderboard", leaderboard="show",
              doc="100 (1 - baseline mpg / mpg): fuel saved per mile against the baseline", signed=True),
    KpiColumn("throughput_veh_per_hour", "float64", "veh/h", "Throughput", "higher", "run_summary",
              leaderboard="show", doc="vehicles entering the measured domain per hour", decimals=0),
    KpiColumn("throughput_change_pct", "float64", "%", "Throughput change", "higher", "leaderboard",
              leaderboard="show", doc="100 (throughput - baseline) / baseline", signed=True),
    KpiColumn("inflow_drop", "bool", "", "Inflow drop", None, "leaderboard", leaderboard="flag",
              flags="throughput_change_pct", doc="throughput dropped by more than the drop threshold"),
    KpiColumn("avg_speed_m_per_s", "float64", "m/s", "Speed", "higher", "run_summary", leaderboard="show",
              doc="time-mean of the instantaneous speeds of measured samples"),
    KpiColumn("speed_change_pct", "float64", "%", "Speed change", "higher", "leaderboard", leaderboard="show",
              doc="100 (speed - baseline) / baseline", signed=True),
    KpiColumn("speed_drop", "bool", "", "Speed drop", None, "leaderboard", leaderboard="flag",
              flags="speed_change_pct", doc="network speed dropped by more than the drop threshold"),
    KpiColumn("lane_changes_per_100_veh", "float64", "per 100 veh", "Lane changes", None, "run_summary",
              leaderboard="show", doc="lane changes in the measured domain per 100 vehicles counted", decimals=1),
    KpiColumn("safety_rate_pct", "float64", "%", "Safety", "higher", "run_summary", leaderboard="show",
              doc="measured samples with a leader whose safety value is > 0", decimals=1),
    _run("submitted_at", "string", "Submitted", "UTC time of submission (ISO 8601)", "show"),
    KpiColumn("local_fuel_economy_mpg", "float64", "mpg", "Local fuel economy", "higher", "run_summary",
              per_distribution=True, doc="fuel economy of the vehicles counted, inside the domain only"),
    KpiColumn("local_vehicles_counted", "int64", "veh", "Vehicles counted (local)", None, "run_summary",
              per_distribution=True, doc="vehicles counted for the local fuel economy"),
    KpiColumn("percent_infeasible", "float64", "%", "Infeasible samples", "lower", "run_summary",
              per_distribution=True, doc="share of measured samples outside the energy model's feasible region"),
    KpiColumn("vehicles_entered", "int64", "veh", "Vehicles entered", None, "run_summary",
              doc="vehicles that entered the measured domain in the measured time"),
    KpiColumn("distance_weighted_speed_m_per_s", "float64", "m/s", "Distance-weighted speed", "higher",
              "run_summary", doc="total distance / total time of the measured vehicles"),
    KpiColumn("vmt_miles", "float64", "mi", "Vehicle miles travelled", None, "run_summary",
              doc="total distance of measured vehicles in the measured domain"),
    KpiColumn("worst_safety_value_m", "float64", "m", "Worst safety value", "higher", "run_summary",
              doc="lowest safety value of any measured sample"),
    KpiColumn("vehicles_counted", "int64", "veh", "Vehicles counted", None, "run_summary",
              doc="vehicles counted for fuel economy (enough distance and samples)"),
    KpiColumn("cavs_counted", "int64", "veh", "Automated vehicles counted", None, "run_summary",
              doc="automated vehicles among the vehicles counted"),
    _run("energy_version", "string", "Energy version", "energy-model version the row was computed with"),
    _run("query_version", "string", "Query version", "KPI query version the row was computed with"),
    KpiColumn("baseline_run_id", "string", "", "Baseline run", None, "leaderboard",
              doc="the baseline run the changes are computed against"),
)

#: The columns of a stored ``run_kpis`` row (what the handler writes and the catalog keeps).
RUN_KPI_COLUMNS: tuple[KpiColumn, ...] = tuple(c for c in COLUMNS if c.source != "leaderboard")

#: The columns the leaderboard query adds to each row, by comparing it with the scenario's baseline.
LEADERBOARD_COLUMNS: tuple[KpiColumn, ...] = tuple(c for c in COLUMNS if c.source == "leaderboard")

#: The columns the leaderboard page shows, in order (flags are shown on the column they mark).
SHOWN_COLUMNS: tuple[KpiColumn, ...] = tuple(c for c in COLUMNS if c.leaderboard != "hidden")

BY_NAME: dict[str, KpiColumn] = {c.name: c for c in COLUMNS}

#: The schema of the stored ``run_kpis`` relation.
RUN_KPIS_SCHEMA = pa.schema([pa.field(c.name, c.arrow_type) for c in RUN_KPI_COLUMNS])

#: The columns ``sql/kpi/run_summary.sql`` must produce.
SUMMARY_COLUMNS: tuple[KpiColumn, ...] = tuple(c for c in RUN_KPI_COLUMNS if c.source == "run_summary")


def summary_values(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The summary entries of the registry's KPI columns from ``run_summary`` rows.

    A per-distribution column becomes ``{distribution id: value}``; any other column is shared by
    the rows (the largest value where they differ, as for the vehicles counted).
    """
    out: dict[str, Any] = {}
    for column in SUMMARY_COLUMNS:
        if column.per_distribution:
            out[column.name] = {r["distribution_id"]: coerce(column, r.get(column.name)) for r in rows}
        else:
            values = [v for v in (coerce(column, r.get(column.name)) for r in rows) if v is not None]
            out[column.name] = max(values) if values else None
    return out


def run_kpis_row(run: dict[str, Any], summary: dict[str, Any], distribution_id: str) -> dict[str, Any]:
    """One stored ``run_kpis`` row: exactly :data:`RUN_KPI_COLUMNS`, each coerced to its type.

    Args:
        run: the ``source="run"`` values (run id, scenario, metadata fields, versions).
        summary: the run's KPI summary (:func:`summary_values` entries among others).
        distribution_id: the distribution of this row.
    """
    raw: dict[str, Any] = {"distribution_id": distribution_id}
    for column in RUN_KPI_COLUMNS:
        if column.source == "run_summary":
            value = summary.get(column.name)
            raw[column.name] = value.get(distribution_id) if isinstance(value, dict) else value
        elif column.name != "distribution_id":
            raw[column.name] = run.get(column.name)
    return stored_row(raw)


def stored_row(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` as stored: exactly :data:`RUN_KPI_COLUMNS`, each coerced to its type."""
    return {c.name: coerce(c, row.get(c.name)) for c in RUN_KPI_COLUMNS}


def coerce(column: KpiColumn, value: Any) -> Any:
    """``value`` as the column's type (None for missing, NaN or infinite numbers)."""
    if value is None:
        return None
    if column.type == "string":
        return str(value)
    if column.type == "bool":
        return bool(value)
    number = float(value)
    if not math.isfinite(number):
        return None
    return int(number) if column.type == "int64" else number


def rows_to_table(rows: list[dict[str, Any]]) -> pa.Table:
    """``run_kpis`` rows as an Arrow table in :data:`RUN_KPIS_SCHEMA` (other keys are dropped)."""
    return pa.table({c.name: pa.array([coerce(c, r.get(c.name)) for r in rows], c.arrow_type)
                     for c in RUN_KPI_COLUMNS}, schema=RUN_KPIS_SCHEMA)

