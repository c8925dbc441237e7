"""The catalog: runs, their status, reasons, summaries, versions and KPI rows, for fast reads.

A SQLite file in the data directory, shared by the web app and workers on one machine. It is a
cache: the store's status, metadata and result objects are the truth, and
:func:`wavebench.pipeline.runstate.RunStates.rebuild` recreates it (into :meth:`Catalog.empty_copy`,
swapped in by :meth:`Catalog.replace_with`).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from wavebench.pipeline.kpi_columns import stored_row
from wavebench.pipeline.queue import connect_sqlite
from wavebench.pipeline.records import RunMetadata, RunRecord
from wavebench.sql import statements


class Catalog:
    """Run rows in SQLite.

    Args:
        path: the SQLite file.
        energy_version: current energy-model version (results made with another are stale).
        query_version: current KPI query version.
    """

    def __init__(self, path: Path, *, energy_version: str, query_version: str) -> None:
        self.path = Path(path)
        self.energy_version = energy_version
        self.query_version = query_version
        self._sql = statements("store/catalog.sql")
        self._con = connect_sqlite(self.path)
        self._con.executescript(self._sql["schema"])
        if "reproduction" not in {r["name"] for r in self._con.execute(self._sql["columns"])}:
            self._con.execute("ALTER TABLE runs ADD COLUMN reproduction TEXT")  # a catalog from an older version
        self._lock = threading.Lock()

    def _exec(self, name: str, params: dict | None = None):
        with self._lock:
            return self._con.execute(self._sql[name], params or {}).fetchall()

    def upsert(self, doc: dict, metadata: dict, summary: dict | None, kpi_rows: list[dict] | None,
               etag: str | None) -> None:
        """Record a run's state (a status document, see :mod:`wavebench.pipeline.runstate`).

        ``kpi_rows`` replaces the run's KPI rows when given (None leaves them as they are).
        """
        params = {
            "run_id": doc["run_id"], "scenario_id": doc["scenario_id"], "status": doc["status"],
            "metadata": json.dumps(metadata), "reasons": json.dumps(doc.get("reasons", [])),
            "summary": None if summary is None else json.dumps(summary),
            "energy_version": doc.get("energy_version"), "query_version": doc.get("query_version"),
            "tables": json.dumps(doc.get("tables", [])), "attempts": doc.get("attempts", 0),
            "created_at": doc["created_at"], "updated_at": doc["updated_at"], "status_etag": etag,
            "reproduction": json.dumps(doc["reproduction"]) if doc.get("reproduction") else None,
        }
        with self._lock:
            self._con.execute("BEGIN IMMEDIATE")
            try:
                self._con.execute(self._sql["upsert_run"], params)
                if kpi_rows is not None:
                    self._con.execute(self._sql["delete_kpis"], {"run_id": doc["run_id"]})
                    for row in kpi_rows:
                        self._con.execute(self._sql["insert_kpi"], {
                            "run_id": doc["run_id"], "distribution_id": row["distribution_id"],
                            "row": json.dumps(stored_row(row))})
                self._con.execute("COMMIT")
            except BaseException:
                self._con.execute("ROLLBACK")
                raise

    def _record(self, row) -> Any:
        ev, qv = row["energy_version"], row["query_version"]
        raw = json.loads(row["metadata"])
        try:
            metadata = RunMetadata.model_validate(raw)
        except ValidationError:  # a run rejected for its metadata
            metadata = RunMetadata.lenient(raw, row["scenario_id"])
        return RunRecord(
            run_id=row["run_id"], metadata=metadata, status=row["status"],
            reasons=json.loads(row["reasons"]), summary=json.loads(row["summary"]) if row["summary"] else None,
            energy_version=ev, query_version=qv,
            stale=ev is not None and (ev != self.energy_version or qv != self.query_version),
            created_at=row["created_at"], updated_at=row["updated_at"], attempts=row["attempts"],
            is_baseline=bool(row["is_baseline"]),
            reproduction=json.loads(row["reproduction"]) if row["reproduction"] else None,
        )

    def get(self, run_id: str):
        """The :class:`wavebench.pipeline.service.RunRecord` of a run, or None."""
        rows = self._exec("get_run", {"run_id": run_id})
        return self._record(rows[0]) if rows else None

    def tables_of(self, run_id: str) -> list[str]:
        rows = self._exec("get_run", {"run_id": run_id})
        return json.loads(rows[0]["tables"]) if rows else []

    def list(self, *, scenario_id: str | None = None, status: str | None = None, limit: int | None = None) -> list:
        """Runs, newest first."""
        rows = self._exec("list_runs", {"scenario_id": scenario_id, "status": status,
                                        "limit": -1 if limit is None else int(limit)})
        return [self._record(r) for r in rows]

    def kpi_rows(self, scenario_id: str, distribution_id: str) -> list[dict]:
        """KPI rows of done runs of a scenario for one distribution (the registry's columns), each
        with ``is_baseline`` (the scenario's current baseline), ``stale`` and the run's ``params``."""
        out = []
        for r in self._exec("kpi_rows", {"scenario_id": scenario_id, "distribution_id": distribution_id}):
            row = json.loads(r["row"])
            row["is_baseline"] = bool(r["is_baseline"])
            row["params"] = json.loads(r["metadata"]).get("params") or {}
            row["reproduction"] = json.loads(r["reproduction"]) if r["reproduction"] else None
            row["stale"] = r["energy_version"] != self.energy_version or r["query_version"] != self.query_version
            out.append(row)
        return out

    def kpi_values(self, scenario_id: str, column: str) -> list[dict]:
        """One KPI column of every done run of a scenario under every distribution, in one query:
        ``{distribution_id, run_id, entry_id, value, stale}`` per (run, distribution)."""
        return [{"distribution_id": r["distribution_id"], "run_id": r["run_id"], "entry_id": r["entry_id"],
                 "value": r["value"],
                 "stale": r["energy_version"] != self.energy_version or r["query_version"] != self.query_version}
                for r in self._exec("kpi_values", {"scenario_id": scenario_id, "column": column})]

    def seed_runs(self, scenario_id: str, entry_id: str, seed: int) -> list[str]:
        """Ids of the live runs (queued, processing, done) of an entry with this seed, oldest first."""
        return [r["run_id"] for r in self._exec("seed_runs", {"scenario_id": scenario_id, "entry_id": entry_id,
                                                               "seed": int(seed)})]

    def entry_runs(self, entry_id: str) -> list:
        """Every run of an entry (any status), oldest first, as records."""
        return [self._record(r) for r in self._exec("entry_runs", {"entry_id": entry_id})]

    def counts_by_scenario(self) -> dict[str, dict[str, int]]:
        return {r["scenario_id"]: {"n_runs": r["n_runs"], "n_done": r["n_done"] or 0}
                for r in self._exec("counts_by_scenario")}

    def etags(self) -> dict[str, str | None]:
        """ETag of the status object each run's row was read from."""
        return {r["run_id"]: r["status_etag"] for r in self._exec("etags")}

    def revision(self) -> tuple[int, int]:
        """A cheap token that changes whenever the catalog changes (a few microseconds).

        Commits of other connections, such as a worker process, change SQLite's data version;
        this connection's own writes change its running count of changed rows.
        """
        with self._lock:
            return self._con.execute(self._sql["data_version"]).fetchone()[0], self._con.total_changes

    def baseline_of(self, scenario_id: str) -> str | None:
        rows = self._exec("get_baseline", {"scenario_id": scenario_id})
        return rows[0]["run_id"] if rows else None

    def set_baseline(self, scenario_id: str, run_id: str | None) -> None:
        if run_id is None:
            self._exec("clear_baseline", {"scenario_id": scenario_id})
        else:
            self._exec("set_baseline", {"scenario_id": scenario_id, "run_id": run_id})

    def delete(self, run_id: str) -> None:
        with self._lock:
            for name in ("delete_kpis", "delete_run_baseline", "delete_run"):
                self._con.execute(self._sql[name], {"run_id": run_id})

    def clear(self) -> None:
        """Forget everything."""
        with self._lock:
            self._con.executescript(self._sql["clear"])

    def empty_copy(self, path: Path) -> Catalog:
        """A new, empty catalog at ``path`` with this one's versions (to rebuild into)."""
        return Catalog(path, energy_version=self.energy_version, query_version=self.query_version)

    def replace_with(self, other: Catalog) -> None:
        """Make this catalog's rows exactly ``other``'s, in one transaction.

        Readers (this process's and other processes' connections) see the old rows or the new,
        never a mix; on any error the old rows stay. The file is not replaced (other processes
        keep their connections to it, and its write-ahead log stays its own).
        """
        with other._lock:
            other._con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        with self._lock:
            self._con.execute("ATTACH DATABASE ? AS fresh", (str(other.path),))
            try:
                self._con.execute("BEGIN IMMEDIATE")
                try:
                    for statement in self._sql["swap_in"].split(";"):
                        if statement.strip():
                            self._con.execute(statement)
                    self._con.execute("COMMIT")
                except BaseException:
                    self._con.execute("ROLLBACK")
                    raise
            finally:
                self._con.execute("DETACH DATABASE fresh")

    def close(self) -> None:
        with self._lock:
            self._con.close()
