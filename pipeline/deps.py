"""What the handler works with, typed by what each part must do (not by which class it is).

Built by :func:`wavebench.pipeline.factories.build_parts` from settings; tests build their own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import duckdb

from wavebench.core.scenarios import Scenario
from wavebench.pipeline.kpis import KpiResult
from wavebench.pipeline.runstate import RunStates
from wavebench.pipeline.settings import PipelineSettings
from wavebench.pipeline.store import ObjectStore


class Converter(Protocol):
    """Validate a trajectory file and write it as contract Parquet (:func:`wavebench.pipeline.readers.convert_to_parquet`)."""

    def __call__(self, src: Path, dst: Path, *, source_id: str, run_id: str, fmt: str | None = None,
                 reuse: bool = False) -> object: ...


class KpiComputer(Protocol):
    """Compute every KPI of a contract Parquet file (:func:`wavebench.pipeline.kpis.compute_kpis`)."""

    def __call__(self, parquet_path: Path, scenario: Scenario | None = None, *,
                 con: duckdb.DuckDBPyConnection | None = None, as_run: str | None = None) -> KpiResult: ...


class JobQueue(Protocol):
    """Where the pipeline queues its own jobs (:class:`wavebench.pipeline.queue.LocalQueue`, SQS)."""

    def send(self, body: str, *, delay_s: float = 0.0) -> str: ...


@dataclass
class Deps:
    """The handler's parts.

    Attributes:
        store: the object store holding raw objects and results.
        states: run state (status objects + catalog).
        convert: validates and converts an upload.
        compute: computes the KPIs.
        energy_version: the current energy-model version.
        query_version: the current KPI query version.
        hold: called with the run id right after a run is claimed (test hook to stop a worker
            mid-run), or None.
        settings: the settings the parts were built from, when they were.
        queue: the queue the pipeline's own jobs go to (:mod:`wavebench.pipeline.jobs`), or None
            (then nothing is re-simulated).
    """

    store: ObjectStore
    states: RunStates
    convert: Converter
    compute: KpiComputer
    energy_version: str
    query_version: str
    hold: Callable[[str], None] | None = None
    settings: PipelineSettings | None = field(default=None, repr=False)
    queue: JobQueue | None = field(default=None, repr=False)

    @property
    def reproduce(self) -> bool:
        """Whether done runs are re-simulated (a queue and the setting on)."""
        return self.queue is not None and (self.settings is None or self.settings.reproduce)

    @property
    def job_delay_s(self) -> float:
        return float(self.settings.reproduce_delay_s) if self.settings is not None else 0.0
