"""`wavebench status RUN...`: the status of runs on a leaderboard server, and why one was rejected."""

from __future__ import annotations

import typer

from wavebench import exit_codes
from wavebench.options import JSON_HELP, TOKEN_ENV, URL_DEFAULT, URL_HELP

#: [s] between two polls of a run with --wait (the API has no push channel).
POLL_S = 0.5

#: The status of a run id the server does not know.
NOT_FOUND = "not_found"


def brief(run_id: str, run: dict | None) -> dict:
    """The ``--json`` item of one run: its status and reasons, and what names the run."""
    if run is None:
        return {"run_id": run_id, "status": NOT_FOUND, "reasons": [], "scenario_id": None, "controller": None,
                "submitter": None, "stale": False, "is_baseline": False, "fuel_economy_mpg": None,
                "updated_at": None}
    meta = run.get("metadata") or {}
    summary = run.get("summary") or {}
    return {"run_id": run_id, "status": run.get("status"), "reasons": run.get("reasons", []),
            "scenario_id": meta.get("scenario_id"), "controller": meta.get("controller"),
            "submitter": meta.get("submitter"), "stale": bool(run.get("stale")),
            "is_baseline": bool(run.get("is_baseline")), "fuel_economy_mpg": _fleet_mpg(summary),
            "updated_at": run.get("updated_at")}


#: The distribution whose fleet mpg the leaderboard ranks by (``wavebench.energy.distributions``;
#: named here so that `status` need not import the energy models).
DEFAULT_DISTRIBUTION = "fleet-mix-v1"


def _fleet_mpg(summary: dict) -> float | None:
    mpg = summary.get("fuel_economy_mpg")  # one figure per distribution
    return mpg.get(DEFAULT_DISTRIBUTION) if isinstance(mpg, dict) else None


def register(app: typer.Typer) -> None:
    @app.command()
    def status(
        run_ids: list[str] = typer.Argument(..., metavar="RUN...", help="Run ids, as `wavebench submit` prints them."),
        url: str = typer.Option(URL_DEFAULT, "--url", help=URL_HELP),
        token: str | None = typer.Option(None, "--token", envvar=TOKEN_ENV,
                                         help="API token (reading is public; sent when given)."),
        wait_: bool = typer.Option(False, "--wait", help="Wait until every run is done, rejected or failed."),
        timeout: float = typer.Option(600.0, "--timeout", min=0.0, help="[s] longest wait with --wait."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
    ) -> None:
        """Print each run's status, one per line, with the reasons of a rejection or failure.

        Examples:

        \b
          wavebench status r20261218T120000-1a2b3c4d
          wavebench status $(wavebench submit runs/*.parquet --token $TOKEN) --wait --timeout 300
          wavebench status RUN1 RUN2 --json

        Exit status: 0 every run found (and, with --wait, done), 1 a run rejected, failed or
        unknown to the server (or the server unreachable), 3 --wait ran out of time while a run was
        still queued or processing.
        """
        import time

        import httpx

        from wavebench.client import FINAL, ApiError
        from wavebench.options import connect, print_json

        deadline = time.monotonic() + timeout
        found: dict[str, dict] = {}
        try:
            with connect(url, token) as client:
                while True:
                    for run_id in run_ids:
                        if run_id not in found or found[run_id]["status"] not in (*FINAL, NOT_FOUND):
                            found[run_id] = brief(run_id, client.run(run_id))
                    settled = all(r["status"] in (*FINAL, NOT_FOUND) for r in found.values())
                    if not wait_ or settled or time.monotonic() >= deadline:
                        break
                    time.sleep(min(POLL_S, max(0.0, deadline - time.monotonic())))
        except ApiError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        except httpx.TransportError as exc:
            typer.echo(f"error: cannot reach {url}: {exc} (is `wavebench serve` running there?)", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        results = [found[r] for r in run_ids]
        if as_json:
            print_json(results)
        else:
            for r in results:
                what = " ".join(str(v) for v in (r["scenario_id"], r["controller"]) if v)
                mpg = f", {r['fuel_economy_mpg']:.2f} mpg" if r["fuel_economy_mpg"] is not None else ""
                typer.echo(f"{r['run_id']}\t{r['status']}" + (f"\t{what}{mpg}" if what else ""))
                for reason in r["reasons"]:
                    typer.echo(f"  - {reason.get('message') if isinstance(reason, dict) else reason}")
        if any(r["status"] in ("rejected", "failed", NOT_FOUND) for r in results):
            raise typer.Exit(exit_codes.FAILED)
        if wait_ and any(r["status"] not in FINAL for r in results):
            typer.echo(f"timed out after {timeout:g} s: "
                       + ", ".join(f"{r['run_id']} {r['status']}" for r in results if r["status"] not in FINAL),
                       err=True)
            raise typer.Exit(exit_codes.TIMEOUT)
