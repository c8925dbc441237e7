"""End to end over a real moto server (HTTP): bucket → S3 notification → SQS → worker → handler.

Uploads go straight into the bucket with boto3, as ``aws s3 cp`` would; moto delivers the
ObjectCreated notifications to the queue; the worker (in-process or ``wavebench worker`` in a
subprocess) hands them to the handler; results are read back from the bucket and the catalog.
"""

from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path

import pytest

from wavebench.pipeline import keys
from wavebench.pipeline.factories import s3_client
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.worker import Worker


def put_run(s3, bucket: str, run_id: str, path: Path, **meta) -> keys.RunKeys:
    """Upload a run the documented way: metadata.json first, then the trajectory."""
    layout = keys.RunKeys("ring-22-v1", run_id)
    metadata = RunMetadata(scenario_id="ring-22-v1", controller=meta.pop("controller", "idm"),
                           filename=path.name, **meta)
    s3.put_object(Bucket=bucket, Key=layout.metadata, Body=metadata.model_dump_json().encode())
    s3.upload_file(str(path), bucket, layout.trajectory(path.name))
    return layout


def bucket_keys(s3, bucket: str, prefix: str = "") -> dict[str, str]:
    out = {}
    for page in s3.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix):
        out |= {o["Key"]: o["ETag"] for o in page.get("Contents", [])}
    return out


def run_results(s3, bucket: str, run_id: str) -> dict[str, str]:
    return {k: e for k, e in bucket_keys(s3, bucket, keys.RESULTS).items() if f"/run={run_id}/" in k}


@pytest.fixture
def s3(s3_settings):
    client = s3_client(s3_settings)
    yield client
    client.close()


@pytest.fixture
def pipeline(s3_settings):
    p = create_pipeline(s3_settings)
    yield p
    p.close()


def drain(pipeline, timeout_s: float = 60.0) -> int:
    return Worker(pipeline.queue, pipeline.deps, pipeline.settings).drain(timeout_s)


def test_put_object_event_handler_results(pipeline, s3, s3_settings, ring_csv) -> None:
    put_run(s3, s3_settings.bucket, "moto-1", ring_csv, is_baseline=True)
    assert drain(pipeline) >= 3  # the s3:TestEvent and the two raw objects' events
    run = pipeline.get_run("moto-1")
    assert run.status == "done" and run.attempts == 1
    assert run.summary["vehicles_counted"] == 22
    results = run_results(s3, s3_settings.bucket, "moto-1")
    ev, qv = run.energy_version, run.query_version
    assert f"results/time_space/scenario=ring-22-v1/run=moto-1/energy={ev}/query={qv}/time_space.parquet" in results
    assert pipeline.read_table("moto-1", "hist_speed").num_rows > 0
    # A second process with an empty catalog sees the same, read from the bucket alone.
    other = create_pipeline(s3_settings.model_copy(update={"data_dir": s3_settings.data_dir.parent / "other"}))
    try:
        assert other.get_run("moto-1").summary == run.summary
        assert [r["run_id"] for r in other.leaderboard("ring-22-v1")] == ["moto-1"]
        assert other.baseline("ring-22-v1").run_id == "moto-1"
    finally:
        other.close()


def test_same_event_twice_changes_nothing(pipeline, s3, s3_settings, ring_csv) -> None:
    layout = put_run(s3, s3_settings.bucket, "moto-twice", ring_csv)
    drain(pipeline)
    before = bucket_keys(s3, s3_settings.bucket)
    head = s3.head_object(Bucket=s3_settings.bucket, Key=layout.trajectory(ring_csv.name))
    from wavebench.pipeline.events import object_created

    body = json.dumps(object_created(s3_settings.bucket, layout.trajectory(ring_csv.name),
                                     head["ContentLength"], head["ETag"]))
    for _ in range(2):
        pipeline.queue.send(body)
    assert drain(pipeline) == 2
    assert bucket_keys(s3, s3_settings.bucket) == before  # same keys, same ETags: nothing rewritten
    run = pipeline.get_run("moto-twice")
    assert run.status == "done" and run.attempts == 1
    assert len(pipeline.leaderboard("ring-22-v1")) == 1


def test_malformed_file_rejected_nothing_partial(pipeline, s3, s3_settings, malformed_csv) -> None:
    put_run(s3, s3_settings.bucket, "moto-bad", malformed_csv)
    drain(pipeline)
    run = pipeline.get_run("moto-bad")
    assert run.status == "rejected"
    assert {"file": "broken.csv", "row": 3, "column": "speed"}.items() <= run.reasons[0].items() or any(
        r["row"] == 3 and r["column"] == "speed" for r in run.reasons), run.reasons
    assert run_results(s3, s3_settings.bucket, "moto-bad") == {}
    assert pipeline.leaderboard("ring-22-v1") == []


def test_failing_run_goes_to_the_dead_letter_queue(pipeline, s3, s3_settings, ring_csv) -> None:
    def outage(*_a, **_k):
        raise ConnectionError("energy service unavailable")

    pipeline.deps.compute = outage
    put_run(s3, s3_settings.bucket, "moto-poison", ring_csv)
    drain(pipeline, timeout_s=60)
    run = pipeline.get_run("moto-poison")
    assert run.status == "failed" and "energy service unavailable" in run.reasons[0]["message"]
    counts = pipeline.queue.counts()
    assert counts["dead"] >= 1 and counts["visible"] == 0
    assert run.attempts <= 2 * s3_settings.max_receives  # bounded: at most each raw object's event, N times


def test_worker_subprocess_killed_mid_run_then_completes_once(pipeline, s3, s3_settings, ring_csv, tmp_path,
                                                              worker_tools) -> None:
    put_run(s3, s3_settings.bucket, "moto-kill", ring_csv)
    env = worker_tools.env(s3_settings.model_copy(update={"data_dir": tmp_path / "worker-data"}))
    proc, writer = worker_tools.start_held(worker_tools.command(), env, tmp_path / "hold")
    proc.kill()  # blocked inside the handler, after claiming the run
    proc.wait(30)
    writer.close()
    assert pipeline.get_run("moto-kill").status == "processing"
    assert run_results(s3, s3_settings.bucket, "moto-kill") == {}
    # The killed worker's messages reappear when their visibility timeout (2 s) ends; a receive
    # that long-polls longer than that is sure to get them.
    env["WAVEBENCH_WAIT_TIME_S"] = "4"
    out = subprocess.run(worker_tools.command("--once"), env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    run = pipeline.get_run("moto-kill")
    assert run.status == "done" and run.attempts == 2
    tables = [k.split("/")[1] for k in run_results(s3, s3_settings.bucket, "moto-kill")]
    assert len(tables) == len(set(tables)) > 10  # one object per table: completed once
    assert len(pipeline.leaderboard("ring-22-v1")) == 1


def test_twenty_uploads_at_once(pipeline, s3, s3_settings, make_ring_csv, tmp_path, worker_tools) -> None:
    files = [make_ring_csv(f"m{k}.csv", seed=k, duration_s=330.0) for k in range(20)]
    threads = [threading.Thread(target=put_run, args=(s3, s3_settings.bucket, f"moto-{k:02d}", f))
               for k, f in enumerate(files)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    env = worker_tools.env(s3_settings.model_copy(update={"data_dir": tmp_path / "worker-data"}))
    out = subprocess.run(worker_tools.command("--once", "--threads", "2"), env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = pipeline.list_runs(scenario_id="ring-22-v1")
    assert sorted(r.run_id for r in runs) == [f"moto-{k:02d}" for k in range(20)]
    assert {r.status for r in runs} == {"done"}
    assert len(pipeline.leaderboard("ring-22-v1")) == 20
    assert pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}
