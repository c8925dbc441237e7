"""The catalog: runs, their status, reasons, summaries, versions and KPI rows, for fast reads.

A SQLite file in the data directory, shared by the web app and workers on one machine. It is a
cache: the store's status, metadata and result objects are the truth, and
:func:`wavebench.pipeline.runstate.RunStates.rebuild` recreates it (into :meth:`Catalog.empty_copy`,
swapped in by :meth:`Catalog.replace_with`).

Reads never wait on writes. SQLite's write-ahead log lets readers go on while a writer (this
process's, a worker's, a ``reprocess``) holds the write lock, so every read runs on a reader
connection of its own (a pool, one per read in flight), never on the writer's and never behind the
writer's lock: a write waiting up to ``write_timeout_s`` for another process to let go of the
database holds up only itself. A write that still finds the database locked raises
:class:`wavebench.core.errors.Unavailable` (a 503) and changes nothing. The revision (:meth:`Catalog.revision`), which every cached read checks on
the event loop, comes from one connection that waits at most :data:`REVISION_TIMEOUT_S`; when
even that cannot read (another process holds the database in exclusive locking mode), the last
revision read is the answer, so cached pages and JSON keep being served as they were.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from wavebench.core.errors import Unavailable
from wavebench.pipeline.kpi_columns import stored_row
from wavebench.pipeline.queue import connect_sqlite
from wavebench.pipeline.records import RunMetadata, RunRecord
from wavebench.sql import statements

log = logging.getLogger(__name__)

#: [s] how long a write waits for another process's write lock before it gives up (a 503).
WRITE_TIMEOUT_S = 10.0
#: [s] how long a read waits on a lock; only an exclusive lock of another process makes it wait.
READ_TIMEOUT_S = 2.0
#: [s] how long the revision check (on the event loop) waits before answering the last one read.
REVISION_TIMEOUT_S = 0.05


def _reader(path: Path, timeout_s: float) -> sqlite3.Connection:
    con = sqlite3.connect(path, timeout=timeout_s, isolation_level=None, check_same_thread=False)
    con.execute("PRAGMA query_only=1")
    con.row_factory = sqlite3.Row
    return con


def _busy(exc: sqlite3.OperationalError) -> bool:
    return "locked" in str(exc) or "busy" in str(exc)


class Catalog:
    """Run rows in SQLite.

    Args:
        path: the SQLite file.
        energy_version: current energy-model version (results made with another are stale).
        query_version: current KPI query version.
        write_timeout_s: [s] how long a write waits for another process's lock (then
            :class:`wavebench.core.errors.Unavailable`).
    """

    def __init__(self, path: Path, *, energy_version: str, query_version: str,
                 write_timeout_s: float = WRITE_TIMEOUT_S) -> None:
        self.path = Path(path)
        self.energy_version = energy_version
        self.query_version = query_version
        self.write_timeout_s = write_timeout_s
        self._sql = statements("store/catalog.sql")
        self._con = connect_sqlite(self.path)  # the writer
        self._con.execute(f"PRAGMA busy_timeout={int(write_timeout_s * 1000)}")
        self._con.executescript(self._sql["schema"])
        if "reproduction" not in {r["name"] for r in self._con.execute(self._sql["columns"])}:
            self._con.execute("ALTER TABLE runs ADD COLUMN reproduction TEXT")  # a catalog from an older version
        self._add_kpi_copies()
        self._lock = threading.Lock()  # the writer's
        self._idle: list[sqlite3.Connection] = []  # readers not in use (list pop/append are atomic)
        self._readers: list[sqlite3.Connection] = []  # every reader made, to close
        self._readers_lock = threading.Lock()
        self._revision_con = _reader(self.path, REVISION_TIMEOUT_S)
        self._revision_lock = threading.Lock()
        self._last_revision: int | None = None
        self._rankings: dict[str, int] = {}  # ranking revision per scenario, read at _last_revision

    def _add_kpi_copies(self) -> None:
        """Give a catalog from before ``run_kpis.fleet_mpg`` its two copied columns, filled, in one
        transaction (another process may be opening the same file: the check is made under the lock)."""
        if "fleet_mpg" in {r["name"] for r in self._con.execute(self._sql["kpi_columns"])}:
            return
        self._con.execute("BEGIN IMMEDIATE")
        try:
            if "fleet_mpg" not in {r["name"] for r in self._con.execute(self._sql["kpi_columns"])}:
                for statement in self._sql["add_kpi_copies"].split(";"):
                    if statement.strip():
                        self._con.execute(statement)
            self._con.execute("COMMIT")
        except BaseException:
            self._con.execute("ROLLBACK")
            raise

    def _take_reader(self) -> sqlite3.Connection:
        try:
            return self._idle.pop()
        except IndexError:  # as many readers as reads at once, made on demand
            con = _reader(self.path, READ_TIMEOUT_S)
            with self._readers_lock:
                self._readers.append(con)
            return con

    def _exec(self, name: str, params: dict | None = None):
        """Run a read statement on a reader of its own (never the writer's connection)."""
        con = self._take_reader()
        try:
            return con.execute(self._sql[name], params or {}).fetchall()
        except sqlite3.OperationalError as exc:
            if _busy(exc):
                raise Unavailable(f"the catalog ({self.path.name}) is locked by another process; retry shortly",
                                  retry_after_s=READ_TIMEOUT_S) from None
            raise
        finally:
            self._idle.append(con)

    def _write(self, names: tuple[str, ...], params: dict) -> None:
        """Run write statements in one transaction on the writer."""
        with self._lock:
            self._begin()
            try:
                for name in names:
                    self._con.execute(self._sql[name], params)
                self._con.execute("COMMIT")
            except BaseException:
                self._rollback()
                raise

    def _rollback(self) -> None:
        """Undo the open transaction, if SQLite has not already (it rolls back by itself on, e.g., a
        full disk, and a second ROLLBACK would hide that error behind "no transaction is active")."""
        if self._con.in_transaction:
            self._con.execute("ROLLBACK")

    def _begin(self) -> None:
        """``BEGIN IMMEDIATE`` on the writer (its lock held), or Unavailable after ``write_timeout_s``."""
        try:
            self._con.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            if _busy(exc):
                log.warning("catalog %s stayed locked for %.0f s; the write was refused", self.path,
                            self.write_timeout_s)
                raise Unavailable(f"the catalog ({self.path.name}) is locked by another process (waited "
                                  f"{self.write_timeout_s:g} s); nothing was changed, retry shortly",
                                  retry_after_s=self.write_timeout_s) from None
            raise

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
            self._begin()
            try:
                self._con.execute(self._sql["upsert_run"], params)
                if kpi_rows is not None:
                    self._con.execute(self._sql["delete_kpis"], {"run_id": doc["run_id"]})
                    for row in kpi_rows:
                        stored = stored_row(row)
                        self._con.execute(self._sql["insert_kpi"], {
                            "run_id": doc["run_id"], "distribution_id": row["distribution_id"],
                            "row": json.dumps(stored), "entry_id": stored.get("entry_id"),
                            "fleet_mpg": stored.get("fuel_economy_mpg")})
                self._con.execute("COMMIT")
            except BaseException:
                self._rollback()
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

    def fleet_mpg_values(self, scenario_id: str) -> list[tuple[str, str, float]]:
        """``(distribution_id, entry_id, fleet mpg)`` of every current, done run of a scenario under
        every distribution, in one query that parses no JSON (a run without an entry id is keyed by
        its run id; runs of other energy or query versions and runs without a finite mpg are left out)."""
        return [tuple(r) for r in self._exec("fleet_mpg_values", {
            "scenario_id": scenario_id, "energy_version": self.energy_version, "query_version": self.query_version})]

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

    def revision(self) -> int:
        """A cheap token that changes whenever the catalog changes (a few microseconds).

        SQLite's data version of a connection that never writes: it changes with every commit,
        this process's writer's and other processes' alike. When the database cannot be read
        within :data:`REVISION_TIMEOUT_S` (another process holds it exclusively), the last
        revision read, so that cached renders go on being served.
        """
        with self._revision_lock:
            try:
                self._last_revision = self._revision_con.execute(self._sql["data_version"]).fetchone()[0]
            except sqlite3.OperationalError as exc:
                if not _busy(exc) or self._last_revision is None:
                    raise Unavailable(f"the catalog ({self.path.name}) cannot be read: {exc}") from None
            return self._last_revision

    def ranking_revision(self, scenario_id: str) -> int:
        """A token that changes whenever what a scenario's leaderboard ranks changes (its done
        runs, their KPI rows and versions, its baseline), and not when a run is queued, processing
        or rejected (a few microseconds; the counter is read again only after a commit).

        While the database cannot be read, the last token read (see :meth:`revision`).
        """
        with self._revision_lock:
            try:
                version = self._revision_con.execute(self._sql["data_version"]).fetchone()[0]
                if version != self._last_revision:
                    self._rankings.clear()
                    self._last_revision = version
                if scenario_id not in self._rankings:
                    row = self._revision_con.execute(self._sql["ranking_revision"],
                                                     {"scenario_id": scenario_id}).fetchone()
                    self._rankings[scenario_id] = row[0] if row else 0
            except sqlite3.OperationalError as exc:
                if not _busy(exc) or scenario_id not in self._rankings:
                    raise Unavailable(f"the catalog ({self.path.name}) cannot be read: {exc}") from None
            return self._rankings[scenario_id]

    def baseline_of(self, scenario_id: str) -> str | None:
        rows = self._exec("get_baseline", {"scenario_id": scenario_id})
        return rows[0]["run_id"] if rows else None

    def set_baseline(self, scenario_id: str, run_id: str | None) -> None:
        if run_id is None:
            self._write(("clear_baseline",), {"scenario_id": scenario_id})
        else:
            self._write(("set_baseline",), {"scenario_id": scenario_id, "run_id": run_id})

    def delete(self, run_id: str) -> None:
        """Drop a run's rows (nothing to write, and so no lock to wait for, when it has none)."""
        if self._exec("get_run", {"run_id": run_id}) or self._exec("has_kpis", {"run_id": run_id}):
            self._write(("delete_kpis", "delete_run_baseline", "delete_run"), {"run_id": run_id})

    def clear(self) -> None:
        """Forget everything."""
        with self._lock:
            self._con.executescript(self._sql["clear"])

    def empty_copy(self, path: Path) -> Catalog:
        """A new, empty catalog at ``path`` with this one's versions (to rebuild into)."""
        return Catalog(path, energy_version=self.energy_version, query_version=self.query_version,
                       write_timeout_s=self.write_timeout_s)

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
                self._begin()
                try:
                    for statement in self._sql["swap_in"].split(";"):
                        if statement.strip():
                            self._con.execute(statement)
                    self._con.execute("COMMIT")
                except BaseException:
                    self._rollback()
                    raise
            finally:
                self._con.execute("DETACH DATABASE fresh")

    def close(self) -> None:
        with self._lock:
            self._con.close()
        with self._revision_lock:
            self._revision_con.close()
        with self._readers_lock:
            for con in self._readers:
                con.close()
            self._readers.clear()
            self._idle.clear()
