"""The pipeline as one object: submit runs, read their state and results, run the consumer.

The web app, the CLI and the tests talk to :class:`Pipeline` only; it ties the object store, the
queue, the catalog and the handler together. Build it with :func:`create_pipeline`; nothing here
is created at import time.

Raw uploads are immutable and stored before anything else happens; everything after them (status,
results, catalog rows) is recomputable from the store, which is why the catalog can be rebuilt
and why ``reprocess`` needs no re-upload.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO, Literal

import pyarrow as pa
from pydantic import BaseModel, Field, field_validator

from wavebench.core.errors import InvalidInput, NotFound, PayloadTooLarge
from wavebench.core.scenarios import SCENARIOS, UnknownScenario, get_scenario
from wavebench.pipeline import keys
from wavebench.pipeline.settings import PipelineSettings

RunStatus = Literal["queued", "processing", "done", "rejected", "failed"]

#: Distribution the leaderboard ranks on unless told otherwise (the paper's Table 1 fleet mix).
DEFAULT_DISTRIBUTION = "fleet-mix-v1"

_CHUNK = 1 << 20  # [bytes] copy buffer for streamed uploads


class RunMetadata(BaseModel):
    """What a submitter tells us about a run; stored next to the raw trajectory as metadata.json.

    Attributes:
        scenario_id: one of :data:`sim.scenarios.SCENARIOS`.
        controller: strategy name, e.g. ``"idm"`` (no control) or ``"follower-stopper"``.
        params: controller parameters, e.g. ``{"v_des": 5.0}`` [SI units].
        penetration: share of automated vehicles, 0..1.
        engine: simulator that produced the run (``"numpy"``, ``"sumo"``, ...).
        engine_version: its version string.
        seed: random seed of the run, when there was one.
        submitter: who submitted it.
        is_baseline: whether this is the scenario's uncontrolled baseline.
        submitted_at: UTC time of submission.
        filename: the uploaded file's name (its extension tells the format when ``format`` is None).
        format: explicit input format (``"csv"``, ``"parquet"``, ``"fcd-xml"``, ...) or None to detect.
        notes: free text.
    """

    scenario_id: str
    controller: str = Field(min_length=1, max_length=100)
    params: dict[str, float | str] = Field(default_factory=dict)
    penetration: float = Field(default=0.0, ge=0.0, le=1.0)
    engine: str = "unknown"
    engine_version: str = ""
    seed: int | None = None
    submitter: str = "anonymous"
    is_baseline: bool = False
    submitted_at: datetime = Field(default_factory=lambda: datetime.now(UTC))
    filename: str = "trajectory.csv"
    format: str | None = None
    notes: str = ""

    @field_validator("scenario_id")
    @classmethod
    def _known_scenario(cls, value: str) -> str:
        try:
            return get_scenario(value).id
        except UnknownScenario as exc:
            raise ValueError(exc.message) from None

    @field_validator("submitted_at")
    @classmethod
    def _utc(cls, value: datetime) -> datetime:
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)

    @field_validator("filename")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        name = Path(value.replace("\\", "/")).name
        if not name or name in (".", ".."):
            raise ValueError(f"filename {value!r} has no file name")
        return name

    @classmethod
    def lenient(cls, raw: dict, scenario_id: str) -> RunMetadata:
        """The valid part of metadata that failed validation (for showing a rejected run).

        Fields that do not validate on their own fall back to their defaults; the scenario is
        the one of the run's key.
        """
        from pydantic import ValidationError

        good: dict[str, Any] = {"scenario_id": scenario_id, "controller": "unknown"}
        for name in cls.model_fields:
            if name in raw and name != "scenario_id":
                try:
                    cls.model_validate(good | {name: raw[name]})
                except ValidationError:
                    continue
                good[name] = raw[name]
        return cls.model_validate(good)

    @field_validator("params")
    @classmethod
    def _finite(cls, value: dict[str, float | str]) -> dict[str, float | str]:
        for name, v in value.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"params[{name!r}] must be finite, got {v}")
        return value


class RunRecord(BaseModel):
    """A run as the catalog knows it.

    Attributes:
        run_id: id given at submission.
        metadata: what the submitter said.
        status: ``queued`` → ``processing`` → ``done`` | ``rejected`` (bad input, with reasons) |
            ``failed`` (an error on our side; retried, then dead-lettered).
        reasons: problems as dicts ``{message, file, row, column}``.
        summary: the KPI summary (``pipeline.kpis.KpiResult.summary``) once done.
        energy_version: energy-model version the results were made with.
        query_version: KPI query version the results were made with.
        stale: results exist but were made with older versions than the current ones.
        created_at: UTC time the run was recorded.
        updated_at: UTC time of the last status change.
        attempts: how many times processing started.
        is_baseline: whether it is the scenario's current baseline.
    """

    run_id: str
    metadata: RunMetadata
    status: RunStatus
    reasons: list[dict[str, Any]] = Field(default_factory=list)
    summary: dict[str, Any] | None = None
    energy_version: str | None = None
    query_version: str | None = None
    stale: bool = False
    created_at: datetime
    updated_at: datetime
    attempts: int = 0
    is_baseline: bool = False


def new_run_id() -> str:
    """A fresh run id: sortable by time, safe in S3 keys and URLs (``r20261212T003000-1a2b3c4d``)."""
    return f"r{datetime.now(UTC):%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:8]}"


class Pipeline:
    """Submission, state and results of runs over one store, queue and catalog.

    Built by :func:`create_pipeline`; see there for the parts it is made of.
    """

    def __init__(self, settings: PipelineSettings, *, store, queue, catalog, deps) -> None:
        self.settings = settings
        self.store = store
        self.queue = queue
        self.catalog = catalog
        self.deps = deps
        self._consumer = None
        self._consumer_lock = threading.Lock()

    # --- submission -------------------------------------------------------------------------

    def submit(self, fileobj: BinaryIO, metadata: RunMetadata, *, max_bytes: int | None = None) -> RunRecord:
        """Store a raw trajectory and its metadata, record the run as queued, and return it.

        The body is streamed to a spool file first so an over-long or broken upload stores
        nothing; then metadata.json, the queued status and the trajectory object are written, in
        that order, and the trajectory's ObjectCreated event queues the processing.

        Args:
            fileobj: readable binary stream of the trajectory (any format the readers accept).
            metadata: what the submitter says about the run.
            max_bytes: [bytes] upload limit; defaults to ``settings.max_upload_bytes``.

        Raises:
            PayloadTooLarge: the body exceeds the limit (nothing stored).
            InvalidInput: the body is empty.
        """
        limit = self.settings.max_upload_bytes if max_bytes is None else max_bytes
        run_id = new_run_id()
        spool_dir = self.settings.data_dir / "spool"
        spool_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=spool_dir, prefix="upload-", delete=True) as spool:
            size = 0
            while chunk := fileobj.read(_CHUNK):
                size += len(chunk)
                if size > limit:
                    raise PayloadTooLarge(f"upload exceeds the limit of {limit} bytes")
                spool.write(chunk)
            if size == 0:
                raise InvalidInput("the uploaded trajectory is empty")
            spool.flush()
            layout = keys.RunKeys(metadata.scenario_id, run_id)
            traj_key = layout.trajectory(metadata.filename)
            self.store.put_bytes(layout.metadata, metadata.model_dump_json(indent=2).encode())
            try:
                record = self.deps.states.write_queued(run_id, metadata)
                self.store.put_file(traj_key, Path(spool.name))
            except BaseException:
                self._purge(layout, run_id)
                raise
        return record

    # --- reads ------------------------------------------------------------------------------

    def get_run(self, run_id: str) -> RunRecord:
        """The run with this id; raises :class:`pipeline.errors.NotFound`."""
        self.deps.states.sync_run(run_id)
        record = self.catalog.get(run_id)
        if record is None:
            raise NotFound(f"no run {run_id!r}")
        return record

    def list_runs(self, scenario_id: str | None = None, status: str | None = None,
                  limit: int | None = None) -> list[RunRecord]:
        """Runs, newest first, optionally of one scenario and/or one status."""
        self.deps.states.sync_all()
        return self.catalog.list(scenario_id=scenario_id, status=status, limit=limit)

    def leaderboard(self, scenario_id: str, distribution_id: str = DEFAULT_DISTRIBUTION) -> list[dict]:
        """Ranked rows of done runs of a scenario (``pipeline.kpis.leaderboard``), as dicts.

        Each row also carries ``stale`` (results made with older energy/query versions).
        """
        from wavebench.pipeline.leaderboard import leaderboard_rows

        self.deps.states.sync_all()
        return leaderboard_rows(self.catalog, scenario_id, distribution_id)

    def baseline(self, scenario_id: str) -> RunRecord | None:
        """The scenario's current baseline run, or None."""
        self.deps.states.sync_all()
        run_id = self.catalog.baseline_of(scenario_id)
        return self.catalog.get(run_id) if run_id else None

    def read_table(self, run_id: str, name: str) -> pa.Table:
        """One KPI result table of a done run (``KpiResult.tables[name]``), for plots.

        Raises:
            NotFound: unknown run, run not done, or no such table.
        """
        record = self.get_run(run_id)
        if record.status != "done" or record.energy_version is None:
            raise NotFound(f"run {run_id!r} has no results (status {record.status})")
        layout = keys.RunKeys(record.metadata.scenario_id, run_id)
        key = layout.result(name, record.energy_version, record.query_version)
        if not keys.is_table_name(name) or not self.store.exists(key):
            raise NotFound(f"run {run_id!r} has no table {name!r}")
        return self.store.read_parquet(key)

    def table_names(self, run_id: str) -> list[str]:
        """Names of the KPI result tables of a done run (empty when not done)."""
        record = self.get_run(run_id)
        if record.status != "done" or record.energy_version is None:
            return []
        return self.deps.states.result_tables(record)

    def scenarios_overview(self) -> list[dict]:
        """Per standard scenario: ``id``, ``title``, ``baseline_run_id``, ``n_runs``, ``n_done``."""
        self.deps.states.sync_all()
        counts = self.catalog.counts_by_scenario()
        return [
            {"id": sid, "title": s.title, "baseline_run_id": self.catalog.baseline_of(sid),
             "n_runs": counts.get(sid, {}).get("n_runs", 0), "n_done": counts.get(sid, {}).get("n_done", 0)}
            for sid, s in SCENARIOS.items()
        ]

    def revision(self) -> tuple[int, int]:
        """A token that changes whenever any run, KPI row or baseline changes.

        Cheap for a local store (no store access, microseconds); a remote store is synchronised
        into the catalog first, as every read does.
        """
        self.deps.states.sync_all()
        return self.catalog.revision()

    # --- changes ----------------------------------------------------------------------------

    def set_baseline(self, run_id: str) -> RunRecord:
        """Make a done run its scenario's baseline; raises NotFound / Conflict."""
        return self.deps.states.set_baseline(self.get_run(run_id))

    def delete_run(self, run_id: str) -> None:
        """Delete a run's raw objects, results, status and catalog rows; raises NotFound."""
        record = self.get_run(run_id)
        self._purge(keys.RunKeys(record.metadata.scenario_id, run_id), run_id)

    def reprocess(self, run_id: str | None = None, all: bool = False) -> list[str]:  # noqa: A002
        """Recompute results from stored raw trajectories; returns the run ids recomputed.

        ``run_id`` recomputes that run whatever its versions; ``all=True`` recomputes every run
        whose results are stale (older energy or query version), failed, or missing.
        """
        from wavebench.pipeline.reprocess import reprocess_runs

        if (run_id is None) == (not all):
            raise InvalidInput("give either a run id or all=True")
        if run_id is not None:
            self.get_run(run_id)
        self.deps.states.sync_all()
        return reprocess_runs(self.deps, run_id=run_id)

    # --- embedded consumer ------------------------------------------------------------------

    def start_consumer(self) -> None:
        """Start a background thread that consumes the queue with the handler (idempotent)."""
        from wavebench.pipeline.worker import Worker

        with self._consumer_lock:
            if self._consumer is None:
                self._consumer = Worker(self.queue, self.deps, self.settings)
                self._consumer.start()

    def stop_consumer(self, timeout_s: float = 30.0) -> None:
        """Stop the background consumer, waiting at most ``timeout_s`` [s] for the current message."""
        with self._consumer_lock:
            consumer, self._consumer = self._consumer, None
        if consumer is not None:
            consumer.stop(timeout_s)

    def process_pending(self, timeout_s: float = 60.0) -> int:
        """Process queued messages in this thread until the queue is empty or ``timeout_s`` [s] passed.

        Returns:
            Number of messages handled (processed or ignored and deleted).
        """
        from wavebench.pipeline.worker import Worker

        return Worker(self.queue, self.deps, self.settings).drain(timeout_s)

    def wait_until_processed(self, run_id: str, timeout_s: float = 60.0) -> RunRecord:
        """Block until the run is done, rejected or failed, at most ``timeout_s`` [s].

        Wakes on in-process status changes at once; changes made by another process are seen
        within ``settings.poll_interval_s``.

        Raises:
            TimeoutError: the run is still queued or processing after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            record = self.get_run(run_id)
            if record.status in ("done", "rejected", "failed"):
                return record
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"run {run_id} still {record.status} after {timeout_s} s")
            self.deps.states.wait_for_change(min(remaining, self.settings.poll_interval_s))

    def close(self) -> None:
        """Stop the consumer and release the catalog and queue connections."""
        self.stop_consumer()
        self.queue.close()
        self.catalog.close()

    def _purge(self, layout: keys.RunKeys, run_id: str) -> None:
        self.store.delete_prefix(layout.raw_prefix)
        for table_prefix in self.store.list_prefixes(keys.RESULTS):
            table = table_prefix[len(keys.RESULTS):].rstrip("/")
            if keys.is_table_name(table):
                self.store.delete_prefix(layout.result_prefix(table))
        self.store.delete(keys.status_key(run_id))
        self.deps.states.forget(run_id, layout.scenario_id)


def create_pipeline(settings: PipelineSettings | None = None) -> Pipeline:
    """Build a pipeline from settings: local directory store + SQLite queue, or S3 + SQS.

    Args:
        settings: validated settings; read from ``WAVEBENCH_*`` environment variables when None.
    """
    from wavebench.pipeline.factories import build_parts

    settings = settings or PipelineSettings()
    store, queue, catalog, deps = build_parts(settings)
    return Pipeline(settings, store=store, queue=queue, catalog=catalog, deps=deps)
