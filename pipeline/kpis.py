"""Key performance indicators of one run, computed by the queries in ``sql/`` on DuckDB.

The queries are layered (``staging`` -> ``kpi`` -> ``leaderboard``), one relation per file, in
the explicit order :data:`RUN_ORDER`. Every value they need (warm-up, measured domain, bin
widths, braking decelerations, FollowerStopper thresholds) is a field of :class:`KpiParams`,
bound as a parameter; the energy models are reached through the functions ``wavebench.energy.duckdb``
registers, so no coefficient or unit constant lives in SQL. See ``docs/kpis.md`` for every KPI.

Typical use::

    result = compute_kpis(Path("run.parquet"), get_scenario("i210-5lane-v1"))
    result.summary["fuel_economy_mpg"]["fleet-mix-v1"]
    result.tables["time_space"]  # pyarrow.Table for a plot
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core import compact
from wavebench.core.errors import Problem, TrajectoryError
from wavebench.core.scenarios import Scenario
from wavebench.core.trajectory import SCHEMA
from wavebench.core.units import METERS_PER_MILE
from wavebench.energy.duckdb import register as register_energy
from wavebench.energy.fuel_models import ENERGY_VERSION
from wavebench.pipeline import sqlrun
from wavebench.pipeline.kpi_columns import summary_values
from wavebench.pipeline.leaderboard import LEADERBOARD_ORDER
from wavebench.pipeline.sqlrun import Step
from wavebench.pipeline.trajectories import EXPORT_ORDER
from wavebench.sim.controllers.follower_stopper import FollowerStopperParams

#: Run order of one run's KPIs. ``trajectory`` and ``energy_trace`` are views: the first only
#: renames the file's columns, the second (every sample under each of its vehicle's models) is
#: read by the per-sample trajectory export and never stored. ``lane_changes`` follows
#: ``energy_profile_samples``, whose one window over (vehicle, time) flags the changes.
RUN_ORDER: tuple[Step, ...] = (
    Step("staging", "trajectory", "view"),
    Step("staging", "run_extent"),
    Step("staging", "measured_samples"),
    Step("staging", "domain_crossings"),
    Step("staging", "vehicles"),
    Step("staging", "vehicle_models"),
    Step("staging", "energy_trace", "view"),
    Step("kpi", "vehicle_energy"),
    Step("kpi", "fuel_economy"),
    Step("kpi", "percent_infeasible"),
    Step("kpi", "throughput"),
    Step("kpi", "flow_by_minute"),
    Step("kpi", "network_speed"),
    Step("kpi", "safety"),
    Step("kpi", "vehicle_metrics"),
    Step("kpi", "hist_mpg"),
    Step("kpi", "hist_space_gap"),
    Step("kpi", "hist_time_gap"),
    Step("kpi", "hist_speed"),
    Step("kpi", "follower_stopper_regions"),
    Step("staging", "energy_profile_samples"),
    Step("kpi", "lane_changes"),
    Step("kpi", "metrics_by_time"),
    Step("kpi", "metrics_by_distance"),
    Step("kpi", "time_space"),
    Step("kpi", "run_summary"),
)

#: Version of the queries: changes whenever any file a stored result depends on (the run's KPIs,
#: the leaderboard, the per-sample export), its kind or the order changes.
QUERY_VERSION: str = "kpi-" + sqlrun.fingerprint(RUN_ORDER + LEADERBOARD_ORDER + EXPORT_ORDER)

#: Relations a page plots or lists, returned in :attr:`KpiResult.tables` (small by construction:
#: per vehicle, per bin or one row; the per-sample staging relations are left out).
RESULT_TABLES: tuple[str, ...] = ("run_extent",) + tuple(s.relation for s in RUN_ORDER if s.layer == "kpi")

@dataclass(frozen=True)
class KpiParams:
    """Everything the KPI queries are parameterised by.

    ``None`` for the domain or the horizon means "what the data covers". There is no step
    parameter: rates are integrated with the step the data was written at (``run_extent.dt_s``,
    bound as ``$dt_s``), so a run written at any step is measured correctly.
    """

    warmup_s: float = 0.0  # [s] samples before this time are not measured
    t_max_s: float | None = None  # [s] samples after this time are not measured; None = run end
    x_min_m: float | None = None  # [m] upstream end of the measured domain; None = lowest x
    x_max_m: float | None = None  # [m] downstream end of the measured domain; None = highest x
    min_distance_m: float = 10.0  # [m] a vehicle counts for fuel economy only beyond this distance
    min_samples: int = 10  # [-] ... and with more samples than this
    flow_bin_s: float = 60.0  # [s] inflow/outflow bin
    time_bin_s: float = 10.0  # [s] metrics-by-time bin
    distance_bin_m: float = 10.0  # [m] metrics-by-distance bin
    ts_time_bin_s: float = 10.0  # [s] time-space diagram time bin
    ts_space_bin_m: float = 20.0  # [m] time-space diagram space bin
    mpg_bin: float = 2.0  # [mile/gal] mpg histogram bin
    space_gap_bin_m: float = 1.0  # [m] space-gap histogram bin
    time_gap_bin_s: float = 0.1  # [s] time-gap histogram bin
    speed_bin_m_per_s: float = 1.0  # [m/s] speed histogram bin
    leader_decel_mps2: float = 2.0  # [m/s^2] leader's braking in the safety manoeuvre
    ego_decel_mps2: float = 1.0  # [m/s^2] ego's braking in the safety manoeuvre
    follower_stopper: FollowerStopperParams = field(default_factory=FollowerStopperParams)
    distribution_id: str | None = None  # distribution of the by-time/by-distance profiles; None = first

    def __post_init__(self) -> None:
        positive = ("flow_bin_s", "time_bin_s", "distance_bin_m", "ts_time_bin_s", "ts_space_bin_m",
                    "mpg_bin", "space_gap_bin_m", "time_gap_bin_s", "speed_bin_m_per_s",
                    "leader_decel_mps2", "ego_decel_mps2")
        for name in positive:
            if not _finite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ValueError(f"KpiParams.{name} must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("warmup_s", "min_distance_m", "min_samples"):
            if not _finite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"KpiParams.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        for name in ("t_max_s", "x_min_m", "x_max_m"):
            value = getattr(self, name)
            if value is not None and not _finite(value):
                raise ValueError(f"KpiParams.{name} must be a finite number or None, got {value!r}")
        if self.x_min_m is not None and self.x_max_m is not None and not self.x_min_m < self.x_max_m:
            raise ValueError(f"KpiParams.x_max_m must exceed x_min_m, got {self.x_min_m!r} .. {self.x_max_m!r}")
        if self.t_max_s is not None and not self.t_max_s > self.warmup_s:
            raise ValueError(f"KpiParams.t_max_s must exceed warmup_s, got {self.t_max_s!r}")

    @classmethod
    def for_scenario(cls, scenario: Scenario | None, **overrides: Any) -> KpiParams:
        """The parameters a scenario defines: its warm-up, horizon and measured domain.

        Without a scenario there is no warm-up and the whole road and run are measured.
        """
        if scenario is None:
            return cls(**overrides)
        lo, hi = scenario.domain
        base = {"warmup_s": scenario.warmup, "t_max_s": scenario.warmup + scenario.horizon,
                "x_min_m": lo, "x_max_m": hi}
        return cls(**{**base, **overrides})

    def bindings(self) -> dict[str, Any]:
        """Every ``$parameter`` the queries may use, with this object's values (None unresolved)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "follower_stopper"}
        fs = self.follower_stopper
        values.update(fs_dx10_m=fs.dx10, fs_dx20_m=fs.dx20, fs_dx30_m=fs.dx30,
                      fs_d1_mps2=fs.d1, fs_d2_mps2=fs.d2, fs_d3_mps2=fs.d3,
                      meters_per_mile=METERS_PER_MILE)
        return values


@dataclass(frozen=True)
class KpiResult:
    """The KPIs of one run.

    Attributes:
        summary: JSON-friendly headline figures (see :func:`compute_kpis`).
        tables: relation name -> pyarrow table, for every relation of :data:`RESULT_TABLES`.
        query_version: :data:`QUERY_VERSION` of the queries that computed it.
        energy_version: version of the energy models (``wavebench.energy.fuel_models.ENERGY_VERSION``).
        timings_s: relation name -> wall time [s] its step took, in run order (a view's readers
            pay for it; ``bench/bench_kpis.py`` prints them).
    """

    summary: dict[str, Any]
    tables: dict[str, pa.Table]
    query_version: str
    energy_version: str
    timings_s: dict[str, float] = field(default_factory=dict)


def compute_kpis(parquet_path: Path, scenario: Scenario | None = None, *,
                 con: duckdb.DuckDBPyConnection | None = None, params: KpiParams | None = None,
                 sql_dir: Path = sqlrun.SQL_DIR, as_run: str | None = None) -> KpiResult:
    """Compute every KPI of one trajectory file.

    Args:
        parquet_path: a Parquet file in ``wavebench.core.trajectory.SCHEMA`` (convert other formats first with
            ``wavebench.pipeline.readers.convert_to_parquet``).
        scenario: the scenario the run belongs to; it defines warm-up, horizon and domain.
        con: DuckDB connection to work on (its temporary relations are replaced); a private
            in-memory one when omitted.
        params: explicit parameters instead of ``KpiParams.for_scenario(scenario)``.
        sql_dir: folder holding the queries (tests point it at modified copies).
        as_run: read the file as its conversion for this run id would hold it (for a file that
            ``convert_to_parquet(reuse=True)`` reused): ``run_id`` and ``source_id`` set to it,
            and a vehicle's first ``realized_accel``, which our simulator leaves empty and
            conversion makes 0, read as 0 (the reuse admits no other empty one).

    Returns:
        The result. ``summary`` holds ``fuel_economy_mpg``, ``local_fuel_economy_mpg`` and
        ``percent_infeasible`` (objects: distribution id -> value), ``throughput_veh_per_hour``,
        ``avg_speed_m_per_s`` (time-mean of instantaneous speeds), ``distance_weighted_speed_m_per_s``,
        ``vmt_miles``, ``vehicles_counted``, ``safety_rate_pct``, ``worst_safety_value_m``,
        ``lane_changes_per_100_veh``, ``n_rows``, ``n_vehicles``, the resolved window, and the
        query and energy versions. Figures that cannot be computed (no vehicle counted, fewer than
        two entries) are None.

    Raises:
        TrajectoryError: the file is not Parquet or lacks a column of the schema.
    """

    path = Path(parquet_path)
    schema = _check_columns(path)
    params = params or KpiParams.for_scenario(scenario)
    own = con is None
    con = con or duckdb.connect()
    try:
        register_energy(con)
        source = con.read_parquet(str(path))
        if compact.is_compact(schema.metadata):
            # The compact form's decimals and differences become the plain DOUBLE columns here,
            # once, so every query sees the types of a plain file (wavebench.core.compact).
            source = source.project(compact.sql_select(schema))
        if as_run is not None:
            source = source.project(_as_converted(as_run))
        source.create_view("trajectory_source", replace=True)
        values = params.bindings()
        timings: dict[str, float] = {}
        for step in RUN_ORDER:
            timings[step.relation] = sqlrun.create(con, sqlrun.load(step, sql_dir), values)
            if step.relation == "run_extent":
                values = _resolve(con, params, values)
        tables = {name: con.table(name).to_arrow_table() for name in RESULT_TABLES}
    finally:
        if own:
            con.close()
    summary = _summary(tables, values, scenario, QUERY_VERSION, ENERGY_VERSION)
    return KpiResult(summary=summary, tables=tables, query_version=QUERY_VERSION, energy_version=ENERGY_VERSION,
                     timings_s=timings)


def _as_converted(run_id: str) -> str:
    """Select list of the contract's columns as conversion for ``run_id`` writes them (``as_run``)."""
    literal = "'" + run_id.replace("'", "''") + "'"
    items = []
    for name in SCHEMA.names:
        if name in ("run_id", "source_id"):
            items.append(f'{literal} AS "{name}"')
        elif name == "realized_accel":
            items.append('coalesce("realized_accel", 0.0) AS "realized_accel"')
        else:
            items.append(f'"{name}"')
    return ", ".join(items)


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check_columns(path: Path) -> pa.Schema:
    """Reject a file that is not Parquet or lacks a schema column, naming file and column.

    Returns:
        The file's schema, with its footer's key-value metadata (the compact form's record).
    """
    try:
        meta = pq.read_metadata(path)
        schema = meta.schema.to_arrow_schema().with_metadata(meta.metadata or {})
        names = set(compact.plain_schema(schema).names) if compact.is_compact(meta.metadata) else set(schema.names)
    except (OSError, pa.ArrowException) as exc:
        raise TrajectoryError(f"{path.name} is not a readable Parquet file",
                              [Problem(str(exc), file=path.name)]) from exc
    missing = [name for name in SCHEMA.names if name not in names]
    if missing:
        raise TrajectoryError(
            f"{path.name} lacks {len(missing)} column(s) of the trajectory schema",
            [Problem("missing column (convert the file with pipeline.readers first)", file=path.name, column=c)
             for c in missing],
        )
    return schema


def _resolve(con: duckdb.DuckDBPyConnection, params: KpiParams, values: dict[str, Any]) -> dict[str, Any]:
    """Fill the window ``params`` leaves to the data from ``run_extent``; note the data's step."""
    t_end, x_lo, x_hi, dt = con.execute("SELECT t_end_s, x_lo_m, x_hi_m, dt_s FROM run_extent").fetchone()
    first = con.execute("SELECT distribution_id FROM energy_distributions LIMIT 1").fetchone()
    resolved = dict(values)
    resolved["dt_s"] = dt
    fallback = {"t_max_s": t_end, "x_min_m": x_lo, "x_max_m": x_hi, "distribution_id": first and first[0]}
    for name, data_value in fallback.items():
        if resolved[name] is None:
            resolved[name] = data_value
    # An empty run has no extent; any finite numbers keep the queries well-formed (they select nothing).
    for name in ("t_max_s", "x_min_m", "x_max_m"):
        resolved[name] = float(0.0 if resolved[name] is None else resolved[name])
    return resolved


def _summary(tables: dict[str, pa.Table], values: dict[str, Any], scenario: Scenario | None,
             query_version: str, energy_version: str) -> dict[str, Any]:
    extent = (tables["run_extent"].to_pylist() or [{}])[0]
    return {
        "scenario_id": scenario.id if scenario else None,
        **summary_values(tables["run_summary"].to_pylist()),
        "n_rows": extent.get("n_rows", 0),
        "n_vehicles": extent.get("n_vehicles", 0),
        "window": {"warmup_s": values["warmup_s"], "t_max_s": values["t_max_s"],
                   "x_min_m": values["x_min_m"], "x_max_m": values["x_max_m"], "dt_s": values["dt_s"]},
        "profile_distribution_id": values["distribution_id"],
        "query_version": query_version,
        "energy_version": energy_version,
    }
