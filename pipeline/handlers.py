"""The Lambda-style handler: one ObjectCreated event in, a processed (or rejected) run out.

``handler(event, context, deps)`` is AWS Lambda's signature plus the parts it works with, and
takes the events AWS delivers: S3 notifications, and SQS messages whose body is an S3
notification (S3 → SQS → Lambda), including the ``s3:TestEvent`` S3 sends when a notification is
configured. The same function runs in-process (embedded default), in ``wavebench worker`` and,
through :mod:`wavebench.pipeline.aws_lambda`, as the Lambda of ``infra/template.yaml``.

The queue also carries the pipeline's own jobs (:mod:`wavebench.pipeline.jobs`): re-simulating
a done run from its provenance (:mod:`wavebench.pipeline.reproduce`) and re-processing a stale
one, alone or as one run of a batch job whose progress it records (:mod:`wavebench.pipeline.jobstate`);
:func:`run_job` runs them.

It is idempotent: results are keyed by run and versions, and a run already done with the current
versions (or rejected) is left alone, so a redelivered event changes nothing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import duckdb
from pydantic import ValidationError

from wavebench.core import compact
from wavebench.core.errors import InvalidInput, NotFound, Problem, TrajectoryError
from wavebench.core.scenarios import UnknownScenario, get_scenario
from wavebench.pipeline import events, jobs, jobstate, keys, reproduce
from wavebench.pipeline.deps import Deps
from wavebench.pipeline.formats import DECODE_ERRORS, ReadLimits, decode_problem, over_time
from wavebench.pipeline.kpi_columns import rows_to_table, run_kpis_row
from wavebench.pipeline.provenance import FROM_RECORD, read_record, resolve, scenario_fit
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.reproduce import reproduce_run
from wavebench.pipeline.runstate import with_submission_time
from wavebench.pipeline.trajectories import write_trajectory_energy

log = logging.getLogger(__name__)


def handler(event: dict, context: Any, deps: Deps) -> dict:
    """Process the runs named by an S3 or SQS-wrapped S3 event.

    Args:
        event: the Lambda event.
        context: the Lambda context (unused).
        deps: the parts to work with (on Lambda, :func:`wavebench.pipeline.aws_lambda.handler`
            builds them from the ``WAVEBENCH_*`` environment).

    Returns:
        For SQS events, the partial batch response ``{"batchItemFailures": [{"itemIdentifier":
        messageId}, ...]}`` naming messages to retry; for S3 events ``{"processed": [...]}``.

    Raises:
        Exception: for a direct S3 event whose processing failed on our side (so it is retried).
    """
    records = events.sqs_records(event)
    if records is not None:
        failures = []
        for record in records:
            try:
                body = events.parse_body(record["body"])
                job = jobs.parse(body)
                if job is not None:
                    run_job(job, deps, receive_count=_receive_count(record))
                elif not events.is_test_event(body):
                    for ref in events.iter_objects(body):
                        process_object(ref, deps)
            except Exception:
                log.exception("message %s failed", record.get("messageId"))
                failures.append({"itemIdentifier": record["messageId"]})
        return {"batchItemFailures": failures}
    if events.is_test_event(event):
        return {"processed": []}
    outcomes = [process_object(ref, deps) for ref in events.iter_objects(event)]
    return {"processed": outcomes}


def run_job(job: jobs.Job, deps: Deps, *, receive_count: int = 1) -> str:
    """Run one of the pipeline's own jobs (:mod:`wavebench.pipeline.jobs`); returns what happened.

    ``receive_count`` is how often the job's message has been received (this time included).
    """
    if job.kind == jobs.REPROCESS:
        if job.job_id is not None:
            return _reprocess_in_job(job, deps, receive_count)
        return process_run(job.scenario_id, job.run_id, deps, force=job.force)
    result = reproduce_run(job.run_id, deps)
    return "skipped" if result is None else result["state"]


def _receive_count(record: dict) -> int:
    try:
        return max(1, int(record.get("attributes", {}).get("ApproximateReceiveCount", 1)))
    except (TypeError, ValueError):
        return 1


def _reprocess_in_job(job: jobs.Job, deps: Deps, receive_count: int) -> str:
    """Re-process one run of a batch job, recording its outcome under the job
    (:mod:`wavebench.pipeline.jobstate`): processing, then done / rejected, or retrying / failed.

    A failure is re-raised so the message is retried; it is recorded as ``failed`` (final) on the
    last receive the queue allows (``settings.max_receives``), ``retrying`` before that. The
    records are bookkeeping: one that cannot be written is logged, and the run is processed all
    the same.
    """
    started = jobstate.now()
    _note(deps, job, "processing", attempts=receive_count, started_at=started)
    try:
        answer = process_run(job.scenario_id, job.run_id, deps, force=job.force)
    except Exception as exc:
        last = deps.settings is None or receive_count >= deps.settings.max_receives
        error = f"{type(exc).__name__}: {exc}"
        _note(deps, job, "failed" if last else "retrying", attempts=receive_count, detail=error,
              reasons=[Problem(error).to_dict()], started_at=started)
        raise
    doc = deps.states.current(job.run_id)
    after = _versions(doc)
    if answer in ("waiting", "deleted"):  # its raw objects are gone: the run was deleted meanwhile
        status, reasons = "failed", [Problem("the run's raw objects are missing (deleted?)").to_dict()]
    elif answer == "failed":  # a raw object is gone; the run's status says which
        status, reasons = "failed", list((doc or {}).get("reasons") or [])
    elif answer == "rejected" or (after or {}).get("status") == "rejected":
        status, reasons = "rejected", list(doc.get("reasons") or [])
    else:  # done, or "current": already brought to the current versions by someone else
        status, reasons = "done", []
    _note(deps, job, status, attempts=receive_count, detail=answer, reasons=reasons, after=after,
          started_at=started)
    return answer


def _note(deps: Deps, job: jobs.Job, status: str, **fields) -> None:
    """Record a run's state within its job; a failure to write it is logged, not raised."""
    try:
        if status in ("failed", "retrying"):
            fields["after"] = _versions(deps.states.current(job.run_id))
        jobstate.record_run(deps.store, job.job_id, job.run_id, status, **fields)
    except Exception:
        log.exception("could not record run %s as %s in job %s", job.run_id, status, job.job_id)


def _versions(doc: dict | None) -> dict | None:
    return None if doc is None else {k: doc.get(k) for k in ("status", "energy_version", "query_version")}


def queue_reproduction(scenario_id: str, run_id: str, deps: Deps) -> None:
    """Queue the low-priority re-simulation of a run that is done now."""
    jobs.send(deps.queue, jobs.Job(jobs.REPRODUCE, scenario_id, run_id), deps.job_delay_s)


def process_object(ref: events.ObjectRef, deps: Deps, *, force: bool = False) -> str:
    """Process the run an object belongs to, once both its metadata and trajectory are stored.

    Returns:
        What happened: ``"ignored"`` (not a raw object of this bucket), ``"waiting"`` (the
        run's other raw object is not there yet), ``"current"`` (already done with the current
        versions, or rejected), ``"done"`` or ``"rejected"``.

    Raises:
        Exception: an error on our side; the run is marked failed with the reason first.
    """
    parsed = keys.parse_raw_key(ref.key)
    if parsed is None or ref.bucket != deps.store.bucket:
        return "ignored"
    scenario_id, run_id, name = parsed
    try:
        get_scenario(scenario_id)
    except UnknownScenario:
        log.warning("ignoring %s: unknown scenario %r", ref.key, scenario_id)
        return "ignored"
    return process_run(scenario_id, run_id, deps, force=force, trigger=name)


def process_run(scenario_id: str, run_id: str, deps: Deps, *, force: bool = False,
                trigger: str | None = None) -> str:
    """Validate, convert, compute KPIs and store results for one run (see :func:`process_object`).

    ``trigger`` is the raw object whose event this is: the later-written of the run's two raw
    objects triggers processing, so the other's event does not process (or fail) the run twice.
    """
    layout = keys.RunKeys(scenario_id, run_id)
    raw = {o.key.rsplit("/", 1)[-1]: o for o in deps.store.list(layout.raw_prefix)}
    trajectory = next((o for name, o in sorted(raw.items()) if keys.is_trajectory_name(name)), None)
    metadata_obj = raw.get(keys.METADATA_NAME)
    if metadata_obj is None or trajectory is None:
        return "waiting" if trigger is not None else _raw_missing(deps, layout, metadata_obj, trajectory)
    if trigger is not None and not force and _other_is_later(trigger, metadata_obj, trajectory):
        return "waiting"
    doc = deps.states.current(run_id)
    if not force and doc is not None and (
            doc["status"] == "rejected"
            or (doc["status"] == "done" and doc.get("energy_version") == deps.energy_version
                and doc.get("query_version") == deps.query_version)):
        return "current"

    metadata_raw, metadata, problems = _read_metadata(deps, layout, scenario_id)
    doc = deps.states.claim(doc, run_id, scenario_id, metadata_raw)
    if problems:
        deps.states.reject(doc, metadata_raw, problems)
        return "rejected"
    if metadata.seed is not None:
        twins = deps.states.catalog.seed_runs(scenario_id, metadata.entry_id, metadata.seed)
        if twins and twins[0] != run_id:
            deps.states.reject(doc, metadata_raw, [Problem(
                f"duplicate: seed {metadata.seed} of entry {metadata.entry_id} is already run {twins[0]}; "
                "an entry takes each seed once", file=metadata.filename, column="seed")])
            return "rejected"
    if deps.hold is not None:
        deps.hold(run_id)
    try:
        return _compute_and_store(deps, layout, doc, metadata, metadata_raw, trajectory.key)
    except TrajectoryError as exc:
        # The file was read under a fixed name (see _compute_and_store): name it as the submitter did.
        local = keys.TRAJECTORY_STEM + keys.trajectory_suffix(trajectory.key)
        problems = [dataclasses.replace(p, file=metadata.filename) if p.file == local else p for p in exc.problems]
        deps.states.reject(doc, metadata_raw, problems or [Problem(exc.message, file=metadata.filename)])
        return "rejected"
    except Exception as exc:
        if deps.states.deleted(run_id):  # deleted meanwhile, its raw objects with it: nothing to retry
            return "deleted"
        deps.states.fail(doc, metadata_raw, f"{type(exc).__name__}: {exc}")
        raise


def _raw_missing(deps: Deps, layout: keys.RunKeys, metadata_obj, trajectory) -> str:
    """A job's run with a raw object missing: ``"deleted"`` (the run was), ``"waiting"`` (it has no
    status: an upload never completed), else ``"failed"``, recorded with the missing objects' keys.

    Raw objects never change, so one that is gone cannot be recomputed: the run fails (an error
    on our side, not the submitter's input) until it is submitted again or deleted.
    """
    if deps.states.deleted(layout.run_id):
        return "deleted"
    doc = deps.states.current(layout.run_id)
    if doc is None:
        return "waiting"
    record = deps.states.catalog.get(layout.run_id)
    metadata_raw = record.metadata.model_dump(mode="json") if record else {"scenario_id": layout.scenario_id}
    filename = record.metadata.filename if record else None
    if metadata_obj is not None:
        metadata_raw, metadata, _ = _read_metadata(deps, layout, layout.scenario_id)
        filename = metadata.filename if metadata is not None else filename
    missing = [] if metadata_obj is not None else [layout.metadata]
    if trajectory is None:
        missing.append(layout.trajectory(filename) if filename else f"{layout.raw_prefix}{keys.TRAJECTORY_STEM}.*")
    deps.states.fail(doc, metadata_raw, f"the run's raw objects are missing: {' and '.join(missing)} not in the "
                                        "store; it cannot be recomputed (submit it again, or delete it)")
    return "failed"


def _other_is_later(trigger: str, metadata_obj, trajectory) -> bool:
    """Whether the run's other raw object was written after ``trigger`` (its event will process)."""
    mine, other = (metadata_obj, trajectory) if trigger == keys.METADATA_NAME else (trajectory, metadata_obj)
    if mine.modified is None or other.modified is None:
        return False
    return other.modified > mine.modified


def _read_metadata(deps: Deps, layout: keys.RunKeys, scenario_id: str):
    """The run's metadata (raw dict, validated model or None, problems)."""

    try:
        raw = json.loads(deps.store.get_bytes(layout.metadata))
    except (NotFound, json.JSONDecodeError) as exc:
        return {"scenario_id": scenario_id}, None, [Problem(f"metadata is not readable JSON: {exc}",
                                                            file=keys.METADATA_NAME)]
    if not isinstance(raw, dict):
        return {"scenario_id": scenario_id}, None, [Problem("metadata must be a JSON object", file=keys.METADATA_NAME)]
    raw = with_submission_time(deps.store, layout.metadata, raw)  # written straight into the bucket?
    try:
        metadata = RunMetadata.model_validate(raw)
    except ValidationError as exc:
        return raw, None, [Problem(e["msg"], file=keys.METADATA_NAME, column=".".join(str(p) for p in e["loc"]))
                           for e in exc.errors()]
    if metadata.scenario_id != scenario_id:
        return raw, None, [Problem(f"scenario_id {metadata.scenario_id!r} differs from the key's scenario "
                                   f"{scenario_id!r}", file=keys.METADATA_NAME, column="scenario_id")]
    return metadata.model_dump(mode="json"), metadata, []


def _remove_quietly(store, keys_written: list[str]) -> None:
    """Delete what a failed result write left (best effort: the store may be what failed)."""
    for key in keys_written:
        try:
            store.delete(key)
        except Exception as exc:
            log.warning("could not remove the partial result %s: %s", key, exc)


def measures_nothing(con, parquet: str, summary: dict, filename: str) -> Problem | None:
    """Why a run cannot be ranked although its file is sound: no vehicle is counted for fuel
    economy (none in the measured domain within the measured time, or none there long enough),
    so every fuel-economy KPI is null. None when some vehicle is counted.

    The problem names the scenario's window (warm-up, horizon and domain) and what the file covers,
    e.g. a ring run of 300 s, which is the ring's warm-up.
    """
    if summary.get("vehicles_counted"):
        return None
    w = summary["window"]
    t0, t1, x0, x1 = con.execute("SELECT min(time_step), max(time_step), min(x), max(x) "
                                 f"FROM {compact.sql_from(parquet)}", [parquet]).fetchone()
    return Problem(f"{filename}: the run measures nothing: no vehicle is counted for fuel economy. Its scenario "
                   f"measures after a warm-up of {w['warmup_s']:g} s for a horizon of "
                   f"{w['t_max_s'] - w['warmup_s']:g} s (t in [{w['warmup_s']:g}, {w['t_max_s']:g}] s) "
                   f"over x in [{w['x_min_m']:g}, {w['x_max_m']:g}] m; the file covers t in [{t0 + 0.0:g}, {t1:g}] s "
                   f"and x in [{x0:g}, {x1:g}] m. Simulate past the warm-up (the default duration is warm-up "
                   f"plus horizon)", file=filename, column="time_step")


class Stages:
    """[s] wall time of each stage of a run's processing, in order (kept in its status object as
    ``stages_s`` and printed in the worker's line for the run)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def end(self, name: str) -> None:
        """The stage ``name`` ends now (it began when the previous one ended)."""
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self._last
        self._last = now


def _compute_and_store(deps: Deps, layout: keys.RunKeys, doc: dict, metadata, metadata_raw: dict,
                       trajectory_key: str) -> str:
    stages = Stages()
    with tempfile.TemporaryDirectory(prefix="wavebench-run-") as tmp:
        # A fixed name with the key's validated extension: the client's file name never becomes
        # a path (it may hold separators, control characters or be too long for the disk).
        # Problems found under it are renamed to the submitter's name (process_run).
        src = Path(tmp, keys.TRAJECTORY_STEM + keys.trajectory_suffix(trajectory_key))
        deps.store.download(trajectory_key, src)
        stages.end("download")
        _check_provenance(src, metadata)
        stages.end("provenance")
        # The run's time budget (max_run_s) counts from here: the reader checks it between
        # chunks, and the queries below are interrupted when it is spent.
        limits = ReadLimits.of(deps.settings)
        deadline = limits.deadline()
        # A compact file that conversion would not change is validated and read as it is
        # (report.reused; its ids are set as it is read): only other files are rewritten.
        report = deps.convert(src, Path(tmp, "converted.parquet"), source_id=layout.run_id, run_id=layout.run_id,
                              fmt=metadata.format, limits=limits, work_file=True, reuse=True)
        parquet = Path(report.dst)
        stages.end("validate" if report.reused else "validate+convert")
        scenario = get_scenario(layout.scenario_id)
        con = duckdb.connect()
        try:
            with _time_budget(con, deadline, metadata.filename, limits):
                misfit = scenario_fit(con, str(parquet), scenario, getattr(report, "step", None), metadata.filename)
                if misfit:
                    raise TrajectoryError(f"{metadata.filename}: the trajectory does not fit scenario {scenario.id}", misfit)
                stages.end("scenario fit")
                result = deps.compute(parquet, scenario, con=con, as_run=layout.run_id if report.reused else None)
                stages.end("energy+kpis")
                nothing = measures_nothing(con, str(parquet), result.summary, metadata.filename)
                if nothing:
                    raise TrajectoryError(nothing.message, [nothing])
                per_sample = None
                if deps.settings.store_trajectories:
                    per_sample = Path(tmp, "trajectories.parquet")
                    write_trajectory_energy(con, per_sample)
                stages.end("per-sample export")
        finally:
            con.close()
        ev, qv = result.energy_version, result.query_version
        rows = kpi_rows(layout.run_id, metadata, result.summary, ev, qv)
        tables = dict(result.tables)
        tables[keys.RUN_KPIS] = rows_to_table(rows)
        if deps.states.deleted(layout.run_id):  # deleted while we computed: write nothing
            return "deleted"
        # Tables first, summary last, status after: readers only look once the status says done.
        written: list[str] = []
        try:
            if per_sample is not None:
                written.append(layout.result(keys.TRAJECTORIES, ev, qv))
                deps.store.put_file(written[-1], per_sample)
            for name, table in tables.items():
                written.append(layout.result(name, ev, qv))
                deps.store.write_parquet(written[-1], table)
            written.append(layout.result(keys.SUMMARY, ev, qv, ext="json"))
            deps.store.put_bytes(written[-1], json.dumps(result.summary, indent=1, default=float).encode())
        except BaseException:  # e.g. a full disk or a cut connection half-way: leave no partial results
            _remove_quietly(deps.store, written)
            raise
        stages.end("results")
    deps.states.done(doc, metadata_raw, summary=result.summary, kpi_rows=rows, energy_version=ev,
                     query_version=qv, tables=[keys.TRAJECTORIES, *tables],
                     reproduction=reproduce.pending() if deps.reproduce else reproduce.turned_off(),
                     stages_s=stages.seconds)
    if deps.reproduce:
        queue_reproduction(layout.scenario_id, layout.run_id, deps)
    if metadata.is_baseline and not deps.store.exists(keys.baseline_key(layout.scenario_id)):
        # The first baseline submission of a scenario becomes its baseline; later ones need
        # an explicit set_baseline so a re-submission never silently moves the reference.
        deps.states.mark_baseline(layout.scenario_id, layout.run_id)
    if deps.states.deleted(layout.run_id):  # deleted while we wrote: remove what we wrote
        deps.states.purge(layout)
        return "deleted"
    return "done"


@contextlib.contextmanager
def _time_budget(con: duckdb.DuckDBPyConnection, deadline: float | None, filename: str,
                 limits: ReadLimits) -> Iterator[None]:
    """Interrupt the queries on ``con`` when the run's time budget is spent (``max_run_s``), and
    turn the interruption into the rejection that names the limit."""
    if deadline is None:
        yield
        return
    timer = threading.Timer(max(0.0, deadline - time.monotonic()), con.interrupt)
    timer.daemon = True
    timer.start()
    try:
        yield
    except duckdb.InterruptException:
        raise over_time(filename, limits) from None
    finally:
        timer.cancel()


def derive_trajectories(deps: Deps, scenario_id: str, run_id: str, dest: Path) -> int:
    """Write a done run's per-sample result (the ``trajectories`` table: its trajectory with the
    energy columns) to ``dest`` from its raw upload, as processing would have stored it with
    ``store_trajectories``; returns the rows written.

    Raises:
        NotFound: the run's raw trajectory is not in the store.
    """
    layout = keys.RunKeys(scenario_id, run_id)
    raw = [o.key for o in deps.store.list(layout.raw_prefix) if keys.is_trajectory_name(o.key.rsplit("/", 1)[-1])]
    if not raw:
        raise NotFound(f"run {run_id!r} has no raw trajectory in the store to derive its trajectories from")
    metadata = RunMetadata.model_validate(json.loads(deps.store.get_bytes(layout.metadata)))
    with tempfile.TemporaryDirectory(prefix="wavebench-derive-") as tmp:
        src = Path(tmp, keys.TRAJECTORY_STEM + keys.trajectory_suffix(raw[0]))
        deps.store.download(raw[0], src)
        report = deps.convert(src, Path(tmp, "converted.parquet"), source_id=run_id, run_id=run_id,
                              fmt=metadata.format, limits=ReadLimits.of(deps.settings), work_file=True, reuse=True)
        con = duckdb.connect()
        try:
            deps.compute(Path(report.dst), get_scenario(scenario_id), con=con, as_run=run_id if report.reused else None)
            return write_trajectory_energy(con, dest)
        finally:
            con.close()


def _check_provenance(src: Path, metadata: RunMetadata) -> None:
    """The stored file's provenance is the one its metadata was resolved with (or agrees with it).

    Raises:
        TrajectoryError: the record is broken, differs from the one read at submission, or (for
            an object stored straight into the bucket) contradicts the metadata.
    """
    try:
        record = read_record(src, metadata.filename)
    except InvalidInput as exc:
        raise TrajectoryError(exc.message, exc.problems) from None
    except DECODE_ERRORS as exc:  # e.g. a damaged gzip stream: the submitter's file, a rejection
        message = decode_problem(exc)
        raise TrajectoryError(f"{metadata.filename}: {message}", [Problem(message, file=metadata.filename)]) from None
    if metadata.provenance is not None and record != metadata.provenance:
        raise TrajectoryError(f"{metadata.filename}: the file's provenance record differs from the one read when "
                              "it was submitted", [Problem("provenance changed after submission",
                                                           file=metadata.filename, column="wavebench.run")])
    if metadata.provenance is None and record is not None:
        declared = metadata.model_dump(include=set(FROM_RECORD))
        try:
            resolve(declared, record, metadata.filename)
        except InvalidInput as exc:
            raise TrajectoryError(exc.message, exc.problems) from None


def kpi_rows(run_id: str, metadata: RunMetadata, summary: dict, energy_version: str,
             query_version: str) -> list[dict]:
    """One ``run_kpis`` row per vehicle distribution of a KPI summary (the registry's columns)."""
    run = {"run_id": run_id, "scenario_id": metadata.scenario_id, "controller": metadata.controller,
           "entry_id": metadata.entry_id, "seed": metadata.seed,
           "penetration": metadata.penetration, "engine": metadata.engine, "submitter": metadata.submitter,
           "submitted_at": metadata.submitted_at.isoformat(), "is_baseline": metadata.is_baseline,
           "energy_version": energy_version, "query_version": query_version}
    distributions = sorted((summary.get("fuel_economy_mpg") or {}).keys())
    return [run_kpis_row(run, summary, dist) for dist in distributions]
