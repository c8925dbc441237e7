"""The SUMO backend against real SUMO (netconvert + libsumo): network, trajectory, invariants."""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np
import pyarrow.parquet as pq
import pytest

from wavebench.core import provenance
from wavebench.core.scenarios import SCENARIOS, get_scenario
from wavebench.core.trajectory import SCHEMA, vehicle_type_from_id
from wavebench.core.version import VERSION
from wavebench.sim import sumo
from wavebench.sim.car_following import IDMParams
from wavebench.sim.controllers.follower_stopper import FollowerStopperParams
from wavebench.sim.engine import EngineParams
from wavebench.sim.failsafe import SafetyBounds
from wavebench.sim.provenance import overrides_from_record
from wavebench.sim.sumo.backend import sumo_version
from wavebench.sim.sumo.demand import arrivals
from wavebench.sim.sumo.network import build_network, read_lanes
from wavebench.sim.trajectory import read_table

pytestmark = pytest.mark.sumo


def test_sumo_is_available() -> None:
    assert sumo.available()
    assert sumo.require_libsumo().__name__ == "libsumo"


def test_missing_libsumo_gives_install_hint(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "libsumo" else real(name, *a))
    assert not sumo.available()
    with pytest.raises(sumo.SumoUnavailable, match=r"pip install wavebench\[sumo\]"):
        sumo.run("ring-22-v1", duration=1.0, out=tmp_path / "t.parquet")


@pytest.mark.parametrize("scenario_id", sorted(SCENARIOS))
def test_network_has_the_scenarios_length_and_lanes(scenario_id: str, tmp_path) -> None:
    scenario = get_scenario(scenario_id)
    net = build_network(scenario, tmp_path)
    lengths, lane_y = read_lanes(net.path)
    assert not [lane for lane in lengths if lane.startswith(":")]  # no junction lanes
    for e in net.edges:
        assert {lane for lane in lengths if lane.rsplit("_", 1)[0] == e} == {f"{e}_{i}" for i in range(scenario.lanes)}
    for i in range(scenario.lanes):
        total = sum(lengths[f"{e}_{i}"] for e in net.edges)
        assert total == pytest.approx(scenario.length, abs=0.05)
    if scenario.kind == "road":
        import sumolib

        sumo_net = sumolib.net.readNet(str(net.path))
        for seg, start in zip(scenario.segments, scenario.segment_starts(), strict=True):
            edge = sumo_net.getEdge(seg.id)
            assert edge.getSpeed() == pytest.approx(seg.speed_limit)
            shape = edge.getLane(0).getShape()
            assert shape[0][0] == pytest.approx(start) and shape[-1][0] == pytest.approx(start + seg.length)
        assert sorted(lane_y.values()) == sorted(net.lane_y)


@pytest.fixture(scope="module")
def ring_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ring") / "ring.parquet"
    info = sumo.run("ring-22-v1", controller="follower-stopper", penetration=0.05, duration=240.0,
                        seed=3, out=out)
    return info, pq.read_table(out)


def test_ring_trajectory_is_valid_and_collision_free(ring_run) -> None:
    info, table = ring_run
    assert table.schema.equals(SCHEMA)
    d = table.to_pandas()
    assert info.rows == len(d) == 22 * 600 and info.vehicles == 22 and info.collisions == 0
    assert (d.groupby("time_step").size() == 22).all()  # the ring keeps its 22 vehicles
    assert d.headway.notna().all() and d.headway.min() >= SafetyBounds().min_gap - 1e-6
    assert d.speed.min() >= 0.0
    assert ((d.x >= 0) & (d.x < 230.0)).all()
    assert set(d.vehicle_type) == {"human", "av"} and info.cavs == 1
    assert (d.id.map(vehicle_type_from_id) == d.vehicle_type).all()
    # Every leader is the vehicle one slot ahead on the circuit, and the follower relation is its inverse.
    last = d[d.time_step == d.time_step.max()].set_index("id")
    assert (last.loc[last.leader_id, "follower_id"].to_numpy() == last.index.to_numpy()).all()
    gap = (last.loc[last.leader_id, "x"].to_numpy() - last.x.to_numpy()) % 230.0 - 5.0
    assert np.allclose(gap, last.headway.to_numpy())


def test_sumo_executes_our_commands_exactly(ring_run) -> None:
    _, table = ring_run
    d = table.to_pandas().sort_values(["id", "time_step"])
    realized = d.realized_accel.notna()
    assert realized.sum() == 22 * 599
    # The speed change SUMO produced is the noisy, fail-safe command we set.
    assert np.allclose(d.realized_accel[realized], d.target_accel_with_noise_with_failsafe[realized], atol=1e-9)
    humans, cav = d[d.vehicle_type == "human"], d[d.vehicle_type == "av"]
    noise = (humans.target_accel_with_noise_no_failsafe - humans.target_accel_no_noise_no_failsafe).dropna()
    assert 0.08 < noise.std() < 0.12 and abs(noise.mean()) < 0.01  # seed paper: std 0.1 m/s^2
    cav_cmd = cav.dropna(subset=["target_accel_no_noise_no_failsafe"])
    assert len(cav_cmd) == 599
    assert (cav_cmd.target_accel_with_noise_no_failsafe == cav_cmd.target_accel_no_noise_no_failsafe).all()
    assert (d.target_accel_with_noise_with_failsafe.dropna() >= -SafetyBounds().max_decel - 1e-9).all()


def test_numpy_engine_parameters_are_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"lc\.politeness"):
        sumo.run("ring-22-v1", params={"lc.politeness": 0.5}, duration=1.0, out=tmp_path / "t.parquet")
    with pytest.raises(ValueError, match=r"engine\.insert_decel"):
        sumo.run("ring-22-v1", params={"engine.insert_decel": 3.0}, duration=1.0, out=tmp_path / "t.parquet")
    with pytest.raises(ValueError, match="max_deccel"):
        sumo.run("ring-22-v1", params={"failsafe.max_deccel": 5}, duration=1.0, out=tmp_path / "t.parquet")


def test_same_seed_same_trajectory_other_seed_differs(tmp_path) -> None:
    paths = [tmp_path / f"{k}.parquet" for k in range(3)]
    for path, seed in zip(paths, (7, 7, 8), strict=True):
        sumo.run("ring-22-v1", duration=60.0, seed=seed, out=path)
    a, b, c = (pq.read_table(p) for p in paths)
    assert a.equals(b)
    assert not a.equals(c)


def test_highway_run_with_cavs_writes_csv_in_the_schema(tmp_path) -> None:
    scenario = get_scenario("highway-1lane-v1")
    out = tmp_path / "hw.csv"
    info = sumo.run(scenario, controller="follower-stopper", params={"v_des": 20.0},
                        penetration=0.1, duration=160.0, out=out)
    table = read_table(out)
    assert table.schema.equals(SCHEMA)
    assert provenance.read(out)["engine"] == "sumo"  # the CSV's first line
    d = table.to_pandas()
    assert info.collisions == 0 and info.rows == len(d)
    assert d.speed.min() >= 0 and d.headway.dropna().min() >= 0
    # ~2215 veh/h for 160 s, minus the vehicles still waiting to enter.
    assert 85 <= info.vehicles <= 99 and info.cavs == d[d.vehicle_type == "av"].id.nunique() >= 8
    # Reference line = SUMO x: x is the edge start plus the lane position; the odometer grows.
    starts = dict(zip([s.id for s in scenario.segments], scenario.segment_starts(), strict=True))
    assert np.allclose(d.x, d.edge_id.map(starts) + d.relative_position)
    assert set(d.edge_id) <= set(starts) and (d.lane_id == 0).all()
    assert (d.sort_values(["id", "time_step"]).groupby("id").distance.diff().dropna() >= -1e-9).all()
    first = d.sort_values("time_step").groupby("id").first()
    assert np.allclose(first.speed, scenario.entry_speed)


def test_leaders_are_the_next_vehicle_in_the_lane_on_a_multilane_road(tmp_path) -> None:
    # Our vectorised leader search on a 3-lane road where humans overtake slow CAVs (SUMO's LC2013).
    base = get_scenario("i210-5lane-v1")
    scenario = dataclasses.replace(base, id="i210-3lane-test", lanes=3)
    workdir = tmp_path / "work"
    out = tmp_path / "i210.parquet"
    sumo.run(scenario, controller="follower-stopper", params={"v_des": 10.0}, penetration=0.1,
                 duration=150.0, out=out, workdir=workdir)
    d = pq.read_table(out).to_pandas()
    assert (workdir / "net.net.xml").is_file() and d.lane_id.nunique() == 3
    assert d.groupby("id").lane_id.nunique().max() > 1  # SUMO changed lanes
    last = d[d.time_step == d.time_step.max()]
    by_id = last.set_index("id")
    with_leader = last[last.leader_id.notna()]
    assert len(with_leader) > 50
    same_lane = by_id.loc[with_leader.leader_id, "lane_id"].to_numpy() == with_leader.lane_id.to_numpy()
    ahead = by_id.loc[with_leader.leader_id, "x"].to_numpy() > with_leader.x.to_numpy()
    assert same_lane.all() and ahead.all()
    assert np.allclose(by_id.loc[with_leader.leader_id, "x"].to_numpy() - with_leader.x - 5.0, with_leader.headway)


def test_trajectory_carries_the_runs_provenance(ring_run) -> None:
    info, _ = ring_run
    record = provenance.read(info.out)
    scenario = get_scenario("ring-22-v1")
    assert record["format"] == provenance.FORMAT and record["scenario_id"] == "ring-22-v1"
    assert record["scenario_hash"] == provenance.scenario_hash(scenario)
    assert record["engine"] == "sumo" and record["wavebench_version"] == VERSION
    assert record["engine_version"] == sumo_version(sumo.require_libsumo())
    assert record["engine_version"].startswith("SUMO ")
    assert record["controller"] == "follower-stopper" and record["controller_source_hash"] is None
    assert record["params"] == dataclasses.asdict(FollowerStopperParams())
    assert record["penetration"] == 0.05 and record["seed"] == 3
    assert record["duration"] == 240.0 and record["dt"] == scenario.dt
    settings = record["settings"]
    assert settings["human_model"] == "idm" and settings["human"] == dataclasses.asdict(IDMParams())
    assert settings["failsafe"] == dataclasses.asdict(SafetyBounds())
    assert settings["engine"] == dataclasses.asdict(EngineParams())
    assert "lc" not in settings  # SUMO's LC2013 changes lanes, not MOBIL


def test_provenance_records_overrides_and_runs_the_experiment_again(tmp_path) -> None:
    params = {"v_des": 4.0, "human.T": 1.2, "failsafe.max_decel": 6.0, "engine.noise_std": 0.2}
    first, again = tmp_path / "first.parquet", tmp_path / "again.parquet"
    sumo.run("ring-22-v1", controller="follower-stopper", penetration=0.1, params=params, seed=5,
             duration=20.0, out=first)
    record = provenance.read(first)
    assert record["params"]["v_des"] == 4.0 and record["settings"]["human"]["T"] == 1.2
    assert record["settings"]["failsafe"]["max_decel"] == 6.0 and record["settings"]["engine"]["noise_std"] == 0.2
    assert record["penetration"] == 0.1 and record["seed"] == 5 and record["duration"] == 20.0
    sumo.run(record["scenario_id"], controller=record["controller"], penetration=record["penetration"],
             params=overrides_from_record(record), seed=record["seed"], duration=record["duration"], out=again)
    assert pq.read_table(first).equals(pq.read_table(again))
    assert provenance.read(again) == record


def test_arrivals_follow_the_jittered_inflow_of_the_numpy_engine() -> None:
    t, lane = arrivals(5, 2050.0, 3600.0, 0.5, np.random.default_rng(0))
    headway = 3600.0 / 2050.0
    assert (np.diff(t) >= 0).all() and set(lane.tolist()) == set(range(5))
    assert t[:5] == pytest.approx(np.arange(5) / 5 * headway)  # lanes start phased as in sim.inflow
    for k in range(5):
        gaps = np.diff(t[lane == k]) / headway
        assert gaps.min() >= 0.5 - 1e-9 and gaps.max() <= 1.5 + 1e-9
        assert gaps.mean() == pytest.approx(1.0, abs=0.015)  # the mean rate (std of the mean: 0.006)
    plain, _ = arrivals(5, 2050.0, 60.0, 0.0, np.random.default_rng(0))
    assert np.diff(plain) == pytest.approx(np.full(len(plain) - 1, headway / 5))


def test_cavs_are_chosen_in_entry_order_over_all_lanes(tmp_path) -> None:
    # Every 10th vehicle to enter is a CAV, whatever the lane, so every lane carries CAVs.
    out = tmp_path / "i210.parquet"
    info = sumo.run("i210-5lane-v1", controller="follower-stopper", params={"v_des": 5.0}, penetration=0.1,
                    duration=120.0, out=out)
    d = pq.read_table(out, columns=["time_step", "id", "lane_id", "vehicle_type"]).to_pandas()
    first = d.sort_values("time_step", kind="stable").groupby("id", sort=False).first()
    assert info.vehicles == len(first) and info.cavs == int((first.vehicle_type == "av").sum())
    assert info.cavs == round(0.1 * info.vehicles)
    assert set(first[first.vehicle_type == "av"].lane_id) == set(range(5))
    assert (d.groupby("id").lane_id.nunique()[first[first.vehicle_type == "av"].index] == 1).all()  # CAVs keep their lane
