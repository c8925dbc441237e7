"""The handler on the embedded default: submit → ObjectCreated → queue → handler → results.

Real readers and KPI queries run on every upload; the store, queue and catalog are the real
SQLite/directory ones in a temporary data directory.
"""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
import threading
from pathlib import Path

import pytest

from wavebench.core.errors import InvalidInput, NotFound, PayloadTooLarge
from wavebench.energy.fuel_models import ENERGY_VERSION
from wavebench.pipeline import events, keys
from wavebench.pipeline.handlers import handler
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import load_settings


def meta(**kw) -> RunMetadata:
    base = {"scenario_id": "ring-22-v1", "controller": "idm", "filename": "ring run.csv", "engine": "numpy"}
    return RunMetadata(**(base | kw))


def submit(pipeline, path: Path, **kw):
    with open(path, "rb") as f:
        return pipeline.submit(f, meta(filename=path.name, **kw))


def result_objects(store, run_id: str) -> dict[str, str | None]:
    """Result keys of a run with their ETags."""
    out = {}
    for table_prefix in store.list_prefixes(keys.RESULTS):
        for obj in store.list(table_prefix):
            if f"/run={run_id}/" in obj.key:
                out[obj.key] = (store.head(obj.key) or obj).etag
    return out


@pytest.fixture
def pipeline(local_settings):
    p = create_pipeline(local_settings)
    yield p
    p.close()


def test_upload_is_processed_and_results_are_readable(pipeline, ring_csv, local_settings) -> None:
    record = submit(pipeline, ring_csv, is_baseline=True)
    assert record.status == "queued"
    # metadata.json's and the trajectory's events, then the low-priority re-simulation job
    assert pipeline.process_pending(60) == 3
    run = pipeline.get_run(record.run_id)
    assert run.status == "done" and run.reasons == [] and run.attempts == 1 and not run.stale
    mpg = run.summary["fuel_economy_mpg"]["fleet-mix-v1"]
    assert 5 < mpg < 80
    assert run.energy_version == ENERGY_VERSION and run.query_version.startswith("kpi-")
    assert run.is_baseline and pipeline.baseline("ring-22-v1").run_id == record.run_id
    time_space = pipeline.read_table(record.run_id, "time_space")
    assert time_space.num_rows > 0
    assert "time_space" in pipeline.table_names(record.run_id)
    # Every sample with its energy (the Athena table): fuel where measured, null in the warm-up.
    samples = pipeline.read_table(record.run_id, "trajectories")
    assert samples.num_rows == 22 * 1051  # 22 vehicles, 420 s at 0.4 s
    fuel = samples.column("fuel_rate_gps")
    assert 0 < fuel.null_count < samples.num_rows
    warmup = [f for t, f in zip(samples.column("time_step").to_pylist(), fuel.to_pylist(), strict=True) if t < 300]
    assert warmup and all(f is None for f in warmup)
    (row,) = pipeline.leaderboard("ring-22-v1")
    assert row["run_id"] == record.run_id and row["fuel_economy_mpg"] == pytest.approx(mpg)
    assert row["stale"] is False
    # The raw upload is kept byte for byte under the documented key.
    raw = keys.RunKeys("ring-22-v1", record.run_id).raw_prefix + "trajectory.csv"
    assert pipeline.store.get_bytes(raw) == ring_csv.read_bytes()
    with pytest.raises(NotFound):
        pipeline.read_table(record.run_id, "no_such_table")

    # Restart: a new pipeline over the same directory sees the same run, and a catalog rebuilt
    # from the store alone matches it.
    pipeline.close()
    again = create_pipeline(local_settings)
    try:
        assert again.get_run(record.run_id).summary == run.summary
    finally:
        again.close()
    for part in local_settings.data_dir.glob("catalog.sqlite*"):
        part.unlink()
    rebuilt = create_pipeline(local_settings)
    try:
        assert rebuilt.list_runs() == []
        assert rebuilt.deps.states.rebuild() == 1
        restored = rebuilt.get_run(record.run_id)
        assert restored.model_dump(exclude={"updated_at"}) == run.model_dump(exclude={"updated_at"})
        assert len(rebuilt.leaderboard("ring-22-v1")) == 1
    finally:
        rebuilt.close()


def test_redelivered_event_changes_nothing(pipeline, ring_csv) -> None:
    record = submit(pipeline, ring_csv)
    pipeline.process_pending(60)
    status_before = pipeline.store.get_bytes(keys.status_key(record.run_id))
    results_before = result_objects(pipeline.store, record.run_id)
    assert results_before
    key = keys.RunKeys("ring-22-v1", record.run_id).raw_prefix + "trajectory.csv"
    info = pipeline.store.head(key)
    body = json.dumps(events.object_created(pipeline.store.bucket, key, info.size, info.etag))
    pipeline.queue.send(body)
    pipeline.queue.send(body)
    assert pipeline.process_pending(60) == 2
    assert pipeline.store.get_bytes(keys.status_key(record.run_id)) == status_before
    assert result_objects(pipeline.store, record.run_id) == results_before
    assert pipeline.get_run(record.run_id).attempts == 1
    assert len(pipeline.leaderboard("ring-22-v1")) == 1
    assert pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}


def test_malformed_file_is_rejected_with_reasons_and_nothing_partial(pipeline, malformed_csv) -> None:
    record = submit(pipeline, malformed_csv)
    pipeline.process_pending(60)
    run = pipeline.get_run(record.run_id)
    assert run.status == "rejected" and run.summary is None
    assert any(r["file"] == "broken.csv" and r["row"] == 3 and r["column"] == "speed" for r in run.reasons), run.reasons
    assert result_objects(pipeline.store, record.run_id) == {}
    assert pipeline.leaderboard("ring-22-v1") == []
    with pytest.raises(NotFound):
        pipeline.read_table(record.run_id, "time_space")


def test_bad_metadata_uploaded_directly_is_rejected_naming_the_field(pipeline, ring_csv) -> None:
    layout = keys.RunKeys("ring-22-v1", "direct-1")
    pipeline.store.put_bytes(layout.metadata, json.dumps({"scenario_id": "ring-22-v1", "controller": "idm",
                                                          "penetration": 2.0}).encode())
    pipeline.store.put_file(layout.trajectory("x.csv"), ring_csv)
    pipeline.process_pending(60)
    run = pipeline.get_run("direct-1")
    assert run.status == "rejected"
    assert [(r["file"], r["column"]) for r in run.reasons] == [("metadata.json", "penetration")]


def test_sqs_wrapped_events_test_event_and_plus_encoded_keys(pipeline, ring_csv) -> None:
    with pytest.raises(ValueError):
        keys.RunKeys("ring-22-v1", "a b")  # run ids never need encoding; file names may
    layout = keys.RunKeys("ring-22-v1", "plus-run")
    pipeline.store.put_bytes(layout.metadata, meta(filename="my run.csv").model_dump_json().encode())
    key = layout.raw_prefix + "trajectory.csv"
    info = pipeline.store.put_file(key, ring_csv)
    # Drop what the local store queued: this test hands the handler AWS-shaped events itself.
    while msgs := pipeline.queue.receive(10):
        for m in msgs:
            pipeline.queue.delete(m.receipt)
    s3_event = events.object_created(pipeline.store.bucket, key, info.size, info.etag)
    assert "%2F" in s3_event["Records"][0]["s3"]["object"]["key"]
    sqs = events.sqs_event([("m-test", "r0", json.dumps({"Event": "s3:TestEvent", "Bucket": "b"}), 1),
                            ("m-run", "r1", json.dumps(s3_event), 1),
                            ("m-bad", "r2", "not json", 1)], queue_arn="arn:aws:sqs:us-east-1:0:q", region="us-east-1")
    response = handler(sqs, None, pipeline.deps)
    assert response == {"batchItemFailures": [{"itemIdentifier": "m-bad"}]}
    assert pipeline.get_run("plus-run").status == "done"
    # A direct S3 event (no SQS) for a run already done is a no-op.
    assert handler(s3_event, None, pipeline.deps) == {"processed": ["current"]}
    assert handler({"Event": "s3:TestEvent"}, None, pipeline.deps) == {"processed": []}


def test_failing_message_is_retried_then_dead_lettered_and_reprocess_recovers(pipeline, ring_csv) -> None:
    real_compute = pipeline.deps.compute

    def outage(*_a, **_k):
        raise RuntimeError("energy service unavailable")

    pipeline.deps.compute = outage
    record = submit(pipeline, ring_csv)
    pipeline.process_pending(30)
    run = pipeline.get_run(record.run_id)
    assert run.status == "failed" and "energy service unavailable" in run.reasons[0]["message"]
    assert run.attempts == 3  # max_receives in local_settings
    counts = pipeline.queue.counts()
    assert counts["dead"] == 1 and counts["visible"] == counts["in_flight"] == 0
    (dead,) = pipeline.queue.dead_letters()
    (ref,) = events.iter_objects(json.loads(dead["body"]))
    assert ref.key == keys.RunKeys("ring-22-v1", record.run_id).raw_prefix + "trajectory.csv"
    pipeline.deps.compute = real_compute
    assert pipeline.reprocess(all=True) == [record.run_id]
    assert pipeline.get_run(record.run_id).status == "done"


def release_energy_version(pipeline, version: str) -> None:
    """What a release with new energy coefficients looks like to the pipeline: a new version."""
    real_compute = pipeline.deps.compute

    def next_version(path, scenario, **kw):
        result = real_compute(path, scenario, **kw)
        return dataclasses.replace(result, energy_version=version, summary=result.summary | {"energy_version": version})

    pipeline.deps.compute = next_version
    pipeline.deps.energy_version = pipeline.catalog.energy_version = version


def test_reprocess_after_an_energy_model_change(pipeline, ring_csv) -> None:
    record = submit(pipeline, ring_csv)
    pipeline.process_pending(60)
    before = pipeline.get_run(record.run_id)
    release_energy_version(pipeline, "pfm-v2")
    assert pipeline.get_run(record.run_id).stale is True
    assert pipeline.leaderboard("ring-22-v1")[0]["stale"] is True
    assert pipeline.reprocess(all=True) == [record.run_id]
    after = pipeline.get_run(record.run_id)
    assert after.status == "done" and not after.stale and after.energy_version == "pfm-v2"
    assert after.summary["fuel_economy_mpg"] == before.summary["fuel_economy_mpg"]
    layout = keys.RunKeys("ring-22-v1", record.run_id)
    for version in (before.energy_version, "pfm-v2"):  # old results stay, new ones beside them
        assert pipeline.store.exists(layout.result("time_space", version, before.query_version))
    assert pipeline.reprocess(all=True) == []  # nothing stale any more
    assert pipeline.reprocess(run_id=record.run_id) == [record.run_id]
    with pytest.raises(InvalidInput):
        pipeline.reprocess()


def test_stale_runs_are_never_ranked_and_are_reprocessed_in_the_background(pipeline, make_ring_csv) -> None:
    old = submit(pipeline, make_ring_csv("old.csv", seed=1, duration_s=330.0))
    pipeline.process_pending(60)
    release_energy_version(pipeline, "pfm-v2")
    fresh = submit(pipeline, make_ring_csv("new.csv", seed=2, duration_s=330.0))
    pipeline.process_pending(60)
    board = pipeline.entries("ring-22-v1")
    ranked = [rid for e in board["entries"] for rid in e["run_ids"]]
    assert ranked == [fresh.run_id]
    assert [r["run_id"] for r in board["awaiting"]] == [old.run_id]
    # A starting consumer queues the stale run's re-processing; the queue's worker does it.
    assert pipeline.queue_stale() == [old.run_id]
    pipeline.process_pending(60)
    board = pipeline.entries("ring-22-v1")
    assert board["awaiting"] == []
    assert sorted(rid for e in board["entries"] for rid in e["run_ids"]) == sorted([old.run_id, fresh.run_id])
    assert pipeline.get_run(old.run_id).energy_version == "pfm-v2"


def test_twenty_uploads_at_once_are_all_processed(pipeline, make_ring_csv) -> None:
    files = [make_ring_csv(f"run{k}.csv", seed=k, duration_s=330.0) for k in range(20)]
    records: list = []
    lock = threading.Lock()

    def upload(path: Path) -> None:
        r = submit(pipeline, path)
        with lock:
            records.append(r)

    pipeline.start_consumer()
    threads = [threading.Thread(target=upload, args=(f,)) for f in files]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(records) == 20
    done = [pipeline.wait_until_processed(r.run_id, timeout_s=120) for r in records]
    pipeline.stop_consumer()
    assert [d.status for d in done] == ["done"] * 20
    assert len({d.run_id for d in done}) == 20
    assert len(pipeline.leaderboard("ring-22-v1")) == 20
    ring = next(s for s in pipeline.scenarios_overview() if s["id"] == "ring-22-v1")
    assert (ring["n_runs"], ring["n_done"], ring["baseline_run_id"]) == (20, 20, None)


def test_worker_killed_mid_run_is_redelivered_and_completes_once(local_settings, ring_csv, tmp_path,
                                                                  worker_tools) -> None:
    pipeline = create_pipeline(local_settings)
    try:
        record = submit(pipeline, ring_csv)
        env = worker_tools.env(local_settings)
        proc, writer = worker_tools.start_held(worker_tools.command("--data", str(local_settings.data_dir)), env,
                                         tmp_path / "hold")
        proc.kill()  # blocked inside the handler, after claiming the run
        proc.wait(30)
        writer.close()
        assert pipeline.get_run(record.run_id).status == "processing"
        assert result_objects(pipeline.store, record.run_id) == {}
        # The killed worker's messages reappear when their visibility timeout (2 s) ends; a
        # receive that long-polls longer than that is sure to get them.
        env["WAVEBENCH_WAIT_TIME_S"] = "4"
        out = subprocess.run(worker_tools.command("--data", str(local_settings.data_dir), "--once"), env=env,
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        run = pipeline.get_run(record.run_id)
        assert run.status == "done" and run.attempts == 2
        tables = [k.split("/")[1] for k in result_objects(pipeline.store, record.run_id)]
        # Once each: every listed table but the derived trajectories, and the summary.
        assert len(tables) == len(set(tables)) == len(run.summary and pipeline.table_names(record.run_id))
        assert "trajectories" not in tables and keys.SUMMARY in tables
        assert pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}
        assert len(pipeline.leaderboard("ring-22-v1")) == 1
    finally:
        pipeline.close()


def test_submit_refuses_oversized_and_empty_bodies_storing_nothing(pipeline, ring_csv) -> None:
    with pytest.raises(PayloadTooLarge):
        pipeline.submit(io.BytesIO(b"x" * 1000), meta(), max_bytes=999)
    with pytest.raises(InvalidInput, match="empty"):
        pipeline.submit(io.BytesIO(b""), meta())
    assert list(pipeline.store.list("")) == [] and pipeline.list_runs() == []
    assert pipeline.queue.counts()["visible"] == 0
    with pytest.raises(NotFound):
        pipeline.get_run("r-missing")


def test_submit_spools_a_stream_once_and_stores_that_very_file(pipeline, ring_csv, local_settings,
                                                               monkeypatch) -> None:
    stored = []
    put_file = pipeline.store.put_file

    def recording(key: str, path: Path):
        stored.append((key, Path(path)))
        return put_file(key, path)

    monkeypatch.setattr(pipeline.store, "put_file", recording)
    record = submit(pipeline, ring_csv)
    [(key, path)] = stored
    spool_dir = local_settings.data_dir / "spool"
    assert path.parent == spool_dir and record.run_id in key and "/trajectory." in key
    assert pipeline.store.get_bytes(key) == ring_csv.read_bytes()
    assert list(spool_dir.iterdir()) == []  # the spool is gone once stored

    with pipeline.spool(max_bytes=10) as spool:
        with pytest.raises(PayloadTooLarge, match="limit of 10 bytes"):
            spool.write(b"x" * 11)
        assert spool.size == 0  # a refused chunk is not written
        spool.write(b"x" * 10)
        with pytest.raises(PayloadTooLarge):
            spool.write(b"y")
        with pytest.raises(InvalidInput, match="empty"), pipeline.spool() as empty:
            pipeline.submit_spool(empty, meta())
    assert list(spool_dir.iterdir()) == [] and len(pipeline.list_runs()) == 1


def test_delete_and_baseline(pipeline, make_ring_csv) -> None:
    a = submit(pipeline, make_ring_csv("a.csv", seed=1, duration_s=330.0), is_baseline=True)
    b = submit(pipeline, make_ring_csv("b.csv", seed=2, duration_s=330.0), controller="follower_stopper")
    pipeline.process_pending(60)
    assert pipeline.baseline("ring-22-v1").run_id == a.run_id
    assert pipeline.set_baseline(b.run_id).is_baseline
    assert pipeline.baseline("ring-22-v1").run_id == b.run_id
    pipeline.delete_run(b.run_id)
    assert pipeline.baseline("ring-22-v1") is None
    with pytest.raises(NotFound):
        pipeline.get_run(b.run_id)
    assert [k for k in (o.key for o in pipeline.store.list("")) if b.run_id in k] == []
    assert [r.run_id for r in pipeline.list_runs(scenario_id="ring-22-v1", status="done")] == [a.run_id]


def test_settings_fail_fast_naming_the_setting(tmp_path) -> None:
    with pytest.raises(InvalidInput, match="queue_url"):
        load_settings(data_dir=tmp_path, store="s3")
    with pytest.raises(InvalidInput, match=r"max_receives \(WAVEBENCH_MAX_RECEIVES\)"):
        load_settings(data_dir=tmp_path, max_receives=0)
    with pytest.raises(InvalidInput, match="bucket"):
        load_settings(data_dir=tmp_path, bucket="Not_A_Bucket")


def test_reprocess_command(local_settings, ring_csv) -> None:
    from typer.testing import CliRunner

    from wavebench.cli import app

    pipeline = create_pipeline(local_settings)
    try:
        record = submit(pipeline, ring_csv)
        pipeline.process_pending(60)
    finally:
        pipeline.close()
    runner = CliRunner()
    data = str(local_settings.data_dir)
    out = runner.invoke(app, ["reprocess", "--all", "--data", data])
    assert out.exit_code == 0 and record.run_id not in out.stdout  # current: nothing to do
    out = runner.invoke(app, ["reprocess", "--run", record.run_id, "--rebuild-catalog", "--data", data])
    assert out.exit_code == 0, out.output
    assert "catalog rebuilt: 1 run(s)" in out.stderr and out.stdout == f"{record.run_id}\tdone\tdone\n"
    assert runner.invoke(app, ["reprocess", "--data", data]).exit_code == 2
    out = runner.invoke(app, ["reprocess", "--run", "r-none", "--data", data])
    assert out.exit_code == 1 and "no run" in out.output
