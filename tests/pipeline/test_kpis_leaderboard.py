"""The leaderboard query on a hand-made ``run_kpis``: ranking, baseline comparison and drop flags."""

from __future__ import annotations

import duckdb
import pyarrow as pa
import pytest

from wavebench.core.errors import InvalidInput
from wavebench.pipeline.leaderboard import rank as leaderboard


def run_kpis(rows: list[tuple]) -> pa.Table:
    names = ["run_id", "scenario_id", "distribution_id", "controller", "is_baseline",
             "fuel_economy_mpg", "throughput_veh_per_hour", "avg_speed_m_per_s", "safety_rate_pct"]
    return pa.table({n: [r[i] for r in rows] for i, n in enumerate(names)})


ROWS = [
    # run, scenario, distribution, controller, baseline, mpg, throughput, speed, safety
    ("base", "i210", "fleet-mix-v1", "human", True, 40.0, 2000.0, 10.0, 99.0),
    ("fs-slow", "i210", "fleet-mix-v1", "follower-stopper", False, 50.0, 1700.0, 9.5, 100.0),
    ("idmr", "i210", "fleet-mix-v1", "idm-relaxation", False, 44.0, 1990.0, 8.5, 100.0),
    ("worse", "i210", "fleet-mix-v1", "pi-saturation", False, 32.0, 2100.0, 10.5, 98.0),
    ("other-dist", "i210", "all-rav4-2019", "follower-stopper", False, 90.0, 1000.0, 1.0, 0.0),
    ("other-scenario", "ring", "fleet-mix-v1", "follower-stopper", False, 99.0, 0.0, 1.0, 0.0),
]


@pytest.fixture()
def con():
    connection = duckdb.connect()
    yield connection
    connection.close()


def test_runs_are_ranked_by_mpg_and_compared_with_the_baseline(con):
    table = leaderboard(con, run_kpis(ROWS), "i210", "fleet-mix-v1")
    rows = {r["run_id"]: r for r in table.to_pylist()}
    assert [r["run_id"] for r in table.to_pylist()] == ["fs-slow", "idmr", "base", "worse"]
    assert [r["rank"] for r in table.to_pylist()] == [1, 2, 3, 4]
    assert rows["fs-slow"]["fuel_saved_pct"] == pytest.approx(100 * (1 - 40.0 / 50.0))  # 20 %
    assert rows["worse"]["fuel_saved_pct"] == pytest.approx(100 * (1 - 40.0 / 32.0))  # -25 %
    assert rows["base"]["fuel_saved_pct"] == pytest.approx(0.0)
    assert rows["fs-slow"]["throughput_change_pct"] == pytest.approx(-15.0)
    assert rows["idmr"]["speed_change_pct"] == pytest.approx(-15.0)
    assert rows["fs-slow"]["speed_change_pct"] == pytest.approx(-5.0)
    assert all(r["baseline_run_id"] == "base" for r in rows.values())
    assert rows["fs-slow"]["safety_rate_pct"] == 100.0  # extra columns pass through


def test_drops_of_more_than_ten_percent_are_flagged(con):
    rows = {r["run_id"]: r for r in leaderboard(con, run_kpis(ROWS), "i210", "fleet-mix-v1").to_pylist()}
    assert (rows["fs-slow"]["inflow_drop"], rows["fs-slow"]["speed_drop"]) == (True, False)
    assert (rows["idmr"]["inflow_drop"], rows["idmr"]["speed_drop"]) == (False, True)
    assert (rows["worse"]["inflow_drop"], rows["worse"]["speed_drop"]) == (False, False)
    exactly_ten = run_kpis([ROWS[0], ("ten", "i210", "fleet-mix-v1", "x", False, 41.0, 1800.0, 9.0, 1.0)])
    ten = {r["run_id"]: r for r in leaderboard(con, exactly_ten, "i210", "fleet-mix-v1").to_pylist()}["ten"]
    assert (ten["inflow_drop"], ten["speed_drop"]) == (False, False)  # "more than" 10 %
    stricter = {r["run_id"]: r for r in leaderboard(con, run_kpis(ROWS), "i210", "fleet-mix-v1",
                                                    drop_threshold_pct=4.0).to_pylist()}
    assert stricter["fs-slow"]["speed_drop"] is True


def test_without_a_baseline_comparisons_are_null(con):
    table = leaderboard(con, run_kpis(ROWS[1:4]), "i210", "fleet-mix-v1")
    assert table.num_rows == 3
    assert all(r["fuel_saved_pct"] is None and r["inflow_drop"] is None for r in table.to_pylist())


def test_other_scenarios_and_distributions_are_left_out_and_a_relation_is_accepted(con):
    rel = con.from_arrow(run_kpis(ROWS))
    table = leaderboard(con, rel, "i210", "all-rav4-2019")
    assert table.column("run_id").to_pylist() == ["other-dist"]


def test_missing_columns_are_named(con):
    with pytest.raises(InvalidInput) as info:
        leaderboard(con, pa.table({"run_id": ["a"]}), "i210", "fleet-mix-v1")
    assert {p.column for p in info.value.problems} >= {"is_baseline", "fuel_economy_mpg"}
