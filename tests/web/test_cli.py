"""`wavebench token`, `wavebench submit` and `wavebench serve` from the command line."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
from conftest import SCENARIO
from typer.testing import CliRunner

from wavebench.cli import app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX

WAVEBENCH = Path(sys.executable).with_name("wavebench")


def test_token_create_prints_a_working_token(tmp_path):
    result = CliRunner().invoke(app, ["token", "create", "--name", "lab-z", "--admin", "--data", str(tmp_path)])
    assert result.exit_code == 0, result.output
    token = result.output.strip()
    holder = TokenStore.in_data_dir(tmp_path).lookup(token)
    assert holder is not None and holder.name == "lab-z" and holder.admin
    listed = CliRunner().invoke(app, ["token", "list", "--data", str(tmp_path)])
    assert listed.output.strip() == "lab-z\tadmin"


def test_submit_uploads_and_prints_the_run_id(server, pipeline):
    path = server.seeded.files / "smooth.parquet"
    result = CliRunner().invoke(app, [
        "submit", str(path), "--url", server.url, "--token", server.submit_token, "--scenario", SCENARIO,
        "--controller", "cli_controller", "--penetration", "0.05", "--param", "v_des=4", "--param", "mode=a",
    ])
    assert result.exit_code == 0, result.output
    run_id = result.stdout.strip()
    record = pipeline.wait_until_processed(run_id, timeout_s=120)
    assert record.status == "done", record.reasons
    assert record.metadata.params == {"v_des": 4.0, "mode": "a"}
    assert record.metadata.penetration == 0.05 and record.metadata.submitter == "lab-d"
    deleted = httpx.delete(f"{server.url}{API_PREFIX}/runs/{run_id}", headers={"Authorization": f"Bearer {server.admin_token}"})
    assert deleted.status_code == 204


def test_submit_reports_the_server_error(server):
    path = server.seeded.files / "smooth.parquet"
    result = CliRunner().invoke(app, ["submit", str(path), "--url", server.url, "--token", "wb_wrong",
                                      "--scenario", SCENARIO, "--controller", "x"])
    assert result.exit_code == 1
    assert "401 unauthorized" in result.stderr



def test_serve_runs_the_app_with_its_consumer(tmp_path, pick_port):
    port = pick_port()
    env = {**os.environ, "LIBSUMO_AS_TRACI": "quiet"}
    proc = subprocess.Popen([str(WAVEBENCH), "serve", "--port", str(port), "--data", str(tmp_path),
                             "--log-level", "info"], stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        lines = []
        while time.monotonic() < deadline:  # uvicorn says when it listens; read until then
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if "Uvicorn running on" in line:
                break
        assert any(f"127.0.0.1:{port}" in line for line in lines), "".join(lines)
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=10).json() == {"status": "ok"}
        scenarios = httpx.get(f"http://127.0.0.1:{port}{API_PREFIX}/scenarios", timeout=10).json()
        assert {s["id"] for s in scenarios} >= {SCENARIO}
        assert (tmp_path / "tokens.sqlite").exists()
    finally:
        proc.terminate()
        rest = proc.communicate(timeout=30)[1]
    # uvicorn re-raises SIGTERM after a graceful shutdown, so the exit status is the signal's
    assert "Application shutdown complete" in rest, rest


def test_serve_with_workers_consumes_once_and_every_worker_sees_changes(tmp_path, trajectory_files, pick_port):
    from wavebench.client import Client

    admin = TokenStore.in_data_dir(tmp_path).create("admin", admin=True)
    port = pick_port()
    url = f"http://127.0.0.1:{port}"
    board = f"{url}{API_PREFIX}/leaderboard/{SCENARIO}"
    env = {**os.environ, "LIBSUMO_AS_TRACI": "quiet"}
    proc = subprocess.Popen([str(WAVEBENCH), "serve", "--port", str(port), "--data", str(tmp_path), "--workers", "2",
                             "--log-level", "info"], stderr=subprocess.PIPE, text=True, env=env)
    try:
        started, lines, deadline = 0, [], time.monotonic() + 90
        while started < 2 and time.monotonic() < deadline:  # each worker says when its app is up
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            started += "Application startup complete" in line
        assert started == 2, "".join(lines)

        def boards() -> list[dict]:
            # a new connection each time, so that the kernel hands them to both workers
            return [httpx.get(board, timeout=30).json() for _ in range(12)]

        assert all(b["rows"] == [] for b in boards())  # every worker caches the empty board
        with Client(url, admin) as client, (trajectory_files / "baseline.parquet").open("rb") as fh:
            response = httpx.post(f"{url}{API_PREFIX}/runs", headers={"Authorization": f"Bearer {admin}"},
                                  files={"file": ("baseline.parquet", fh)},
                                  data={"scenario_id": SCENARIO, "controller": "idm"}, timeout=60)
            assert response.status_code == 202, response.text
            run_id = response.json()["run_id"]
            assert client.wait(run_id, 120)["status"] == "done"  # processed by the consumer beside the workers
        assert all([r["run_id"] for r in b["rows"]] == [run_id] for b in boards())
        marked = httpx.post(f"{url}{API_PREFIX}/runs/{run_id}/baseline", headers={"Authorization": f"Bearer {admin}"},
                            timeout=30)
        assert marked.status_code == 200, marked.text
        assert all(b["baseline"] and b["baseline"]["run_id"] == run_id for b in boards())
    finally:
        proc.terminate()
        rest = proc.communicate(timeout=60)[1]
    assert rest.count("Application shutdown complete") == 2, rest
