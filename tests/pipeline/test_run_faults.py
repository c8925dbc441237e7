"""Faults a hostile tester found: a run deleted while it is processed, junk objects in the store,
and a run whose raw trajectory is gone.

The handler is held mid-run with the ``hold_fifo`` hook (it blocks after claiming a run until the
FIFO's writer closes it), so "while it is processed" is a fixed point, not a race.
"""

from __future__ import annotations

import os
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import uvicorn
from typer.testing import CliRunner

from wavebench.cli import app as cli
from wavebench.core.errors import NotFound
from wavebench.pipeline import keys
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX
from wavebench.web.settings import WebSettings

SCENARIO = "ring-22-v1"


def submit(pipeline, path: Path, **kw):
    meta = RunMetadata(scenario_id=SCENARIO, controller="idm", filename=path.name, **kw)
    with open(path, "rb") as f:
        return pipeline.submit(f, meta)


def run_keys(pipeline, run_id: str) -> list[str]:
    return sorted(o.key for o in pipeline.store.list("") if run_id in o.key)


def assert_gone(pipeline, run_id: str) -> None:
    """No status, no results, no raw objects, no catalog row, not on the leaderboard."""
    assert pipeline.deps.states.current(run_id) is None
    assert [k for k in run_keys(pipeline, run_id) if k.startswith((keys.STATUS, keys.RESULTS, keys.RAW))] == []
    assert pipeline.catalog.get(run_id) is None
    with pytest.raises(NotFound):
        pipeline.get_run(run_id)
    assert run_id not in [r["run_id"] for r in pipeline.leaderboard(SCENARIO)]
    assert run_id not in [r.run_id for r in pipeline.list_runs()]


@contextmanager
def serving(app) -> Iterator[httpx.Client]:
    """``app`` on uvicorn on a loopback socket in a thread; yields a client of it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(16)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{sock.getsockname()[1]}", timeout=60.0) as client:
            yield client
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()
    assert not thread.is_alive(), "uvicorn did not stop"


@pytest.fixture
def settings(local_settings):
    return WebSettings(**(local_settings.model_dump() | {"reproduce": False, "run_consumer": False}))


@pytest.fixture
def pipeline(settings):
    p = create_pipeline(settings)
    yield p
    p.close()


@pytest.fixture
def api(settings, pipeline):
    """A test client on the web app over ``pipeline``, and the admin's headers."""
    token = TokenStore.in_data_dir(settings.data_dir).create("admin", admin=True)
    with serving(create_app(settings, pipeline=pipeline)) as client:
        yield client, {"Authorization": f"Bearer {token}"}


# --- 1. deletion wins over a run in flight -----------------------------------------------------


def test_a_run_deleted_while_the_handler_holds_it_stays_deleted(settings, ring_csv, tmp_path) -> None:
    fifo = tmp_path / "hold"
    os.mkfifo(fifo)
    held = settings.model_copy(update={"hold_fifo": fifo})
    pipeline = create_pipeline(held)
    token = TokenStore.in_data_dir(held.data_dir).create("admin", admin=True)
    try:
        record = submit(pipeline, ring_csv)
        handled: list[int] = []
        worker = threading.Thread(target=lambda: handled.append(pipeline.process_pending(120)), daemon=True)
        worker.start()
        opened = []
        opener = threading.Thread(target=lambda: opened.append(open(fifo, "w")), daemon=True)  # noqa: SIM115
        opener.start()
        opener.join(60)  # returns once the handler opened the FIFO: it holds the claimed run
        assert opened, "the handler never reached the hold"
        try:
            assert pipeline.get_run(record.run_id).status == "processing"
            with serving(create_app(held, pipeline=pipeline)) as client:
                answer = client.delete(f"{API_PREFIX}/runs/{record.run_id}",
                                       headers={"Authorization": f"Bearer {token}"})
                assert answer.status_code in (202, 204), answer.text
        finally:
            opened[0].close()  # the handler goes on
        worker.join(120)
        assert not worker.is_alive() and handled
        assert_gone(pipeline, record.run_id)
        assert pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}
    finally:
        pipeline.close()


@pytest.mark.parametrize("moment", ["after the KPIs are computed", "before the status turns done"])
def test_a_run_deleted_later_in_its_processing_stays_deleted(pipeline, ring_csv, moment) -> None:
    """The delete lands after the handler has read the trajectory: before it writes the results,
    or after it wrote them and before the status says done."""
    record = submit(pipeline, ring_csv)
    deps = pipeline.deps
    if moment == "after the KPIs are computed":
        compute = deps.compute

        def compute_then_delete(*args, **kwargs):
            result = compute(*args, **kwargs)
            pipeline.delete_run(record.run_id)
            return result

        deps.compute = compute_then_delete
    else:
        done = deps.states.done

        def delete_then_done(*args, **kwargs):
            assert [k for k in run_keys(pipeline, record.run_id) if k.startswith(keys.RESULTS)]
            pipeline.delete_run(record.run_id)
            return done(*args, **kwargs)

        deps.states.done = delete_then_done
    pipeline.process_pending(120)
    assert_gone(pipeline, record.run_id)
    assert pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}


def test_deleting_a_done_run_leaves_no_key_naming_it(pipeline, ring_csv) -> None:
    record = submit(pipeline, ring_csv)
    pipeline.process_pending(120)
    assert pipeline.get_run(record.run_id).status == "done"
    pipeline.delete_run(record.run_id)
    assert run_keys(pipeline, record.run_id) == []
    assert_gone(pipeline, record.run_id)


# --- 2. junk objects ---------------------------------------------------------------------------


@pytest.fixture
def three_runs(pipeline, make_ring_csv) -> list[str]:
    runs = [submit(pipeline, make_ring_csv(f"r{i}.csv", seed=i, duration_s=330.0), seed=i).run_id for i in range(3)]
    pipeline.process_pending(180)
    assert [pipeline.get_run(r).status for r in runs] == ["done"] * 3
    return runs


def _spoil(pipeline, runs: list[str]) -> tuple[str, str]:
    """Junk the first run's status object and the second run's metadata; their keys."""
    status = keys.status_key(runs[0])
    pipeline.store.put_bytes(status, b"{not json")
    metadata = keys.RunKeys(SCENARIO, runs[1]).metadata
    pipeline.store.put_bytes(metadata, b'{"scenario_id": "ring-22-v1", "notes": "\xff\xfe"}')
    return status, metadata


def test_reprocess_over_http_with_a_junk_status_object_is_not_a_500(api, pipeline, three_runs) -> None:
    client, admin = api
    status, _ = _spoil(pipeline, three_runs)
    answer = client.post(f"{API_PREFIX}/reprocess", json={"all": True, "dry_run": True}, headers=admin)
    assert answer.status_code == 200, answer.text
    selected = {r["run_id"]: r for r in answer.json()["runs"]}
    assert list(selected) == [three_runs[0]]  # the others are current
    assert selected[three_runs[0]]["why"] == "missing" and status in selected[three_runs[0]]["reason"]
    answer = client.post(f"{API_PREFIX}/runs/{three_runs[0]}/reprocess", headers=admin)
    assert answer.status_code == 202, answer.text
    pipeline.process_pending(120)
    assert pipeline.get_run(three_runs[0]).status == "done"  # a fresh status written from the raw objects


def test_rebuild_skips_and_reports_junk_objects_and_keeps_the_rest(pipeline, three_runs, settings) -> None:
    status, metadata = _spoil(pipeline, three_runs)
    pipeline.close()
    out = CliRunner().invoke(cli, ["reprocess", "--all", "--dry-run", "--rebuild-catalog",
                                   "--data", str(settings.data_dir)])
    assert out.exit_code == 0, out.output
    assert "catalog rebuilt: 1 run(s)" in out.stderr
    assert f"skipped {status}" in out.stderr and f"skipped {metadata}" in out.stderr
    again = create_pipeline(settings)
    try:
        assert [r.run_id for r in again.list_runs()] == [three_runs[2]]
    finally:
        again.close()


def test_a_rebuild_that_fails_keeps_the_old_catalog(pipeline, three_runs) -> None:
    before = pipeline.list_runs()
    board = pipeline.leaderboard(SCENARIO)
    store = pipeline.store
    get_bytes = store.get_bytes
    calls = []

    def flaky(key: str) -> bytes:  # the store goes away half-way through the rebuild
        calls.append(key)
        if len(calls) > 2:
            raise OSError("connection reset")
        return get_bytes(key)

    store.get_bytes = flaky
    with pytest.raises(OSError, match="connection reset"):
        pipeline.deps.states.rebuild()
    store.get_bytes = get_bytes
    assert pipeline.list_runs() == before
    assert pipeline.leaderboard(SCENARIO) == board
    assert [p.name for p in pipeline.settings.data_dir.iterdir() if "rebuild" in p.name] == []
    assert pipeline.deps.states.rebuild() == 3
    assert [r.run_id for r in pipeline.list_runs()] == [r.run_id for r in before]


# --- 3. a run whose raw trajectory is gone -----------------------------------------------------


def test_reprocessing_a_run_whose_trajectory_is_gone_fails_naming_the_object(pipeline, ring_csv) -> None:
    record = submit(pipeline, ring_csv)
    pipeline.process_pending(120)
    trajectory = next(k for k in run_keys(pipeline, record.run_id) if keys.is_trajectory_name(k.rsplit("/", 1)[-1]))
    pipeline.store.delete(trajectory)
    assert pipeline.reprocess(run_id=record.run_id) == []
    run = pipeline.get_run(record.run_id)
    assert run.status == "failed"
    assert trajectory in run.reasons[0]["message"] and "missing" in run.reasons[0]["message"]
    assert pipeline.deps.states.current(record.run_id)["status"] == "failed"
    assert record.run_id not in [r["run_id"] for r in pipeline.leaderboard(SCENARIO)]
