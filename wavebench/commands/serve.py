"""`wavebench serve`: the leaderboard web service, with the queue consumer in the same process.

With ``--workers N`` (N > 1) uvicorn runs N server processes on one socket and this process
supervises them and runs the queue consumer itself, so runs are processed exactly once. Each
worker's leaderboard cache is validated against the catalog's revision on every request (SQLite's
``data_version`` moves when another process commits), so a run finished by the consumer, or a
baseline changed through another worker, shows in every worker at once.
"""

from __future__ import annotations

import gc
import os
from pathlib import Path

import typer

from wavebench.options import ENERGY_MODELS_HELP, private_files, use_energy_models


def _freeze() -> None:
    # Everything built so far lives as long as the process; moving it out of the collector's
    # reach makes a full collection take microseconds instead of the tens of milliseconds that
    # would stall every request in flight.
    gc.collect()
    gc.freeze()


def worker_app():
    """App factory of each ``--workers`` process (uvicorn imports it by name): settings from the
    environment, which ``serve`` fills in before it starts the workers."""
    from wavebench.web.app import create_app
    from wavebench.web.settings import WebSettings

    app = create_app(WebSettings())
    _freeze()
    return app


def register(app: typer.Typer) -> None:
    @app.command()
    def serve(
        host: str = typer.Option("127.0.0.1", help="Address to bind; keep 127.0.0.1 unless behind a proxy."),
        port: int = typer.Option(8000, min=0, max=65535, help="TCP port."),
        data: Path | None = typer.Option(None, "--data", help="Data directory (default: WAVEBENCH_DATA_DIR)."),
        energy_models: Path | None = typer.Option(None, "--energy-models", help=ENERGY_MODELS_HELP),
        consumer: bool = typer.Option(True, "--consumer/--no-consumer",
                                      help="Process uploaded runs (in the server, or beside the workers)."),
        workers: int = typer.Option(1, min=1, help="Server processes sharing the socket."),
        log_level: str = typer.Option("info", help="uvicorn log level."),
        access_log: bool = typer.Option(False, "--access-log/--no-access-log",
                                        help="Log every request (at info level); costs ~10 % of a cached read."),
        backlog: int = typer.Option(2048, min=1, help="Connections the kernel queues before uvicorn accepts."),
    ) -> None:
        """Serve the leaderboard, its JSON API and the upload endpoint."""
        use_energy_models(energy_models)
        private_files()
        import uvicorn

        from wavebench.pipeline.service import create_pipeline
        from wavebench.web.app import create_app
        from wavebench.web.settings import WebSettings

        overrides: dict[str, object] = {"run_consumer": consumer and workers == 1}
        if data is not None:
            overrides["data_dir"] = data
        settings = WebSettings(**overrides)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        typer.echo(f"wavebench leaderboard on http://{host}:{port}/ (data in {settings.data_dir}, "
                   f"{workers} server process{'es' if workers > 1 else ''})")
        # uvloop and httptools (C event loop and parser) named outright, so a missing one fails
        # at start-up instead of silently falling back to the pure-Python versions.
        server = {"host": host, "port": port, "log_level": log_level, "loop": "uvloop", "http": "httptools",
                  "access_log": access_log, "backlog": backlog}

        if workers == 1:
            def factory():
                built = create_app(settings)
                _freeze()
                return built

            uvicorn.run(factory, factory=True, **server)
            return

        # The workers are spawned afresh and read their settings from the environment.
        os.environ["WAVEBENCH_DATA_DIR"] = str(settings.data_dir)
        os.environ["WAVEBENCH_RUN_CONSUMER"] = "false"
        pipeline = create_pipeline(settings) if consumer else None
        if pipeline is not None:
            pipeline.start_consumer()
        try:
            uvicorn.run("wavebench.commands.serve:worker_app", factory=True, workers=workers, **server)
        finally:
            if pipeline is not None:
                pipeline.stop_consumer()
                pipeline.close()
