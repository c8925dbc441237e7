"""`wavebench demo`: simulate, submit over HTTP, process, and serve the leaderboard."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        scenario: str = typer.Option("i210-5lane-v1", help="Scenario id (the demo is made for I-210)."),
        quick: bool = typer.Option(False, "--quick", help="Short horizon (warm-up + 180 s) for a first look."),
        data: Path = typer.Option(Path("data/demo"), "--data", help="Data directory, kept between demos."),
        host: str = typer.Option("127.0.0.1", help="Address to serve on."),
        port: int = typer.Option(8000, min=0, max=65535, help="TCP port (0 picks a free one)."),
        seed: int = typer.Option(0, help="Random seed of the simulations."),
        duration: float | None = typer.Option(None, help="[s] simulated time (overrides --quick)."),
        serve: bool = typer.Option(True, "--serve/--no-serve", help="Keep serving after processing."),
        timeout: float = typer.Option(900.0, help="[s] longest wait for one run's processing."),
    ) -> None:
        """Run the whole chain on the seed paper's I-210 scenario and serve the leaderboard.

        Simulates the uncontrolled baseline, FollowerStopper and IDM with relaxation (5 % CAVs),
        uploads them over HTTP to the embedded service, waits for the pipeline, prints the
        ranking and serves it on http://127.0.0.1:8000 until Ctrl-C. A second demo reuses the
        simulations and runs already in the data directory.

        Example: wavebench demo --quick
        """
        from rich.console import Console
        from rich.table import Table

        from wavebench import demo as d
        from wavebench.core.scenarios import UnknownScenario, get_scenario
        from wavebench.web.app import create_app
        from wavebench.web.settings import WebSettings

        console = Console()
        try:
            get_scenario(scenario)
        except UnknownScenario as exc:
            console.print(f"[red]error:[/] {exc.message}")
            raise typer.Exit(2) from None
        total = d.demo_duration(scenario, quick, duration)
        data.mkdir(parents=True, exist_ok=True)
        console.print(f"[bold]wavebench demo[/] on {scenario}: {total:g} s simulated, data in {data}")
        files = d.simulate_runs(scenario, data / "simulations", total, seed, console.print)

        app = create_app(WebSettings(data_dir=data, run_consumer=True))
        server = d.BackgroundServer(app, host, port)
        try:
            url = server.start()
        except RuntimeError as exc:
            console.print(f"[red]error:[/] {exc}")
            raise typer.Exit(1) from None
        try:
            token = d.demo_token(data)
            d.submit_runs(scenario, url, token, app.state.pipeline, files, total, seed, console.print, timeout)
            rows = app.state.pipeline.leaderboard(scenario)
            table = Table(title=f"Leaderboard {scenario} (fleet-mix-v1)")
            for col in ("rank", "controller", "fleet mpg", "vs baseline %", "throughput veh/h", "speed m/s"):
                table.add_column(col, no_wrap=col == "controller")
            for r in rows:
                table.add_row(str(r.get("rank", "")), str(r.get("controller")),
                              _fmt(r.get("fuel_economy_mpg")), _fmt(r.get("fuel_saved_pct")),
                              _fmt(r.get("throughput_veh_per_hour"), 0), _fmt(r.get("avg_speed_m_per_s")))
            console.print(table)
            console.print(f"[bold green]Leaderboard:[/] {url}/leaderboard/{scenario}")
            if serve:
                console.print(f"Serving on {url} (Ctrl-C to stop)")
                with contextlib.suppress(KeyboardInterrupt):
                    server.thread.join()
        except RuntimeError as exc:
            console.print(f"[red]error:[/] {exc}")
            raise typer.Exit(1) from None
        finally:
            server.stop()


def _fmt(value: object, digits: int = 2) -> str:
    return "" if value is None else f"{float(value):.{digits}f}"
