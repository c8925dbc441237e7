"""Run state: the status object each run has in the store, mirrored into the catalog.

The status object (``status/run=<id>.json``) is the truth, so that workers on other machines
(a Lambda, a worker against S3) and the web app agree; the catalog is refreshed from it. A status
document::

    {"run_id", "scenario_id", "status", "reasons", "attempts", "energy_version", "query_version",
     "tables", "created_at", "updated_at"}
"""

from __future__ import annotations

import json
import threading
from datetime import UTC, datetime

from wavebench.core.errors import Conflict, NotFound, Problem
from wavebench.pipeline import keys


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class RunStates:
    """Reads and writes run state in the store and keeps the catalog in step.

    Args:
        store: the object store.
        catalog: the catalog (cache).
    """

    def __init__(self, store, catalog) -> None:
        self.store = store
        self.catalog = catalog
        self._changed = threading.Condition()

    # --- writes -----------------------------------------------------------------------------

    def _write(self, doc: dict, metadata: dict, *, summary: dict | None = None,
               kpi_rows: list[dict] | None = None) -> dict:
        doc["updated_at"] = _now()
        info = self.store.put_bytes(keys.status_key(doc["run_id"]), json.dumps(doc, indent=1).encode())
        self.catalog.upsert(doc, metadata, summary, kpi_rows, info.etag)
        with self._changed:
            self._changed.notify_all()
        return doc

    def write_queued(self, run_id: str, metadata):
        """Record a freshly submitted run; returns its RunRecord."""
        created = _now()
        doc = {"run_id": run_id, "scenario_id": metadata.scenario_id, "status": "queued", "reasons": [],
               "attempts": 0, "energy_version": None, "query_version": None, "tables": [],
               "created_at": created, "updated_at": created}
        self._write(doc, metadata.model_dump(mode="json"))
        return self.catalog.get(run_id)

    def current(self, run_id: str) -> dict | None:
        """The run's status document from the store, or None."""
        try:
            return json.loads(self.store.get_bytes(keys.status_key(run_id)))
        except NotFound:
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
             query_version: str, tables: list[str], reproduction: dict | None = None) -> dict:
        doc = dict(doc, status="done", reasons=[], energy_version=energy_version, query_version=query_version,
                   tables=sorted(tables), reproduction=reproduction)
        return self._write(doc, metadata, summary=summary, kpi_rows=kpi_rows)

    def set_reproduction(self, run_id: str, result: dict) -> None:
        """Store a re-simulation outcome with a run (its status document, then the catalog)."""
        doc = self.current(run_id)
        if doc is None:
            return
        doc = dict(doc, reproduction=result, updated_at=_now())
        info = self.store.put_bytes(keys.status_key(run_id), json.dumps(doc, indent=1).encode())
        self._load(run_id, info.etag)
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

    def wait_for_change(self, timeout_s: float) -> None:
        """Wait until this process changes some run's state, at most ``timeout_s`` [s]."""
        with self._changed:
            self._changed.wait(timeout_s)

    # --- reads from the store (remote stores only: a local store's writers share the catalog) --

    def result_tables(self, record) -> list[str]:
        return self.catalog.tables_of(record.run_id)

    def _load(self, run_id: str, etag: str | None) -> None:
        doc = self.current(run_id)
        if doc is None:
            return
        layout = keys.RunKeys(doc["scenario_id"], run_id)
        try:
            metadata = json.loads(self.store.get_bytes(layout.metadata))
        except NotFound:
            return  # a run being deleted
        summary, rows = None, []
        if doc["status"] == "done":
            ev, qv = doc["energy_version"], doc["query_version"]
            try:
                summary = json.loads(self.store.get_bytes(layout.result(keys.SUMMARY, ev, qv, ext="json")))
                rows = self.store.read_parquet(layout.result(keys.RUN_KPIS, ev, qv)).to_pylist()
            except NotFound:
                doc = dict(doc, status="failed", reasons=[Problem("results missing from the store").to_dict()])
        self.catalog.upsert(doc, metadata, summary, rows, etag)

    def sync_run(self, run_id: str) -> None:
        """Refresh one run from the store (remote stores)."""
        if not self.store.remote or not keys.is_key_segment(run_id):
            return
        head = self.store.head(keys.status_key(run_id))
        if head is not None and self.catalog.etags().get(run_id) != head.etag:
            self._load(run_id, head.etag)

    def sync_all(self) -> None:
        """Refresh runs whose status object changed, and baselines (remote stores)."""
        if self.store.remote:
            self.rebuild(incremental=True)

    def rebuild(self, *, incremental: bool = False) -> int:
        """Recreate the catalog from the store's status, metadata and result objects.

        Returns:
            Number of runs (re)loaded.
        """
        if not incremental:
            self.catalog.clear()
        known = self.catalog.etags()
        seen, loaded = set(), 0
        for obj in self.store.list(keys.STATUS):
            run_id = keys.parse_status_key(obj.key)
            if run_id is None:
                continue
            seen.add(run_id)
            etag = obj.etag or (self.store.head(obj.key) or obj).etag
            if run_id not in known or known[run_id] != etag or not incremental:
                self._load(run_id, etag)
                loaded += 1
        for run_id in set(known) - seen:
            self.catalog.delete(run_id)
        for obj in self.store.list(keys.BASELINES):
            scenario_id = keys.parse_baseline_key(obj.key)
            if scenario_id:
                self.catalog.set_baseline(scenario_id, json.loads(self.store.get_bytes(obj.key))["run_id"])
        return loaded
