"""`wavebench submit`: upload trajectory files to a leaderboard over HTTP and print their run ids.

Each file becomes its own run. A file that carries its provenance (the ``wavebench.run`` record,
``docs/trajectory-format.md``) needs no metadata: the server reads scenario, controller,
parameters, penetration, seed and engine from it, so only what the user types is sent and the
server refuses a typed value that contradicts the file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import typer

from wavebench import exit_codes
from wavebench.options import JSON_HELP, print_json


def upload_query(*, filename: str, scenario: str | None = None, controller: str | None = None,
                 penetration: float | None = None, seed: int | None = None, params: Sequence[str] = (),
                 baseline: bool = False, engine: str | None = None, notes: str | None = None) -> list[tuple[str, str]]:
    """The upload's metadata fields: only those given, so the server takes the rest from the file."""
    query = [("filename", filename)]
    query += [(name, value) for name, value in (("scenario_id", scenario), ("controller", controller),
                                                ("engine", engine), ("notes", notes)) if value]
    if penetration is not None:
        query.append(("penetration", repr(penetration)))
    if seed is not None:
        query.append(("seed", str(seed)))
    query += [("param", p) for p in params]
    if baseline:
        query.append(("is_baseline", "true"))
    return query


def missing_metadata(file: Path, scenario: str | None, controller: str | None) -> str | None:
    """Why ``file`` cannot be submitted without ``--scenario``/``--controller``, or None when it can.

    The file's provenance record must then carry what is missing (``scenario_id``; ``controller``,
    which is null for the all-human baseline). Only the record is read, not the trajectory.
    """
    from wavebench.core import provenance

    if scenario and controller:
        return None
    names = [name for name, value in (("scenario", scenario), ("controller", controller)) if not value]
    missing = " and ".join(f"--{name}" for name in names)
    try:
        record = provenance.read(file)
    except provenance.ProvenanceError as exc:
        return f"{exc} (give {missing})"
    except OSError as exc:
        return f"{file}: not readable ({exc})"
    if record is None:
        return (f"{file}: the file has no {provenance.KEY} provenance record to take its {' and '.join(names)} "
                f"from; give {missing}")
    if not controller and "controller" not in record:
        return f"{file}: its {provenance.KEY} record does not name the controller; give --controller"
    return None


def register(app: typer.Typer) -> None:
    @app.command()
    def submit(
        files: list[Path] = typer.Argument(..., exists=True, dir_okay=False, readable=True,
                                           help="Trajectories: CSV, gzip CSV, Parquet or SUMO FCD; one run each."),
        url: str = typer.Option("http://127.0.0.1:8000", "--url", help="Leaderboard base URL."),
        token: str = typer.Option(..., "--token", envvar="WAVEBENCH_TOKEN", help="API token."),
        scenario: str | None = typer.Option(None, "--scenario",
                                            help="Scenario id, e.g. i210-5lane-v1; default: the file's provenance."),
        controller: str | None = typer.Option(None, "--controller",
                                              help="Controller name, e.g. follower-stopper; default: the file's "
                                                   "provenance."),
        penetration: float | None = typer.Option(None, "--penetration", min=0.0, max=1.0,
                                                 help="Share of automated vehicles, 0..1; default: the file's."),
        param: list[str] = typer.Option([], "--param", help="Controller parameter K=V (repeatable)."),
        seed: int | None = typer.Option(None, "--seed", min=0, help="Random seed of the run; default: the file's."),
        baseline: bool = typer.Option(False, "--baseline", help="Submit as the scenario's baseline (admin)."),
        engine: str | None = typer.Option(None, "--engine", help="Simulator that produced the file; default: the "
                                                                 "file's."),
        notes: str | None = typer.Option(None, "--notes", help="Free text shown with the run."),
        wait_: bool = typer.Option(False, "--wait", help="Wait until every run is processed."),
        timeout: float = typer.Option(600.0, "--timeout", min=0.0, help="[s] longest wait for all runs with --wait."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
    ) -> None:
        """Upload runs and print their ids, one per line (and, with --wait, their final status).

        Files written by `wavebench simulate` carry their provenance, so the first example is
        enough; a file without provenance needs --scenario and --controller. The options apply to
        every file. Examples:

          wavebench submit runs/fs-seed*.parquet --token $TOKEN --wait

          wavebench submit run.csv --scenario ring-22-v1 --controller idm --json

        Exit status: 0 every file accepted (with --wait: every run
        done), 1 a file refused or (with --wait) a run rejected or failed, 2 a usage error, 3 --wait
        ran out of time before every run was settled.
        """
        import time

        for p in param:
            if "=" not in p:
                raise typer.BadParameter(f"{p!r} is not K=V", param_hint="--param")
        problems = [m for m in (missing_metadata(f, scenario, controller) for f in files) if m]
        if problems:
            for message in problems:
                typer.echo(f"error: {message}", err=True)
            raise typer.Exit(exit_codes.USAGE)
        import httpx

        from wavebench.client import FINAL, ApiError, Client, upload_with_progress

        try:
            client = Client(url, token)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--url") from None
        results: list[dict] = []  # the --json document: one item per file, in order
        with client:
            for file in files:
                query = upload_query(filename=file.name, scenario=scenario, controller=controller,
                                     penetration=penetration, seed=seed, params=param, baseline=baseline,
                                     engine=engine, notes=notes)
                try:
                    answer = upload_with_progress(client, file, query, progress=not as_json)
                except ApiError as exc:
                    typer.echo(f"{file}: {exc}" if len(files) > 1 else str(exc), err=True)
                    results.append({"file": str(file), "run_id": None, "status": "refused", "error": str(exc),
                                    "http_status": exc.status, "reasons": []})
                    continue
                except httpx.TransportError as exc:
                    typer.echo(f"cannot reach {url}: {exc} (is `wavebench serve` running there?)", err=True)
                    raise typer.Exit(exit_codes.FAILED) from None
                if not as_json:
                    typer.echo(answer["run_id"])
                results.append({"file": str(file), "run_id": answer["run_id"], "status": answer.get("status"),
                                "error": None, "http_status": 202, "reasons": []})
            if wait_:
                deadline = time.monotonic() + timeout
                for item in results:
                    if item["run_id"] is None:
                        continue
                    try:
                        run = client.wait(item["run_id"], max(0.0, deadline - time.monotonic()))
                    except (ApiError, httpx.TransportError) as exc:
                        run = {"status": f"unknown ({exc})"}
                    item["status"] = run.get("status")
                    item["reasons"] = [r.get("message") for r in run.get("reasons", [])]
                    if not as_json:
                        name = Path(item["file"]).name
                        typer.echo(f"{item['run_id']} ({name}): {item['status']}" if len(files) > 1
                                   else f"status: {item['status']}", err=True)
                        for reason in item["reasons"]:
                            typer.echo(f"  - {reason}", err=True)
        if as_json:
            print_json(results)
        refused = [r for r in results if r["run_id"] is None]
        if not wait_:
            if refused:
                raise typer.Exit(exit_codes.FAILED)
            return
        # still queued or processing when the wait ran out; a status that could not be read is an error
        unsettled = [r for r in results if r["run_id"] is not None and r["status"] not in FINAL
                     and not str(r["status"]).startswith("unknown")]
        not_done = [r for r in results if r["run_id"] is not None and r["status"] != "done"]
        if not_done:
            typer.echo("not done: " + ", ".join(f"{r['run_id']} ({Path(r['file']).name}: {r['status']})"
                                                for r in not_done), err=True)
        if refused or len(not_done) > len(unsettled):
            raise typer.Exit(exit_codes.FAILED)
        if unsettled:
            typer.echo(f"timed out after {timeout:g} s waiting for {len(unsettled)} run(s)", err=True)
            raise typer.Exit(exit_codes.TIMEOUT)
