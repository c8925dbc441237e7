"""The command line as a whole, without a server: help with examples, exit statuses, --json, tokens
with expiry and revocation, table headers that keep their units, one default data directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from wavebench import exit_codes
from wavebench.cli import app
from wavebench.web.auth import TokenStore

ROOT = Path(__file__).resolve().parents[1]


def _leaves(group, prefix: tuple[str, ...] = ()):
    for name, command in sorted(group.commands.items()):
        if hasattr(command, "commands"):  # a group (typer vendors its own click)
            yield from _leaves(command, (*prefix, name))
        else:
            yield (*prefix, name), command


LEAVES = list(_leaves(typer.main.get_command(app)))


def test_the_commands_of_the_issue_are_there():
    names = {" ".join(path) for path, _ in LEAVES}
    assert {"runs", "status", "submit", "token create", "token list", "token revoke", "energy list",
            "energy show", "reprocess", "simulate", "demo", "serve"} <= names


@pytest.mark.parametrize("path", [p for p, _ in LEAVES], ids=" ".join)
def test_every_command_has_an_example_in_its_help(path):
    result = CliRunner().invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Example" in result.output, result.output
    assert f"wavebench {' '.join(path)}" in result.output.split("Example", 1)[1], result.output


def test_every_data_option_has_the_one_default():
    with_data = [(path, cmd) for path, cmd in LEAVES if any(p.name == "data" for p in cmd.params)]
    assert {" ".join(p) for p, _ in with_data} >= {"demo", "serve", "worker", "reprocess", "token create",
                                                   "token list", "token revoke", "study paper"}
    for path, cmd in with_data:
        option = next(p for p in cmd.params if p.name == "data")
        assert option.default is None, path  # the pipeline settings' default: WAVEBENCH_DATA_DIR or ./wavebench-data
        assert "wavebench-data" in option.help, path


def test_every_result_printing_command_has_json():
    expected = {"submit", "runs", "status", "reprocess", "token create", "token list", "token revoke",
                "energy list", "energy show", "energy validate", "simulate", "stability", "study paper", "demo"}
    with_json = {" ".join(p) for p, cmd in LEAVES if any("--json" in getattr(o, "opts", ()) for o in cmd.params)}
    assert expected <= with_json, expected - with_json


def test_docs_describe_every_command_and_exit_status():
    doc = (ROOT / "docs" / "cli.md").read_text()
    for path, _ in LEAVES:
        assert f"`wavebench {' '.join(path)}" in doc, path
    for name in ("OK", "FAILED", "USAGE", "TIMEOUT"):
        assert f"| {getattr(exit_codes, name)} |" in doc
    assert "docs/cli.md" in (ROOT / "README.md").read_text()


def test_runs_knows_every_run_status():
    from typing import get_args

    from wavebench.commands.runs import STATUSES
    from wavebench.pipeline.records import RunStatus

    assert get_args(RunStatus) == STATUSES


def test_exit_status_values_and_a_usage_error():
    assert (exit_codes.OK, exit_codes.FAILED, exit_codes.USAGE, exit_codes.TIMEOUT) == (0, 1, 2, 3)
    assert CliRunner().invoke(app, ["runs", "--no-such-option"]).exit_code == exit_codes.USAGE
    assert CliRunner().invoke(app, ["runs", "--status", "finished"]).exit_code == exit_codes.USAGE


def test_help_imports_nothing_heavy():
    code = ("import sys, wavebench.cli; heavy = {'rich', 'httpx', 'numpy', 'pyarrow', 'duckdb', 'fastapi', "
            "'pydantic', 'uvicorn'}; print(sorted(heavy & {m.split('.')[0] for m in sys.modules}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_token_create_with_expiry_list_and_revoke(tmp_path):
    run = CliRunner().invoke
    data = ["--data", str(tmp_path)]
    made = run(app, ["token", "create", "--name", "ci", "--expires-in", "30d", "--json", *data])
    assert made.exit_code == 0, made.output
    doc = json.loads(made.stdout)
    expires = datetime.fromisoformat(doc["expires_at"])
    assert abs(expires - (datetime.now(UTC) + timedelta(days=30))) < timedelta(minutes=1)
    store = TokenStore.in_data_dir(tmp_path)
    assert store.lookup(doc["token"]).name == "ci" and doc["admin"] is False
    dated = run(app, ["token", "create", "--name", "admin", "--admin", "--expires", "2999-01-01", *data])
    assert dated.exit_code == 0 and dated.stdout.startswith("wb_"), dated.output

    listed = json.loads(run(app, ["token", "list", "--json", *data]).stdout)
    assert [(t["name"], t["admin"], t["state"]) for t in listed] == [("ci", False, "active"), ("admin", True, "active")]
    assert listed[1]["expires_at"] == "2999-01-01T00:00:00+00:00"

    revoked = run(app, ["token", "revoke", "ci", *data])
    assert revoked.exit_code == 0 and "revoked 1 token(s) of ci" in revoked.stdout, revoked.output
    assert store.lookup(doc["token"]) is None
    again = run(app, ["token", "revoke", "ci", *data])
    assert again.exit_code == exit_codes.FAILED and "holds no token" in again.stderr
    assert run(app, ["token", "list", *data]).stdout.splitlines() == [
        "admin\tadmin\tactive\texpires 2999-01-01T00:00:00+00:00"]
    everything = json.loads(run(app, ["token", "list", "--all", "--json", *data]).stdout)
    assert [t["state"] for t in everything] == ["revoked", "active"] and everything[0]["revoked_at"]


@pytest.mark.parametrize("args, message", [
    (["--expires-in", "soon"], "expected a duration"),
    (["--expires-in", "-3d"], "must be positive"),
    (["--expires", "2020-01-01"], "not in the future"),
    (["--expires", "next year"], "expected an ISO date"),
    (["--expires", "2999-01-01", "--expires-in", "1d"], "not both"),
])
def test_token_create_refuses_bad_expiries(tmp_path, args, message):
    result = CliRunner().invoke(app, ["token", "create", "--name", "x", *args, "--data", str(tmp_path)])
    assert result.exit_code == exit_codes.USAGE and message in result.output, result.output
    assert TokenStore.in_data_dir(tmp_path).tokens() == []


def test_an_expired_token_is_refused_with_its_reason(tmp_path):
    from wavebench.core.errors import Unauthorized

    store = TokenStore.in_data_dir(tmp_path)
    token = store.create("old", expires_at=datetime.now(UTC) - timedelta(seconds=1))
    assert store.lookup(token) is None and store.tokens()[0].state() == "expired"
    with pytest.raises(Unauthorized, match="expired at"):
        store.authenticate(token)


def test_a_token_database_from_before_expiry_gains_the_columns(tmp_path):
    import sqlite3

    with sqlite3.connect(tmp_path / "tokens.sqlite") as con:
        con.execute("CREATE TABLE tokens (digest TEXT PRIMARY KEY, name TEXT NOT NULL, admin INTEGER NOT NULL, "
                    "created_at TEXT NOT NULL)")
        con.execute("INSERT INTO tokens VALUES ('abc', 'legacy', 0, '2026-01-01T00:00:00+00:00')")
    store = TokenStore.in_data_dir(tmp_path)
    assert [(t.name, t.state(), t.expires_at) for t in store.tokens()] == [("legacy", "active", None)]
    assert store.revoke("legacy") == 1


def test_the_default_data_directory_is_wavebench_data(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "WAVEBENCH_DATA_DIR"}
    out = subprocess.run([sys.executable, "-m", "wavebench.cli", "token", "create", "--name", "here"], cwd=tmp_path,
                         env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert TokenStore.in_data_dir(tmp_path / "wavebench-data").lookup(out.stdout.strip()).name == "here"


def test_energy_show_keeps_the_units_in_its_headers():
    result = CliRunner().invoke(app, ["energy", "show", "pfm-v2"])
    assert result.exit_code == 0, result.output
    assert "mass [kg]" in result.stdout and "human vehicles [share]" in result.stdout


def test_kpis_keeps_the_units_in_its_table(tmp_path):
    from wavebench.sim.run import simulate

    path = tmp_path / "ring.parquet"
    simulate("ring-22-v1", duration=320.0, out=path)
    result = CliRunner().invoke(app, ["kpis", str(path), "--scenario", "ring-22-v1"])
    assert result.exit_code == 0, result.output
    assert "throughput [veh/h]" in result.stdout and "mean speed [m/s]" in result.stdout


def test_energy_show_json_and_an_unknown_id():
    shown = CliRunner().invoke(app, ["energy", "show", "pfm-v2", "--json"])
    assert shown.exit_code == 0 and json.loads(shown.stdout)["family"] == "pfm-v2", shown.output
    unknown = CliRunner().invoke(app, ["energy", "show", "no-such-family"])
    assert unknown.exit_code == exit_codes.USAGE and "energy list" in unknown.stderr


def test_energy_validate_json_and_an_invalid_family(tmp_path):
    packaged = ROOT / "energy" / "data" / "families" / "pfm-v1.json"
    result = CliRunner().invoke(app, ["energy", "validate", str(packaged), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert (doc["ok"], doc["family"], doc["classes"], doc["cycles"]) == (True, "pfm-v1", 7, None)
    broken = tmp_path / "broken.json"
    broken.write_text("{}")
    refused = CliRunner().invoke(app, ["energy", "validate", str(broken), "--json"])
    assert refused.exit_code == exit_codes.FAILED and refused.stdout == "", refused.output


def test_simulate_json(tmp_path):
    out = tmp_path / "ring.csv"
    result = CliRunner().invoke(app, ["simulate", "ring-22-v1", "--duration", "10", "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    (run,) = json.loads(result.stdout)
    assert (run["scenario_id"], run["seed"], run["engine"], run["out"]) == ("ring-22-v1", 0, "numpy", str(out))
    assert run["vehicles"] == 22 and run["rows"] > 0 and out.is_file()
