"""The pipeline as one object: submit runs, read their state and results, run the consumer.

The web app, the CLI and the tests talk to :class:`Pipeline` only; it ties the object store, the
queue, the catalog and the handler together. Build it with :func:`create_pipeline`; nothing here
is created at import time.

Raw uploads are immutable and stored before anything else happens; everything after them (status,
results, catalog rows) is recomputable from the store, which is why the catalog can be rebuilt
and why ``reprocess`` needs no re-upload.
"""

from __future__ import annotations

import contextlib
import json
import logging
import tempfile
import threading
import time
from pathlib import Path
from typing import BinaryIO

import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core.errors import Conflict, InvalidInput, NotFound, Problem, WavebenchError
from wavebench.core.scenarios import SCENARIOS
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.pipeline import events, jobs, jobstate, keys
from wavebench.pipeline import leaderboard as ranking
from wavebench.pipeline.entries import rank_entries
from wavebench.pipeline.factories import build_parts
from wavebench.pipeline.handlers import derive_trajectories
from wavebench.pipeline.provenance import read_record, resolve
from wavebench.pipeline.records import RunMetadata, RunRecord, new_run_id
from wavebench.pipeline.reprocess import Target, reprocess_runs, select_targets, selection
from wavebench.pipeline.runstate import SETTLED
from wavebench.pipeline.settings import PipelineSettings
from wavebench.pipeline.spool import Pending, PendingUpload, Spool
from wavebench.pipeline.store import StoreUnavailable, unreachable
from wavebench.pipeline.worker import Worker

log = logging.getLogger(__name__)

#: [s] how often the consumer looks for uploads that never finished (:meth:`Pipeline.recover_uploads`).
RECOVER_EVERY_S = 5.0


def _refusal(exc: Exception, what: str) -> Exception:
    """The error an upload is refused with: ``exc`` itself when it is the client's (a
    :class:`WavebenchError`), else 503 naming the cause."""
    if isinstance(exc, WavebenchError):
        return exc
    where = "reached" if unreachable(exc) else "used"
    return StoreUnavailable(f"the run store could not be {where} ({type(exc).__name__}: {exc}); the upload was not "
                            f"accepted and {what}: send it again later")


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
        self.job_states = jobstate.JobStates(store)
        self.pending = Pending(settings.data_dir / "pending")
        self._consumer = None
        self._consumer_lock = threading.Lock()
        self._recovery_lock = threading.Lock()
        self._last_recovery: float | None = None

    # --- submission -------------------------------------------------------------------------

    def spool(self, max_bytes: int | None = None) -> Spool:
        """An empty spool file for one upload, in ``<data_dir>/spool``; close it when done.

        Whoever receives an upload writes it here once (the web layer from the request body,
        :meth:`submit` from a stream); :meth:`submit_spool` then stores that very file.

        Args:
            max_bytes: [bytes] upload limit the spool enforces; defaults to
                ``settings.max_upload_bytes``.
        """
        limit = self.settings.max_upload_bytes if max_bytes is None else max_bytes
        return Spool(self.settings.data_dir / "spool", limit)

    def submit(self, fileobj: BinaryIO, metadata: RunMetadata, *, max_bytes: int | None = None) -> RunRecord:
        """Spool a stream once (:meth:`spool`) and submit it (:meth:`submit_spool`).

        Args:
            fileobj: readable binary stream of the trajectory (any format the readers accept).
            metadata: what the submitter says about the run.
            max_bytes: [bytes] upload limit; defaults to ``settings.max_upload_bytes``.

        Raises:
            PayloadTooLarge: the body exceeds the limit (nothing stored).
            InvalidInput: the body is empty.
        """
        with self.spool(max_bytes) as spool:
            spool.fill(fileobj)
            return self.submit_spool(spool, metadata)

    def submit_spool(self, spool: Spool, metadata: RunMetadata) -> RunRecord:
        """Store a spooled trajectory and its metadata, record the run as queued, and return it.

        The spool holds the whole upload, already held to its limit while it was written, so an
        over-long or broken upload never gets here and stores nothing. metadata.json, the queued
        status and the trajectory object (the spool file itself) are written, in that order, and
        the trajectory's ObjectCreated event queues the processing. The run is accepted once this
        returns: every accepted upload is kept until it is processed or rejected. A failure on
        the way undoes what was written (as a deletion does: tombstone, raw objects, status,
        catalog row), so nothing of a refused upload is listed; when the store is unreachable
        even for that, the upload's pending entry (:class:`wavebench.pipeline.spool.Pending`)
        stays and :meth:`recover_uploads` undoes it once the store answers. The caller still
        owns (and closes) the spool.

        Args:
            spool: the upload, from :meth:`spool`.
            metadata: what the submitter says about the run.

        Raises:
            InvalidInput: the spool is empty.
            StoreUnavailable: the store or the queue could not be reached or could not take the
                upload (HTTP 503 with ``Retry-After``); the run was not accepted.
        """
        if spool.size == 0:
            raise InvalidInput("the uploaded trajectory is empty")
        spool.flush()
        try:
            metadata = self.checked_metadata(spool, metadata)
        except Exception as exc:
            raise _refusal(exc, "nothing was stored") from exc
        run_id = new_run_id()
        layout = keys.RunKeys(metadata.scenario_id, run_id)
        traj_key = layout.trajectory(metadata.filename)
        entry = self.pending.begin(run_id=run_id, scenario_id=metadata.scenario_id, metadata_key=layout.metadata,
                                   trajectory_key=traj_key, step="metadata")
        try:
            self.store.put_bytes(layout.metadata, metadata.model_dump_json(indent=2).encode())
            record = self.deps.states.write_queued(run_id, metadata)
            entry.note(step="trajectory")  # from here on its event may be out: undo with a tombstone
            self.store.put_file(traj_key, spool.path)
        except BaseException as exc:
            entry.note(state="failed")
            undone = self._undo_upload(entry)
            if isinstance(exc, Exception):
                raise _refusal(exc, "nothing of it is kept" if undone else
                               "what was stored of it will be removed when the store answers again") from exc
            raise
        entry.finish()
        return record

    def recover_uploads(self, *, every_s: float = 0.0) -> list[str]:
        """Finish or undo the uploads whose storing never finished (:class:`wavebench.pipeline.spool.Pending`).

        An upload whose process was killed after all its objects were stored is kept (it may
        have been answered) and, on the embedded store, its trajectory's event sent again (the
        kill may have come before it); the handler leaves a run it already processed alone.
        Every other one (killed half-way, or refused with 503 while the store was unreachable)
        is undone. Runs when the consumer starts and then from its loop.

        Args:
            every_s: [s] do nothing when the last recovery was less than this long ago.

        Returns:
            Ids of the runs undone.
        """
        with self._recovery_lock:
            now = time.monotonic()
            if self._last_recovery is not None and now - self._last_recovery < every_s:
                return []
            self._last_recovery = now
            undone = []
            for entry in self.pending.abandoned():
                doc = entry.doc
                try:
                    if doc.get("state") == "storing" and self._stored_whole(doc):
                        self._requeue(doc["trajectory_key"])
                        log.info("upload of run %s was stored whole before its process ended: kept", doc["run_id"])
                        entry.finish()
                        continue
                except Exception as exc:
                    log.warning("upload of run %s: cannot look at it now (%s: %s)", doc["run_id"], type(exc).__name__,
                                exc)
                    entry.release()
                    continue
                if self._undo_upload(entry):
                    log.info("upload of run %s never finished: undone", doc["run_id"])
                    undone.append(doc["run_id"])
            return undone

    def _stored_whole(self, doc: dict) -> bool:
        return (self.store.exists(doc["trajectory_key"]) and self.store.exists(doc["metadata_key"])
                and self.deps.states.current(doc["run_id"]) is not None)

    def _requeue(self, trajectory_key: str) -> None:
        if self.store.remote:
            return  # the bucket's own notification sent the event when the object was stored
        info = self.store.head(trajectory_key)
        if info is not None:
            self.queue.send(json.dumps(events.object_created(self.store.bucket, trajectory_key, info.size,
                                                             info.etag or "", region=self.settings.region)))

    def _undo_upload(self, entry: PendingUpload) -> bool:
        """Remove what an upload stored, as a deletion does; False (the entry kept) when the
        store cannot be reached. Its catalog row goes at once, so it is not listed meanwhile."""
        doc = entry.doc
        layout = keys.RunKeys(doc["scenario_id"], doc["run_id"])
        try:
            self.deps.states.delete(layout, in_flight=doc.get("step") == "trajectory")
        except Exception as exc:
            log.warning("cannot undo the upload of run %s now (%s: %s); will try again", layout.run_id,
                        type(exc).__name__, exc)
            with contextlib.suppress(Exception):
                self.catalog.delete(layout.run_id)
            entry.release()
            return False
        entry.finish()
        return True

    def checked_metadata(self, spool: Spool, metadata: RunMetadata) -> RunMetadata:
        """``metadata`` with the file's provenance applied, refused if it contradicts the file or
        repeats a seed of its entry.

        Raises:
            InvalidInput: the declared fields contradict the file's provenance record.
            Conflict: a live run of the same entry has the same seed.
        """
        if metadata.provenance is None:
            record = read_record(spool.path, metadata.filename)
            if record is not None:
                declared = metadata.model_dump(include=metadata.model_fields_set - {"provenance"})
                metadata = RunMetadata(**resolve(declared, record, metadata.filename))
        if metadata.seed is not None:
            self.deps.states.sync_all()
            twins = self.catalog.seed_runs(metadata.scenario_id, metadata.entry_id, metadata.seed)
            if twins:
                raise Conflict(f"{metadata.filename}: duplicate: seed {metadata.seed} of entry {metadata.entry_id} "
                               f"is already run {twins[0]}; an entry takes each seed once",
                               [Problem("duplicate seed", file=metadata.filename, column="seed")])
        return metadata

    # --- reads ------------------------------------------------------------------------------

    def get_run(self, run_id: str) -> RunRecord:
        """The run with this id; raises :class:`wavebench.core.errors.NotFound`."""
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
        """Ranked rows of done runs of a scenario (:func:`wavebench.pipeline.leaderboard.leaderboard`)."""
        self.deps.states.sync_all()
        return ranking.leaderboard(self.catalog, scenario_id, distribution_id)

    def entries(self, scenario_id: str, distribution_id: str = DEFAULT_DISTRIBUTION) -> dict:
        """Ranked entries of a scenario (:func:`wavebench.pipeline.entries.rank_entries`)."""
        self.deps.states.sync_all()
        return rank_entries(self.catalog.kpi_rows(scenario_id, distribution_id))

    def entry(self, entry_id: str, distribution_id: str = DEFAULT_DISTRIBUTION) -> dict:
        """One entry as ranked among its scenario's, with ``runs``: every run of it (any status).

        Raises:
            NotFound: no run belongs to this entry.
        """
        self.deps.states.sync_all()
        runs = self.catalog.entry_runs(entry_id)
        if not runs:
            raise NotFound(f"no entry {entry_id!r}")
        scenario_id = runs[0].metadata.scenario_id
        ranked = rank_entries(self.catalog.kpi_rows(scenario_id, distribution_id))
        found = next((e for e in ranked["entries"] if e["entry_id"] == entry_id), None)
        return {"entry_id": entry_id, "scenario_id": scenario_id, "distribution_id": distribution_id,
                "ranked": found, "n_entries": len(ranked["entries"]),
                "baseline_entry_id": ranked["baseline_entry_id"], "runs": runs}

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
        if not keys.is_key_segment(name) or not self.store.exists(key):
            if name == keys.TRAJECTORIES and name in self.table_names(run_id):  # not kept: derive it
                with tempfile.TemporaryDirectory(prefix="wavebench-derive-") as tmp:
                    self.derive_trajectories(run_id, Path(tmp, "trajectories.parquet"))
                    return pq.read_table(Path(tmp, "trajectories.parquet"))
            raise NotFound(f"run {run_id!r} has no table {name!r}")
        return self.store.read_parquet(key)

    def derive_trajectories(self, run_id: str, dest: Path) -> int:
        """Write a done run's ``trajectories`` table (per sample, with the energy columns) to
        ``dest``, recomputed from its raw upload (a store without ``store_trajectories`` keeps
        none); returns the rows written.

        Raises:
            NotFound: unknown run, not done, or its raw upload is gone.
        """
        record = self.get_run(run_id)
        if record.status != "done":
            raise NotFound(f"run {run_id!r} has no results (status {record.status})")
        return derive_trajectories(self.deps, record.metadata.scenario_id, run_id, Path(dest))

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

    def revision(self, scenario_id: str | None = None) -> int:
        """A token that changes whenever any run, KPI row or baseline changes; with
        ``scenario_id``, whenever what that scenario's leaderboard ranks changes
        (:meth:`wavebench.pipeline.catalog.Catalog.ranking_revision`).

        Cheap for a local store (no store access, microseconds); a remote store is synchronised
        into the catalog first, as every read does.
        """
        self.deps.states.sync_all()
        return self.catalog.revision() if scenario_id is None else self.catalog.ranking_revision(scenario_id)

    # --- changes ----------------------------------------------------------------------------

    def set_baseline(self, run_id: str) -> RunRecord:
        """Make a done run its scenario's baseline; raises NotFound / Conflict."""
        return self.deps.states.set_baseline(self.get_run(run_id))

    def delete_run(self, run_id: str) -> None:
        """Delete a run's raw objects, results, status and catalog rows, whatever its status.

        A run being processed is deleted all the same, and stays deleted: the deletion leaves a
        tombstone that the handler checks before and after it writes (:meth:`RunStates.delete
        <wavebench.pipeline.runstate.RunStates.delete>`).

        Raises:
            NotFound: no such run (neither a catalog row nor a status object).
        """
        if not keys.is_key_segment(run_id):
            raise NotFound(f"no run {run_id!r}")
        self.deps.states.sync_run(run_id)
        record = self.catalog.get(run_id)
        doc = self.deps.states.current(run_id)
        if record is None and doc is None:
            raise NotFound(f"no run {run_id!r}")
        scenario_id = record.metadata.scenario_id if record is not None else doc["scenario_id"]
        status = doc["status"] if doc is not None else record.status
        self.deps.states.delete(keys.RunKeys(scenario_id, run_id), in_flight=status not in SETTLED)

    def reprocess(self, run_id: str | None = None, all: bool = False) -> list[str]:  # noqa: A002
        """Recompute results from stored raw trajectories, in this thread; returns the run ids recomputed.

        ``run_id`` recomputes that run whatever its versions; ``all=True`` recomputes every run
        whose results are stale (older energy or query version), failed, or missing. The queue's
        way of doing the same is :meth:`start_reprocess`; many runs side by side,
        :func:`wavebench.pipeline.reprocess.run_targets`.
        """

        if (run_id is None) == (not all):
            raise InvalidInput("give either a run id or all=True")
        if run_id is not None:
            self.get_run(run_id)
        self.deps.states.sync_all()
        return reprocess_runs(self.deps, run_id=run_id)

    def reprocess_targets(self, *, run_id: str | None = None, scenario_id: str | None = None,
                          all: bool = False) -> list[Target]:  # noqa: A002
        """The runs a re-processing would recompute, and why
        (:func:`wavebench.pipeline.reprocess.select_targets`).

        Raises:
            InvalidInput: not exactly one of ``run_id``, ``scenario_id`` and ``all``.
            NotFound: an unknown run or scenario.
        """
        selection(run_id=run_id, scenario_id=scenario_id, all=all)
        if run_id is not None:
            self.get_run(run_id)
        self.deps.states.sync_all()
        return select_targets(self.deps, run_id=run_id, scenario_id=scenario_id, all=all)

    def start_reprocess(self, *, run_id: str | None = None, scenario_id: str | None = None,
                        all: bool = False, dry_run: bool = False) -> dict:  # noqa: A002
        """Queue a re-processing job: one ``reprocess`` message per selected run, for the
        queue's consumers (this server's, ``wavebench worker``, the Lambda) to do.

        The job's document is stored first (:mod:`wavebench.pipeline.jobstate`), then the
        messages are sent; a run whose message cannot be sent is recorded as failed at once.

        Args:
            run_id, scenario_id, all: the selection, as :meth:`reprocess_targets`.
            dry_run: only say what would be re-processed: nothing is stored or queued.

        Returns:
            The job as :func:`wavebench.pipeline.jobstate.summarize` shows it when accepted
            (``status`` ``queued``, or ``done`` for a job without runs); for a dry run the same
            shape with ``job_id`` None and ``status`` ``"dry-run"``.
        """
        picked = selection(run_id=run_id, scenario_id=scenario_id, all=all)
        targets = self.reprocess_targets(run_id=run_id, scenario_id=scenario_id, all=all)
        versions = {"energy_version": self.deps.energy_version, "query_version": self.deps.query_version}
        runs = [t.to_dict() for t in targets]
        if dry_run:
            doc = {"job_id": None, "kind": jobstate.REPROCESS, "selection": picked, "versions": versions,
                   "created_at": jobstate.now(), "runs": runs}
            return jobstate.summarize(doc, {}) | {"status": "dry-run", "finished_at": None}
        job_id = jobstate.new_job_id()
        doc = jobstate.create(self.store, job_id=job_id, kind=jobstate.REPROCESS, selection=picked,
                              versions=versions, runs=runs)
        unsent: dict[str, dict] = {}
        problem = None
        for target in targets:
            if problem is None:
                job = jobs.Job(jobs.REPROCESS, target.scenario_id, target.run_id, job_id=job_id, force=target.force)
                try:
                    jobs.send(self.queue, job, priority=jobs.BATCH_PRIORITY)
                    continue
                except Exception as exc:  # the queue is down: neither this run nor the rest will happen
                    problem = Problem(f"could not be queued: {type(exc).__name__}: {exc}").to_dict()
            jobstate.record_run(self.store, job_id, target.run_id, "failed", detail="not queued", reasons=[problem])
            unsent[target.run_id] = {"status": "failed", "reasons": [problem], "detail": "not queued"}
        return jobstate.summarize(doc, unsent)

    def job(self, job_id: str) -> dict:
        """A job's progress (:func:`wavebench.pipeline.jobstate.summarize`).

        Raises:
            NotFound: no such job.
        """
        return self.job_states.view(job_id)

    # --- embedded consumer ------------------------------------------------------------------

    def queue_stale(self) -> list[str]:
        """Queue background re-processing of every done run whose results are stale.

        Stale runs (computed with an older energy-model or query version) are never ranked; the
        leaderboard lists them as awaiting re-processing until their job has run. Returns their ids.
        """
        self.deps.states.sync_all()
        stale = [r for r in self.catalog.list(status="done") if r.stale]
        for record in stale:
            jobs.send(self.queue, jobs.Job(jobs.REPROCESS, record.metadata.scenario_id, record.run_id),
                      self.deps.job_delay_s)
        return [r.run_id for r in stale]

    def _server_consumer(self, housekeeping: bool = True) -> Worker:
        """The consumer of a server: stale runs queued for re-processing first
        (:meth:`queue_stale`), unfinished uploads recovered at start and as it goes. Without
        ``housekeeping`` it only consumes (the other consumers of a server that has several:
        one of them does the housekeeping)."""
        if not housekeeping:
            return Worker(self.queue, self.deps, self.settings)
        with contextlib.suppress(Exception):  # the store may be away: the loop tries again
            self.recover_uploads()
        self.queue_stale()
        return Worker(self.queue, self.deps, self.settings,
                      housekeeping=lambda: self.recover_uploads(every_s=RECOVER_EVERY_S))

    def start_consumer(self) -> None:
        """Start a background thread that consumes the queue with the handler (idempotent)."""

        with self._consumer_lock:
            if self._consumer is None:
                self._consumer = self._server_consumer()
                self._consumer.start()

    def consume(self, *, once: bool = False, max_messages: int | None = None, threads: int | None = None,
                housekeeping: bool = True) -> int:
        """Consume the queue in this thread as a server's consumer would (``wavebench serve`` runs
        this in processes of their own, ``settings.server_consumers`` of them, one with
        ``housekeeping``); returns the number of messages handled."""
        return self._server_consumer(housekeeping).run(once=once, max_messages=max_messages, threads=threads)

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


def create_pipeline(settings: PipelineSettings | None = None) -> Pipeline:
    """Build a pipeline from settings: local directory store + SQLite queue, or S3 + SQS.

    Args:
        settings: validated settings; read from ``WAVEBENCH_*`` environment variables when None.
    """

    settings = settings or PipelineSettings()
    store, queue, catalog, deps = build_parts(settings)
    return Pipeline(settings, store=store, queue=queue, catalog=catalog, deps=deps)
