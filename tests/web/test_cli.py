"""`wavebench token`, `wavebench simulate`, `wavebench submit` and `wavebench serve` from the command line."""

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
from wavebench.core import provenance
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
    assert listed.output.strip() == "lab-z\tadmin\tactive\tno expiry"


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



def test_simulate_seeds_writes_one_file_per_seed_with_its_seed_in_the_provenance(tmp_path):
    base = ["simulate", "ring-22-v1", "-c", "follower-stopper", "-p", "v_des=4", "--duration", "20"]
    result = CliRunner().invoke(app, [*base, "--seeds", "0-2", "-o", str(tmp_path / "fs.parquet")])
    assert result.exit_code == 0, result.output
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 3, result.stdout
    for seed, line in zip((0, 1, 2), lines, strict=True):
        path = tmp_path / f"fs-seed{seed}.parquet"
        assert f"seed={seed}:" in line and line.endswith(str(path))
        record = provenance.read(path)
        assert record["seed"] == seed and record["scenario_id"] == "ring-22-v1"
        assert record["controller"] == "follower-stopper" and record["params"]["v_des"] == 4
    assert not (tmp_path / "fs.parquet").exists()

    # one seed again, alone: the same bytes
    again = CliRunner().invoke(app, [*base, "--seed", "1", "-o", str(tmp_path / "again.parquet")])
    assert again.exit_code == 0, again.output
    assert (tmp_path / "again.parquet").read_bytes() == (tmp_path / "fs-seed1.parquet").read_bytes()


def test_simulate_seeds_in_worker_processes_with_a_seed_field(tmp_path):
    out = tmp_path / "{seed}" / "base.csv"
    result = CliRunner().invoke(app, ["simulate", "ring-22-v1", "--duration", "20", "--seeds", "0,2",
                                      "--workers", "2", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert len(result.stdout.strip().splitlines()) == 2
    assert [provenance.read(tmp_path / s / "base.csv")["seed"] for s in ("0", "2")] == [0, 2]
    alone = CliRunner().invoke(app, ["simulate", "ring-22-v1", "--duration", "20", "--seed", "2",
                                     "-o", str(tmp_path / "alone.csv")])
    assert alone.exit_code == 0, alone.output
    assert (tmp_path / "alone.csv").read_bytes() == (tmp_path / "2" / "base.csv").read_bytes()


def test_simulate_refuses_bad_seeds(tmp_path):
    out = str(tmp_path / "x.parquet")
    for args, message in ((["--seeds", "3-1"], "not a range of non-negative seeds"), (["--seeds", "a"], "expected seeds like 0,1,2 or 0-4"),
                          (["--seeds", "1", "--seed", "2"], "not both")):
        result = CliRunner().invoke(app, ["simulate", "ring-22-v1", "-o", out, *args])
        assert result.exit_code == 2 and message in result.output, result.output
    assert not list(tmp_path.iterdir())


def _delete(server, run_ids) -> None:
    for run_id in run_ids:
        deleted = httpx.delete(f"{server.url}{API_PREFIX}/runs/{run_id}",
                               headers={"Authorization": f"Bearer {server.admin_token}"})
        assert deleted.status_code == 204, deleted.text


def test_submit_uploads_several_files_and_waits_for_all(server, pipeline, tmp_path):
    bad = tmp_path / "negative-speed.csv"  # accepted on upload, rejected when processed
    bad.write_text("time_step,id,x,speed\n0.0,human_0,10.0,-1.0\n")
    files = [server.seeded.files / "smooth.parquet", server.seeded.files / "upload.csv"]
    result = CliRunner().invoke(app, ["submit", *map(str, files), "--url", server.url, "--token",
                                      server.submit_token, "--scenario", SCENARIO, "--controller", "cli_many",
                                      "--wait"])
    assert result.exit_code == 0, result.output
    run_ids = result.stdout.split()
    assert len(run_ids) == 2 and len(set(run_ids)) == 2
    try:
        records = [pipeline.get_run(r) for r in run_ids]
        assert [r.status for r in records] == ["done", "done"]
        # The CSV went gzipped (Client.upload compresses text files on the way): stored as it came.
        assert [r.metadata.filename for r in records] == ["smooth.parquet", "upload.csv.gz"]
        assert all(r.metadata.controller == "cli_many" and r.metadata.seed is None for r in records)

        waited = CliRunner().invoke(app, ["submit", str(files[0]), str(bad), "--url", server.url, "--token",
                                          server.submit_token, "--scenario", SCENARIO, "--controller", "cli_bad",
                                          "--wait"])
        assert waited.exit_code == 1, waited.output  # a rejected run (exit_codes.FAILED); 3 is a timeout
        more = waited.stdout.split()
        run_ids += more
        assert len(more) == 2
        assert f"not done: {more[1]} (negative-speed.csv: rejected)" in waited.stderr
        assert more[0] not in waited.stderr.split("not done:")[1]
    finally:
        _delete(server, run_ids)


def test_submit_takes_scenario_and_controller_from_the_files_provenance(server, pipeline, tmp_path):
    # Needs the server to read the wavebench.run record (pipeline/provenance.py).
    simulated = CliRunner().invoke(app, ["simulate", "ring-22-v1", "-c", "follower-stopper", "-p", "v_des=4",
                                         "--duration", "360", "--seeds", "0-1", "-o", str(tmp_path / "fs.parquet")])
    assert simulated.exit_code == 0, simulated.output
    files = [tmp_path / "fs-seed0.parquet", tmp_path / "fs-seed1.parquet"]
    result = CliRunner().invoke(app, ["submit", *map(str, files), "--url", server.url, "--token",
                                      server.submit_token, "--wait"])
    run_ids = result.stdout.split()
    try:
        assert result.exit_code == 0, result.output
        assert len(run_ids) == 2
        for seed, run_id in enumerate(run_ids):
            m = pipeline.get_run(run_id).metadata
            assert (m.scenario_id, m.controller, m.seed, m.engine) == ("ring-22-v1", "follower-stopper", seed, "numpy")
            assert m.params["v_des"] == 4 and m.penetration == 0.05
    finally:
        _delete(server, run_ids)


def test_submit_without_provenance_needs_scenario_and_controller(server, pipeline, tmp_path):
    before = len(pipeline.list_runs())
    simulated = CliRunner().invoke(app, ["simulate", "ring-22-v1", "--duration", "20", "-o",
                                         str(tmp_path / "ring.parquet")])
    assert simulated.exit_code == 0, simulated.output
    plain = server.seeded.files / "upload.csv"
    result = CliRunner().invoke(app, ["submit", str(tmp_path / "ring.parquet"), str(plain), "--url", server.url,
                                      "--token", server.submit_token])
    assert result.exit_code == 2, result.output
    assert "upload.csv: the file has no wavebench.run provenance record" in result.stderr
    assert "give --scenario and --controller" in result.stderr
    assert "ring.parquet" not in result.stderr and result.stdout == ""
    only = CliRunner().invoke(app, ["submit", str(plain), "--url", server.url, "--token", server.submit_token,
                                    "--scenario", SCENARIO])
    assert only.exit_code == 2 and "give --controller" in only.stderr, only.output
    assert len(pipeline.list_runs()) == before  # nothing was uploaded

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
