"""`wavebench study`: parameter studies run through the real pipeline (``study paper``: Figure 3)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from wavebench import exit_codes
from wavebench.options import DATA_HELP, JSON_HELP

study_app = typer.Typer(
    help=("Parameter studies: simulate many runs, submit them through the pipeline, plot the KPIs.\n\n"
          "Example:\n\n"
          "  wavebench study paper --quick"),
    no_args_is_help=True,
)

_STAGE_TEXT = {"simulate": "simulating", "submit": "submitting", "process": "processing"}


def parse_floats(text: str, option: str) -> list[float]:
    """``"3,4,5"`` -> ``[3.0, 4.0, 5.0]``; an empty text gives ``[]``.

    Raises:
        typer.BadParameter: an item that is not a number, naming the option.
    """
    try:
        return [float(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=option) from None


class RichReporter:
    """Rich progress bars, one per stage, printed to stderr."""

    def __init__(self, progress) -> None:
        self.progress = progress
        self.tasks: dict[str, int] = {}

    def start(self, stage: str, total: int) -> None:
        self.tasks[stage] = self.progress.add_task(_STAGE_TEXT.get(stage, stage), total=max(total, 0), detail="")

    def advance(self, stage: str, detail: str = "") -> None:
        self.progress.update(self.tasks[stage], advance=1, detail=detail)

    def note(self, message: str) -> None:
        self.progress.console.print(f"[yellow]note:[/yellow] {message}")


def register(app: typer.Typer) -> None:
    """Add the ``study`` command group to ``app``."""
    app.add_typer(study_app, name="study")


@study_app.command("paper")
def paper(
    scenario: str = typer.Option("i210-5lane-v1", "--scenario", help="Scenario id."),
    duration: float | None = typer.Option(None, "--duration", help="[s] simulated time per run, warm-up "
                                          "included; default the scenario's warm-up + horizon."),
    quick: bool = typer.Option(False, "--quick", help="Warm-up + 180 s measured per run, for a first look."),
    penetrations: str = typer.Option("0.05,0.10", "--penetrations", help="CAV shares, comma-separated."),
    v_des: str = typer.Option("3,4,5,6,7", "--v-des", help="[m/s] desired speeds, comma-separated."),
    gammas: str = typer.Option("0.5,1.0", "--gammas", help="[1/s] IDM+R gains, comma-separated; '' for none."),
    follower_stopper: bool = typer.Option(True, "--follower-stopper/--no-follower-stopper",
                                          help="Include the FollowerStopper runs."),
    workers: int | None = typer.Option(None, "--workers", min=1, help="Simulation processes; default all cores."),
    executor: str = typer.Option("local", "--executor", help="local (process pool) or dask (distributed)."),
    dask_address: str | None = typer.Option(None, "--dask-address",
                                            help="Scheduler of an existing Dask cluster; default a local one."),
    out: Path = typer.Option(Path("study-paper"), "--out", "-o", help="Output directory (figure, table, "
                             "summary, manifest)."),
    data: Path | None = typer.Option(None, "--data", help="Embedded pipeline's " + DATA_HELP[0].lower() + DATA_HELP[1:]),
    url: str | None = typer.Option(None, "--url", help="Submit to this server instead, e.g. http://127.0.0.1:8000."),
    token: str | None = typer.Option(None, "--token", envvar="WAVEBENCH_TOKEN", help="API token for --url."),
    seed: int | None = typer.Option(None, "--seed", min=0, help="Random seed shared by every run (default 0)."),
    seeds: str | None = typer.Option(None, "--seeds", help="Several seeds, e.g. 0,1,2 or 0-4: every run, the "
                                     "baseline too, once per seed; entries.csv, the figure and the summary "
                                     "then give 95 % intervals over seeds."),
    engine: str = typer.Option("numpy", "--engine", help="numpy (built-in) or sumo (needs wavebench[sumo])."),
    timeout: float = typer.Option(3600.0, "--timeout", min=1.0, help="[s] longest wait for one run's KPIs."),
    keep_trajectories: bool = typer.Option(False, "--keep-trajectories",
                                           help="Keep trajectory files in --out after processing."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Reproduce the seed paper's Figure 3: FollowerStopper and IDM+R over v_des and penetration.

    Every run is simulated (in parallel), submitted through the pipeline, processed, and compared with the uncontrolled baseline of its seed; OUT gets figure.png, figure.html, table.csv (one row per run), entries.csv (one row per configuration, with intervals over seeds) and summary.md. Finished runs are recorded in OUT/manifest.json and not redone. See docs/study.md.

    Examples:

    \b
      wavebench study paper --quick --data wavebench-data
      wavebench study paper --seeds 0-2 --workers 2 --data wavebench-data --out study-3seeds
      wavebench study paper --engine sumo --seeds 0,1,2 --data wavebench-data --out study-sumo
      wavebench study paper --url http://127.0.0.1:8000 --token $TOKEN --workers 8
      wavebench study paper --executor dask --dask-address tcp://scheduler:8786 --out /shared/study
    """
    from rich.console import Console
    from rich.markup import escape
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from wavebench.core.errors import WavebenchError
    from wavebench.core.scenarios import UnknownScenario
    from wavebench.study.executors import make_executor
    from wavebench.study.paper import run_paper_study
    from wavebench.study.plan import ENGINES, paper_plan, parse_seeds, resolve_duration
    from wavebench.study.targets import make_target

    started = time.perf_counter()
    console = Console(stderr=True)
    if engine not in ENGINES:
        raise typer.BadParameter(f"unknown engine {engine!r}; use one of {', '.join(ENGINES)}", param_hint="--engine")
    if engine == "sumo":
        # Only a SUMO study asks whether libsumo is there: say so before anything is simulated.
        from wavebench.sim import sumo

        if not sumo.available():
            raise typer.BadParameter(f"the SUMO backend is not installed: {sumo.INSTALL_HINT}", param_hint="--engine")
    if seed is not None and seeds is not None:
        raise typer.BadParameter("give either --seed N or --seeds LIST, not both", param_hint="--seeds")
    try:
        run_seeds = parse_seeds(seeds) if seeds is not None else [0 if seed is None else seed]
        seconds = resolve_duration(scenario, duration, quick)
        specs = paper_plan(scenario, duration=seconds, seeds=run_seeds,
                           penetrations=parse_floats(penetrations, "--penetrations"),
                           v_des=parse_floats(v_des, "--v-des"), gammas=parse_floats(gammas, "--gammas"),
                           follower_stopper=follower_stopper, engine=engine)
    except UnknownScenario as exc:
        raise typer.BadParameter(exc.message) from None
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    try:
        target = make_target(data_dir=data, url=url, token=token)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    try:
        runner = make_executor(executor, workers, dask_address)
    except ValueError as exc:
        target.close()
        raise typer.BadParameter(str(exc), param_hint="--executor") from None
    seed_text = f"seed {run_seeds[0]}" if len(run_seeds) == 1 else f"{len(run_seeds)} seeds"
    console.print(f"study paper on {scenario} ({engine}): {len(specs)} runs of {seconds:g} s ({seed_text}), "
                  f"executor {runner.name} ({runner.workers} workers), submitting to {target.id}")
    columns = (TextColumn("{task.description:<11}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.fields[detail]}", style="dim"))
    try:
        with Progress(*columns, console=console, transient=False) as bar:
            result = run_paper_study(specs, executor=runner, target=target, out_dir=out, reporter=RichReporter(bar),
                                     timeout_s=timeout, keep_trajectories=keep_trajectories)
    except TimeoutError as exc:
        console.print(f"[red]timed out:[/red] {escape(str(exc))}")
        raise typer.Exit(exit_codes.TIMEOUT) from None
    except WavebenchError as exc:
        console.print(f"[red]error:[/red] {escape(exc.message)}")
        raise typer.Exit(exit_codes.FAILED) from None
    finally:
        runner.close()
        target.close()
    wall = time.perf_counter() - started
    sweep = result.sweep
    report = {
        "scenario": scenario, "engine": engine, "seeds": run_seeds, "runs": len(specs),
        "configurations": len(result.entries), "done": len(sweep.done), "failed": len(sweep.failed),
        "simulated": sweep.simulated, "submitted": sweep.submitted, "reused": sweep.reused,
        "wall_s": round(wall, 2), "files": {k: str(v) for k, v in result.files.items()},
        "failures": [{"run": e.spec.seed_label, "reasons": [r.get("message") for r in e.reasons]} for e in sweep.failed],
    }
    if as_json:
        typer.echo(json.dumps(report, indent=2))
    else:
        console.print((out / "summary.md").read_text())
        for kind, path in result.files.items():
            typer.echo(f"{kind:<9} {path}")
    console.print(f"{len(sweep.done)}/{len(specs)} runs done ({sweep.simulated} simulated, {sweep.submitted} "
                  f"submitted, {sweep.reused} reused from the manifest); total wall time {wall:.1f} s")
    if sweep.failed:
        for e in sweep.failed:
            console.print("[red]failed:[/red] " + escape(f"{e.spec.seed_label}: "
                                                           f"{e.reasons[0]['message'] if e.reasons else e.state}"))
        raise typer.Exit(exit_codes.FAILED)

