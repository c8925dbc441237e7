"""`wavebench simulate`: run a scenario, for one seed or several, and write its trajectory files."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import typer

from wavebench import exit_codes
from wavebench.options import JSON_HELP, parse_param_pairs, print_json

ENGINES = ("numpy", "sumo")

#: What ``--out`` may contain to place the seed in each file's name.
SEED_FIELD = "{seed}"


def seed_path(out: Path, seed: int, several: bool) -> Path:
    """The trajectory file of one seed.

    ``{seed}`` in ``out`` is replaced by the seed; otherwise, with several seeds, the seed goes
    before the extension (``runs/fs.parquet`` -> ``runs/fs-seed3.parquet``); one seed writes ``out``.
    """
    if SEED_FIELD in str(out):
        return Path(str(out).replace(SEED_FIELD, str(seed)))
    return out.with_name(f"{out.stem}-seed{seed}{out.suffix}") if several else out


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` sub-command to ``app``."""

    @app.command("simulate")
    def simulate(
        scenario: str = typer.Argument(..., help="Scenario id, e.g. ring-22-v1, highway-1lane-v1, i210-5lane-v1."),
        out: Path = typer.Option(..., "--out", "-o",
                                 help="Trajectory file to write (.parquet or .csv). With several seeds each "
                                      "file is named by its seed: runs/fs.parquet -> runs/fs-seed0.parquet, ..., "
                                      "or put {seed} where the seed goes (runs/{seed}/fs.parquet)."),
        engine: str = typer.Option("numpy", "--engine", help="numpy (built-in) or sumo (needs wavebench[sumo])."),
        controller: str | None = typer.Option(None, "--controller", "-c",
                                              help="CAV controller; omit for the all-human baseline."),
        penetration: float = typer.Option(0.05, "--penetration", help="Share of CAVs in [0, 1]."),
        param: list[str] = typer.Option(
            [], "--param", "-p",
            help="Override K=V (repeatable): controller (v_des=5), human model (human.T=1.2), "
                 "lane changes (lc.politeness=0.3), fail-safe (failsafe.max_decel=6), engine (engine.noise_std=0.2).",
        ),
        seed: int | None = typer.Option(None, "--seed", min=0,
                                        help="Random seed (default 0); the same seed gives the same file."),
        seeds: str | None = typer.Option(None, "--seeds",
                                         help="Several seeds, one run and file each: 0-4, or 0,2,5."),
        workers: int = typer.Option(1, "--workers", min=1, max=64,
                                    help="Runs side by side in separate processes (with several seeds)."),
        duration: float | None = typer.Option(None, "--duration", help="[s] simulated time; default warm-up + horizon."),
        plugin: list[str] = typer.Option([], "--plugin", help="Python file or module registering controllers (also: WAVEBENCH_PLUGINS, os.pathsep-separated)."),
        plain: bool = typer.Option(False, "--plain",
                                   help="Write Parquet as plain float64 columns instead of the compact form "
                                        "(values at their declared precision, ~10x smaller; "
                                        "docs/trajectory-format.md)."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
    ) -> None:
        """Simulate SCENARIO and stream its trajectory, in the contract schema, to --out.

        Prints one line per run (--json: one list of runs).

        Examples:

        \b
          wavebench simulate ring-22-v1 -c follower-stopper -p v_des=4 -o fs.parquet
          wavebench simulate i210-5lane-v1 --seeds 0-4 --workers 2 -o runs/baseline.parquet
          wavebench simulate ring-22-v1 --duration 60 -o ring.csv --json

        Exit status 1 when a run fails, 2 for a usage error (unknown scenario, controller, option).
        """
        from wavebench.core.errors import WavebenchError
        from wavebench.core.scenarios import UnknownScenario, get_scenario
        from wavebench.sim.controllers import CONTROLLERS, load_plugin
        from wavebench.sim.controllers.plugins import PLUGINS_ENV
        from wavebench.sim.trajectory import trajectory_format
        from wavebench.study.plan import parse_seeds

        if engine not in ENGINES:
            raise typer.BadParameter(f"unknown engine {engine!r}; use numpy or sumo", param_hint="--engine")
        try:
            chosen = get_scenario(scenario)
        except UnknownScenario as exc:
            raise typer.BadParameter(exc.message, param_hint="SCENARIO") from None
        if seed is not None and seeds is not None:
            raise typer.BadParameter("give either --seed or --seeds, not both", param_hint="--seeds")
        try:
            chosen_seeds = parse_seeds(seeds) if seeds is not None else [0 if seed is None else seed]
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--seeds") from None
        outs = {s: seed_path(out, s, len(chosen_seeds) > 1) for s in chosen_seeds}
        for path in outs.values():
            try:
                trajectory_format(path)
            except ValueError as exc:
                raise typer.BadParameter(str(exc), param_hint="--out") from None
        overrides = parse_param_pairs(param)
        # WAVEBENCH_PLUGINS first, then --plugin; the jobs get both (a spawned worker loads them again).
        plugins = (*(item for item in os.environ.get(PLUGINS_ENV, "").split(os.pathsep) if item.strip()), *plugin)
        try:
            for item in plugins:
                load_plugin(item)
        except WavebenchError as exc:
            raise typer.BadParameter(exc.message, param_hint="--plugin or WAVEBENCH_PLUGINS") from None
        if controller is not None and controller not in CONTROLLERS and ":" not in controller:
            raise typer.BadParameter(f"unknown controller {controller!r}; known: {', '.join(sorted(CONTROLLERS))}",
                                     param_hint="--controller")

        jobs = [(plugins, engine, scenario, controller, penetration, overrides, s, duration, outs[s], not plain)
                for s in chosen_seeds]
        label = f"{scenario} [{engine}] controller={controller or 'none (baseline)'}"
        total_s = duration if duration is not None else chosen.duration
        if workers > 1 and len(jobs) > 1:
            results = _in_processes(jobs, workers, label)
        else:
            results = _in_turn(jobs, label, total_s)
        finished: list[dict] = []
        for kind, value in results:
            if kind == "bad":
                raise typer.BadParameter(value)
            if kind == "error":
                typer.echo(f"error: {value}", err=True)
                if as_json:
                    print_json(finished)
                raise typer.Exit(exit_codes.FAILED)
            if as_json:
                finished.append(_as_dict(value, engine))
            else:
                typer.echo(_summary(value, label))
        if as_json:
            print_json(finished)


def _as_dict(info: Any, engine: str) -> dict:
    """The ``--json`` item of one run."""
    wall = float(info.wall_s)
    return {"scenario_id": info.scenario, "engine": engine, "controller": info.controller,
            "penetration": info.penetration, "seed": info.seed, "duration_s": info.duration,
            "vehicles": info.vehicles, "cavs": info.cavs, "rows": info.rows, "wall_s": round(wall, 3),
            "vehicle_updates_per_s": round(info.vehicle_updates / wall, 1) if wall > 0 else None,
            "out": str(info.out) if info.out is not None else None}


def _summary(info: Any, label: str) -> str:
    wall = float(info.wall_s)
    rate = info.vehicle_updates / wall if wall > 0 else float("inf")
    return (f"{label} seed={info.seed}: {info.vehicles} vehicles, {info.rows} rows, {wall:.2f} s wall, "
            f"{rate:,.0f} vehicle-updates/s -> {info.out}")


def _in_turn(jobs: list[tuple], label: str, total_s: float):
    """Run the jobs one after the other in this process, each with a progress bar; yields outcomes."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    console = Console(stderr=True)
    for job in jobs:
        seed = job[6]
        columns = (TextColumn(f"{label} seed={seed}"), BarColumn(),
                   TextColumn("{task.completed:.0f}/{task.total:.0f} s"), TimeElapsedColumn(), TimeRemainingColumn())
        with Progress(*columns, console=console, transient=True) as bar:
            task = bar.add_task("simulate", total=total_s)

            def progress(done: float, total: float, task=task, bar=bar) -> None:
                bar.update(task, completed=done, total=total)

            outcome = run_job(*job, progress=progress)
        yield outcome
        if outcome[0] != "ok":
            return


def _in_processes(jobs: list[tuple], workers: int, label: str):
    """Run the jobs in a pool of ``workers`` processes; yields outcomes as runs finish.

    No live progress bar: the runs' lines go to stdout as they finish, which a bar on the same
    terminal would have to capture.
    """
    from wavebench.study.executors import LocalExecutor

    typer.echo(f"{label}: {len(jobs)} runs, {min(workers, len(jobs))} at a time...", err=True)
    with LocalExecutor(workers) as pool:
        for _, outcome in pool.run(run_job, jobs):
            yield outcome
            if outcome[0] != "ok":
                return


#: Plugins already imported by this process (a pool's worker runs several jobs).
_LOADED_PLUGINS: set[str] = set()


def run_job(plugins: tuple[str, ...], engine: str, scenario: str, controller: str | None, penetration: float,
            overrides: dict[str, str], seed: int, duration: float | None, out: Path, compact: bool = True,
            progress=None) -> tuple[str, Any]:
    """One run, in this process or a pool's: ``("ok", RunInfo)``, or ``("bad" | "error", message)``.

    Outcomes rather than exceptions cross the process boundary, so a failed seed is reported with
    its message and the command's exit status stays that of a single run.
    """
    from wavebench.core.errors import WavebenchError
    from wavebench.sim.controllers import load_plugin

    try:
        for item in plugins:
            if item not in _LOADED_PLUGINS:  # a spawned worker has none of the parent's plugins
                load_plugin(item)
                _LOADED_PLUGINS.add(item)
        return "ok", _run(engine, scenario, controller, penetration, overrides, seed, duration, out, progress,
                          compact)
    except WavebenchError as exc:
        return "error", f"seed {seed}: {exc.message}"
    except (KeyError, ValueError) as exc:
        return "bad", f"seed {seed}: " + str(exc).strip("'\"")


def _run(engine, scenario, controller, penetration, overrides, seed, duration, out, progress, compact=True):
    if engine == "sumo":
        from wavebench.sim import sumo

        params = dict(overrides)
        human = None
        human_keys = {k for k in params if k.startswith("human.")}
        if human_keys:
            from wavebench.sim.car_following import make_model_params

            human = make_model_params("idm", {k.split(".", 1)[1]: params.pop(k) for k in human_keys})
        return sumo.run(scenario, controller=controller, penetration=penetration, params=params, seed=seed,
                            duration=duration, out=out, progress=progress, human=human, compact=compact)
    from wavebench.sim.run import simulate as run_numpy

    return run_numpy(scenario, controller=controller, penetration=penetration, params=overrides, seed=seed,
                     duration=duration, out=out, progress=progress, compact=compact)
