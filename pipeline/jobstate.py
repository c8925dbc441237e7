"""Batch jobs in the store: a job document, and one outcome object per run written by whichever
consumer handled that run.

::

    jobs/job=<job_id>/job.json                  the job: kind, selection, versions, its runs as selected
    jobs/job=<job_id>/runs/run=<run_id>.json    one run's outcome: processing, retrying, done, rejected, failed

A job (``POST /api/v1/reprocess``) is queued as one message per run (:mod:`wavebench.pipeline.jobs`),
and the consumers that take them may be the server's own thread, ``wavebench worker`` processes
or Lambdas: what they share is the store, so the job lives there, like a run's status object
(:mod:`wavebench.pipeline.runstate`), and survives restarts of any of them. Each message is one
run, and each run writes only its own outcome object, so no two consumers ever update the same
object (no read-modify-write of a shared counter, which S3 could not do atomically); the job's
counts are computed from a listing of its outcome objects when it is read.

A run whose processing failed is ``retrying`` while its message will be offered again and
``failed`` once the queue gives up on it (its last receive), so a job's counts only move forward.
"""

from __future__ import annotations

import json
import re
import threading
import uuid
from collections import OrderedDict
from datetime import UTC, datetime

from wavebench.core.errors import NotFound
from wavebench.pipeline import keys

JOBS = "jobs/"
REPROCESS = "reprocess"

#: A job's states: nothing started, some runs started, every run finished (``failed``: some failed).
JOB_STATUSES = ("queued", "running", "done", "failed")

#: A run's states within a job; the last three are final.
RUN_STATUSES = ("queued", "processing", "retrying", "done", "rejected", "failed")
FINAL = ("done", "rejected", "failed")

_RUN_KEY = re.compile(r"/runs/run=(?P<run>[^/]+)\.json$")

#: Jobs whose outcome objects a :class:`JobStates` keeps parsed (the ones being polled).
_CACHED_JOBS = 32


def now() -> str:
    """UTC time as the status documents write it (ISO 8601, milliseconds)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def new_job_id() -> str:
    """A fresh job id: sortable by time, safe in keys and URLs (``j20261212T003000-1a2b3c4d``)."""
    return f"j{datetime.now(UTC):%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:8]}"


def job_key(job_id: str) -> str:
    return f"{JOBS}job={_checked(job_id)}/job.json"


def runs_prefix(job_id: str) -> str:
    return f"{JOBS}job={_checked(job_id)}/runs/"


def run_key(job_id: str, run_id: str) -> str:
    if not keys.is_key_segment(run_id):
        raise ValueError(f"run id {run_id!r} cannot be part of an object key")
    return f"{runs_prefix(job_id)}run={run_id}.json"


def _checked(job_id: str) -> str:
    if not keys.is_key_segment(job_id):
        raise ValueError(f"job id {job_id!r} cannot be part of an object key")
    return job_id


def create(store, *, job_id: str, kind: str, selection: dict, versions: dict, runs: list[dict]) -> dict:
    """Write a job's document (before any of its messages is sent) and return it.

    Args:
        store: the object store.
        job_id: from :func:`new_job_id`.
        kind: ``"reprocess"``.
        selection: what was asked for (``{"all": true}``, ``{"scenario_id": ...}``, ``{"run_id": ...}``).
        versions: the ``energy_version`` and ``query_version`` the runs are brought to.
        runs: the runs selected, each ``{"run_id", "scenario_id", "why", "reason", "before": {...}}``.
    """
    doc = {"job_id": job_id, "kind": kind, "selection": selection, "versions": versions,
           "created_at": now(), "runs": runs}
    store.put_bytes(job_key(job_id), json.dumps(doc, indent=1).encode())
    return doc


def record_run(store, job_id: str, run_id: str, status: str, *, attempts: int = 0, detail: str | None = None,
               reasons: list[dict] | None = None, after: dict | None = None, started_at: str | None = None) -> None:
    """Write one run's outcome within a job (only the consumer handling the run's message does).

    Args:
        status: one of :data:`RUN_STATUSES` but ``queued``.
        attempts: receives of the run's message so far.
        detail: what the handler answered (``done``, ``current``, ``rejected``, ...).
        reasons: problems (``Problem.to_dict()``), for rejected, retrying and failed runs.
        after: the run's ``status``, ``energy_version`` and ``query_version`` afterwards.
        started_at: when this attempt started.
    """
    if status not in RUN_STATUSES[1:]:
        raise ValueError(f"unknown run status {status!r} in a job")
    doc = {"run_id": run_id, "status": status, "attempts": int(attempts), "detail": detail,
           "reasons": list(reasons or []), "after": after, "started_at": started_at, "updated_at": now()}
    store.put_bytes(run_key(job_id, run_id), json.dumps(doc, indent=1).encode())


def summarize(doc: dict, outcomes: dict[str, dict]) -> dict:
    """A job's view from its document and its runs' outcome objects (by run id).

    Returns:
        ``{"job_id", "kind", "status", "selection", "versions", "total", "queued", "processing",
        "done", "rejected", "failed", "runs": [...], "created_at", "finished_at"}``; each run is
        its selection entry plus ``status``, ``after``, ``reasons``, ``attempts``, ``detail``
        and ``updated_at``.
    """
    runs, counts = [], dict.fromkeys(("queued", "processing", "done", "rejected", "failed"), 0)
    for selected in doc["runs"]:
        got = outcomes.get(selected["run_id"]) or {}
        status = got.get("status", "queued")
        counts["processing" if status == "retrying" else status] += 1
        runs.append({**selected, "status": status, "after": got.get("after"), "reasons": got.get("reasons", []),
                     "attempts": got.get("attempts", 0), "detail": got.get("detail"),
                     "updated_at": got.get("updated_at")})
    total = len(runs)
    finished = counts["done"] + counts["rejected"] + counts["failed"]
    if finished == total:
        status = "failed" if counts["failed"] else "done"
        finished_at = max((r["updated_at"] for r in runs if r["updated_at"]), default=doc["created_at"])
    else:
        status = "queued" if counts["queued"] == total else "running"
        finished_at = None
    return {"job_id": doc["job_id"], "kind": doc["kind"], "status": status, "selection": doc["selection"],
            "versions": doc["versions"], "total": total, **counts, "runs": runs,
            "created_at": doc["created_at"], "finished_at": finished_at}


class JobStates:
    """Reads jobs from the store, re-reading only the outcome objects that changed since last time.

    A job being polled is listed once per read; an outcome object is parsed again only when its
    listing (ETag, size, modification time) differs, so polling a job of a thousand runs costs a
    listing and the few objects that moved.

    Args:
        store: the object store.
    """

    def __init__(self, store) -> None:
        self.store = store
        self._docs: OrderedDict[str, dict] = OrderedDict()
        self._outcomes: OrderedDict[str, dict[str, tuple[tuple, dict]]] = OrderedDict()
        self._lock = threading.Lock()

    def document(self, job_id: str) -> dict:
        """The job's document (it never changes once written).

        Raises:
            NotFound: no such job.
        """
        with self._lock:
            if job_id in self._docs:
                return self._docs[job_id]
        if not keys.is_key_segment(job_id):
            raise NotFound(f"no job {job_id!r}")
        try:
            doc = json.loads(self.store.get_bytes(job_key(job_id)))
        except NotFound:
            raise NotFound(f"no job {job_id!r}") from None
        with self._lock:
            self._docs[job_id] = doc
            _trim(self._docs)
        return doc

    def outcomes(self, job_id: str) -> dict[str, dict]:
        """The job's runs' outcome objects, by run id (runs not started yet have none)."""
        with self._lock:
            known = dict(self._outcomes.get(job_id, {}))
        fresh: dict[str, tuple[tuple, dict]] = {}
        for obj in self.store.list(runs_prefix(job_id)):
            m = _RUN_KEY.search(obj.key)
            if m is None:
                continue
            stamp = (obj.etag, obj.size, obj.modified)
            cached = known.get(m["run"])
            if cached is not None and cached[0] == stamp:
                fresh[m["run"]] = cached
                continue
            try:
                fresh[m["run"]] = (stamp, json.loads(self.store.get_bytes(obj.key)))
            except (NotFound, json.JSONDecodeError):
                continue  # replaced or half-visible between the listing and the read: the next read sees it
        with self._lock:
            self._outcomes[job_id] = fresh
            self._outcomes.move_to_end(job_id)
            _trim(self._outcomes)
        return {run_id: doc for run_id, (_stamp, doc) in fresh.items()}

    def view(self, job_id: str) -> dict:
        """The job as :func:`summarize` shows it.

        Raises:
            NotFound: no such job.
        """
        doc = self.document(job_id)
        return summarize(doc, self.outcomes(job_id))


def _trim(cache: OrderedDict) -> None:
    while len(cache) > _CACHED_JOBS:
        cache.popitem(last=False)
