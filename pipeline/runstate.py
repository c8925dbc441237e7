"""Run state: the status object each run has in the store, mirrored into the catalog.

The status object (``status/run=<id>.json``) is the truth, so that workers on other machines
(a Lambda, a worker against S3) and the web app agree; the catalog is refreshed from it. A status
document::

    {"run_id", "scenario_id", "status", "reasons", "attempts", "energy_version", "query_version",
     "tables", "created_at", "updated_at"}

Deleting a run (:meth:`RunStates.delete`) writes a tombstone (``deleted/run=<id>.json``) before
it removes anything. Every status write checks it before and after writing (and undoes its write
when the run was deleted meanwhile), and the handler checks it around the results it writes, so a
handler that was processing the run when it was deleted cannot bring it back. The tombstone of a
run that was not in flight (done or rejected) is removed at the end of the deletion; the others
stay, a few bytes each (run ids are never reused).

Objects that are not what they should be (a status object that is not a JSON status document,
metadata that is not UTF-8 JSON, an unreadable baseline) are skipped by the catalog's
synchronisation and reported by key in :attr:`RunStates.skipped`, not raised: one junk object
must not stop every other run from being listed.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import threading
from datetime import UTC, datetime
from pathlib import Path

from wavebench.core.errors import Conflict, NotFound, Problem
from wavebench.pipeline import keys

log = logging.getLogger(__name__)

#: Prefix of the tombstones of deleted runs.
TOMBSTONES = "deleted/"

#: Statuses of a run no handler is working on (nor will: its event was handled).
SETTLED = ("done", "rejected")


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def tombstone_key(run_id: str) -> str:
    """Key of the marker a deleted run leaves behind (:meth:`RunStates.delete`)."""
    return keys.status_key(run_id).replace(keys.STATUS, TOMBSTONES, 1)


class JunkObject(ValueError):
    """A stored object that cannot be what its key says (not UTF-8, not JSON, not the right shape)."""

    def __init__(self, key: str, why: str) -> None:
        super().__init__(f"{key}: {why}")
        self.key, self.why = key, why


def _json_object(key: str, data: bytes) -> dict:
    """``data`` as a JSON object, or :class:`JunkObject` naming the key."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise JunkObject(key, f"not UTF-8 ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise JunkObject(key, f"not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise JunkObject(key, "not a JSON object")
    return doc


def with_submission_time(store, key: str, metadata: dict) -> dict:
    """``metadata`` (a raw metadata.json document at ``key``) with a ``submitted_at``: its own, or
    for a run written straight into the bucket without one, the time the object landed there
    (the same on every read, in every process)."""
    if "submitted_at" in metadata:
        return metadata
    info = next((o for o in store.list(key) if o.key == key), None)
    if info is None or info.modified is None:
        return metadata
    return {**metadata, "submitted_at": datetime.fromtimestamp(info.modified, UTC).isoformat()}


def parse_status(run_id: str, data: bytes) -> dict:
    """A status object's document, checked for the fields everything else relies on.

    Raises:
        JunkObject: not a status document of this run.
    """
    key = keys.status_key(run_id)
    doc = _json_object(key, data)
    if doc.get("run_id") != run_id:
        raise JunkObject(key, f"run_id {doc.get('run_id')!r} is not the key's {run_id!r}")
    for field in ("scenario_id", "status", "created_at"):
        if not isinstance(doc.get(field), str):
            raise JunkObject(key, f"{field} missing or not a string")
    if not keys.is_key_segment(doc["scenario_id"]):
        raise JunkObject(key, f"scenario_id {doc['scenario_id']!r} cannot be part of a key")
    return doc


class RunStates:
    """Reads and writes run state in the store and keeps the catalog in step.

    Args:
        store: the object store.
        catalog: the catalog (cache).
    """

    def __init__(self, store, catalog) -> None:
        self.store = store
        self.catalog = catalog
        #: The junk objects the last synchronisation or rebuild skipped: key → why.
        self.skipped: dict[str, str] = {}
        self._reported: dict[str, str] = {}  # logged already (a remote store is synchronised per read)
        self._changed = threading.Condition()

    # --- writes -----------------------------------------------------------------------------

    def _write(self, doc: dict, metadata: dict, *, summary: dict | None = None,
               kpi_rows: list[dict] | None = None) -> dict:
        """Write a status document and its catalog row, unless the run was deleted (before or
        while writing: then what was written is removed again)."""
        run_id = doc["run_id"]
        doc["updated_at"] = _now()
        if self.deleted(run_id):
            return doc
        info = self.store.put_bytes(keys.status_key(run_id), json.dumps(doc, indent=1).encode())
        self.catalog.upsert(doc, metadata, summary, kpi_rows, info.etag)
        self._undo_if_deleted(run_id)
        with self._changed:
            self._changed.notify_all()
        return doc

    def _undo_if_deleted(self, run_id: str) -> None:
        if self.deleted(run_id):  # deleted while we wrote: the deletion wins
            self.store.delete(keys.status_key(run_id))
            self.catalog.delete(run_id)

    def write_queued(self, run_id: str, metadata):
        """Record a freshly submitted run; returns its RunRecord."""
        created = _now()
        doc = {"run_id": run_id, "scenario_id": metadata.scenario_id, "status": "queued", "reasons": [],
               "attempts": 0, "energy_version": None, "query_version": None, "tables": [],
               "created_at": created, "updated_at": created}
        self._write(doc, metadata.model_dump(mode="json"))
        return self.catalog.get(run_id)

    def current(self, run_id: str) -> dict | None:
        """The run's status document from the store, or None (none, or junk: logged with its key)."""
        try:
            return parse_status(run_id, self.store.get_bytes(keys.status_key(run_id)))
        except NotFound:
            return None
        except JunkObject as exc:
            log.warning("ignoring status object %s", exc)
            return None

    def claim(self, doc: dict | None, run_id: str, scenario_id: str, metadata: dict) -> dict:
        """Mark a run processing (one more attempt); creates the status for uploads made
        straight into the bucket."""
        if doc is None:
            created = _now()
            doc = {"run_id": run_id, "scenario_id": scenario_id, "reasons": [], "attempts": 0,
                   "energy_version": None, "query_version": None, "tables": [], "created_at": created}
        doc = dict(doc, status="processing", attempts=int(doc.get("attempts", 0)) + 1)
        return self._write(doc, metadata)

    def reject(self, doc: dict, metadata: dict, problems: list[Problem]) -> dict:
        """Bad input: status rejected with the problems; old results are no longer current."""
        doc = dict(doc, status="rejected", reasons=[p.to_dict() for p in problems],
                   energy_version=None, query_version=None, tables=[])
        return self._write(doc, metadata, kpi_rows=[])

    def fail(self, doc: dict, metadata: dict, reason: str) -> dict:
        """An error on our side: status failed with the reason (the message will be retried)."""
        doc = dict(doc, status="failed", reasons=[Problem(reason).to_dict()])
        return self._write(doc, metadata)

    def done(self, doc: dict, metadata: dict, *, summary: dict, kpi_rows: list[dict], energy_version: str,
             query_version: str, tables: list[str], reproduction: dict | None = None,
             stages_s: dict[str, float] | None = None) -> dict:
        """Record a run as done; ``stages_s`` ([s] per stage of its processing) is kept in the
        status object only (``stages_s``), not in the catalog."""
        doc = dict(doc, status="done", reasons=[], energy_version=energy_version, query_version=query_version,
                   tables=sorted(tables), reproduction=reproduction)
        if stages_s is not None:
            doc["stages_s"] = {k: round(v, 3) for k, v in stages_s.items()}
        return self._write(doc, metadata, summary=summary, kpi_rows=kpi_rows)

    def set_reproduction(self, run_id: str, result: dict) -> None:
        """Store a re-simulation outcome with a run (its status document, then the catalog)."""
        doc = self.current(run_id)
        if doc is None:
            return
        doc = dict(doc, reproduction=result, updated_at=_now())
        info = self.store.put_bytes(keys.status_key(run_id), json.dumps(doc, indent=1).encode())
        self._load(run_id, info.etag)
        self._undo_if_deleted(run_id)
        with self._changed:
            self._changed.notify_all()

    def set_baseline(self, record):
        """Make a done run its scenario's baseline; returns the updated record."""
        if record.status != "done":
            raise Conflict(f"run {record.run_id} is {record.status}; only a done run can be the baseline")
        self.mark_baseline(record.metadata.scenario_id, record.run_id)
        return self.catalog.get(record.run_id)

    def mark_baseline(self, scenario_id: str, run_id: str) -> None:
        self.store.put_bytes(keys.baseline_key(scenario_id), json.dumps({"run_id": run_id}).encode())
        self.catalog.set_baseline(scenario_id, run_id)
        with self._changed:
            self._changed.notify_all()

    def forget(self, run_id: str, scenario_id: str) -> None:
        """Drop a deleted run from the catalog (and its scenario's baseline pointer if it was it)."""
        if self.catalog.baseline_of(scenario_id) == run_id:
            self.store.delete(keys.baseline_key(scenario_id))
        self.catalog.delete(run_id)
        with self._changed:
            self._changed.notify_all()

    def deleted(self, run_id: str) -> bool:
        """Whether the run was deleted (its tombstone is there)."""
        return self.store.exists(tombstone_key(run_id))

    def delete(self, layout: keys.RunKeys, *, in_flight: bool) -> None:
        """Delete a run: tombstone first, then raw objects, results, status and catalog rows.

        ``in_flight``: a handler may be working on the run (it is not done or rejected); its
        tombstone then stays, so that handler's writes are undone whenever they land.
        """
        self.store.put_bytes(tombstone_key(layout.run_id), json.dumps({"run_id": layout.run_id,
                                                                       "deleted_at": _now()}).encode())
        self.purge(layout)
        if not in_flight:
            self.store.delete(tombstone_key(layout.run_id))

    def purge(self, layout: keys.RunKeys) -> None:
        """Remove everything stored for a run (raw objects, every version of its results, its
        status) and its catalog rows."""
        self.store.delete_prefix(layout.raw_prefix)
        for table_prefix in self.store.list_prefixes(keys.RESULTS):
            table = table_prefix[len(keys.RESULTS):].rstrip("/")
            if keys.is_key_segment(table):
                self.store.delete_prefix(layout.result_prefix(table))
        self.store.delete(keys.status_key(layout.run_id))
        self.forget(layout.run_id, layout.scenario_id)

    def wait_for_change(self, timeout_s: float) -> None:
        """Wait until this process changes some run's state, at most ``timeout_s`` [s]."""
        with self._changed:
            self._changed.wait(timeout_s)

    # --- reads from the store (remote stores only: a local store's writers share the catalog) --

    def result_tables(self, record) -> list[str]:
        return self.catalog.tables_of(record.run_id)

    def _load(self, run_id: str, etag: str | None, catalog=None) -> bool:
        """Copy one run's state from the store into ``catalog`` (this one by default).

        Returns:
            Whether it was loaded: False for a run without status or metadata (being deleted).

        Raises:
            JunkObject: its status object or metadata is junk.
        """
        catalog = catalog or self.catalog
        try:
            doc = parse_status(run_id, self.store.get_bytes(keys.status_key(run_id)))
        except NotFound:
            return False
        layout = keys.RunKeys(doc["scenario_id"], run_id)
        try:
            metadata = _json_object(layout.metadata, self.store.get_bytes(layout.metadata))
        except NotFound:
            return False  # a run being deleted
        metadata = with_submission_time(self.store, layout.metadata, metadata)
        summary, rows = None, []
        if doc["status"] == "done":
            ev, qv = doc.get("energy_version"), doc.get("query_version")
            try:
                summary_key = layout.result(keys.SUMMARY, ev, qv, ext="json")
                summary = _json_object(summary_key, self.store.get_bytes(summary_key))
                rows = self.store.read_parquet(layout.result(keys.RUN_KPIS, ev, qv)).to_pylist()
            except (NotFound, ValueError) as exc:  # missing, or junk (not JSON, not Parquet, bad versions)
                problem = "results missing from the store" if isinstance(exc, NotFound) else f"results unreadable: {exc}"
                doc = dict(doc, status="failed", reasons=[Problem(problem).to_dict()])
                summary, rows = None, []
        catalog.upsert(doc, metadata, summary, rows, etag)
        return True

    def _skip(self, exc: JunkObject) -> None:
        self.skipped[exc.key] = exc.why
        if self._reported.get(exc.key) != exc.why:
            self._reported[exc.key] = exc.why
            log.warning("skipping %s: %s", exc.key, exc.why)

    def sync_run(self, run_id: str) -> None:
        """Refresh one run from the store (remote stores)."""
        if not self.store.remote or not keys.is_key_segment(run_id):
            return
        head = self.store.head(keys.status_key(run_id))
        if head is not None and self.catalog.etags().get(run_id) != head.etag:
            try:
                self._load(run_id, head.etag)
            except JunkObject as exc:
                self._skip(exc)

    def sync_all(self) -> None:
        """Refresh runs whose status object changed, and baselines (remote stores)."""
        if self.store.remote:
            self.rebuild(incremental=True)

    def rebuild(self, *, incremental: bool = False) -> int:
        """Recreate the catalog from the store's status, metadata and result objects.

        A full rebuild fills a new SQLite file next to the catalog and swaps its contents in
        with one transaction once it is complete (:meth:`wavebench.pipeline.catalog.Catalog.replace_with`):
        until then readers see the old catalog, and on any failure it stays as it was. An
        incremental one (``sync_all``) reloads the runs whose status object changed in place.
        Junk objects are skipped and listed in :attr:`skipped`.

        Returns:
            Number of runs (re)loaded.
        """
        self.skipped = {}
        if incremental:
            return self._fill(self.catalog, incremental=True)
        fd, name = tempfile.mkstemp(dir=self.catalog.path.parent, prefix=self.catalog.path.name + ".rebuild-")
        os.close(fd)
        fresh = self.catalog.empty_copy(Path(name))
        try:
            loaded = self._fill(fresh, incremental=False)
            self.catalog.replace_with(fresh)
        finally:
            fresh.close()
            for suffix in ("", "-wal", "-shm", "-journal"):
                Path(name + suffix).unlink(missing_ok=True)
        with self._changed:
            self._changed.notify_all()
        return loaded

    def _fill(self, catalog, *, incremental: bool) -> int:
        known = catalog.etags()
        seen, loaded = set(), 0
        for obj in self.store.list(keys.STATUS):
            run_id = keys.parse_status_key(obj.key)
            if run_id is None or not keys.is_key_segment(run_id):
                continue
            seen.add(run_id)
            etag = obj.etag or (self.store.head(obj.key) or obj).etag
            if run_id not in known or known[run_id] != etag or not incremental:
                try:
                    loaded += self._load(run_id, etag, catalog)
                except JunkObject as exc:
                    self._skip(exc)
        for run_id in set(known) - seen:
            catalog.delete(run_id)
        for obj in self.store.list(keys.BASELINES):
            scenario_id = keys.parse_baseline_key(obj.key)
            if scenario_id:
                try:
                    run_id = _json_object(obj.key, self.store.get_bytes(obj.key)).get("run_id")
                    if not isinstance(run_id, str):
                        raise JunkObject(obj.key, "run_id missing or not a string")
                except JunkObject as exc:
                    self._skip(exc)
                    continue
                catalog.set_baseline(scenario_id, run_id)
        return loaded
