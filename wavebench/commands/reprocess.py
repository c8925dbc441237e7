"""`wavebench reprocess`: recompute results from stored raw trajectories, without re-uploading.

Runs are re-processed side by side in a pool of processes (``--workers``), each building its own
pipeline parts from the same settings; a rich progress bar on stderr follows them, and ``--json``
prints one document on stdout instead.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

import typer

from wavebench import exit_codes
from wavebench.options import DATA_HELP, ENERGY_MODELS_HELP, JSON_HELP, private_files, use_energy_models


def default_workers() -> int:
    """The CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def register(app: typer.Typer) -> None:
    @app.command()
    def reprocess(
        all_runs: bool = typer.Option(False, "--all",
                                      help="Every run that is stale (older energy or query version), failed or "
                                           "without results; rejections stand."),
        scenario: str | None = typer.Option(None, "--scenario", help="The same, among this scenario's runs."),
        run: str | None = typer.Option(None, "--run", help="This run, whatever its versions."),
        dry_run: bool = typer.Option(False, "--dry-run", help="List what would be re-processed and why; change nothing."),
        workers: int | None = typer.Option(None, "--workers", min=1, max=64,
                                           help="Runs side by side in separate processes (default: the CPUs, at "
                                                "most the number of runs)."),
        json_out: bool = typer.Option(False, "--json", help=JSON_HELP + " No progress bar."),
        data: Path | None = typer.Option(None, "--data", help=DATA_HELP),
        energy_models: Path | None = typer.Option(None, "--energy-models", help=ENERGY_MODELS_HELP),
        rebuild_catalog: bool = typer.Option(False, "--rebuild-catalog",
                                             help="Rebuild the catalog from the store first."),
    ) -> None:
        """Recompute KPI results after an energy-model or query change (see `wavebench kpis`).

        Other settings (store, bucket, ...) come from WAVEBENCH_* variables, as for `wavebench worker`.
        Prints one line per run (run id, outcome, detail) and a summary on stderr. Exit status 1
        when a run failed, 2 for a usage error or invalid settings.

        Examples:

        \b
          wavebench reprocess --all --dry-run --data data/mine
          wavebench reprocess --scenario i210-5lane-v1 --workers 2 --data data/mine
          wavebench reprocess --run r20261212T003000-1a2b3c4d --json --data data/mine
        """
        use_energy_models(energy_models)
        private_files()
        from wavebench.core.errors import WavebenchError
        from wavebench.pipeline.reprocess import counts, run_targets
        from wavebench.pipeline.service import create_pipeline
        from wavebench.pipeline.settings import load_settings

        if sum((all_runs, scenario is not None, run is not None)) != 1:
            typer.echo("error: give exactly one of --all, --scenario ID or --run ID", err=True)
            raise typer.Exit(exit_codes.USAGE)
        try:
            settings = load_settings(data_dir=data)
            pipeline = create_pipeline(settings)
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            raise typer.Exit(exit_codes.USAGE) from None
        try:
            if rebuild_catalog:
                # Built into a new file and swapped in once complete: on a failure the old catalog stays.
                n = pipeline.deps.states.rebuild()
                for key, why in pipeline.deps.states.skipped.items():
                    typer.echo(f"skipped {key}: {why}", err=True)
                typer.echo(f"catalog rebuilt: {n} run(s)", err=True)
            targets = pipeline.reprocess_targets(run_id=run, scenario_id=scenario, all=all_runs)
            versions = {"energy_version": pipeline.deps.energy_version, "query_version": pipeline.deps.query_version}
            picked = ({"run_id": run} if run is not None else {"scenario_id": scenario} if scenario is not None
                      else {"all": True})
            if dry_run:
                _print_dry_run(targets, picked, versions, json_out)
                return
            n_workers = max(1, min(workers or default_workers(), len(targets)))
            started = time.perf_counter()
            outcomes = _run(run_targets(targets, workers=n_workers, settings=settings, deps=pipeline.deps),
                            len(targets), show=not json_out)
            wall_s = time.perf_counter() - started
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            raise typer.Exit(exit_codes.FAILED) from None
        finally:
            pipeline.close()
        order = {t.run_id: i for i, t in enumerate(targets)}
        outcomes.sort(key=lambda o: order[o.target.run_id])
        tally = counts(outcomes)
        rate = len(outcomes) * 60.0 / wall_s if wall_s > 0 and outcomes else 0.0
        if json_out:
            typer.echo(_json({"selection": picked, "dry_run": False, "versions": versions, "workers": n_workers,
                              "total": len(targets), "counts": tally, "wall_s": round(wall_s, 3),
                              "runs_per_min": round(rate, 2), "runs": [o.to_dict() for o in outcomes]}))
        else:
            for o in outcomes:
                typer.echo(f"{o.target.run_id}\t{o.outcome}\t{o.detail}")
            typer.echo(f"re-processed {len(outcomes)} run(s) with {n_workers} worker(s): {tally['done']} done, "
                       f"{tally['rejected']} rejected, {tally['failed']} failed in {wall_s:.1f} s "
                       f"({rate:.1f} runs/min)", err=True)
        if tally["failed"]:
            raise typer.Exit(exit_codes.FAILED)


def _json(doc: dict) -> str:
    return json.dumps(doc, indent=2)


def _print_dry_run(targets: list, picked: dict, versions: dict, json_out: bool) -> None:
    by_why = dict(Counter(t.why for t in targets))
    if json_out:
        typer.echo(_json({"selection": picked, "dry_run": True, "versions": versions, "total": len(targets),
                          "counts": by_why, "runs": [t.to_dict() for t in targets]}))
        return
    for t in targets:
        typer.echo(f"{t.run_id}\t{t.scenario_id}\t{t.reason}")
    typer.echo(f"would re-process {len(targets)} run(s) to energy {versions['energy_version']}, query "
               f"{versions['query_version']}; nothing changed (dry run)", err=True)


def _run(outcomes: Any, total: int, *, show: bool) -> list:
    """Collect the outcomes as they arrive, with a progress bar on stderr when ``show``."""
    # rich only when a bar is drawn: --help and --json need none of it.
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    class RunsPerMinute(ProgressColumn):
        def render(self, task) -> Text:
            elapsed = task.finished_time if task.finished else task.elapsed
            rate = task.completed * 60.0 / elapsed if elapsed and task.completed else 0.0
            return Text(f"{rate:.1f} runs/min")

    done: list = []
    if not show or total == 0:
        done.extend(outcomes)
        return done
    console = Console(stderr=True)
    columns = (TextColumn("re-processing"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"), RunsPerMinute(),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("reprocess", total=total)
        for outcome in outcomes:
            done.append(outcome)
            if outcome.outcome == "failed":
                bar.console.print(f"failed: {outcome.target.run_id}: {outcome.detail}")
            bar.advance(task)
    return done
