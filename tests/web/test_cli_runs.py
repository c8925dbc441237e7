"""`wavebench runs`, `status`, `submit --wait` and `token revoke`/expiry as processes against real
servers over loopback: the filters, the --json shapes and the exit statuses (docs/cli.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import httpx
from conftest import SCENARIO, serving
from typer.testing import CliRunner

from wavebench import exit_codes
from wavebench.cli import app
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX
from wavebench.web.settings import WebSettings

WAVEBENCH = Path(sys.executable).with_name("wavebench")

#: A file that is accepted on upload and rejected when processed.
NEGATIVE_SPEED = "time_step,id,x,speed\n0.0,human_0,10.0,-1.0\n"


def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != "WAVEBENCH_TOKEN"}
    return subprocess.run([str(WAVEBENCH), *args], capture_output=True, text=True, timeout=120,
                          env={**environ, **(env or {})})


def _delete(server, run_id: str) -> None:
    response = httpx.delete(f"{server.url}{API_PREFIX}/runs/{run_id}",
                            headers={"Authorization": f"Bearer {server.admin_token}"}, timeout=30)
    assert response.status_code == 204, response.text


def test_runs_lists_filters_and_prints_json(server):
    seeded = server.seeded
    done = cli("runs", "--url", server.url, "--scenario", SCENARIO, "--status", "done", "--json")
    assert done.returncode == 0, done.stderr
    listed = json.loads(done.stdout)
    assert {seeded.baseline, seeded.smooth, seeded.rough} <= {r["run_id"] for r in listed}
    assert all(r["status"] == "done" and r["scenario_id"] == SCENARIO for r in listed)
    assert {"run_id", "scenario_id", "controller", "seed", "submitter", "status", "fuel_economy_mpg",
            "submitted_at"} <= set(listed[0])

    mine = json.loads(cli("runs", "--url", server.url, "--submitter", "lab-b", "--json").stdout)
    assert [r["run_id"] for r in mine] == [seeded.smooth]  # filtered by the server
    assert len(json.loads(cli("runs", "--url", server.url, "--limit", "1", "--json").stdout)) == 1
    none = cli("runs", "--url", server.url, "--scenario", "no-such-scenario-v1", "--json")
    assert none.returncode == 0 and json.loads(none.stdout) == []

    table = cli("runs", "--url", server.url, "--submitter", "lab-c")
    assert table.returncode == 0, table.stderr
    assert "fleet [mpg]" in table.stdout and "submitted [UTC]" in table.stdout  # units not eaten as markup
    assert seeded.rough in table.stdout and seeded.smooth not in table.stdout


def test_runs_and_status_report_an_unreachable_server(pick_port):
    url = f"http://127.0.0.1:{pick_port()}"  # nothing listens there: no server needed, so in-process
    for args in (["runs"], ["status", "r1"]):
        result = CliRunner().invoke(app, [*args, "--url", url])
        assert result.exit_code == exit_codes.FAILED and "cannot reach" in result.stderr, result.output
    assert CliRunner().invoke(app, ["runs", "--url", "ftp://x"]).exit_code == exit_codes.USAGE


def test_status_of_done_and_unknown_runs(server):
    seeded = server.seeded
    ok = cli("status", seeded.smooth, seeded.baseline, "--url", server.url, "--json")
    assert ok.returncode == exit_codes.OK, ok.stderr
    runs = json.loads(ok.stdout)
    assert [(r["run_id"], r["status"]) for r in runs] == [(seeded.smooth, "done"), (seeded.baseline, "done")]
    assert runs[0]["controller"] == "follower-stopper" and runs[0]["submitter"] == "lab-b"
    assert runs[0]["fuel_economy_mpg"] > 0 and runs[1]["is_baseline"] is True

    unknown = cli("status", seeded.smooth, "r-no-such-run", "--url", server.url)
    assert unknown.returncode == exit_codes.FAILED
    assert unknown.stdout.splitlines()[0].startswith(f"{seeded.smooth}\tdone\t{SCENARIO} follower-stopper, ")
    assert "r-no-such-run\tnot_found" in unknown.stdout


def test_a_rejected_run_exits_1_with_its_reasons(server, tmp_path):
    bad = tmp_path / "negative-speed.csv"
    bad.write_text(NEGATIVE_SPEED)
    submitted = cli("submit", str(bad), "--url", server.url, "--token", server.submit_token, "--scenario", SCENARIO,
                    "--controller", "cli_bad", "--wait", "--timeout", "120", "--json")
    (item,) = json.loads(submitted.stdout)
    try:
        assert submitted.returncode == exit_codes.FAILED, submitted.stderr
        assert item["status"] == "rejected" and item["file"] == str(bad) and item["reasons"], item
        status = cli("status", item["run_id"], "--url", server.url, "--wait", "--timeout", "30")
        assert status.returncode == exit_codes.FAILED, status.stderr
        assert status.stdout.startswith(f"{item['run_id']}\trejected")
        assert f"  - {item['reasons'][0]}" in status.stdout
    finally:
        _delete(server, item["run_id"])


def test_waits_that_run_out_exit_3(tmp_path, trajectory_files):
    # No consumer: every upload stays queued, so each wait runs out, deterministically.
    app = create_app(WebSettings(data_dir=tmp_path, run_consumer=False))
    token = TokenStore.in_data_dir(tmp_path).create("lab-q")
    with serving(app) as url:
        started = time.monotonic()
        submitted = cli("submit", str(trajectory_files / "upload.csv"), "--url", url, "--token", token,
                        "--scenario", SCENARIO, "--controller", "idm", "--wait", "--timeout", "0.5")
        assert submitted.returncode == exit_codes.TIMEOUT, submitted.stderr
        assert "timed out after 0.5 s" in submitted.stderr
        run_id = submitted.stdout.strip()
        status = cli("status", run_id, "--url", url, "--wait", "--timeout", "0.6")
        assert status.returncode == exit_codes.TIMEOUT and status.stdout.startswith(f"{run_id}\tqueued")
        assert time.monotonic() - started < 30
        once = cli("status", run_id, "--url", url, "--json")  # without --wait, queued is no failure
        assert once.returncode == exit_codes.OK and json.loads(once.stdout)[0]["status"] == "queued"
        queued = json.loads(cli("runs", "--url", url, "--status", "queued", "--json").stdout)
        assert [(r["run_id"], r["submitter"]) for r in queued] == [(run_id, "lab-q")]


def test_revoked_and_expired_tokens_get_401_saying_so(server):
    data = ["--data", str(server.data_dir)]
    token = cli("token", "create", "--name", "lab-revoked", *data).stdout.strip()
    short = json.loads(cli("token", "create", "--name", "lab-short", "--expires-in", "1s", "--json", *data).stdout)
    baseline = f"{server.url}{API_PREFIX}/runs/{server.seeded.smooth}/baseline"  # admin only: no side effect

    def answer(t: str) -> tuple[int, str]:
        response = httpx.post(baseline, headers={"Authorization": f"Bearer {t}"}, timeout=30)
        return response.status_code, response.json()["error"]["message"]

    assert answer(token)[0] == 403  # a working submitter token
    revoked = cli("token", "revoke", "lab-revoked", "--json", *data)
    assert revoked.returncode == 0 and json.loads(revoked.stdout) == {"name": "lab-revoked", "revoked": 1}
    status, message = answer(token)
    assert status == 401 and "lab-revoked" in message and "was revoked" in message, message

    short_expiry = short["expires_at"]
    time.sleep(max(0.0, (datetime.fromisoformat(short_expiry) - datetime.now(UTC)).total_seconds()) + 0.05)
    status, message = answer(short["token"])
    assert status == 401 and f"expired at {short_expiry}" in message, message

    submit = cli("submit", str(server.seeded.files / "upload.csv"), "--url", server.url, "--token", token,
                 "--scenario", SCENARIO, "--controller", "idm")
    assert submit.returncode == exit_codes.FAILED and "was revoked" in submit.stderr, submit.stderr
    listed = {t["name"]: t["state"] for t in json.loads(cli("token", "list", "--all", "--json", *data).stdout)}
    assert listed["lab-revoked"] == "revoked" and listed["lab-short"] == "expired"
