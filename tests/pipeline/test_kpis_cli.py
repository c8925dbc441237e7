"""`wavebench kpis FILE [--scenario ID] [--json]` through the real command line app."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pytest
from typer.testing import CliRunner

from wavebench.cli import app
from wavebench.sim.run import simulate

DT = 0.4


@pytest.fixture()
def csv_run(tmp_path):
    """Two vehicles in our schema's column names, as a CSV a submitter would write."""
    steps = 40
    t = np.round(np.tile(np.arange(steps) * DT, 2), 2)
    ids = ["human_1"] * steps + ["av_2"] * steps
    x = np.concatenate([10.0 * np.arange(steps) * DT, 30.0 + 10.0 * np.arange(steps) * DT])
    table = pa.table({"time_step": t, "id": ids, "x": x, "speed": np.full(2 * steps, 10.0)})
    path = tmp_path / "run.csv"
    pacsv.write_csv(table.sort_by([("time_step", "ascending"), ("id", "ascending")]), path)
    return path


def test_json_prints_one_object_with_the_headline_kpis(csv_run):
    result = CliRunner().invoke(app, ["kpis", str(csv_run), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert set(summary["fuel_economy_mpg"]) >= {"fleet-mix-v1", "all-rav4-2019"}
    assert summary["vehicles_counted"] == 2
    assert summary["avg_speed_m_per_s"] == pytest.approx(10.0)
    assert "throughput_veh_per_hour" in summary and summary["n_rows"] == 80


def test_table_output_and_scenario_window(csv_run):
    result = CliRunner().invoke(app, ["kpis", str(csv_run), "--scenario", "ring-22-v1"])
    assert result.exit_code == 0, result.output
    assert "fleet-mix-v1" in result.stdout and "measured 300 s" in result.stdout


def test_unknown_scenario_and_bad_file_exit_non_zero_with_a_message(csv_run, tmp_path):
    unknown = CliRunner().invoke(app, ["kpis", str(csv_run), "--scenario", "no-such-v9"])
    assert unknown.exit_code != 0 and "no-such-v9" in unknown.stderr and "ring-22-v1" in unknown.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("time_step,id\n0.0,human_1\n")
    broken = CliRunner().invoke(app, ["kpis", str(bad)])
    assert broken.exit_code != 0 and "bad.csv" in broken.stderr and "'x'" in broken.stderr
    missing = CliRunner().invoke(app, ["kpis", str(tmp_path / "nope.parquet")])
    assert missing.exit_code != 0 and "no such file" in missing.stderr


def test_the_scenario_comes_from_the_file_when_not_given(tmp_path):
    out = tmp_path / "ring.parquet"
    simulate("ring-22-v1", duration=330.0, out=out)
    from_file = CliRunner().invoke(app, ["kpis", str(out), "--json"])
    given = CliRunner().invoke(app, ["kpis", str(out), "--json", "--scenario", "ring-22-v1"])
    assert from_file.exit_code == 0 and given.exit_code == 0, from_file.output
    a, b = json.loads(from_file.stdout), json.loads(given.stdout)
    assert a["window"] == b["window"] and a["window"]["warmup_s"] == 300.0
    assert a["fuel_economy_mpg"] == b["fuel_economy_mpg"]
