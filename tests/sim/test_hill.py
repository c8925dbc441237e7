"""The grade profile and ``hill-1lane-v1`` on the numpy engine: road_grade written, dynamics untouched."""

from __future__ import annotations

import dataclasses

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest

from wavebench.core import provenance
from wavebench.core.scenarios import FLAT, SCENARIOS, GradeProfile, elevation_at, get_scenario, grade_at
from wavebench.core.trajectory import SCHEMA
from wavebench.pipeline.provenance import scenario_fit
from wavebench.sim.failsafe import SafetyBounds
from wavebench.sim.run import simulate

HILL = "hill-1lane-v1"

#: Hashes of the scenarios defined before grade existed, computed before the grade field was
#: added: a flat profile must leave them as they were (records written since still fit).
PINNED_HASHES = {
    "ring-22-v1": "0f10bd63dd62d4e6",
    "highway-1lane-v1": "3d8ed4e5848cc963",
    "i210-5lane-v1": "04b49723dc570a08",
}

#: [m] the hill's stretches: (start, end, grade).
STRETCHES = ((0.0, 600.0, 0.0), (600.0, 1100.0, 0.03), (1100.0, 1300.0, 0.0), (1300.0, 1800.0, -0.03),
             (1800.0, 2800.0, 0.0))


def test_existing_scenarios_keep_their_hashes() -> None:
    for scenario_id, expected in PINNED_HASHES.items():
        scenario = get_scenario(scenario_id)
        assert scenario.grade.flat
        assert provenance.scenario_hash(scenario) == expected, scenario_id


def test_grade_is_part_of_the_hash_unless_flat() -> None:
    hill = get_scenario(HILL)
    steeper = dataclasses.replace(hill, grade=GradeProfile(((600.0, 0.04), (1100.0, 0.0))))
    flattened = dataclasses.replace(hill, grade=FLAT)
    zeros = dataclasses.replace(hill, grade=GradeProfile(((600.0, 0.0),)))  # flat, spelled out
    hashes = {provenance.scenario_hash(s) for s in (hill, steeper, flattened)}
    assert len(hashes) == 3
    assert provenance.scenario_hash(zeros) == provenance.scenario_hash(flattened)


def test_grade_profile_is_piecewise_constant_and_elevation_its_integral() -> None:
    profile = GradeProfile(((100.0, 0.02), (300.0, -0.01)))
    x = np.array([[-5.0, 0.0, 99.9], [100.0, 299.9, 300.0], [500.0, 1e6, 200.0]])
    np.testing.assert_array_equal(profile.at(x), [[0, 0, 0], [0.02, 0.02, -0.01], [-0.01, -0.01, 0.02]])
    assert profile.at(150.0).shape == ()
    np.testing.assert_allclose(profile.elevation([0.0, 100.0, 200.0, 300.0, 500.0]), [0, 0, 2.0, 4.0, 2.0])
    # Numerically integrating the grade gives the elevation.
    xs = np.linspace(0.0, 600.0, 600_001)
    np.testing.assert_allclose(np.cumsum(profile.at(xs[:-1]) * np.diff(xs))[-1], profile.elevation(600.0),
                               atol=1e-6)
    assert FLAT.flat and not FLAT.at(np.arange(4.0)).any() and not FLAT.elevation(7.0)


@pytest.mark.parametrize("breaks", [
    ((100.0, 0.02), (100.0, 0.0)),  # starts must increase
    ((300.0, 0.02), (100.0, 0.0)),
    ((-1.0, 0.02),),
    ((100.0, 1.72),),  # 3 % given in degrees
    ((100.0, float("nan")),),
])
def test_grade_profile_refuses_bad_breakpoints(breaks) -> None:
    with pytest.raises(ValueError, match="GradeProfile"):
        GradeProfile(breaks)


def test_scenarios_refuse_a_grade_they_cannot_hold() -> None:
    hill = get_scenario(HILL)
    with pytest.raises(ValueError, match="before the road's end"):
        dataclasses.replace(hill, grade=GradeProfile(((2800.0, 0.01),)))
    with pytest.raises(ValueError, match="ring must be flat"):
        dataclasses.replace(get_scenario("ring-22-v1"), grade=GradeProfile(((10.0, 0.01),)))


def test_hill_is_the_highway_over_a_hill() -> None:
    hill, highway = get_scenario(HILL), get_scenario("highway-1lane-v1")
    assert HILL in SCENARIOS and "hill" in hill.tags and "3 %" in hill.title
    for name in ("kind", "lanes", "dt", "warmup", "horizon", "domain", "inflow_veh_per_hour_per_lane",
                 "entry_speed", "vehicle_length"):
        assert getattr(hill, name) == getattr(highway, name), name
    assert hill.length == highway.length
    assert [s.speed_limit for s in hill.segments] == [30.0] * 5 + [6.0]
    for start, end, grade in STRETCHES:
        xs = np.linspace(start, end, 50, endpoint=False)
        np.testing.assert_array_equal(grade_at(hill, xs), np.full(50, grade))
    assert elevation_at(hill, 1200.0) == pytest.approx(15.0) and elevation_at(hill, 2800.0) == pytest.approx(0.0)
    # The measured domain holds both slopes, and every grade breakpoint is a segment boundary.
    lo, hi = hill.domain
    assert lo <= 600.0 and hi >= 1800.0
    assert set(hill.grade.starts()) <= set(hill.segment_starts())


@pytest.fixture(scope="module")
def hill_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("hill") / "hill.parquet"
    info = simulate(HILL, controller="follower-stopper", penetration=0.1, duration=150.0, out=out, seed=1)
    return info, out


def test_numpy_engine_writes_the_profiles_grade(hill_run) -> None:
    info, out = hill_run
    t = pq.read_table(out)
    assert t.schema.equals(SCHEMA) and t.num_rows == info.rows > 0
    d = t.to_pandas()
    np.testing.assert_array_equal(d.road_grade, grade_at(get_scenario(HILL), d.x.to_numpy()))
    by_edge = d.groupby("edge_id").road_grade.agg(["min", "max"])
    assert (by_edge.loc["uphill"] == 0.03).all() and (by_edge.loc["downhill"] == -0.03).all()
    for flat in ("approach", "crest", "exit", "bottleneck"):
        assert (by_edge.loc[flat] == 0).all(), flat
    assert d.speed.min() >= 0 and d.headway.min() >= SafetyBounds().min_gap - 1e-9
    assert d.x.max() > get_scenario(HILL).domain[1]  # traffic crossed the whole hill


def test_grade_does_not_change_the_dynamics(hill_run, tmp_path) -> None:
    # The IDM and the controllers have no grade term: the hill's traffic is the highway's.
    _, out = hill_run
    flat = tmp_path / "highway.parquet"
    simulate("highway-1lane-v1", controller="follower-stopper", penetration=0.1, duration=150.0, out=flat, seed=1)
    cols = ["time_step", "id", "x", "speed", "headway", "target_accel_with_noise_with_failsafe"]
    assert pq.read_table(out, columns=cols).equals(pq.read_table(flat, columns=cols))
    assert not pq.read_table(flat, columns=["road_grade"]).column(0).to_numpy().any()


def test_hill_run_carries_its_scenario_and_fits_it(hill_run) -> None:
    _, out = hill_run
    hill = get_scenario(HILL)
    record = provenance.read(out)
    assert record["scenario_id"] == HILL and record["scenario_hash"] == provenance.scenario_hash(hill)
    with duckdb.connect() as con:
        assert scenario_fit(con, str(out), hill, hill.dt, "hill.parquet") == []
        # The highway's run has the wrong edges for the hill, and vice versa.
        problems = scenario_fit(con, str(out), get_scenario("highway-1lane-v1"), hill.dt, "hill.parquet")
        assert [p.column for p in problems] == ["edge_id"]


def test_a_grade_that_does_not_follow_the_profile_does_not_fit(hill_run, tmp_path) -> None:
    _, out = hill_run
    hill = get_scenario(HILL)
    table = pq.read_table(out)
    index = table.schema.get_field_index("road_grade")
    grade = table["road_grade"].to_numpy()
    with duckdb.connect() as con:
        for name, wrong in (("degrees", np.degrees(np.arctan(grade))), ("flipped", -grade),
                            ("percent", 100 * grade)):
            path = tmp_path / f"{name}.parquet"
            pq.write_table(table.set_column(index, "road_grade", [wrong]), path)
            problems = scenario_fit(con, str(path), hill, hill.dt, path.name)
            assert [p.column for p in problems] == ["road_grade"], name
            assert "rise over run" in problems[0].message
        # No grade written at all is the contract's "absent": not judged.
        path = tmp_path / "absent.parquet"
        pq.write_table(table.set_column(index, "road_grade", [np.zeros_like(grade)]), path)
        assert scenario_fit(con, str(path), hill, hill.dt, path.name) == []
