"""`wavebench submit`: upload a trajectory file to a leaderboard over HTTP and print its run id."""

from __future__ import annotations

from pathlib import Path

import typer


def _query(scenario: str, controller: str, penetration: float | None, params: list[str], baseline: bool,
           engine: str | None, notes: str | None, filename: str) -> list[tuple[str, str]]:
    query = [("scenario_id", scenario), ("controller", controller), ("filename", filename)]
    if penetration is not None:
        query.append(("penetration", repr(penetration)))
    query += [("param", p) for p in params]
    if baseline:
        query.append(("is_baseline", "true"))
    if engine:
        query.append(("engine", engine))
    if notes:
        query.append(("notes", notes))
    return query


def register(app: typer.Typer) -> None:
    @app.command()
    def submit(
        file: Path = typer.Argument(..., exists=True, dir_okay=False, readable=True,
                                    help="Trajectory: CSV, gzip CSV, Parquet or SUMO FCD."),
        url: str = typer.Option("http://127.0.0.1:8000", "--url", help="Leaderboard base URL."),
        token: str = typer.Option(..., "--token", envvar="WAVEBENCH_TOKEN", help="API token."),
        scenario: str = typer.Option(..., "--scenario", help="Scenario id, e.g. i210-5lane-v1."),
        controller: str = typer.Option(..., "--controller", help="Controller name, e.g. follower-stopper."),
        penetration: float | None = typer.Option(None, "--penetration", min=0.0, max=1.0,
                                                 help="Share of automated vehicles, 0..1."),
        param: list[str] = typer.Option([], "--param", help="Controller parameter K=V (repeatable)."),
        baseline: bool = typer.Option(False, "--baseline", help="Submit as the scenario's baseline (admin)."),
        engine: str | None = typer.Option(None, "--engine", help="Simulator that produced the file."),
        notes: str | None = typer.Option(None, "--notes", help="Free text shown with the run."),
        wait_: bool = typer.Option(False, "--wait", help="Wait until the run is processed."),
        timeout: float = typer.Option(600.0, "--timeout", help="[s] longest wait with --wait."),
    ) -> None:
        """Upload a run and print its id (and, with --wait, its final status)."""
        for p in param:
            if "=" not in p:
                raise typer.BadParameter(f"{p!r} is not K=V", param_hint="--param")
        import httpx

        from wavebench.client import ApiError, Client, upload_with_progress

        query = _query(scenario, controller, penetration, param, baseline, engine, notes, file.name)
        try:
            client = Client(url, token)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--url") from None
        with client:
            try:
                accepted = upload_with_progress(client, file, query)
                typer.echo(accepted["run_id"])
                run = client.wait(accepted["run_id"], timeout) if wait_ else None
            except ApiError as exc:
                typer.echo(str(exc), err=True)
                raise typer.Exit(1) from None
            except httpx.TransportError as exc:
                typer.echo(f"cannot reach {url}: {exc} (is `wavebench serve` running there?)", err=True)
                raise typer.Exit(1) from None
        if run is not None:
            typer.echo(f"status: {run.get('status')}", err=True)
            for reason in run.get("reasons", []):
                typer.echo(f"  - {reason.get('message')}", err=True)
            if run.get("status") != "done":
                raise typer.Exit(2)
