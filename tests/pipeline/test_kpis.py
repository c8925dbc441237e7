"""KPI values on hand-built trajectories, each checked against a figure computed here by hand or
with the energy package's Python functions (the same code the SQL functions call)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wavebench.core.errors import TrajectoryError
from wavebench.core.scenarios import get_scenario
from wavebench.core.trajectory import SCHEMA
from wavebench.core.units import METERS_PER_MILE
from wavebench.energy.distributions import DISTRIBUTIONS, assign_models
from wavebench.energy.fuel_models import (
    ENERGY_VERSION,
    fuel_rate_by_model,
    gallons_per_gram,
    infeasible_by_model,
    power_by_model,
)
from wavebench.pipeline.kpis import QUERY_VERSION, RUN_ORDER, KpiParams, compute_kpis
from wavebench.sim.controllers.follower_stopper import FollowerStopperParams, thresholds

DT = 0.4  # [s]
CHECKS = json.loads((Path(__file__).resolve().parents[2] / "energy" / "data" / "families" / "pfm-v1.json").read_text())["checks"]


def vehicle(vid: str, t: np.ndarray, x: np.ndarray, v: np.ndarray, *, a: np.ndarray | None = None,
            vehicle_type: str = "human", lane: np.ndarray | int = 0, edge: np.ndarray | str = "main",
            headway: np.ndarray | float | None = None, leader: str | None = None,
            rel_speed: np.ndarray | float | None = None) -> dict[str, list]:
    """Rows of one vehicle as column lists; absent quantities are null, as in our own files."""
    n = len(t)

    def full(value, default=None):
        if value is None:
            return [default] * n
        return list(np.broadcast_to(np.asarray(value, dtype=object), (n,)))

    return {
        "time_step": list(map(float, t)), "id": [vid] * n, "x": list(map(float, x)), "speed": list(map(float, v)),
        "realized_accel": full(a, 0.0), "vehicle_type": [vehicle_type] * n, "lane_id": full(lane),
        "edge_id": full(edge), "headway": full(headway), "leader_id": full(leader),
        "leader_rel_speed": full(rel_speed), "distance": list(map(float, x - x[0])),
    }


def write_run(path: Path, *vehicles: dict[str, list]) -> Path:
    """Write vehicles as one Parquet file in the schema (missing columns null)."""
    columns = {}
    n = sum(len(v["id"]) for v in vehicles)
    for field in SCHEMA:
        if field.name in vehicles[0]:
            values = [x for v in vehicles for x in v[field.name]]
            values = [None if x is None else (x.item() if hasattr(x, "item") else x) for x in values]
            columns[field.name] = pa.array(values, type=field.type)
        else:
            columns[field.name] = pa.nulls(n, field.type)
    pq.write_table(pa.table(columns, schema=SCHEMA), path)
    return path


def cruise(vid: str, speed: float, steps: int, x0: float = 0.0, t0: float = 0.0, **kw) -> dict[str, list]:
    t = t0 + np.arange(steps) * DT
    return vehicle(vid, t, x0 + speed * (t - t0), np.full(steps, speed), a=np.zeros(steps), **kw)


def test_constant_speed_mpg_is_the_models_mpg_and_the_published_check(tmp_path):
    check = next(r for r in CHECKS if r["class"] == "compact-sedan" and "mpg" in r)
    v = float(check["v"])
    result = compute_kpis(write_run(tmp_path / "run.parquet", cruise("human_1", v, 60)))
    fuel_gps = float(fuel_rate_by_model(["pfm-v1/compact-sedan"], np.array([v]), np.array([0.0]))[0])
    expected = (v / METERS_PER_MILE) / (fuel_gps * gallons_per_gram("pfm-v1/compact-sedan"))
    got = result.summary["fuel_economy_mpg"]["all-compact-sedan"]
    assert got == pytest.approx(expected, rel=1e-9)
    assert round(got, 2) == check["mpg"]
    assert fuel_gps == pytest.approx(check["fuel_rate_gps"], abs=1e-6)
    assert result.summary["vehicles_counted"] == 1
    assert result.summary["avg_speed_m_per_s"] == pytest.approx(v)
    assert result.summary["distance_weighted_speed_m_per_s"] == pytest.approx(v)
    assert result.summary["vmt_miles"] == pytest.approx(v * 59 * DT / METERS_PER_MILE)
    assert result.query_version == QUERY_VERSION == result.summary["query_version"]
    assert result.energy_version == ENERGY_VERSION and ENERGY_VERSION.startswith("pfm-v1.")


def test_stop_and_go_fuel_integrates_rate_over_steps_and_costs_more_than_cruising(tmp_path):
    steps = 200
    t = np.arange(steps) * DT
    v = 8.0 + 7.0 * np.sin(2 * np.pi * t / 20.0)  # [m/s] between 1 and 15 m/s, a 20 s wave
    a = 7.0 * 2 * np.pi / 20.0 * np.cos(2 * np.pi * t / 20.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    result = compute_kpis(write_run(tmp_path / "run.parquet", vehicle("human_1", t, x, v, a=a)))
    model = "pfm-v1/midsize-suv"
    rate = fuel_rate_by_model([model] * steps, v, a)
    fuel_g = float(np.sum(rate[:-1] * DT))  # each sample stands for the step to the next one
    expected = (x[-1] / METERS_PER_MILE) / (fuel_g * gallons_per_gram(model))
    got = result.summary["fuel_economy_mpg"]["all-midsize-suv"]
    assert got == pytest.approx(expected, rel=1e-9)
    mean_v = x[-1] / (t[-1] - t[0])
    cruising = (mean_v / METERS_PER_MILE) / (
        float(fuel_rate_by_model([model], np.array([mean_v]), np.array([0.0]))[0]) * gallons_per_gram(model))
    assert got < cruising
    per_vehicle = result.tables["vehicle_energy"].to_pylist()
    suv = next(r for r in per_vehicle if r["distribution_id"] == "all-midsize-suv")
    assert suv["fuel_g"] == pytest.approx(fuel_g, rel=1e-9)
    # The by-time profile integrates power the same way.
    power = power_by_model([model] * steps, v, a)
    profile = compute_kpis(tmp_path / "run.parquet", params=KpiParams(distribution_id="all-midsize-suv"))
    by_time = profile.tables["metrics_by_time"].to_pylist()
    last_bin = by_time[-1]
    cumulative = np.concatenate([[0.0], np.cumsum(power[:-1] * DT)])
    in_last = (np.floor(t / 10.0) == last_bin["bin"])
    assert last_bin["cumulative_energy_mean_j"] == pytest.approx(float(np.mean(cumulative[in_last])), rel=1e-9)
    assert last_bin["speed_mean_m_per_s"] == pytest.approx(float(np.mean(v[in_last])), rel=1e-9)


def test_network_fuel_economy_is_a_ratio_of_sums_and_short_vehicles_do_not_count(tmp_path):
    fast, slow = cruise("human_1", 25.0, 50), cruise("human_2", 10.0, 100, x0=3.0)
    barely = cruise("human_3", 5.0, 8)  # 8 samples: not counted
    result = compute_kpis(write_run(tmp_path / "run.parquet", fast, slow, barely))
    model = "pfm-v1/light-duty-pickup"
    gpg = gallons_per_gram(model)
    miles, gallons = 0.0, 0.0
    for speed, steps in ((25.0, 50), (10.0, 100)):
        rate = float(fuel_rate_by_model([model], np.array([speed]), np.array([0.0]))[0])
        miles += speed * (steps - 1) * DT / METERS_PER_MILE
        gallons += rate * (steps - 1) * DT * gpg
    assert result.summary["fuel_economy_mpg"]["all-light-duty-pickup"] == pytest.approx(miles / gallons, rel=1e-9)
    assert result.summary["vehicles_counted"] == 2
    rows = [r for r in result.tables["vehicle_energy"].to_pylist() if r["distribution_id"] == "all-light-duty-pickup"]
    assert {r["id"]: r["counted"] for r in rows} == {"human_1": True, "human_2": True, "human_3": False}
    hist = [r for r in result.tables["hist_mpg"].to_pylist() if r["distribution_id"] == "all-light-duty-pickup"]
    assert sum(r["vehicles"] for r in hist) == 2
    assert all(r["bin_hi_mpg"] - r["bin_lo_mpg"] == pytest.approx(2.0) for r in hist)


def test_local_fuel_economy_keeps_cavs_and_their_direct_followers(tmp_path):
    cav = cruise("av_1", 20.0, 40, x0=100.0, vehicle_type="av")
    follower = cruise("human_1", 20.0, 40, x0=70.0, headway=25.0, leader="av_1", rel_speed=0.0)
    elsewhere = cruise("human_2", 12.0, 40, x0=0.0, lane=1)
    result = compute_kpis(write_run(tmp_path / "run.parquet", cav, follower, elsewhere))
    model = "pfm-v1/rav4-2019"
    rate = float(fuel_rate_by_model([model], np.array([20.0]), np.array([0.0]))[0])
    assert result.summary["local_fuel_economy_mpg"]["all-rav4-2019"] == pytest.approx(
        (20.0 / METERS_PER_MILE) / (rate * gallons_per_gram(model)), rel=1e-9)
    fleet = result.summary["fuel_economy_mpg"]["fleet-mix-v1"]
    assert fleet is not None and fleet != result.summary["local_fuel_economy_mpg"]["fleet-mix-v1"]


def test_infeasible_samples_follow_the_published_check(tmp_path):
    check = next(r for r in CHECKS if r.get("infeasible"))
    steps = 20
    t = np.arange(steps) * DT
    hard = vehicle("truck_1", t, check["v"] * t, np.full(steps, float(check["v"])),
                   a=np.full(steps, float(check["a"])), vehicle_type="truck")
    result = compute_kpis(write_run(tmp_path / "run.parquet", hard))
    assert result.summary["percent_infeasible"][f"all-{check['class']}"] == pytest.approx(100.0)
    assert result.summary["percent_infeasible"]["all-compact-sedan"] < 100.0


def minimum_gap_by_integration(h: float, v_l: float, v_e: float, b_l: float, b_e: float) -> float:
    """Brute force: step both vehicles' braking finely and keep the smallest gap seen."""
    t = np.linspace(0.0, max(v_l / b_l, v_e / b_e), 200_001)
    x_l = np.where(t < v_l / b_l, v_l * t - b_l * t * t / 2, v_l * v_l / (2 * b_l))
    x_e = np.where(t < v_e / b_e, v_e * t - b_e * t * t / 2, v_e * v_e / (2 * b_e))
    return float(np.min(h + x_l - x_e))


@pytest.mark.parametrize(("h", "v_l", "v_e", "b_l", "b_e"), [
    (20.0, 15.0, 15.0, 2.0, 1.0),  # same speed: the ego needs twice the leader's stopping distance
    (10.0, 20.0, 10.0, 2.0, 1.0),  # ego stops first: the gap never shrinks below the headway
    (80.0, 10.0, 20.0, 2.0, 1.0),  # leader stops first, ego still rolling
    (5.0, 16.0, 20.0, 1.0, 2.0),   # ego brakes harder: closest approach while both move
])
def test_safety_value_is_the_smallest_gap_of_the_braking_manoeuvre(tmp_path, h, v_l, v_e, b_l, b_e):
    steps = 12
    leader = cruise("human_2", v_l, steps, x0=100.0)
    ego = vehicle("human_1", np.arange(steps) * DT, np.full(steps, 100.0 - 5.0 - h), np.full(steps, v_e),
                  headway=h, leader="human_2", rel_speed=v_l - v_e)
    params = KpiParams(leader_decel_mps2=b_l, ego_decel_mps2=b_e)
    result = compute_kpis(write_run(tmp_path / "run.parquet", leader, ego), params=params)
    expected = minimum_gap_by_integration(h, v_l, v_e, b_l, b_e)
    assert result.summary["worst_safety_value_m"] == pytest.approx(expected, abs=1e-6)
    assert result.summary["safety_rate_pct"] == (100.0 if expected > 0 else 0.0)
    assert result.tables["safety"].column("n_samples")[0].as_py() == steps  # the leader has no leader


def test_two_vehicles_with_a_known_gap_give_their_time_gap_and_safety_value(tmp_path):
    steps = 15
    leader = cruise("human_2", 15.0, steps, x0=200.0)
    ego = cruise("av_1", 15.0, steps, x0=175.0, vehicle_type="av", headway=20.0, leader="human_2", rel_speed=0.0)
    result = compute_kpis(write_run(tmp_path / "run.parquet", leader, ego))
    # h + v^2 / (2 * 2) - v^2 / (2 * 1) with h = 20 m, v = 15 m/s
    assert result.summary["worst_safety_value_m"] == pytest.approx(20.0 + 225.0 / 4 - 225.0 / 2)
    assert result.summary["safety_rate_pct"] == 0.0
    metrics = {r["vehicle_group"]: r for r in result.tables["vehicle_metrics"].to_pylist()}
    assert metrics["av"]["time_gap_mean_s"] == pytest.approx(20.0 / 15.0)
    assert metrics["av"]["space_gap_max_m"] == pytest.approx(20.0)
    assert metrics["all"]["n_samples"] == 2 * steps and metrics["av"]["n_samples"] == steps
    hist = result.tables["hist_time_gap"].to_pylist()
    assert len(hist) == 1 and hist[0]["bin_lo_s"] == pytest.approx(1.3) and hist[0]["samples"] == steps


def test_a_lane_change_is_counted_once_and_an_edge_change_not_at_all(tmp_path):
    steps = 20
    changer = cruise("human_1", 10.0, steps, lane=np.where(np.arange(steps) < 8, 0, 1))
    next_edge = cruise("human_2", 10.0, steps, x0=50.0, lane=np.where(np.arange(steps) < 10, 2, 0),
                       edge=np.where(np.arange(steps) < 10, "a", "b"))
    result = compute_kpis(write_run(tmp_path / "run.parquet", changer, next_edge))
    row = result.tables["lane_changes"].to_pylist()[0]
    assert row["lane_changes"] == 1 and row["vehicles"] == 2
    assert result.summary["lane_changes_per_100_veh"] == pytest.approx(50.0)


def test_warmup_horizon_and_domain_filters_are_respected(tmp_path):
    steps = 100
    t = np.arange(steps) * DT
    x = 10.0 * t
    # 30 m/s before the warm-up (t < 8 s) and beyond the horizon (t > 32 s), 10 m/s inside.
    v = np.where((t < 8.0) | (t > 32.0), 30.0, 10.0)
    params = KpiParams(warmup_s=8.0, t_max_s=32.0, x_min_m=0.0, x_max_m=300.0)
    result = compute_kpis(write_run(tmp_path / "run.parquet", vehicle("human_1", t, x, v)), params=params)
    inside = (t >= 8.0) & (t <= 32.0) & (x <= 300.0)
    assert result.summary["avg_speed_m_per_s"] == pytest.approx(10.0)
    assert result.tables["safety"].column("n_samples")[0].as_py() == 0
    assert result.tables["vehicle_metrics"].to_pylist()[0]["n_samples"] == int(inside.sum())
    assert result.summary["window"]["warmup_s"] == 8.0 and result.summary["window"]["x_max_m"] == 300.0


def test_without_a_scenario_the_whole_run_and_road_are_measured(tmp_path):
    result = compute_kpis(write_run(tmp_path / "run.parquet", cruise("human_1", 10.0, 30, x0=42.0)))
    window = result.summary["window"]
    assert window["warmup_s"] == 0.0 and window["x_min_m"] == pytest.approx(42.0)
    assert window["x_max_m"] == pytest.approx(42.0 + 10.0 * 29 * DT)
    assert window["dt_s"] == pytest.approx(DT)
    assert result.summary["n_rows"] == 30


def test_scenario_parameters_come_from_its_definition():
    scenario = get_scenario("i210-5lane-v1")
    params = KpiParams.for_scenario(scenario)
    assert (params.warmup_s, params.x_min_m, params.x_max_m) == (scenario.warmup, *scenario.domain)
    assert params.t_max_s == scenario.warmup + scenario.horizon
    assert KpiParams.for_scenario(None) == KpiParams()
    with pytest.raises(ValueError, match="time_gap_bin_s"):
        KpiParams(time_gap_bin_s=0.0)
    with pytest.raises(ValueError, match="x_max_m"):
        KpiParams(x_min_m=5.0, x_max_m=1.0)


def test_throughput_and_per_minute_flow_count_entries_after_the_warmup(tmp_path):
    # Vehicles enter the domain (x >= 100 m) at 10 m/s: one inserted every 20 s at x = 0 reaches it
    # 10 s later. The first enters during the warm-up (t = 10 s < 15 s) and is not counted.
    fleet = [cruise(f"human_{k}", 10.0, 100, x0=0.0, t0=20.0 * k) for k in range(5)]
    params = KpiParams(warmup_s=15.0, x_min_m=100.0, x_max_m=10_000.0, flow_bin_s=60.0)
    result = compute_kpis(write_run(tmp_path / "run.parquet", *fleet), params=params)
    entries = [30.0, 50.0, 70.0, 90.0]  # [s] times of first sample with x >= 100 m
    assert result.summary["vehicles_entered"] == 4
    assert result.summary["throughput_veh_per_hour"] == pytest.approx(4 * 3600.0 / (entries[-1] - entries[0]))
    flow = result.tables["flow_by_minute"].to_pylist()
    assert [r["vehicles_in"] for r in flow][:2] == [3, 1]  # [15, 75) s and [75, 135) s
    assert flow[0]["inflow_veh_per_hour"] == pytest.approx(3 * 60.0)
    # A vehicle leaves when its last sample inside the domain comes before the run's end:
    # vehicles 0-3 stop at 39.6, 59.6, 79.6 and 99.6 s; vehicle 4 is still there at the end.
    assert [r["vehicles_out"] for r in flow][:2] == [2, 2]


def test_follower_stopper_regions_match_the_controllers_thresholds(tmp_path):
    fs = FollowerStopperParams()
    v, v_lead = 10.0, 8.0
    dx1, dx2, dx3 = (float(d[0]) for d in thresholds(np.array([v]), np.array([v_lead]), fs))
    gaps = [dx1 - 0.1, dx1 + 0.1, dx2 + 0.1, dx3 + 0.1, dx3 + 5.0]
    steps = 12
    cavs = [cruise(f"av_{k}", v, steps, x0=1000.0 * k, vehicle_type="av", headway=g,
                   leader=f"human_{k}", rel_speed=v_lead - v) for k, g in enumerate(gaps)]
    result = compute_kpis(write_run(tmp_path / "run.parquet", *cavs))
    regions = result.tables["follower_stopper_regions"].to_pylist()
    assert [r["samples"] for r in regions] == [steps, steps, steps, 2 * steps]
    assert [r["share_pct"] for r in regions] == pytest.approx([20.0, 20.0, 20.0, 40.0])


def test_time_space_bins_per_lane(tmp_path):
    lane0 = cruise("human_1", 10.0, 50)  # 0..196 m over 0..19.6 s
    lane1 = cruise("human_2", 5.0, 50, lane=1)
    params = KpiParams(ts_time_bin_s=10.0, ts_space_bin_m=100.0)
    result = compute_kpis(write_run(tmp_path / "run.parquet", lane0, lane1), params=params)
    cells = result.tables["time_space"].to_pylist()
    assert {r["lane_id"] for r in cells} == {0, 1}
    assert sum(r["samples"] for r in cells) == 100
    lane1_cells = [r for r in cells if r["lane_id"] == 1]
    assert all(r["speed_mean_m_per_s"] == pytest.approx(5.0) for r in lane1_cells)
    assert {(r["t_start_s"], r["x_start_m"]) for r in lane1_cells} == {(0.0, 0.0), (10.0, 0.0)}


def test_a_file_outside_the_schema_is_rejected_naming_file_and_column(tmp_path):
    path = tmp_path / "partial.parquet"
    pq.write_table(pa.table({"time_step": [0.0], "id": ["human_1"]}), path)
    with pytest.raises(TrajectoryError) as info:
        compute_kpis(path)
    problems = {p.column for p in info.value.problems}
    assert {"x", "speed"} <= problems and all(p.file == "partial.parquet" for p in info.value.problems)
    not_parquet = tmp_path / "run.parquet"
    not_parquet.write_text("time_step,id\n0,a\n")
    with pytest.raises(TrajectoryError, match="not a readable Parquet"):
        compute_kpis(not_parquet)


def test_each_vehicle_gets_every_models_fuel_and_infeasible_count_as_the_python_path(tmp_path):
    # Three vehicle types with different accelerations, some beyond every model's boundary, so the
    # one-pass evaluation over all models must hand each (vehicle, model) its own sums.
    steps = 40
    t = np.arange(steps) * DT
    fleet = []
    for k, (kind, amp) in enumerate([("human", 1.0), ("human", 4.5), ("av", 2.0), ("truck", 0.5)]):
        v = 12.0 + 4.0 * np.sin(2 * np.pi * t / 16.0 + k)
        a = amp * np.cos(2 * np.pi * t / 16.0 + k)
        x = 30.0 * k + np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
        fleet.append(vehicle(f"{kind}_{k}", t, x, v, a=a, vehicle_type=kind, lane=k))
    result = compute_kpis(write_run(tmp_path / "run.parquet", *fleet))
    rows = result.tables["vehicle_energy"].to_pylist()
    assert len(rows) == 4 * len(DISTRIBUTIONS)
    by_vehicle = {f["id"][0]: f for f in fleet}
    fleet_mix = {r["id"]: r["model_id"] for r in rows if r["distribution_id"] == "fleet-mix-v1"}
    assert fleet_mix == dict(zip(by_vehicle, assign_models("fleet-mix-v1", list(by_vehicle),
                                                             [f["vehicle_type"][0] for f in fleet]), strict=True))
    infeasible_seen = 0
    for r in rows:
        f = by_vehicle[r["id"]]
        v, a = np.array(f["speed"]), np.array(f["realized_accel"], dtype=float)
        rate = fuel_rate_by_model([r["model_id"]] * steps, v, a)
        assert r["fuel_g"] == pytest.approx(float(np.sum(rate[:-1]) * DT), rel=1e-9)
        flags = int(infeasible_by_model([r["model_id"]] * steps, v, a).sum())
        assert r["infeasible_samples"] == flags
        infeasible_seen += flags
    assert 0 < infeasible_seen < len(rows) * steps


def test_lane_changes_are_counted_per_vehicle_even_side_by_side(tmp_path):
    # Two vehicles drive abreast at the same time steps: a window that mixed them up would see
    # a lane change on every step.
    steps = 30
    weaver = cruise("human_1", 10.0, steps, lane=np.where((np.arange(steps) >= 10) & (np.arange(steps) < 20), 1, 0))
    steady = cruise("human_2", 10.0, steps, x0=1.0, lane=2)
    once = cruise("human_3", 10.0, steps, x0=2.0, lane=np.where(np.arange(steps) < 5, 3, 4))
    result = compute_kpis(write_run(tmp_path / "run.parquet", weaver, steady, once))
    row = result.tables["lane_changes"].to_pylist()[0]
    assert (row["lane_changes"], row["vehicles_changing_lane"], row["vehicles"]) == (3, 2, 3)
    assert result.summary["lane_changes_per_100_veh"] == pytest.approx(100.0)


def test_every_step_is_timed(tmp_path):
    result = compute_kpis(write_run(tmp_path / "run.parquet", cruise("human_1", 10.0, 20)))
    assert list(result.timings_s) == [s.relation for s in RUN_ORDER]
    assert all(seconds >= 0.0 for seconds in result.timings_s.values())
