"""`wavebench kpis`: every KPI of one trajectory file, as a table or as one JSON object, and with
``--out`` every result table written as files (the same files ``wavebench download`` fetches)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import typer

from wavebench import exit_codes
from wavebench.options import header


def register(app: typer.Typer) -> None:
    @app.command()
    def kpis(
        file: Path = typer.Argument(..., help="Trajectory file: Parquet, CSV, gzip CSV or SUMO FCD output."),
        scenario: str | None = typer.Option(
            None, "--scenario", "-s",
            help="Scenario id (e.g. i210-5lane-v1): its warm-up, horizon and measured domain apply. "
                 "Without it, the scenario of the file's provenance record; for a file without one, the "
                 "whole run and road are measured."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON object (the summary) instead of a table."),
        out: Path | None = typer.Option(None, "--out", "-o", file_okay=False,
                                        help="Directory to write every result table and summary.json into "
                                             "(created if missing)."),
        fmt: str = typer.Option("parquet", "--format", help="Format of the tables written with --out: parquet, "
                                                            "csv or json."),
    ) -> None:
        """Compute every KPI of one run: fuel economy per vehicle distribution, throughput, speeds,
        safety, lane changes and more (docs/kpis.md).

        Examples:

          wavebench kpis ring.parquet --scenario ring-22-v1 --json

          wavebench kpis ring.parquet --out ring-kpis/                 # every table as Parquet + summary.json

          wavebench kpis ring.parquet --out ring-kpis/ --format csv
        """
        from wavebench.core import provenance
        from wavebench.core.errors import WavebenchError
        from wavebench.core.scenarios import get_scenario
        from wavebench.pipeline.kpis import compute_kpis

        if fmt not in ("parquet", "csv", "json"):
            raise typer.BadParameter(f"unknown format {fmt!r}; use parquet, csv or json", param_hint="--format")
        if not file.is_file():
            typer.echo(f"error: {file}: no such file", err=True)
            raise typer.Exit(exit_codes.USAGE)
        try:
            if scenario is None:
                record = provenance.read(file)
                scenario = record.get("scenario_id") if record else None
            chosen = get_scenario(scenario) if scenario else None
        except provenance.ProvenanceError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_codes.USAGE) from None
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            raise typer.Exit(exit_codes.USAGE) from None
        try:
            with tempfile.TemporaryDirectory(prefix="wavebench-kpis-") as tmp:
                parquet = _as_parquet(file, Path(tmp))
                result = compute_kpis(parquet, chosen)
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            for problem in exc.problems[:20]:
                typer.echo(f"  {problem}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        if out is not None:
            from wavebench.api import write_tables

            written = write_tables(result.tables, result.summary, out, fmt)
            typer.echo(f"wrote {len(written) - 1} tables ({fmt}) and {written['summary'].name} to {out}", err=True)
        if as_json:
            typer.echo(json.dumps(result.summary, allow_nan=False))
        else:
            _print_table(result.summary)


def _as_parquet(src: Path, tmp: Path) -> Path:
    """A validated copy of ``src`` in the schema (any accepted format); nothing is trusted unchecked."""
    from wavebench.pipeline.readers import convert_to_parquet

    dst = tmp / "trajectory.parquet"
    convert_to_parquet(src, dst)
    return dst


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:,.{digits}f}"
    return str(value)


def _print_table(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    fuel = Table(title="Fuel economy by vehicle distribution")
    for title in ("distribution", "network mpg", "local mpg", "% infeasible"):
        fuel.add_column(header(title), justify="right" if title != "distribution" else "left")
    for dist, mpg in summary["fuel_economy_mpg"].items():
        fuel.add_row(dist, _fmt(mpg), _fmt(summary["local_fuel_economy_mpg"].get(dist)),
                     _fmt(summary["percent_infeasible"].get(dist)))
    console.print(fuel)

    flow = Table(title="Traffic")
    flow.add_column("KPI")
    flow.add_column("value", justify="right")
    rows = (
        ("vehicles counted", summary["vehicles_counted"]),
        ("throughput [veh/h]", summary["throughput_veh_per_hour"]),
        ("mean speed [m/s]", summary["avg_speed_m_per_s"]),
        ("distance-weighted speed [m/s]", summary["distance_weighted_speed_m_per_s"]),
        ("VMT [mile]", summary["vmt_miles"]),
        ("safety rate [%]", summary["safety_rate_pct"]),
        ("worst safety value [m]", summary["worst_safety_value_m"]),
        ("lane changes per 100 veh", summary["lane_changes_per_100_veh"]),
        ("rows", summary["n_rows"]),
    )
    for name, value in rows:
        flow.add_row(header(name), _fmt(value))
    console.print(flow)
    window = summary["window"]
    console.print(
        f"measured {window['warmup_s']:g} s .. {window['t_max_s']:g} s, "
        f"x {window['x_min_m']:g} m .. {window['x_max_m']:g} m, step {window['dt_s']:g} s; "
        f"queries {summary['query_version']}, energy {summary['energy_version']}"
    )
