"""`wavebench reprocess`: recompute results from stored raw trajectories, without re-uploading."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def reprocess(
        run: str | None = typer.Option(None, "--run", help="Recompute this run, whatever its versions."),
        all_runs: bool = typer.Option(False, "--all", help="Recompute every stale, failed or unprocessed run."),
        data: Path | None = typer.Option(None, "--data", help="Data directory (default: WAVEBENCH_DATA_DIR)."),
        rebuild_catalog: bool = typer.Option(False, "--rebuild-catalog",
                                             help="Rebuild the catalog from the store first."),
    ) -> None:
        """Recompute KPI results after an energy-model or query change (see `wavebench kpis`)."""
        from wavebench.core.errors import WavebenchError
        from wavebench.pipeline.service import create_pipeline
        from wavebench.pipeline.settings import load_settings

        if (run is None) == (not all_runs):
            typer.echo("error: give exactly one of --run ID or --all", err=True)
            raise typer.Exit(2)
        try:
            pipeline = create_pipeline(load_settings(data_dir=data))
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            raise typer.Exit(2) from None
        try:
            if rebuild_catalog:
                n = pipeline.deps.states.rebuild()
                typer.echo(f"catalog rebuilt: {n} run(s)")
            done = pipeline.reprocess(run_id=run, all=all_runs)
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            raise typer.Exit(1) from None
        finally:
            pipeline.close()
        for run_id in done:
            typer.echo(run_id)
        typer.echo(f"reprocessed {len(done)} run(s)", err=True)
