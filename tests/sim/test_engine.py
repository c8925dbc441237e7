"""The numpy engine end to end: contract, safety in every scenario and controller, seeds, inflow, lanes."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from wavebench.core.scenarios import SCENARIOS, get_scenario
from wavebench.core.trajectory import SCHEMA
from wavebench.sim.controllers import CONTROLLERS
from wavebench.sim.engine import Engine, EngineParams
from wavebench.sim.failsafe import SafetyBounds
from wavebench.sim.penetration import cav_mask
from wavebench.sim.run import simulate
from wavebench.sim.trajectory import TrajectoryWriter, dictionary_column, read_table

#: Short runs: long enough for rings to interact and roads to fill past their first segment.
SHORT = {"ring-22-v1": 60.0, "highway-1lane-v1": 150.0, "hill-1lane-v1": 150.0, "i210-5lane-v1": 120.0}


@pytest.mark.parametrize("scenario_id", sorted(SCENARIOS))
@pytest.mark.parametrize("controller", [None, *sorted(CONTROLLERS)])
def test_no_collisions_no_negative_speeds(tmp_path, scenario_id, controller):
    out = tmp_path / "run.parquet"
    info = simulate(scenario_id, controller=controller, penetration=0.1, duration=SHORT.get(scenario_id, 60.0),
                    out=out, seed=3)
    t = pq.read_table(out)
    assert t.schema.equals(SCHEMA)
    assert t.num_rows == info.rows > 0
    speed = t["speed"].to_numpy()
    assert (speed >= 0).all()
    headway = t["headway"].to_numpy(zero_copy_only=False)
    assert np.nanmin(headway) >= SafetyBounds().min_gap - 1e-9
    types = set(t["vehicle_type"].to_pylist())
    assert types == ({"human", "av"} if controller else {"human"})
    # Rows with a leader carry its id and relative speed; rows without have nulls in all three.
    has_leader = t["leader_id"].is_valid().to_numpy(zero_copy_only=False)
    assert (~np.isnan(headway) == has_leader).all()


def test_rows_follow_the_contract(tmp_path):
    out = tmp_path / "ring.csv"
    simulate("ring-22-v1", controller="follower-stopper", penetration=0.05, duration=8.0, out=out)
    t = read_table(out)
    df = t.to_pandas()
    assert list(df.columns) == SCHEMA.names
    assert df["time_step"].nunique() == 21 and df.groupby("time_step").size().eq(22).all()
    first = df[df.time_step == 0]
    assert first["target_accel_with_noise_with_failsafe"].isna().all()  # nothing commanded yet
    later = df[df.time_step > 0]
    assert later[["target_accel_no_noise_no_failsafe", "realized_accel"]].notna().all().all()
    # realized_accel is the backward difference of speed, as the contract defines it.
    one = df[df.id == "human_3"].sort_values("time_step")
    np.testing.assert_allclose(one.realized_accel.iloc[1:], np.diff(one.speed) / 0.4, atol=1e-9)
    # The applied command is the realised one unless the vehicle stopped inside the step.
    np.testing.assert_allclose(one.realized_accel.iloc[1:], one.target_accel_with_noise_with_failsafe.iloc[1:],
                               atol=1e-9)
    # Humans get noise, the CAV does not (default cav_noise_std = 0).
    av = later[later.vehicle_type == "av"]
    assert (av.target_accel_with_noise_no_failsafe == av.target_accel_no_noise_no_failsafe).all()
    hum = later[later.vehicle_type == "human"]
    assert (hum.target_accel_with_noise_no_failsafe != hum.target_accel_no_noise_no_failsafe).mean() > 0.99
    assert df.id.str.match(r"^(human|av)_\d+$").all() and (df.edge_id == "ring").all()
    lead = df[df.time_step == 4.0].set_index("id")
    follower_of_leader = lead.loc[lead.loc["human_3", "leader_id"], "follower_id"]
    assert follower_of_leader == "human_3"
    np.testing.assert_allclose(df.distance.max(), df.groupby("id").distance.max().max())


def test_same_seed_same_file_different_seed_different(tmp_path):
    paths = [tmp_path / f"{k}.parquet" for k in ("a", "b", "c")]
    for path, seed in zip(paths, (7, 7, 8), strict=True):
        simulate("highway-1lane-v1", controller="idm-relaxation", penetration=0.1, seed=seed, duration=40.0, out=path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    a, c = pq.read_table(paths[0]), pq.read_table(paths[2])
    assert not a.equals(c)


def test_writer_is_atomic_and_streams_in_chunks(tmp_path):
    out = tmp_path / "t.parquet"
    with pytest.raises(RuntimeError), TrajectoryWriter(out, chunk_rows=10) as w:
        w.write({"time_step": np.zeros(25), "id": ["human_0"] * 25, "x": np.arange(25.0), "speed": np.ones(25)})
        raise RuntimeError("simulation failed half-way")
    assert not out.exists() and list(tmp_path.iterdir()) == []
    with TrajectoryWriter(out, chunk_rows=10) as w:
        for k in range(3):
            w.write({"time_step": np.full(12, k * 0.4), "id": ["av_1"] * 12, "x": np.arange(12.0),
                     "speed": np.ones(12), "headway": np.where(np.arange(12) > 5, np.nan, 3.0)})
    meta = pq.ParquetFile(out).metadata
    assert meta.num_rows == 36 and meta.num_row_groups >= 2  # written in chunks, not at the end
    t = pq.read_table(out)
    assert t["headway"].null_count == 18 and t["time_step"].to_pylist()[-1] == 0.8
    with pytest.raises(ValueError, match="not trajectory columns: speeed"), TrajectoryWriter(tmp_path / "u.csv") as w:
        w.write({"speeed": np.ones(2)})


def test_dictionary_and_plain_string_columns_give_the_same_file(tmp_path):
    names = pa.array(["human_0", "av_1", "human_2"])
    codes = np.array([0, 1, 2, 1, 0, 2])
    leaders = np.array([1, -1, 0, 2, -1, 1])
    plain = {"time_step": np.repeat([0.0, 0.4], 3), "x": np.arange(6.0), "speed": np.ones(6),
             "id": [names[i].as_py() for i in codes],
             "leader_id": [None if i < 0 else names[i].as_py() for i in leaders]}
    tables = []
    for name in ("plain.parquet", "dict.parquet", "dict.csv"):
        with TrajectoryWriter(tmp_path / name, chunk_rows=4) as w:
            for part, known in ((slice(0, 2), names[:2]), (slice(2, 6), names)):
                cols = {k: v[part] for k, v in plain.items()}
                if name.startswith("dict"):
                    # The vehicle names grow between chunks, as the engine's do.
                    cols["id"] = dictionary_column(codes[part], known)
                    cols["leader_id"] = dictionary_column(leaders[part], known)
                w.write(cols)
        if name.endswith(".csv"):
            opts = pacsv.ConvertOptions(column_types=SCHEMA, strings_can_be_null=True)
            t = pacsv.read_csv(tmp_path / name, convert_options=opts)
        else:
            t = pq.read_table(tmp_path / name)
        # Read back as the contract: plain strings, not dictionaries, whatever was handed over.
        assert t.schema.equals(SCHEMA), name
        tables.append(t)
    assert tables[0].equals(tables[1])
    assert tables[1]["leader_id"].to_pylist() == tables[2]["leader_id"].to_pylist()
    assert tables[1]["leader_id"].to_pylist() == ["av_1", None, "human_0", "human_2", None, "av_1"]
    # Both chunks went into one row group, whose column chunk holds a single dictionary page.
    meta = pq.ParquetFile(tmp_path / "dict.parquet").metadata
    assert meta.num_row_groups == 1 and meta.row_group(0).column(1).has_dictionary_page


def test_memory_stays_bounded_on_a_long_five_lane_run(tmp_path):
    info = simulate("i210-5lane-v1", duration=60.0, out=tmp_path / "i.parquet", chunk_rows=5_000)
    assert pq.ParquetFile(tmp_path / "i.parquet").metadata.num_row_groups >= info.rows // 20_000


def test_cav_mask_spreads_cavs_evenly():
    m = cav_mask(100, 0.1)
    assert m.sum() == 10 and set(np.diff(np.flatnonzero(m))) == {10}
    assert cav_mask(22, 0.05).sum() == 1
    assert not cav_mask(50, 0.0).any() and cav_mask(7, 1.0).all()
    np.testing.assert_array_equal(cav_mask(np.arange(40, 60), 0.1), cav_mask(60, 0.1)[40:])
    with pytest.raises(ValueError, match="penetration"):
        cav_mask(10, 1.5)


def test_ring_cavs_and_road_cavs_follow_the_penetration():
    eng = Engine(get_scenario("ring-22-v1"), controller=_controller(), penetration=0.1)
    assert eng.cav.sum() == 2
    road = simulate("highway-1lane-v1", controller="follower-stopper", penetration=0.2, duration=60.0)
    assert road.cavs == round(road.vehicles * 0.2)


def _controller():
    from wavebench.sim.controllers import make_controller

    return make_controller("follower-stopper")


def test_inflow_respects_the_rate():
    sc = get_scenario("highway-1lane-v1")
    exact = Engine(sc, params=EngineParams(inflow_jitter=0.0))
    for _ in range(int(90 / exact.dt)):
        exact.step()
    headway = 3600.0 / sc.inflow_veh_per_hour_per_lane
    assert exact.inflow.arrived == int(90 // headway) + 1
    assert exact.inflow.inserted == exact.inflow.arrived  # the empty road takes everybody at once
    jittered = Engine(sc, seed=5)
    for _ in range(int(300 / jittered.dt)):
        jittered.step()
    expected = 300 / headway
    assert abs(jittered.inflow.arrived - expected) <= 0.1 * expected
    assert jittered.inflow.inserted + jittered.inflow.pending.sum() == jittered.inflow.arrived
    assert jittered.inflow.delayed > 0  # short headways had to wait for a safe gap
    assert (jittered.v[jittered.x < 1.0] == sc.entry_speed).all()


def test_lane_changes_happen_within_edges_on_the_five_lane_road(tmp_path):
    out = tmp_path / "i210.parquet"
    info = simulate("i210-5lane-v1", duration=150.0, out=out, seed=1)
    df = pq.read_table(out, columns=["time_step", "id", "lane_id", "edge_id", "y"]).to_pandas()
    df = df.sort_values(["id", "time_step"])
    same_vehicle = df.id.eq(df.id.shift())
    changed = same_vehicle & df.lane_id.ne(df.lane_id.shift())
    assert changed.sum() == info.lane_changes > 20
    assert (df.edge_id[changed] == df.edge_id.shift()[changed]).all()
    assert (df.lane_id.shift()[changed] - df.lane_id[changed]).abs().eq(1).all()
    assert set(df.lane_id.unique()) == set(range(5))
    np.testing.assert_allclose(df.y, df.lane_id * 3.2)


def test_i210_congests_upstream_of_the_slow_segment():
    sc = get_scenario("i210-5lane-v1")
    eng = Engine(sc, seed=2)
    slow_start = sc.segment_starts()[2]
    for _ in range(int(420 / eng.dt)):
        eng.step()
    queue = (eng.x > slow_start - 600) & (eng.x < slow_start)
    upstream = eng.x < 400
    assert eng.v[queue].mean() < 8.0  # a jam backs up from the 5 m/s segment
    assert eng.v[upstream].mean() > 20.0  # free flow upstream of the jam's tail
    assert queue.sum() > 5 * 600 / 30  # dense: more than one vehicle per 30 m per lane


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="noise_std"):
        simulate("ring-22-v1", params={"engine.noise_std": "-1"}, duration=1.0)
    with pytest.raises(ValueError, match="unknown prefix 'road'"):
        simulate("ring-22-v1", params={"road.x": "1"}, duration=1.0)
    with pytest.raises(ValueError, match="no controller"):
        simulate("ring-22-v1", params={"v_des": "4"}, duration=1.0)
    info = simulate("ring-22-v1", controller="follower-stopper", params={"v_des": "4", "human.T": "1.2"},
                    duration=2.0)
    assert info.rows == 0 and info.vehicle_updates == 22 * 5


def test_cli_simulate_writes_a_file(tmp_path):
    from typer.testing import CliRunner

    from wavebench.cli import app

    out = tmp_path / "r.parquet"
    res = CliRunner().invoke(app, ["simulate", "ring-22-v1", "--controller", "follower-stopper", "--param", "v_des=4",
                                   "--duration", "10", "--seed", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "22 vehicles" in res.output and "vehicle-updates/s" in res.output
    assert pq.read_table(out).num_rows == 22 * 26
    bad = CliRunner().invoke(app, ["simulate", "ring-22-v1", "--controller", "nope", "--out", str(out)])
    assert bad.exit_code != 0 and "unknown controller" in bad.output
    assert isinstance(pq.read_schema(out), pa.Schema)
