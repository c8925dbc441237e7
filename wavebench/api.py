"""The Python API for notebooks and scripts: ``wavebench.simulate``, ``wavebench.kpis``, ``wavebench.Client``.

The same machinery as the command line, with Python values in and out: a trajectory as a pyarrow
Table, the KPIs as an object holding the summary and every result table (pandas on request), a
server's results as DataFrames. ``import wavebench`` loads none of this; the package's
``__getattr__`` imports this module on first use, and this module imports the simulator, DuckDB
and pandas only inside the functions that need them. See docs/python.md.
"""

from __future__ import annotations

import html
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from wavebench.client import ApiError, Client

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from wavebench.core.scenarios import Scenario
    from wavebench.sim.run import RunInfo

__all__ = ["ApiError", "Client", "Kpis", "kpis", "simulate", "write_tables"]

#: File name of the summary :meth:`Kpis.write` and ``wavebench kpis --out`` write beside the tables.
SUMMARY_FILE = "summary.json"


def simulate(scenario: str | Scenario, controller: str | None = None, *, penetration: float = 0.05,
             params: Mapping[str, Any] | None = None, seed: int = 0, duration: float | None = None,
             out: str | Path | None = None, human_model: str = "idm", compact: bool = False) -> pa.Table | RunInfo:
    """Run a scenario on the numpy engine (``wavebench simulate``).

    Args:
        scenario: scenario id, e.g. ``"ring-22-v1"``.
        controller: registered controller name (``"follower-stopper"``...); None is the all-human baseline.
        penetration: [-] share of CAVs (ignored without a controller).
        params: overrides as ``--param`` spells them: ``{"v_des": 4}``, ``{"human.T": 1.2}``.
        seed: random seed; equal seeds give identical trajectories.
        duration: [s] simulated time; the scenario's warm-up plus horizon when None.
        out: a ``.parquet`` or ``.csv`` file to write instead of returning the trajectory.
        human_model: car-following model of the human drivers.
        compact: write ``out`` (Parquet) in the compact form, a tenth of the bytes, as
            ``wavebench simulate`` does (docs/trajectory-format.md, "Compact form"); plain float64
            columns when False, which any Parquet reader takes as they are.

    Returns:
        Without ``out``, the trajectory as a pyarrow Table in the trajectory schema, its provenance
        record in the schema metadata (so :func:`kpis` finds the scenario); with ``out``, the run's
        :class:`~wavebench.sim.run.RunInfo` (``.out`` is the file).
    """
    import pyarrow.parquet as pq

    from wavebench.sim.run import simulate as run

    kwargs = dict(controller=controller, penetration=penetration, params=dict(params or {}), seed=seed,
                  duration=duration, human_model=human_model)
    if out is not None:
        return run(scenario, out=out, compact=compact, **kwargs)
    with tempfile.TemporaryDirectory(prefix="wavebench-sim-") as tmp:
        path = Path(tmp) / "trajectory.parquet"
        run(scenario, out=path, **kwargs)
        return pq.read_table(path)


@dataclass(frozen=True)
class Kpis:
    """Every KPI of one run: the summary and each result table.

    Attributes:
        summary: headline figures as ``wavebench kpis --json`` prints them (``fuel_economy_mpg`` is
            distribution id -> mpg, and so on; docs/kpis.md).
        tables: table name -> pyarrow Table (``vehicle_metrics``, ``time_space``, ``hist_mpg``, ...).

    A table is also an attribute, as a DataFrame: ``result.vehicle_metrics``.
    """

    summary: dict[str, Any]
    tables: dict[str, pa.Table] = field(repr=False)

    @property
    def names(self) -> list[str]:
        """The result tables' names, in the queries' order."""
        return list(self.tables)

    @property
    def fleet_mpg(self) -> float | None:
        """[mpg] fleet fuel economy under the leaderboard's default distribution (``fleet-mix-v1``)."""
        mpg = self.summary.get("fuel_economy_mpg") or {}
        return mpg.get("fleet-mix-v1") if isinstance(mpg, dict) else None

    def table(self, name: str) -> pa.Table:
        """One result table as Arrow; raises KeyError naming the known ones."""
        try:
            return self.tables[name]
        except KeyError:
            raise KeyError(f"no table {name!r}; tables: {', '.join(self.tables)}") from None

    def to_pandas(self, name: str | None = None) -> pd.DataFrame | dict[str, pd.DataFrame]:
        """One table as a DataFrame, or every table (name -> DataFrame) without ``name``."""
        if name is not None:
            return self.table(name).to_pandas()
        return {n: t.to_pandas() for n, t in self.tables.items()}

    def __getattr__(self, name: str) -> pd.DataFrame:
        tables = self.__dict__.get("tables") or {}
        if name in tables:
            return tables[name].to_pandas()
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r} (tables: {', '.join(tables)})")

    def __dir__(self) -> list[str]:
        return [*super().__dir__(), *self.tables]

    def write(self, out: str | Path, format: Literal["parquet", "csv", "json"] = "parquet") -> dict[str, Path]:  # noqa: A002
        """Write every table as ``<out>/<name>.<format>`` and the summary as ``<out>/summary.json``.

        CSV and JSON are the bytes the server's ``/runs/{id}/tables/{name}`` answers for them.
        Returns table name (and ``"summary"``) -> file written.
        """
        return write_tables(self.tables, self.summary, Path(out), format)

    def _headline(self) -> list[tuple[str, str]]:
        s = self.summary
        window = s.get("window") or {}
        rows = [("scenario", str(s.get("scenario_id") or "(none: whole run measured)")),
                ("fleet mpg (fleet-mix-v1)", _fmt(self.fleet_mpg)),
                ("vehicles counted", _fmt(s.get("vehicles_counted"))),
                ("throughput [veh/h]", _fmt(s.get("throughput_veh_per_hour"))),
                ("mean speed [m/s]", _fmt(s.get("avg_speed_m_per_s"))),
                ("window [s]", f"{_fmt(window.get('warmup_s'))} .. {_fmt(window.get('t_max_s'))}"),
                ("tables", ", ".join(self.tables))]
        return rows

    def __repr__(self) -> str:
        lines = [f"  {k}: {v}" for k, v in self._headline()]
        return "Kpis(\n" + "\n".join(lines) + "\n)"

    def _repr_html_(self) -> str:
        cells = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
                        for k, v in self._headline())
        return f"<table><caption>wavebench KPIs</caption>{cells}</table>"


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:,.2f}"
    return str(value)


def kpis(data: str | Path | pd.DataFrame | pa.Table, scenario: str | Scenario | None = None,
         **params: Any) -> Kpis:
    """Compute every KPI of one run (``wavebench kpis``).

    Args:
        data: a trajectory file (Parquet, CSV, gzip CSV, SUMO FCD, the predecessor's emission CSV),
            a pandas DataFrame or a pyarrow Table with the trajectory columns (docs/trajectory-format.md).
            It is validated and converted exactly as an upload is.
        scenario: scenario id (its warm-up, horizon and measured domain apply); without it, the
            scenario of the data's provenance record (a file's, or a Table's schema metadata), and
            for data without one the whole run and road are measured.
        **params: overrides of :class:`wavebench.pipeline.kpis.KpiParams` (``time_bin_s=5``...).

    Raises:
        wavebench.core.errors.TrajectoryError: the data breaks the trajectory contract (its problems
            name row and column).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from wavebench.core import provenance
    from wavebench.core.scenarios import Scenario, get_scenario
    from wavebench.pipeline.kpis import KpiParams, compute_kpis
    from wavebench.pipeline.readers import convert_to_parquet

    with tempfile.TemporaryDirectory(prefix="wavebench-kpis-") as tmp:
        tmp_dir = Path(tmp)
        if isinstance(data, str | Path):
            src = Path(data)
            if not src.is_file():
                raise FileNotFoundError(f"{src}: no such file")
            record = provenance.read(src)
        else:
            table = data if isinstance(data, pa.Table) else pa.Table.from_pandas(data, preserve_index=False)
            record = provenance.from_parquet_metadata(table.schema.metadata, "the table's schema metadata")
            src = tmp_dir / "input.parquet"
            pq.write_table(table, src)
        if scenario is None and record is not None:
            scenario = record.get("scenario_id")
        chosen = scenario if isinstance(scenario, Scenario) else get_scenario(scenario) if scenario else None
        parquet = tmp_dir / "trajectory.parquet"
        convert_to_parquet(src, parquet)
        result = compute_kpis(parquet, chosen, params=KpiParams.for_scenario(chosen, **params) if params else None)
    return Kpis(summary=result.summary, tables=dict(result.tables))


def write_tables(tables: Mapping[str, pa.Table], summary: Mapping[str, Any], out: Path,
                 format: Literal["parquet", "csv", "json"] = "parquet") -> dict[str, Path]:  # noqa: A002
    """Write each table as ``<out>/<name>.<format>`` and ``summary`` as ``<out>/summary.json``."""
    from wavebench.web.exports import write_json_value, write_table

    if format not in ("parquet", "csv", "json"):
        raise ValueError(f"unknown format {format!r}; use parquet, csv or json")
    out.mkdir(parents=True, exist_ok=True)
    written = {name: write_table(table, out / f"{name}.{format}", format) for name, table in tables.items()}
    summary_path = out / SUMMARY_FILE
    summary_path.write_bytes(write_json_value(dict(summary)))
    written["summary"] = summary_path
    return written
