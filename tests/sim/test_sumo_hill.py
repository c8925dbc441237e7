"""``hill-1lane-v1`` on real SUMO: a 3-D network, and SUMO's slope written as road_grade.

SUMO's vehicle slope (``libsumo.vehicle.getSlope``, FCD ``slope``) is in degrees and is the angle
of the chord from the vehicle's back bumper to its front one (``MSVehicle::getSlope``). On our
networks, one straight 3-D lane segment per stretch of one grade, that is exactly

    tan(slope) = (z(x) - z(x - L)) / L,     L = the vehicle length (5 m),

which equals the profile's grade except within one vehicle length past a breakpoint, where it
ramps from the old grade to the new one. The tests hold SUMO to that formula to 1e-9 (both are
computed in doubles from elevations netconvert writes to 0.01 m, exact here), and to the profile
itself to 1e-9 wherever the vehicle lies wholly on one stretch.
"""

from __future__ import annotations

import dataclasses

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
import sumolib

from wavebench.core import provenance
from wavebench.core.scenarios import GradeProfile, elevation_at, get_scenario, grade_at
from wavebench.core.trajectory import SCHEMA
from wavebench.pipeline.provenance import scenario_fit
from wavebench.sim import sumo
from wavebench.sim.sumo.network import build_network

pytestmark = pytest.mark.sumo

HILL = "hill-1lane-v1"


def _lane_shapes(net_path) -> dict[str, list[tuple[float, ...]]]:
    net = sumolib.net.readNet(str(net_path))
    return {e.getID(): e.getLane(0).getShape3D() for e in net.getEdges()}


def test_hill_network_is_laid_out_in_3d(tmp_path) -> None:
    hill = get_scenario(HILL)
    net = build_network(hill, tmp_path)
    shapes = _lane_shapes(net.path)
    for seg, start in zip(hill.segments, hill.segment_starts(), strict=True):
        (x0, _, z0), (x1, _, z1) = shapes[seg.id]  # one straight segment per edge
        assert (x0, x1) == pytest.approx((start, start + seg.length))
        np.testing.assert_allclose([z0, z1], elevation_at(hill, [x0, x1]), atol=1e-9)
        assert (z1 - z0) / (x1 - x0) == pytest.approx(float(grade_at(hill, (x0 + x1) / 2)), abs=1e-12)
        assert net.lane_lengths[f"{seg.id}_0"] == pytest.approx(seg.length)  # lengths stay runs along x
    assert max(z for shape in shapes.values() for _, _, z in shape) == pytest.approx(15.0)
    # A flat scenario's network keeps its 2-D node file.
    flat = build_network(get_scenario("highway-1lane-v1"), tmp_path / "flat")
    assert " z=" not in (tmp_path / "flat" / "net.nod.xml").read_text()
    assert all(len(shape[0]) == 2 or shape[0][2] == 0 for shape in _lane_shapes(flat.path).values())


def test_a_breakpoint_inside_an_edge_becomes_a_shape_point(tmp_path) -> None:
    base = get_scenario("highway-1lane-v1")
    scenario = dataclasses.replace(base, id="grade-inside-test",
                                   grade=GradeProfile(((1000.0, 0.02), (1500.0, -0.01), (2600.0, 0.0))))
    shapes = _lane_shapes(build_network(scenario, tmp_path).path)
    np.testing.assert_allclose([(x, z) for x, _, z in shapes["highway"]], [(0, 0), (1000, 0), (1500, 10), (2500, 0)])
    np.testing.assert_allclose([(x, z) for x, _, z in shapes["bottleneck"]], [(2500, 0), (2600, -1), (2800, -1)])


@pytest.fixture(scope="module")
def sumo_hill(tmp_path_factory):
    out = tmp_path_factory.mktemp("sumo-hill") / "hill.parquet"
    # 120 s: the first vehicles are past the descent (x = 1800 m) after about 75 s.
    info = sumo.run(HILL, controller="follower-stopper", params={"v_des": 20.0}, penetration=0.1,
                    duration=120.0, seed=2, out=out)
    return info, out


def test_sumo_road_grade_is_its_slope_as_rise_over_run(sumo_hill) -> None:
    info, out = sumo_hill
    hill = get_scenario(HILL)
    table = pq.read_table(out)
    assert table.schema.equals(SCHEMA)
    d = table.to_pandas()
    assert info.collisions == 0 and d.speed.min() >= 0 and d.headway.dropna().min() >= 0
    x = d.x.to_numpy()
    length = hill.vehicle_length
    chord = (elevation_at(hill, x) - elevation_at(hill, x - length)) / length
    np.testing.assert_allclose(d.road_grade, chord, rtol=0, atol=1e-9)
    whole = grade_at(hill, x) == grade_at(hill, x - length)  # the vehicle lies on one stretch
    assert whole.mean() > 0.95
    np.testing.assert_allclose(d.road_grade[whole], grade_at(hill, x[whole]), rtol=0, atol=1e-9)
    by_edge = d[whole].groupby("edge_id").road_grade.agg(["min", "max", "count"])
    assert by_edge.loc["uphill", "min"] == pytest.approx(0.03) and by_edge.loc["downhill", "max"] == pytest.approx(-0.03)
    assert (by_edge.loc[["approach", "crest", "exit"], ["min", "max"]].abs() < 1e-12).all().all()
    assert (by_edge["count"] > 100).all()


def test_sumo_hill_run_carries_its_scenario_and_fits_it(sumo_hill) -> None:
    _, out = sumo_hill
    hill = get_scenario(HILL)
    record = provenance.read(out)
    assert record["scenario_id"] == HILL and record["scenario_hash"] == provenance.scenario_hash(hill)
    assert record["engine"] == "sumo"
    with duckdb.connect() as con:
        assert scenario_fit(con, str(out), hill, hill.dt, out.name) == []
