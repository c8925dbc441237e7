"""`wavebench demo`: simulate, submit over HTTP, process, and serve the leaderboard."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer

from wavebench import exit_codes
from wavebench.options import DATA_HELP, JSON_HELP, print_json


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        scenario: str = typer.Option("i210-5lane-v1", help="Scenario id (the demo is made for I-210)."),
        quick: bool = typer.Option(False, "--quick", help="Short horizon (warm-up + 180 s) for a first look."),
        data: Path | None = typer.Option(None, "--data", help=DATA_HELP + " Kept between demos: the "
                                         "simulations go to its simulations/ folder."),
        host: str = typer.Option("127.0.0.1", help="Address to serve on."),
        port: int = typer.Option(8000, min=0, max=65535, help="TCP port (0 picks a free one)."),
        seeds: str | None = typer.Option(None, "--seeds",
                                         help="Seeds of every run, e.g. 0-4 or 0,3,7 (default: 0-2)."),
        workers: int | None = typer.Option(None, "--workers", min=1, max=64,
                                           help="Simulations (and runs processed) side by side; default: every core."),
        duration: float | None = typer.Option(None, help="[s] simulated time (overrides --quick)."),
        serve: bool = typer.Option(True, "--serve/--no-serve", help="Keep serving after processing."),
        timeout: float = typer.Option(900.0, help="[s] longest wait for one run's processing."),
        as_json: bool = typer.Option(False, "--json", help=JSON_HELP + " Progress goes to stderr."),
    ) -> None:
        """Run the whole chain on the seed paper's I-210 scenario and serve the leaderboard.

        Simulates the uncontrolled baseline, FollowerStopper and IDM with relaxation (5 % CAVs),
        each with three seeds, in worker processes; uploads each trajectory over HTTP to the
        embedded service as soon as it is written, waits for the pipeline, prints the ranking and
        serves it on http://127.0.0.1:8000 until Ctrl-C (--no-serve exits instead). The data
        directory is every command's (./wavebench-data unless --data or WAVEBENCH_DATA_DIR say
        otherwise), so `wavebench serve`, `runs` and `reprocess` see the demo's runs; a second demo
        reuses the simulations (in its simulations/ folder) and the runs already there.

        Exit status 1 when a run did not end done or the server could not start, 2 for a usage error.

        Examples:

          wavebench demo --quick

          wavebench demo --no-serve --seeds 0-4 --workers 2 --data data/demo
        """
        import time

        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        from wavebench import demo as d
        from wavebench.core.scenarios import UnknownScenario, get_scenario
        from wavebench.pipeline.settings import load_settings
        from wavebench.study.executors import LocalExecutor, default_workers
        from wavebench.study.plan import parse_seeds
        from wavebench.web.app import create_app
        from wavebench.web.settings import WebSettings

        started = time.monotonic()
        console = Console(stderr=as_json)
        try:
            get_scenario(scenario)
        except UnknownScenario as exc:
            console.print(f"[red]error:[/] {escape(exc.message)}")
            raise typer.Exit(exit_codes.USAGE) from None
        try:
            chosen_seeds = parse_seeds(seeds) if seeds is not None else list(d.DEMO_SEEDS)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--seeds") from None
        n = workers or default_workers()
        total = d.demo_duration(scenario, quick, duration)
        data = load_settings(data_dir=data).data_dir
        data.mkdir(parents=True, exist_ok=True)
        wanted = d.trajectories(scenario, data / "simulations", total, chosen_seeds)
        console.print(f"[bold]wavebench demo[/] on {scenario}: {len(d.DEMO_RUNS)} runs x {len(chosen_seeds)} seeds, "
                      f"{total:g} s simulated each, {n} at a time, data in {data}")

        # Our own consumers, one run each at a time, instead of the embedded one (d.Consumers).
        app = create_app(WebSettings(data_dir=data, run_consumer=False))
        server = d.BackgroundServer(app, host, port)
        try:
            url = server.start()
        except RuntimeError as exc:
            console.print(f"[red]error:[/] {escape(str(exc))}")
            raise typer.Exit(exit_codes.FAILED) from None
        consumers = d.Consumers(app.state.pipeline, n)
        consumers.start()
        try:
            token = d.demo_token(data)
            with contextlib.ExitStack() as stack:
                executor = stack.enter_context(LocalExecutor(n)) if n > 1 else None
                ready = d.simulate_runs(scenario, wanted, total, console.print, executor)
                run_ids = d.submit_runs(scenario, url, token, app.state.pipeline, ready, total, console.print,
                                        timeout, baseline_seed=chosen_seeds[0])
            # One row per entry (a configuration over its seeds): means with 95 % intervals.
            entries = app.state.pipeline.entries(scenario)["entries"]
            table = Table(title=escape(f"Leaderboard {scenario} (fleet-mix-v1), means over seeds [95 % interval]"))
            for col in ("rank", "controller", "seeds", "fleet [mpg]", "fuel saved [%]", "throughput [veh/h]",
                        "speed [m/s]"):
                table.add_column(escape(col), no_wrap=col in ("rank", "controller"))
            for e in entries:
                table.add_row(*(escape(v) for v in (
                    str(e.get("band_label") or e.get("rank", "")), str(e.get("controller")), str(e.get("n")),
                    _interval(e.get("fuel_economy_mpg")), _interval(e.get("fuel_saved_pct"), 1),
                    _interval(e.get("throughput_veh_per_hour"), 0), _interval(e.get("avg_speed_m_per_s")))))
            if as_json:
                print_json({"scenario_id": scenario, "url": url, "leaderboard_url": f"{url}/leaderboard/{scenario}",
                            "runs": run_ids, "entries": entries})
            else:
                console.print(table)
            console.print(f"[bold green]Leaderboard:[/] {url}/leaderboard/{scenario} "
                          f"(ready {time.monotonic() - started:.0f} s after the demo started)")
            if serve:
                console.print(f"Serving on {url} (Ctrl-C to stop)")
                with contextlib.suppress(KeyboardInterrupt):
                    server.thread.join()
        except TimeoutError as exc:
            console.print(f"[red]error:[/] {escape(str(exc))}")
            raise typer.Exit(exit_codes.TIMEOUT) from None
        except RuntimeError as exc:
            console.print(f"[red]error:[/] {escape(str(exc))}")
            raise typer.Exit(exit_codes.FAILED) from None
        finally:
            consumers.stop()  # before the server, whose shutdown closes the pipeline
            server.stop()


def _interval(figure: dict | None, digits: int = 2) -> str:
    """``mean [low, high]`` of an entry's figure (``{"value", "low", "high"}``); the mean alone with one seed."""
    if not figure or figure.get("value") is None:
        return ""
    text = f"{figure['value']:.{digits}f}"
    if figure.get("low") is not None and figure.get("high") is not None:
        text += f" [{figure['low']:.{digits}f}, {figure['high']:.{digits}f}]"
    return text
