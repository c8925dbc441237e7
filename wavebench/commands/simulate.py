"""`wavebench simulate`: run a scenario and write its trajectory file."""

from __future__ import annotations

from pathlib import Path

import typer

from wavebench.options import parse_param_pairs

ENGINES = ("numpy", "sumo")


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` sub-command to ``app``."""

    @app.command("simulate")
    def simulate(
        scenario: str = typer.Argument(..., help="Scenario id, e.g. ring-22-v1, highway-1lane-v1, i210-5lane-v1."),
        out: Path = typer.Option(..., "--out", "-o", help="Trajectory file to write (.parquet or .csv)."),
        engine: str = typer.Option("numpy", "--engine", help="numpy (built-in) or sumo (needs wavebench[sumo])."),
        controller: str | None = typer.Option(None, "--controller", "-c",
                                              help="CAV controller; omit for the all-human baseline."),
        penetration: float = typer.Option(0.05, "--penetration", help="Share of CAVs in [0, 1]."),
        param: list[str] = typer.Option(
            [], "--param", "-p",
            help="Override K=V (repeatable): controller (v_des=5), human model (human.T=1.2), "
                 "lane changes (lc.politeness=0.3), fail-safe (failsafe.max_decel=6), engine (engine.noise_std=0.2).",
        ),
        seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same file."),
        duration: float | None = typer.Option(None, "--duration", help="[s] simulated time; default warm-up + horizon."),
        plugin: list[str] = typer.Option([], "--plugin", help="Python file or module registering controllers."),
    ) -> None:
        """Simulate SCENARIO and stream its trajectory, in the contract schema, to --out."""
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        from wavebench.core.errors import WavebenchError
        from wavebench.core.scenarios import UnknownScenario, get_scenario
        from wavebench.sim.controllers import CONTROLLERS, load_plugin
        from wavebench.sim.trajectory import trajectory_format

        if engine not in ENGINES:
            raise typer.BadParameter(f"unknown engine {engine!r}; use numpy or sumo", param_hint="--engine")
        try:
            chosen = get_scenario(scenario)
        except UnknownScenario as exc:
            raise typer.BadParameter(exc.message, param_hint="SCENARIO") from None
        try:
            trajectory_format(out)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--out") from None
        overrides = parse_param_pairs(param)
        try:
            for item in plugin:
                load_plugin(item)
        except WavebenchError as exc:
            raise typer.BadParameter(exc.message, param_hint="--plugin") from None
        if controller is not None and controller not in CONTROLLERS and ":" not in controller:
            raise typer.BadParameter(f"unknown controller {controller!r}; known: {', '.join(sorted(CONTROLLERS))}",
                                     param_hint="--controller")

        console = Console(stderr=True)
        columns = (TextColumn(f"{scenario} [{engine}]"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                   TimeElapsedColumn(), TimeRemainingColumn())
        with Progress(*columns, console=console, transient=True) as bar:
            total_s = duration if duration is not None else chosen.duration
            task = bar.add_task("simulate", total=total_s)

            def progress(done: float, total: float) -> None:
                bar.update(task, completed=done, total=total)

            try:
                info = _run(engine, scenario, controller, penetration, overrides, seed, duration, out, progress)
            except WavebenchError as exc:
                console.print(f"[red]error:[/red] {exc.message}")
                raise typer.Exit(1) from None
            except (KeyError, ValueError) as exc:
                raise typer.BadParameter(str(exc).strip("'\"")) from None

        updates, wall = info.vehicle_updates, float(info.wall_s)
        rate = updates / wall if wall > 0 else float("inf")
        typer.echo(
            f"{scenario} [{engine}] controller={controller or 'none (baseline)'} seed={seed}: "
            f"{info.vehicles} vehicles, {info.rows} rows, {wall:.2f} s wall, {rate:,.0f} vehicle-updates/s -> {out}"
        )


def _run(engine, scenario, controller, penetration, overrides, seed, duration, out, progress):
    if engine == "sumo":
        from wavebench.sim import sumo

        params = dict(overrides)
        human = None
        human_keys = {k for k in params if k.startswith("human.")}
        if human_keys:
            from wavebench.sim.car_following import make_model_params

            human = make_model_params("idm", {k.split(".", 1)[1]: params.pop(k) for k in human_keys})
        return sumo.run(scenario, controller=controller, penetration=penetration, params=params, seed=seed,
                            duration=duration, out=out, progress=progress, human=human)
    from wavebench.sim.run import simulate as run_numpy

    return run_numpy(scenario, controller=controller, penetration=penetration, params=overrides, seed=seed,
                     duration=duration, out=out, progress=progress)
