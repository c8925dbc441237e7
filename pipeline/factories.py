"""Factories: AWS clients, store, queue, catalog and handler dependencies, from settings.

Nothing is created at import time; every process builds its own parts from its settings.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from pathlib import Path

from wavebench.energy.families import REGISTRY
from wavebench.energy.fuel_models import ENERGY_VERSION
from wavebench.pipeline.catalog import Catalog
from wavebench.pipeline.deps import Deps
from wavebench.pipeline.kpis import QUERY_VERSION, compute_kpis
from wavebench.pipeline.queue import LocalQueue, SqsQueue
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.pipeline.runstate import RunStates
from wavebench.pipeline.settings import PipelineSettings
from wavebench.pipeline.store import LocalStore, S3Store


def _client(service: str, settings: PipelineSettings):
    # boto3 takes ~0.3 s to import and only S3/SQS deployments need it.
    import boto3
    from botocore.config import Config

    # Bounded retries and timeouts: a dead endpoint fails in seconds instead of hanging a worker.
    config = Config(retries={"max_attempts": 3, "mode": "standard"}, connect_timeout=5, read_timeout=30)
    return boto3.session.Session().client(service, region_name=settings.region,
                                          endpoint_url=settings.s3_endpoint_url, config=config)


def s3_client(settings: PipelineSettings):
    """A boto3 S3 client for the settings' endpoint and region."""
    return _client("s3", settings)


def sqs_client(settings: PipelineSettings):
    """A boto3 SQS client for the settings' endpoint and region."""
    return _client("sqs", settings)


def versions() -> tuple[str, str]:
    """The current ``(energy_version, query_version)``."""
    return ENERGY_VERSION, QUERY_VERSION


def check_energy_models(settings: PipelineSettings) -> None:
    """Refuse settings whose ``energy_models`` directory is not the one this process loaded.

    The registry is read once, when ``wavebench.energy`` is first imported, from
    ``WAVEBENCH_ENERGY_MODELS``; a directory given only to the settings later would be ignored.
    """
    wanted = Path(settings.energy_models).resolve() if settings.energy_models else None
    loaded = Path(REGISTRY.directory).resolve() if REGISTRY.directory else None
    if wanted != loaded:
        raise ValueError(f"energy_models is {wanted or 'not set'} but this process loaded the energy-model families "
                         f"of {loaded or 'the package only'}: set WAVEBENCH_ENERGY_MODELS before the process starts "
                         "(or pass --energy-models to the command)")


def fifo_hold(path: Path) -> Callable[[str], None]:
    """Block until a writer opens and then closes the FIFO at ``path`` (the ``hold_fifo`` hook)."""
    def hold(run_id: str) -> None:
        with open(path, encoding="utf-8") as fifo:  # opening blocks until the writer opens
            fifo.read()  # returns once the writer closes
    return hold


def build_parts(settings: PipelineSettings):
    """``(store, queue, catalog, deps)`` for the settings' mode."""
    data_dir = Path(settings.data_dir)
    data_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    with contextlib.suppress(PermissionError):  # a directory someone else owns keeps its mode
        data_dir.chmod(0o700)  # tokens, uploads and results: the owner's only
    check_energy_models(settings)
    energy_version, query_version = versions()
    if settings.store == "local":
        queue = LocalQueue(data_dir / "queue.sqlite", max_receives=settings.max_receives,
                           poll_interval_s=settings.poll_interval_s)
        store = LocalStore(data_dir / "store" / settings.bucket, settings.bucket,
                           notify=lambda event: queue.send(json.dumps(event)), region=settings.region)
    else:
        store = S3Store(s3_client(settings), settings.bucket)
        queue = SqsQueue(sqs_client(settings), settings.queue_url)
    catalog = Catalog(data_dir / "catalog.sqlite", energy_version=energy_version, query_version=query_version,
                      write_timeout_s=settings.catalog_write_timeout_s)
    states = RunStates(store, catalog)
    deps = Deps(store=store, states=states, convert=convert_to_parquet, compute=compute_kpis,
                energy_version=energy_version, query_version=query_version,
                hold=fifo_hold(settings.hold_fifo) if settings.hold_fifo else None, settings=settings,
                queue=queue)
    return store, queue, catalog, deps


def build_deps(settings: PipelineSettings) -> Deps:
    """Handler dependencies (with the queue the handler sends its own jobs to)."""
    _store, _queue, _catalog, deps = build_parts(settings)
    return deps
