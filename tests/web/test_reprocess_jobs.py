"""Re-processing as an asynchronous job over HTTP: ``POST /api/v1/reprocess`` answers at once, the
queue's consumer (a ``wavebench worker`` process, or the server's own thread) does the work, and
``GET /api/v1/jobs/{id}`` follows it, across a server restart.

The servers run in this process, whose energy version is fixed when it starts (the families of
``WAVEBENCH_ENERGY_MODELS`` are read at import), so the data directory holds runs processed by
"an older release": real KPIs whose results carry an older energy-model version than the current
one. They are stale for the servers and for the worker process, which run unpatched.
(``tests/pipeline/test_reprocess_parallel.py`` makes a new version with a family file instead.)
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import pytest
from conftest import SCENARIO, serving

from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX
from wavebench.web.settings import WebSettings

OLD_ENERGY = "pfm-v0"

#: [s] longest wait for a job in the polling loops.
JOB_TIMEOUT_S = 240.0


@dataclasses.dataclass(frozen=True)
class StaleData:
    data: Path
    runs: tuple[str, ...]  # baseline, smooth, rough: all stale
    admin: str
    submitter: str


@pytest.fixture(scope="module")
def stale_data(tmp_path_factory, trajectory_files) -> StaleData:
    data = tmp_path_factory.mktemp("reprocess-jobs") / "data"
    pipeline = create_pipeline(PipelineSettings(data_dir=data, reproduce=False, poll_interval_s=0.05))
    real = pipeline.deps.compute

    def older_release(path, scenario, **kw):
        result = real(path, scenario, **kw)
        return dataclasses.replace(result, energy_version=OLD_ENERGY,
                                   summary=result.summary | {"energy_version": OLD_ENERGY})

    pipeline.deps.compute = older_release
    runs = []
    try:
        for name, meta in (("baseline", {"controller": "idm", "is_baseline": True}),
                           ("smooth", {"controller": "follower-stopper", "params": {"v_des": 5.0}}),
                           ("rough", {"controller": "idm_relaxation", "params": {"v_des": 3.0}})):
            path = trajectory_files / f"{name}.parquet"
            with path.open("rb") as fh:
                runs.append(pipeline.submit(fh, RunMetadata(scenario_id=SCENARIO, filename=path.name, engine="numpy",
                                                            **meta)).run_id)
        pipeline.process_pending(120)
        assert [pipeline.get_run(r).energy_version for r in runs] == [OLD_ENERGY] * 3
    finally:
        pipeline.close()
    tokens = TokenStore.in_data_dir(data)
    return StaleData(data, tuple(runs), tokens.create("admin", admin=True), tokens.create("lab-x"))


def _copy(stale: StaleData, tmp_path: Path) -> Path:
    return Path(shutil.copytree(stale.data, tmp_path / "data"))


def _server_settings(data: Path, *, consumer: bool) -> WebSettings:
    return WebSettings(data_dir=data, run_consumer=consumer, reproduce=False, poll_interval_s=0.05, wait_time_s=1)


def _admin(stale: StaleData) -> dict[str, str]:
    return {"Authorization": f"Bearer {stale.admin}"}


def wait_for_job(client: httpx.Client, url: str, timeout_s: float = JOB_TIMEOUT_S) -> dict:
    """Poll a job until it is done or failed (bounded)."""
    deadline = time.monotonic() + timeout_s
    while True:
        job = client.get(url)
        assert job.status_code == 200, job.text
        if job.json()["status"] in ("done", "failed"):
            return job.json()
        assert time.monotonic() < deadline, f"job still {job.json()['status']} after {timeout_s} s: {job.json()}"
        time.sleep(0.1)


def test_reprocess_all_is_a_job_that_a_worker_process_does_and_survives_a_restart(
        stale_data, tmp_path, worker_tools) -> None:
    data = _copy(stale_data, tmp_path)
    pipeline = create_pipeline(_server_settings(data, consumer=False))
    try:
        with serving(create_app(_server_settings(data, consumer=False), pipeline=pipeline)) as url, \
                httpx.Client(base_url=url, timeout=60.0) as client:
            board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()
            assert board["entries"] == [] and sorted(r["run_id"] for r in board["awaiting"]) == sorted(stale_data.runs)

            queued_before = pipeline.queue.counts()
            dry = client.post(f"{API_PREFIX}/reprocess", json={"all": True, "dry_run": True}, headers=_admin(stale_data))
            assert dry.status_code == 200, dry.text
            assert dry.json()["job_id"] is None and dry.json()["status"] == "dry-run" and dry.json()["total"] == 3
            assert "location" not in dry.headers and pipeline.queue.counts() == queued_before

            accepted = client.post(f"{API_PREFIX}/reprocess", json={"all": True}, headers=_admin(stale_data))
            assert accepted.status_code == 202, accepted.text
            job = accepted.json()
            assert job["status"] == "queued" and job["total"] == 3 and job["kind"] == "reprocess"
            assert accepted.headers["location"] == f"{API_PREFIX}/jobs/{job['job_id']}" == job["job_url"]
            assert [r["run_id"] for r in job["runs"]] == list(stale_data.runs)  # oldest first
            for r in job["runs"]:
                assert r["status"] == "queued" and r["why"] == "stale" and r["before"]["energy_version"] == OLD_ENERGY
            job_url = accepted.headers["location"]
            # No consumer runs in this server: the request did no work and the job waits on the queue.
            assert client.get(job_url).json()["status"] == "queued"
    finally:
        pipeline.close()

    # A restarted server still knows the job; a worker process is the consumer.
    pipeline = create_pipeline(_server_settings(data, consumer=False))
    try:
        with serving(create_app(_server_settings(data, consumer=False), pipeline=pipeline)) as url, \
                httpx.Client(base_url=url, timeout=60.0) as client:
            again = client.get(job_url).json()
            assert again["status"] == "queued" and [r["run_id"] for r in again["runs"]] == list(stale_data.runs)
            stale_board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()  # cached by this server
            assert stale_board["entries"] == []

            worker_settings = PipelineSettings(data_dir=data, reproduce=False, wait_time_s=1, poll_interval_s=0.05)
            worker = subprocess.Popen(worker_tools.command("--once"), env=worker_tools.env(worker_settings),
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            try:
                finished = wait_for_job(client, job_url)
            finally:
                out = worker.communicate(timeout=120)[0]
            assert worker.returncode == 0, out
            assert finished["status"] == "done", finished
            assert (finished["done"], finished["rejected"], finished["failed"], finished["queued"]) == (3, 0, 0, 0)
            assert finished["finished_at"] is not None
            current = finished["versions"]["energy_version"]
            for r in finished["runs"]:
                assert r["status"] == "done" and r["attempts"] == 1 and r["detail"] == "done"
                assert r["after"] == {"status": "done", **finished["versions"]}
                assert r["before"]["energy_version"] == OLD_ENERGY != current

            # The leaderboard this server had cached shows the re-processed runs, ranked.
            board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()
            assert board["awaiting"] == []
            assert sorted(rid for e in board["entries"] for rid in e["run_ids"]) == sorted(stale_data.runs)
            assert {e["energy_version"] for e in board["entries"]} == {current}
    finally:
        pipeline.close()


@pytest.fixture
def embedded(stale_data, tmp_path):
    """A server on a copy of the stale data that consumes its queue in its own thread."""
    settings = _server_settings(_copy(stale_data, tmp_path), consumer=True)
    with serving(create_app(settings)) as url, httpx.Client(base_url=url, timeout=60.0) as client:
        yield client


def test_reprocessing_one_run_answers_at_once_with_its_job(stale_data, embedded) -> None:
    run_id = stale_data.runs[1]
    accepted = embedded.post(f"{API_PREFIX}/runs/{run_id}/reprocess", headers=_admin(stale_data))
    assert accepted.status_code == 202, accepted.text
    body = accepted.json()
    assert body["run_id"] == run_id and body["metadata"]["controller"] == "follower-stopper"  # the run, as before
    assert accepted.headers["location"] == body["job_url"] == f"{API_PREFIX}/jobs/{body['job_id']}"
    job = wait_for_job(embedded, body["job_url"])
    assert job["status"] == "done" and job["total"] == 1 and job["selection"] == {"run_id": run_id}
    (run,) = job["runs"]
    assert run["why"] == "named" and run["status"] == "done" and run["after"]["status"] == "done"
    assert embedded.get(f"{API_PREFIX}/runs/{run_id}").json()["stale"] is False


def test_job_requests_are_checked_and_an_unknown_job_is_not_found(stale_data, embedded) -> None:
    admin = _admin(stale_data)
    missing = embedded.get(f"{API_PREFIX}/jobs/j-none")
    assert missing.status_code == 404
    assert missing.json() == {"error": {"code": "not_found", "message": "no job 'j-none'", "problems": []}}
    for body in ({}, {"all": True, "run_id": stale_data.runs[0]}, {"all": False}):
        refused = embedded.post(f"{API_PREFIX}/reprocess", json=body, headers=admin)
        assert refused.status_code == 400 and refused.json()["error"]["code"] == "invalid_input", body
        assert "give exactly one of" in refused.json()["error"]["message"]
    extra = embedded.post(f"{API_PREFIX}/reprocess", json={"all": True, "everything": True}, headers=admin)
    assert extra.status_code == 400 and extra.json()["error"]["problems"][0]["column"] == "everything"
    for body, message in (({"run_id": "r-none"}, "no run 'r-none'"), ({"scenario_id": "nowhere-v1"}, "unknown scenario")):
        absent = embedded.post(f"{API_PREFIX}/reprocess", json=body, headers=admin)
        assert absent.status_code == 404 and message in absent.json()["error"]["message"]
    assert embedded.post(f"{API_PREFIX}/reprocess", json={"all": True}).status_code == 401
    paths = embedded.get("/openapi.json").json()["paths"]
    assert {"post"} <= set(paths[f"{API_PREFIX}/reprocess"]) and {"get"} <= set(paths[f"{API_PREFIX}/jobs/{{job_id}}"])
    submitter = {"Authorization": f"Bearer {stale_data.submitter}"}
    assert embedded.post(f"{API_PREFIX}/reprocess", json={"all": True}, headers=submitter).status_code == 403
