"""A full disk: a store write that runs out of space leaves no object, and a conversion that runs
out of space fails the run naming ENOSPC, writes no results and is retried.

The disks are small tmpfs mounts made by the test (the tests run as root); where mounting is not
allowed, a file wrapper raising ``ENOSPC`` after a budget of bytes stands in for them.
"""

from __future__ import annotations

import errno
import json
import logging
import subprocess
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from wavebench.pipeline import events, keys
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.store import LocalStore
from wavebench.pipeline.worker import Worker


@contextmanager
def small_disk(path: Path, size_bytes: int) -> Iterator[Path]:
    """A tmpfs of ``size_bytes`` mounted at ``path`` for the block."""
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(path)], check=True,
                   capture_output=True, timeout=30)
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=True, capture_output=True, timeout=30)


def test_a_store_write_that_runs_out_of_space_leaves_no_object(tmp_path) -> None:
    with small_disk(tmp_path / "disk", 256 * 1024) as disk:
        store = LocalStore(disk / "bucket", "wb")
        store.put_bytes("raw/scenario=ring-22-v1/run=small/metadata.json", b"{}")
        with pytest.raises(OSError) as caught:
            store.put_bytes("raw/scenario=ring-22-v1/run=big/trajectory.csv", b"x" * (1024 * 1024))
        assert caught.value.errno == errno.ENOSPC
        assert [o.key for o in store.list("")] == ["raw/scenario=ring-22-v1/run=small/metadata.json"]
        assert not store.exists("raw/scenario=ring-22-v1/run=big/trajectory.csv")
        files = sorted(p.name for p in (disk / "bucket").rglob("*") if p.is_file())
        assert files == ["metadata.json"]  # no temporary file left behind either
        # The space is given back: the same write fits once the disk has room again.
        store.delete("raw/scenario=ring-22-v1/run=small/metadata.json")
        store.put_bytes("raw/scenario=ring-22-v1/run=big/trajectory.csv", b"x" * (128 * 1024))
        assert store.get_bytes("raw/scenario=ring-22-v1/run=big/trajectory.csv") == b"x" * (128 * 1024)


def test_a_parquet_write_that_runs_out_of_space_leaves_no_object(tmp_path) -> None:
    import pyarrow as pa

    with small_disk(tmp_path / "disk", 128 * 1024) as disk:
        store = LocalStore(disk / "bucket", "wb")
        table = pa.table({"x": pa.array([str(uuid.uuid4()) for _ in range(20000)])})
        with pytest.raises(OSError) as caught:
            store.write_parquet("results/t/run=a/t.parquet", table)
        assert caught.value.errno == errno.ENOSPC
        assert list(store.list("")) == []
        assert [p for p in (disk / "bucket").rglob("*") if p.is_file()] == []


@pytest.fixture
def pipeline(local_settings):
    p = create_pipeline(local_settings.model_copy(update={"reproduce": False, "max_receives": 5}))
    yield p
    p.close()


def _run_keys(pipeline, run_id: str, prefix: str) -> list[str]:
    return [o.key for o in pipeline.store.list(prefix) if f"/run={run_id}/" in o.key]


def test_a_conversion_that_runs_out_of_space_fails_naming_enospc_and_is_retried(
        pipeline, ring_csv: Path, tmp_path, monkeypatch, caplog) -> None:
    caplog.set_level(logging.INFO, logger="wavebench.pipeline.worker")
    with ring_csv.open("rb") as f:
        run_id = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                filename=ring_csv.name)).run_id
    size = ring_csv.stat().st_size
    # Room for the downloaded trajectory, not for what is converted from it.
    with small_disk(tmp_path / "work", size + 64 * 1024) as work:
        monkeypatch.setattr(tempfile, "tempdir", str(work))
        worker = Worker(pipeline.queue, pipeline.deps, pipeline.settings)
        assert worker.poll_once(wait_s=0, max_messages=10) >= 1  # both raw objects' events
        run = pipeline.get_run(run_id)
        assert run.status == "failed", run
        reason = run.reasons[0]["message"]
        assert "No space left on device" in reason and "Errno 28" in reason, reason
        assert _run_keys(pipeline, run_id, keys.RESULTS) == []  # nothing half written
        assert [p for p in Path(work).iterdir()] == []  # the work directory was cleaned up
        assert f"run {run_id} retry in " in caplog.text
    monkeypatch.setattr(tempfile, "tempdir", None)
    # The message is offered again (its backoff is retry_delay_s = 0 here) and the run completes.
    pipeline.process_pending(120)
    run = pipeline.get_run(run_id)
    assert run.status == "done" and run.attempts == 2
    tables = [k.split("/")[1] for k in _run_keys(pipeline, run_id, keys.RESULTS)]
    assert len(tables) == len(set(tables)) > 10
    assert pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}


def test_results_that_run_out_of_space_half_way_are_removed_and_the_retry_completes(
        pipeline, ring_csv: Path, monkeypatch) -> None:
    # Why: a result write failing part-way (a full disk, a cut connection) left the tables written
    # before it under results/, never cleaned up once the run was dead-lettered.
    with ring_csv.open("rb") as f:
        run_id = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                filename=ring_csv.name)).run_id
    write_parquet, calls = pipeline.store.write_parquet, []

    def full_after_three(key, table):  # the disk fills up at the fourth table
        calls.append(key)
        if len(calls) == 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        return write_parquet(key, table)

    monkeypatch.setattr(pipeline.store, "write_parquet", full_after_three)
    worker = Worker(pipeline.queue, pipeline.deps, pipeline.settings)
    assert worker.poll_once(wait_s=0, max_messages=10) >= 1  # both raw objects' events
    run = pipeline.get_run(run_id)
    assert run.status == "failed" and "No space left on device" in run.reasons[0]["message"]
    assert len(calls) == 4 and _run_keys(pipeline, run_id, keys.RESULTS) == []
    monkeypatch.setattr(pipeline.store, "write_parquet", write_parquet)
    pipeline.process_pending(120)
    assert pipeline.get_run(run_id).status == "done"
    assert len(_run_keys(pipeline, run_id, keys.RESULTS)) > 10


def test_the_worker_logs_one_line_per_run(pipeline, make_ring_csv: Callable[..., Path], malformed_csv: Path,
                                          caplog) -> None:
    caplog.set_level(logging.INFO, logger="wavebench.pipeline.worker")
    good = make_ring_csv("good.csv", duration_s=330.0)
    ids = {}
    for name, path in (("good", good), ("bad", malformed_csv)):
        with path.open("rb") as f:
            ids[name] = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                       filename=path.name)).run_id
    pipeline.process_pending(120)
    lines = [r.getMessage() for r in caplog.records if r.name == "wavebench.pipeline.worker"]
    for name, outcome in (("good", "done"), ("bad", "rejected")):
        mine = [line for line in lines if line.startswith(f"run {ids[name]} ")]
        final = [line for line in mine if f" {outcome} in " in line]
        assert len(final) == 1, lines
        seconds = float(final[0].split(" in ")[1].split(" s ")[0])
        assert 0 < seconds < 120 and "(upload, receive 1" in final[0]
    # A done run's line ends with its stages, which add up to at most its time.
    done_line = next(line for line in lines if line.startswith(f"run {ids['good']} done in "))
    stages = dict(part.rsplit(" ", 2)[:2] for part in done_line.rstrip(")").split("; ")[1:])
    assert {"download", "validate+convert", "energy+kpis", "results"} <= set(stages), done_line
    total = float(done_line.split(" in ")[1].split(" s ")[0])
    assert 0 < sum(float(v) for v in stages.values()) <= total + 0.01
    status = json.loads(pipeline.store.get_bytes(keys.status_key(ids["good"])))
    assert set(status["stages_s"]) == set(stages)

    # The same event again (SQS delivers at least once): the run is not done a second time.
    caplog.clear()
    (trajectory,) = [o for o in pipeline.store.list(keys.RAW) if f"/run={ids['good']}/trajectory" in o.key]
    info = pipeline.store.head(trajectory.key)
    pipeline.queue.send(json.dumps(events.object_created(pipeline.store.bucket, trajectory.key, info.size, info.etag)))
    pipeline.process_pending(60)
    again = [r.getMessage() for r in caplog.records if r.getMessage().startswith(f"run {ids['good']} ")]
    assert len(again) == 1 and " current in " in again[0], again

    def outage(*_a, **_k):
        raise RuntimeError("energy service unavailable")

    caplog.clear()
    pipeline.deps.compute = outage
    with good.open("rb") as f:
        failing = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm", filename="again.csv",
                                                 seed=99)).run_id
    pipeline.process_pending(120)
    mine = [r.getMessage() for r in caplog.records if r.getMessage().startswith(f"run {failing} ")]
    # The metadata's event finds the trajectory not there yet ("waiting"); the trajectory's is
    # retried until its last receive.
    assert [line.split()[2] for line in mine] == ["waiting"] + ["retry"] * 4 + ["failed"], mine
    assert pipeline.queue.counts()["dead"] == 1


def test_a_store_on_a_full_disk_pauses_the_consumer_until_there_is_room(local_settings, ring_csv: Path, tmp_path,
                                                                         monkeypatch, caplog) -> None:
    caplog.set_level(logging.INFO, logger="wavebench.pipeline.worker")
    with small_disk(tmp_path / "disk", 8 * 1024 * 1024) as disk:
        # Two receives only: without the outage check the full disk would dead-letter the run.
        settings = local_settings.model_copy(update={"data_dir": disk / "data", "reproduce": False,
                                                     "max_receives": 2, "lease_s": 3, "max_backoff_s": 1.0})
        pipeline = create_pipeline(settings)
        try:
            with ring_csv.open("rb") as f:
                run_id = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                        filename=ring_csv.name)).run_id
            filler = disk / "filler"
            with filler.open("wb") as out, pytest.raises(OSError) as full:
                while True:
                    out.write(b"\0" * 65536)
                    out.flush()
            assert full.value.errno == errno.ENOSPC
            consumer = Worker(pipeline.queue, pipeline.deps, settings)
            consumer.start()
            try:
                # Receiving (the queue's SQLite file is on the same disk) or the store check fails.
                wait_until(lambda: caplog.text.count("3 in a row") >= 1, 60)
                assert "database or disk is full" in caplog.text or "No space left" in caplog.text
                assert pipeline.queue.counts()["dead"] == 0
                filler.unlink()  # room again
                wait_until(lambda: pipeline.get_run(run_id).status == "done", 60)
            finally:
                consumer.stop()
            run = pipeline.get_run(run_id)
            assert run.status == "done"
            tables = [k.split("/")[1] for k in _run_keys(pipeline, run_id, keys.RESULTS)]
            assert len(tables) == len(set(tables)) > 10
            wait_until(lambda: pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}, 30)
        finally:
            pipeline.close()


def wait_until(what, deadline_s: float) -> None:
    """Poll ``what()`` every 50 ms until it is true, at most ``deadline_s`` [s]."""
    deadline = time.monotonic() + deadline_s
    while not what():
        assert time.monotonic() < deadline, f"not within {deadline_s} s"
        time.sleep(0.05)
