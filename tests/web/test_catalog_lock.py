"""Reads never wait on a write lock of the catalog; a write that cannot get it is a 503 that stores nothing.

Another process (a worker, a ``reprocess``, an operator's ``sqlite3``) holding catalog.sqlite's
write lock used to stall the whole server: the upload's catalog write waited for it while holding
the connection every read shared, and the revision check of cached reads ran on the event loop
behind it (``/healthz`` took 8.8 s with the lock held 10 s).
"""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest
from conftest import SCENARIO, serving
from trajectories import road_wave, write

from wavebench.pipeline.catalog import Catalog
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.settings import WebSettings

#: [s] the catalog write timeout of the server under test: the upload waits this long.
WRITE_TIMEOUT_S = 3.0

READS = ("/healthz", f"/api/v1/leaderboard/{SCENARIO}", f"/leaderboard/{SCENARIO}", "/api/v1/runs",
         f"/api/v1/leaderboard/{SCENARIO}?distribution=all-compact-sedan")

_HOLDER = """
import sqlite3, sys
con = sqlite3.connect(sys.argv[1], isolation_level=None, timeout=10)
con.execute("BEGIN IMMEDIATE")
con.execute("UPDATE runs SET attempts = attempts")
print("locked", flush=True)
sys.stdin.readline()
con.execute("ROLLBACK")
"""


class LockHolder:
    """Another process holding the write lock of a SQLite file until :meth:`release`."""

    def __init__(self, path: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "locked"

    def release(self) -> None:
        self.proc.stdin.close()
        assert self.proc.wait(30) == 0


@pytest.fixture()
def lockable(tmp_path):
    """A server with one processed run and a short catalog write timeout."""
    settings = WebSettings(data_dir=tmp_path / "data", poll_interval_s=0.05, catalog_write_timeout_s=WRITE_TIMEOUT_S,
                           reproduce=False)
    pipeline = create_pipeline(settings)
    path = tmp_path / "base.parquet"
    write(road_wave(SCENARIO, amplitude=5.0, spacing=60.0), path)
    with path.open("rb") as fh:
        pipeline.submit(fh, RunMetadata(scenario_id=SCENARIO, filename=path.name, controller="idm", is_baseline=True))
    pipeline.process_pending(timeout_s=120)
    token = TokenStore.in_data_dir(settings.data_dir).create("lab")
    with serving(create_app(settings, pipeline=pipeline)) as url:
        yield url, token, path, pipeline, settings.data_dir / "catalog.sqlite"
    pipeline.close()


def _upload(url: str, token: str, path: Path, seed: int) -> httpx.Response:
    return httpx.post(f"{url}/api/v1/runs", headers={"Authorization": f"Bearer {token}"}, timeout=60,
                      files={"file": (path.name, path.read_bytes())},
                      data={"scenario_id": SCENARIO, "controller": "idm", "seed": str(seed)})


def test_reads_answer_while_another_process_holds_the_write_lock_and_the_upload_gets_a_503(lockable) -> None:
    url, token, path, pipeline, catalog = lockable
    with httpx.Client(base_url=url, timeout=2.0) as client:
        for read in READS:  # fill the render caches
            assert client.get(read).status_code == 200
        runs_before = {r["run_id"] for r in client.get("/api/v1/runs").json()}
        keys_before = {o.key for o in pipeline.store.list("")}

        holder = LockHolder(catalog)
        try:
            answer: list[httpx.Response] = []
            upload = threading.Thread(target=lambda: answer.append(_upload(url, token, path, 7)))
            upload.start()
            # While the upload waits for the lock, every read answers (a 2 s client timeout: a stall
            # behind the upload's write would time out).
            rounds = 0
            while upload.is_alive() and rounds < 200:
                for read in READS:
                    assert client.get(read).status_code == 200, read
                rounds += 1
            upload.join(60)
            assert rounds >= 2, "the upload did not wait for the lock"
        finally:
            holder.release()

        response = answer[0]
        assert response.status_code == 503, response.text
        assert response.headers["retry-after"] == str(int(WRITE_TIMEOUT_S))
        error = response.json()["error"]
        assert error["code"] == "unavailable" and "catalog" in error["message"] and "locked" in error["message"]
        # Nothing of the refused upload is stored or listed.
        assert {o.key for o in pipeline.store.list("")} == keys_before
        assert {r["run_id"] for r in client.get("/api/v1/runs").json()} == runs_before

        # Once the lock is gone the same upload is accepted and listed.
        again = _upload(url, token, path, 7)
        assert again.status_code == 202, again.text
        assert again.json()["run_id"] in {r["run_id"] for r in client.get("/api/v1/runs").json()}


def test_the_revision_is_the_last_one_read_while_the_database_cannot_be_read(tmp_path) -> None:
    catalog = Catalog(tmp_path / "catalog.sqlite", energy_version="e", query_version="q")
    good = catalog.revision()
    # A database another process holds exclusively (rollback journal, EXCLUSIVE transaction): its
    # reads fail with SQLITE_BUSY, as the catalog's would if anything took it that way.
    other = tmp_path / "held.sqlite"
    with sqlite3.connect(other) as con:
        con.execute("CREATE TABLE t (x)")
    holder = subprocess.Popen([sys.executable, "-c", "import sqlite3, sys\n"
                               "con = sqlite3.connect(sys.argv[1], isolation_level=None)\n"
                               "con.execute('BEGIN EXCLUSIVE'); con.execute('INSERT INTO t VALUES (1)')\n"
                               "print('locked', flush=True); sys.stdin.readline()", str(other)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        catalog._revision_con.close()
        catalog._revision_con = sqlite3.connect(other, timeout=0.05, check_same_thread=False)
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            catalog._revision_con.execute("SELECT count(*) FROM t").fetchall()
        assert catalog.revision() == good
    finally:
        holder.stdin.close()
        holder.wait(30)
        catalog.close()
