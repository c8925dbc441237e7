"""Tokens: hashed at rest; no token and wrong token are 401, a submitter on admin actions 403."""

from __future__ import annotations

import sqlite3
import time

import pytest
from conftest import SCENARIO

from wavebench.web.auth import TOKENS_DB, TokenStore, digest
from wavebench.web.paths import API_PREFIX


def _code(response) -> tuple[int, str]:
    return response.status_code, response.json()["error"]["code"]


def test_tokens_are_stored_only_as_sha256(tmp_path):
    store = TokenStore.in_data_dir(tmp_path)
    token = store.create("lab-x", admin=True)
    assert store.lookup(token).name == "lab-x" and store.lookup(token).admin
    assert store.lookup(token + "x") is None
    with sqlite3.connect(tmp_path / TOKENS_DB) as con:
        rows = con.execute("SELECT digest, name, admin FROM tokens").fetchall()
    assert rows == [(digest(token), "lab-x", 1)]
    assert token not in (tmp_path / TOKENS_DB).read_bytes().decode("latin-1")


def test_token_names_must_not_be_empty(tmp_path):
    from wavebench.core.errors import InvalidInput

    with pytest.raises(InvalidInput, match="name"):
        TokenStore.in_data_dir(tmp_path).create("  ")


def test_submitting_without_or_with_a_wrong_token_is_401(client):
    fields = {"scenario_id": SCENARIO, "controller": "idm"}
    files = {"file": ("a.csv", b"time_step,id,x,speed\n0,human_1,0,1\n", "text/csv")}
    assert _code(client.post(f"{API_PREFIX}/runs", data=fields, files=files)) == (401, "unauthorized")
    wrong = {"Authorization": "Bearer wb_not-a-real-token"}
    assert _code(client.post(f"{API_PREFIX}/runs", data=fields, files=files, headers=wrong)) == (401, "unauthorized")
    basic = {"Authorization": "Basic dXNlcjpwYXNz"}
    assert _code(client.post(f"{API_PREFIX}/runs", data=fields, files=files, headers=basic)) == (401, "unauthorized")


@pytest.mark.parametrize("method, path", [
    ("POST", API_PREFIX + "/runs/{run}/baseline"),
    ("POST", API_PREFIX + "/runs/{run}/reprocess"),
    ("DELETE", API_PREFIX + "/runs/{run}"),
])
def test_admin_actions_need_an_admin_token(client, server, method, path):
    url = path.format(run=server.seeded.smooth)
    assert _code(client.request(method, url)) == (401, "unauthorized")
    assert _code(client.request(method, url, headers={"Authorization": "Bearer wrong"})) == (401, "unauthorized")
    submitter = {"Authorization": f"Bearer {server.submit_token}"}
    assert _code(client.request(method, url, headers=submitter)) == (403, "forbidden")
    assert client.get(f"{API_PREFIX}/runs/{server.seeded.smooth}").json()["status"] == "done"


def test_a_submitter_cannot_submit_a_baseline(client, server):
    response = client.post(f"{API_PREFIX}/runs", headers={"Authorization": f"Bearer {server.submit_token}"},
                           data={"scenario_id": SCENARIO, "controller": "idm", "is_baseline": "true"},
                           files={"file": ("a.csv", b"time_step,id,x,speed\n0,human_1,0,1\n", "text/csv")})
    assert _code(response) == (403, "forbidden")


def test_admin_reprocesses_sets_baseline_and_deletes(client, server, pipeline):
    admin = {"Authorization": f"Bearer {server.admin_token}"}
    path = server.seeded.files / "smooth.parquet"
    with path.open("rb") as fh:
        response = client.post(f"{API_PREFIX}/runs", headers=admin, files={"file": (path.name, fh)},
                               data={"scenario_id": SCENARIO, "controller": "follower-stopper"})
    run_id = response.json()["run_id"]
    assert pipeline.wait_until_processed(run_id, timeout_s=120).status == "done"
    reprocessed = client.post(f"{API_PREFIX}/runs/{run_id}/reprocess", headers=admin)
    assert reprocessed.status_code == 202 and reprocessed.json()["run_id"] == run_id
    # Queued for the server's consumer: follow the job (bounded) before changing the run further.
    job_url = reprocessed.headers["location"]
    deadline = time.monotonic() + 120
    while (job := client.get(job_url).json())["status"] not in ("done", "failed"):
        assert time.monotonic() < deadline, job
        time.sleep(0.05)
    assert job["status"] == "done" and job["runs"][0]["run_id"] == run_id
    assert pipeline.get_run(run_id).status == "done"
    try:
        marked = client.post(f"{API_PREFIX}/runs/{run_id}/baseline", headers=admin)
        assert marked.status_code == 200, marked.text
        scenarios = {s["id"]: s for s in client.get(f"{API_PREFIX}/scenarios").json()}
        assert scenarios[SCENARIO]["baseline"]["run_id"] == run_id
    finally:
        restored = client.post(f"{API_PREFIX}/runs/{server.seeded.baseline}/baseline", headers=admin)
        assert restored.status_code == 200, restored.text
    assert client.delete(f"{API_PREFIX}/runs/{run_id}", headers=admin).status_code == 204
    assert _code(client.get(f"{API_PREFIX}/runs/{run_id}")) == (404, "not_found")
    assert _code(client.delete(f"{API_PREFIX}/runs/{run_id}", headers=admin)) == (404, "not_found")
