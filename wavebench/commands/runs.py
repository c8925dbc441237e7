"""`wavebench runs`: list a leaderboard server's runs (``GET /api/v1/runs``), newest first."""

from __future__ import annotations

import typer

from wavebench import exit_codes
from wavebench.options import JSON_HELP, TOKEN_ENV, URL_DEFAULT, URL_HELP

#: ``wavebench.pipeline.records.RunStatus``, named here so that listing runs does not import the
#: pipeline (pyarrow: half a second); a test keeps the two equal.
STATUSES = ("queued", "processing", "done", "rejected", "failed")

#: Most runs the server lists in one answer (``GET /api/v1/runs?limit=``).
SERVER_LIMIT = 5000

#: Table columns: header (units in brackets) and the ``RunBrief`` field shown.
COLUMNS = (("run", "run_id"), ("scenario", "scenario_id"), ("controller", "controller"), ("seed", "seed"),
           ("penetration", "penetration"), ("submitter", "submitter"), ("status", "status"),
           ("fleet [mpg]", "fuel_economy_mpg"), ("submitted [UTC]", "submitted_at"))


def _cell(field: str, run: dict) -> str:
    value = run.get(field)
    if value is None:
        return "-"
    if field == "fuel_economy_mpg":
        return f"{value:.2f}"
    if field == "status":
        return value + (" (stale)" if run.get("stale") else "") + (" (baseline)" if run.get("is_baseline") else "")
    if field == "submitted_at":
        return str(value).replace("T", " ")[:19]
    return str(value)


def register(app: typer.Typer) -> None:
    @app.command()
    def runs(
        url: str = typer.Option(URL_DEFAULT, "--url", help=URL_HELP),
        token: str | None = typer.Option(None, "--token", envvar=TOKEN_ENV,
                                         help="API token (listing is public; sent when given)."),
        scenario: str | None = typer.Option(None, "--scenario", help="Only this scenario's runs, e.g. ring-22-v1."),
        status: str | None = typer.Option(None, "--status",
                                          help="Only runs in this status: queued, processing, done, rejected, failed."),
        submitter: str | None = typer.Option(None, "--submitter", help="Only the runs of this token holder."),
        limit: int = typer.Option(50, "--limit", min=1, max=SERVER_LIMIT, help="At most this many runs."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
    ) -> None:
        """List the runs of a leaderboard server, newest first, as a table (or --json).

        Examples:

          wavebench runs --url http://127.0.0.1:8000

          wavebench runs --scenario ring-22-v1 --status rejected --limit 10

          wavebench runs --submitter alice --json

        Exit status 1 when the server cannot be reached or answers an error.
        """
        import httpx

        from wavebench.client import ApiError
        from wavebench.options import connect, header, print_json, table_console
        from wavebench.web.paths import API_PREFIX

        if status is not None and status not in STATUSES:
            raise typer.BadParameter(f"unknown status {status!r}; use one of {', '.join(STATUSES)}",
                                     param_hint="--status")
        query: dict[str, object] = {"limit": limit}
        for name, value in (("scenario", scenario), ("status", status), ("submitter", submitter)):
            if value:
                query[name] = value
        try:
            with connect(url, token) as client:
                listed = client.get(f"{API_PREFIX}/runs", **query)
        except ApiError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        except httpx.TransportError as exc:
            typer.echo(f"error: cannot reach {url}: {exc} (is `wavebench serve` running there?)", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        if as_json:
            print_json(listed)
            return
        from rich.table import Table

        table = Table(title=f"{len(listed)} run(s) on {url}", title_justify="left")
        for name, _ in COLUMNS:
            table.add_column(header(name), no_wrap=True, justify="right" if name.startswith("fleet") else "left")
        for run in listed:
            table.add_row(*(header(_cell(field, run)) for _, field in COLUMNS))
        table_console().print(table)
