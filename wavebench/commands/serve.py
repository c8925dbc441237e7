"""`wavebench serve`: the leaderboard web service, with the queue consumer beside it.

The consumers run in processes of their own (``wavebench worker --server-consumer``), started and
stopped with the server, at a lower CPU priority (nice +10): validating, converting and scoring a
run takes seconds of CPU, which in the server's process would hold the interpreter and the cores
away from the readers (a burst of 50 uploads used to push the p99 of cached reads past half a
second). On Linux each is also told to stop when the server dies, however it dies. There are
``--consumers`` of them (setting ``server_consumers``, default 2), each handling one run at a
time: a slow or hostile run holds up only its own consumer, and two runs are processed side by
side when the cores are idle. The first one also does the housekeeping (stale runs queued for
re-processing, unfinished uploads recovered).

With ``--workers N`` (N > 1) uvicorn runs N server processes on one socket; the consumers
still process every run exactly once. Each
worker's leaderboard cache is validated against the catalog's revision on every request (SQLite's
``data_version`` moves when another process commits), so a run finished by the consumer, or a
baseline changed through another worker, shows in every worker at once.
"""

from __future__ import annotations

import gc
import os
import sys
from pathlib import Path

import typer

from wavebench.options import DATA_HELP, ENERGY_MODELS_HELP, private_files, use_energy_models
from wavebench.pipeline.consumers import ConsumerProcesses

#: [s] how long a thread may hold the interpreter before another that waits gets it (Python's
#: default is 5 ms). The event loop answers a cached read in tens of microseconds, but each of
#: its turns waits for the interpreter behind the threads that render, spool uploads or parse
#: JSON; a shorter slice makes those waits shorter.
SWITCH_INTERVAL_S = 0.0005


def _freeze() -> None:
    # Everything built so far lives as long as the process; moving it out of the collector's
    # reach makes a full collection take microseconds instead of the tens of milliseconds that
    # would stall every request in flight.
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)


def worker_app():
    """App factory of each ``--workers`` process (uvicorn imports it by name): settings from the
    environment, which ``serve`` fills in before it starts the workers."""
    from wavebench.web.app import create_app
    from wavebench.web.settings import WebSettings

    app = create_app(WebSettings())
    _freeze()
    return app


def _drop_orphan_spools(directory: Path) -> int:
    """Remove the spool files of uploads a killed server was receiving (no upload is in flight
    before this server starts; what was accepted of them is in the store, see
    ``Pipeline.recover_uploads``). Returns how many were removed."""
    removed = 0
    for leftover in directory.glob("upload-*"):
        leftover.unlink(missing_ok=True)
        removed += 1
    return removed


def register(app: typer.Typer) -> None:
    @app.command()
    def serve(
        host: str = typer.Option("127.0.0.1", help="Address to bind; keep 127.0.0.1 unless behind a proxy."),
        port: int = typer.Option(8000, min=0, max=65535, help="TCP port."),
        data: Path | None = typer.Option(None, "--data", help=DATA_HELP),
        energy_models: Path | None = typer.Option(None, "--energy-models", help=ENERGY_MODELS_HELP),
        consumer: bool = typer.Option(True, "--consumer/--no-consumer",
                                      help="Process uploaded runs (in the server, or beside the workers)."),
        workers: int = typer.Option(1, min=1, help="Server processes sharing the socket."),
        consumers: int | None = typer.Option(None, min=1, max=64,
                                             help="Consumer processes, each processing one run at a time "
                                                  "(default WAVEBENCH_SERVER_CONSUMERS or 2)."),
        log_level: str = typer.Option("info", help="uvicorn log level."),
        access_log: bool = typer.Option(False, "--access-log/--no-access-log",
                                        help="Log every request (at info level); costs ~10 % of a cached read."),
        backlog: int = typer.Option(2048, min=1, help="Connections the kernel queues before uvicorn accepts."),
    ) -> None:
        """Serve the leaderboard, its JSON API and the upload endpoint.

        Runs until Ctrl-C (or SIGTERM); prints nothing but uvicorn's log, so it has no --json.

        Examples:

          wavebench serve

          wavebench serve --data data/mine --port 8080 --workers 2
        """
        use_energy_models(energy_models)
        private_files()
        import uvicorn

        from wavebench.pipeline.service import create_pipeline
        from wavebench.web.app import create_app
        from wavebench.web.settings import WebSettings

        overrides: dict[str, object] = {"run_consumer": False}
        if data is not None:
            overrides["data_dir"] = data
        settings = WebSettings(**overrides)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        typer.echo(f"wavebench leaderboard on http://{host}:{port}/ (data in {settings.data_dir}, "
                   f"{workers} server process{'es' if workers > 1 else ''})")
        # uvloop and httptools (C event loop and parser) where installed (uvicorn[standard] installs
        # them where they exist: not uvloop on Windows), the pure-Python ones otherwise.
        server = {"host": host, "port": port, "log_level": log_level, "loop": "auto", "http": "auto",
                  "access_log": access_log, "backlog": backlog}

        # The consumer and the --workers processes read their settings from the environment.
        os.environ["WAVEBENCH_DATA_DIR"] = str(settings.data_dir)
        os.environ["WAVEBENCH_RUN_CONSUMER"] = "false"
        create_pipeline(settings).close()  # the data directory's stores exist before either starts
        _drop_orphan_spools(settings.data_dir / "spool")
        procs = ConsumerProcesses(settings.data_dir, consumers or settings.server_consumers) if consumer else None
        if procs is not None:
            procs.start()
        try:
            if workers == 1:
                def factory():
                    built = create_app(settings)
                    _freeze()
                    return built

                uvicorn.run(factory, factory=True, **server)
            else:
                uvicorn.run("wavebench.commands.serve:worker_app", factory=True, workers=workers, **server)
        finally:
            if procs is not None:
                procs.stop()
