"""`wavebench worker`: consume ObjectCreated events and run the handler on them."""

from __future__ import annotations

from pathlib import Path

import typer

from wavebench import exit_codes
from wavebench.options import DATA_HELP, ENERGY_MODELS_HELP, private_files, use_energy_models


def register(app: typer.Typer) -> None:
    @app.command()
    def worker(
        data: Path | None = typer.Option(None, "--data", help=DATA_HELP),
        energy_models: Path | None = typer.Option(None, "--energy-models", help=ENERGY_MODELS_HELP),
        s3_endpoint: str | None = typer.Option(None, "--s3-endpoint", help="S3/SQS endpoint URL (S3 mode)."),
        bucket: str | None = typer.Option(None, "--bucket", help="Bucket name (S3 mode)."),
        queue_url: str | None = typer.Option(None, "--queue-url", help="SQS queue URL (S3 mode)."),
        once: bool = typer.Option(False, "--once", help="Stop when the queue is empty."),
        max_messages: int | None = typer.Option(None, "--max-messages", min=1, help="Stop after N messages."),
        threads: int | None = typer.Option(None, "--threads", min=1, max=64,
                                           help="Receive loops side by side (default WAVEBENCH_WORKER_THREADS or 1)."),
        provision: bool = typer.Option(False, "--provision",
                                       help="Create bucket, queue, dead-letter queue and notification first "
                                            "(S3 mode, for local endpoints)."),
        server_consumer: bool = typer.Option(False, "--server-consumer", hidden=True,
                                             help="Run as `serve`'s consumer: queue stale runs first and "
                                                  "recover unfinished uploads as it goes, at a lower priority."),
        housekeeping: bool = typer.Option(True, "--housekeeping/--no-housekeeping", hidden=True,
                                          help="As `serve`'s consumer: also queue stale runs and recover uploads "
                                               "(one consumer of a server does)."),
        parent: int | None = typer.Option(None, "--parent", hidden=True,
                                          help="Process id of the server this consumer serves: stop with it."),
    ) -> None:
        """Process uploaded runs: the embedded store's queue, or an SQS queue fed by a bucket.

        S3 mode is chosen by --queue-url (or WAVEBENCH_STORE=s3); other settings come from
        WAVEBENCH_* variables. Exit status 2 for invalid settings.

        Examples:

        \b
          wavebench worker --once
          wavebench worker --queue-url $QUEUE_URL --bucket wavebench --s3-endpoint $ENDPOINT
        """
        use_energy_models(energy_models)
        private_files()
        if server_consumer:
            _serve_beside(parent)
        import logging

        from wavebench.core.errors import WavebenchError
        from wavebench.pipeline.settings import load_settings

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        try:
            settings = load_settings(data_dir=data, s3_endpoint_url=s3_endpoint, bucket=bucket, queue_url=queue_url,
                                     store="s3" if queue_url else None)
        except WavebenchError as exc:
            typer.echo(f"error: {exc.message}", err=True)
            raise typer.Exit(exit_codes.USAGE) from None
        if provision:
            _provision(settings)
        from wavebench.pipeline.service import create_pipeline
        from wavebench.pipeline.worker import Worker

        pipeline = create_pipeline(settings)
        where = settings.queue_url if settings.store == "s3" else settings.data_dir
        typer.echo(f"wavebench worker: consuming {where}", err=True)
        try:
            if server_consumer:
                handled = pipeline.consume(once=once, max_messages=max_messages, threads=threads,
                                           housekeeping=housekeeping)
            else:
                handled = Worker(pipeline.queue, pipeline.deps, settings).run(once=once, max_messages=max_messages,
                                                                                 threads=threads)
        except KeyboardInterrupt:
            handled = None
        finally:
            pipeline.close()
        if handled is not None:
            typer.echo(f"handled {handled} message(s)", err=True)


#: Niceness of the server's consumer (nice(2)): below the server, so that reads come first.
CONSUMER_NICE = 10


def _serve_beside(parent: int | None) -> None:
    """Lower this process's priority by :data:`CONSUMER_NICE` (its DuckDB threads with it) and, on
    Linux, ask for a SIGTERM when ``parent`` dies, however it dies (kill -9 included), so that no
    consumer outlives its server.

    SIGINT, how the server or study asks its consumers to finish their run and stop, raises
    KeyboardInterrupt here even when this process was started with SIGINT ignored: a shell
    starts a background job (``wavebench serve ... &``, ``nohup``) so, the children inherit it, and
    the consumers then sat out the 20 s stop deadline and were killed."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    os.nice(CONSUMER_NICE)
    if parent is None:
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the server's exit handler stops it
        return
    if os.getppid() != parent:  # the server died before the request took effect
        raise SystemExit(0)


def _provision(settings) -> None:
    import typer

    from wavebench.pipeline.factories import s3_client, sqs_client
    from wavebench.pipeline.provision import provision

    if settings.store != "s3":
        typer.echo("error: --provision needs S3 mode (--queue-url or WAVEBENCH_STORE=s3)", err=True)
        raise typer.Exit(exit_codes.USAGE)
    name = settings.queue_url.rstrip("/").rsplit("/", 1)[-1]
    provision(s3_client(settings), sqs_client(settings), bucket=settings.bucket, queue_name=name,
              max_receives=settings.max_receives, visibility_timeout_s=settings.visibility_timeout_s,
              region=settings.region)
