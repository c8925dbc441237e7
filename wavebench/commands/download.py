"""`wavebench download RUN`: a done run's result tables from a leaderboard server, as files."""

from __future__ import annotations

from pathlib import Path

import typer

from wavebench import exit_codes
from wavebench.options import JSON_HELP, TOKEN_ENV, URL_DEFAULT, URL_HELP

FORMATS = ("parquet", "csv", "json")


def register(app: typer.Typer) -> None:
    @app.command()
    def download(
        run_id: str = typer.Argument(..., metavar="RUN", help="Run id, as `wavebench submit` prints it."),
        tables: list[str] = typer.Option([], "--table", "-t",
                                         help="A table to download (repeatable); default: every table of the run."),
        fmt: str = typer.Option("parquet", "--format", help="parquet, csv or json (records)."),
        out: Path = typer.Option(..., "--out", "-o", file_okay=False, help="Directory to write <table>.<format> "
                                                                           "files into (created if missing)."),
        url: str = typer.Option(URL_DEFAULT, "--url", help=URL_HELP),
        token: str | None = typer.Option(None, "--token", envvar=TOKEN_ENV,
                                         help="API token (reading is public; sent when given)."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
    ) -> None:
        """Download the result tables of a done run, one file per table.

        Examples:

          wavebench download r20261218T120000-1a2b3c4d --out results/

          wavebench download RUN --table vehicle_metrics --table time_space --format csv --out results/

          wavebench download RUN --out results/ --json        # what was written, as JSON

        CSV text cells that a spreadsheet would read as a formula start with a quote ('). Exit
        status: 0 every table written, 1 the run is unknown, not done or lacks a table named (or
        the server is unreachable), 2 a usage error.
        """
        if fmt not in FORMATS:
            raise typer.BadParameter(f"unknown format {fmt!r}; use one of {', '.join(FORMATS)}", param_hint="--format")
        import httpx

        from wavebench.client import ApiError
        from wavebench.options import connect, print_json

        try:
            with connect(url, token) as client:
                written = client.download(run_id, tables or None, out=out, format=fmt)
        except ApiError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        except httpx.TransportError as exc:
            typer.echo(f"error: cannot reach {url}: {exc} (is `wavebench serve` running there?)", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        except OSError as exc:
            typer.echo(f"error: cannot write into {out}: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        files = [{"table": name, "path": str(path), "bytes": path.stat().st_size} for name, path in written.items()]
        if as_json:
            print_json({"run_id": run_id, "format": fmt, "out": str(out), "files": files})
        else:
            for item in files:
                typer.echo(f"{item['path']}\t{item['bytes']} bytes")
