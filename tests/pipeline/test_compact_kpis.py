"""Every KPI of a compact trajectory equals the plain file's within the declared precision.

Tolerances follow from the precisions of ``wavebench.core.trajectory`` (``DECIMALS``): a stored
value is within half a unit of the plain one (0.5 mm, 0.5 mm/s, 0.05 mm/s^2), so

* a mean of speeds is within 0.5 mm/s, an odometer difference within 1 mm;
* a sum over samples of speed x step is within ``n x 0.5 mm/s x dt``;
* a safety margin ``h + v_l^2 / 2 b_l - v_e^2 / 2 b_e`` is within ``0.5 mm + v_max (1 mm/s) / 2 b_l
  + v_max (0.5 mm/s) / b_e`` (v_l = v_e + relative speed carries two roundings);
* fuel, a smooth function of speed and acceleration for the pfm-v1 models and pfm-v2's diesel
  ones, moves by ``dF/da x 0.05 mm/s^2``: below 1e-3 relative, since the tractive term it scales
  (m v a) is never more than ~1000x that change against the road load it adds to;
* pfm-v2's gasoline models cut fuel when braking and idle at standstill: a sample whose speed or
  acceleration lies within the rounding of such a switch point changes by up to one sample's
  fuel, so a vehicle's fuel may move by a few samples' worth (allowed: 3 of its mean samples);
* counts of samples past a threshold (safety rate, infeasible share) may flip the samples within
  rounding of it: allowed 0.1 percentage point; counts of vehicles and rows are exact (a vehicle
  crossing a measuring point is allowed one either way);
* a vehicle's sample within 0.5 mm of an end of the measured domain may fall on the other side:
  its measured samples may differ by one at each end, its distance by a step's travel and its
  fuel by a few samples' worth for each.
"""

from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wavebench.core import compact
from wavebench.core.errors import TrajectoryError
from wavebench.core.scenarios import get_scenario
from wavebench.core.trajectory import DECIMALS
from wavebench.core.units import METERS_PER_MILE
from wavebench.pipeline.kpis import KpiParams, compute_kpis
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.pipeline.trajectories import ENERGY_DECIMALS, write_trajectory_energy
from wavebench.sim.run import simulate

RUNS = {"ring-22-v1": None, "i210-5lane-v1": 900.0}  # the ring's own duration; a short I-210 run

HALF_SPEED = 0.5 * 10.0**-DECIMALS["speed"]  # [m/s]
HALF_POSITION = 0.5 * 10.0**-DECIMALS["x"]  # [m]
EXACT = ("vehicles_counted", "cavs_counted", "local_vehicles_counted", "vehicles_entered", "n_rows", "n_vehicles",
         "lane_changes_per_100_veh", "scenario_id", "profile_distribution_id", "query_version", "energy_version")
ONE_VEHICLE = ("throughput_veh_per_hour",)


def _simulated(scenario: str, tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp(scenario)
    paths = {}
    for form in ("plain", "compact"):
        paths[form] = d / f"{form}.parquet"
        simulate(scenario, controller="follower-stopper", penetration=0.1, duration=RUNS[scenario], seed=1,
                 out=paths[form], compact=form == "compact")
    return {"scenario": get_scenario(scenario), "dir": d, **paths}


@pytest.fixture(scope="module", params=sorted(RUNS))
def runs(request, tmp_path_factory) -> dict:
    """Both runs, for the KPI comparison."""
    return _simulated(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def ring_runs(tmp_path_factory) -> dict:
    """The ring only: the converter and the result writer do per row what they would do on the
    I-210 run, whose compact file the KPI comparison reads."""
    return _simulated("ring-22-v1", tmp_path_factory)


def _flat(summary: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in summary.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def _assert_summaries_agree(plain: dict, other: dict, *, rows: int, dt: float, v_max: float) -> None:
    p, c = _flat(plain), _flat(other)
    assert p.keys() == c.keys()
    params = KpiParams()
    margin = HALF_POSITION + v_max * 2 * HALF_SPEED / params.leader_decel_mps2 + v_max * HALF_SPEED / params.ego_decel_mps2
    for key, a in p.items():
        b = c[key]
        if a is None or b is None or isinstance(a, str) or key.startswith("window.dt"):
            assert a == b, key
            continue
        name = key.split(".")[0]
        if name in EXACT:
            assert a == b, key
        elif name in ONE_VEHICLE:
            assert b == pytest.approx(a, abs=3600.0 / 60), key  # one vehicle in a window of >= 60 s
        elif name in ("avg_speed_m_per_s", "distance_weighted_speed_m_per_s"):
            assert b == pytest.approx(a, abs=HALF_SPEED), key
        elif name == "vmt_miles":
            assert b == pytest.approx(a, abs=rows * HALF_SPEED * dt / METERS_PER_MILE), key
        elif name == "worst_safety_value_m":
            assert b == pytest.approx(a, abs=margin), key
        elif name in ("safety_rate_pct", "percent_infeasible"):
            assert b == pytest.approx(a, abs=0.1), key
        elif name in ("fuel_economy_mpg", "local_fuel_economy_mpg"):
            assert b == pytest.approx(a, rel=1e-3), key
        elif name == "measured_penetration":
            assert a == b, key
        elif name == "window":
            assert b == pytest.approx(a, abs=HALF_POSITION), key
        else:
            raise AssertionError(f"{key}: no tolerance declared for this KPI")


def _assert_vehicles_agree(plain: pa.Table, other: pa.Table, *, dt: float, v_max: float) -> None:
    keys = ["distribution_id", "id"]
    a = plain.sort_by([(k, "ascending") for k in keys]).to_pandas()
    b = other.sort_by([(k, "ascending") for k in keys]).to_pandas()
    assert len(a) == len(b) and (a[keys].to_numpy() == b[keys].to_numpy()).all()
    for name in ("vehicle_type", "model_id", "follows_cav", "counted"):
        assert (a[name].to_numpy() == b[name].to_numpy()).all(), name
    flipped = np.abs(a.n_samples.to_numpy() - b.n_samples.to_numpy())  # samples at the domain's ends
    assert flipped.max() <= 2 and (flipped > 0).mean() < 0.01
    distance = np.abs(b.distance_m.to_numpy() - a.distance_m.to_numpy())
    assert (distance <= 2 * HALF_POSITION * (1 + 1e-9) + flipped * v_max * dt).all()
    switching = a.model_id.str.startswith("pfm-v2/") & ~a.model_id.str.contains("truck|tractor")
    per_sample = (a.fuel_g / a.n_samples.clip(lower=1)).to_numpy()
    allowed = (1e-3 * a.fuel_g.abs().to_numpy() + np.where(switching, 3 * per_sample, 0.0) + 3 * flipped * per_sample
               + 1e-9)
    worst = np.abs(b.fuel_g.to_numpy() - a.fuel_g.to_numpy()) - allowed
    assert (worst <= 0).all(), a.loc[worst > 0, ["distribution_id", "id", "fuel_g"]].assign(other=b.fuel_g[worst > 0])


def _run_facts(path) -> tuple[int, float, float]:
    table = pq.read_table(path, columns=["time_step", "speed"])
    times = np.unique(table["time_step"].to_numpy())
    return table.num_rows, float(np.min(np.diff(times))), float(np.max(table["speed"].to_numpy()))


def test_every_kpi_of_the_compact_file_equals_the_plain_files(runs) -> None:
    sc = runs["scenario"]
    plain, comp = compute_kpis(runs["plain"], sc), compute_kpis(runs["compact"], sc)
    rows, dt, v_max = _run_facts(runs["plain"])
    assert plain.summary["n_rows"] == rows and comp.summary["n_rows"] == rows
    _assert_summaries_agree(plain.summary, comp.summary, rows=rows, dt=dt, v_max=v_max)
    _assert_vehicles_agree(plain.tables["vehicle_energy"], comp.tables["vehicle_energy"], dt=dt, v_max=v_max)
    assert plain.tables.keys() == comp.tables.keys()
    for name in ("vehicle_metrics", "fuel_economy", "run_summary"):
        assert plain.tables[name].num_rows == comp.tables[name].num_rows, name


def test_converter_reads_compact_input_and_writes_compact_output(ring_runs) -> None:
    runs = ring_runs
    sc, d = runs["scenario"], runs["dir"]
    from_plain = convert_to_parquet(runs["plain"], d / "conv-plain.parquet")
    from_compact = convert_to_parquet(runs["compact"], d / "conv-compact.parquet")
    # Every column is read from the compact file (the differences included): nothing derived.
    assert from_compact.columns_derived == from_plain.columns_derived == ()
    assert from_compact.rows == from_plain.rows and from_compact.vehicles == from_plain.vehicles
    assert from_compact.step == from_plain.step and from_compact.time_end == from_plain.time_end
    as_compact = convert_to_parquet(runs["plain"], d / "conv-to-compact.parquet", source_id="s", run_id="r",
                                    compact=True)
    meta = pq.read_metadata(as_compact.dst)
    assert compact.is_compact(meta.metadata)
    assert meta.serialized_size < (d / "conv-to-compact.parquet").stat().st_size
    assert (d / "conv-to-compact.parquet").stat().st_size < (d / "conv-plain.parquet").stat().st_size / 5
    again = convert_to_parquet(as_compact.dst, d / "conv-again.parquet")  # the converter's compact output as input
    assert again.rows == from_plain.rows and again.columns_derived == ()
    assert set(pq.read_table(again.dst, columns=["source_id"])["source_id"].to_pylist()) == {"s"}
    reference = compute_kpis(from_plain.dst, sc).summary
    rows, dt, v_max = _run_facts(runs["plain"])
    for path in (from_compact.dst, as_compact.dst):
        _assert_summaries_agree(reference, compute_kpis(path, sc).summary, rows=rows, dt=dt, v_max=v_max)


def test_converter_falls_back_to_plain_for_values_the_integers_cannot_hold(tmp_path) -> None:
    src = tmp_path / "far.csv"
    src.write_text("time_step,id,x,speed\n0.0,human_0,5000000.0,1.0\n0.1,human_0,5000000.1,1.0\n")
    report = convert_to_parquet(src, tmp_path / "out.parquet", compact=True)
    assert report.rows == 2 and not compact.is_compact(pq.read_metadata(report.dst).metadata)
    assert pq.read_table(report.dst)["x"].to_pylist() == [5000000.0, 5000000.1]


def _write_compact(path, stored: pa.Table, plain: pa.Schema):
    """Write ``stored`` (compact columns) to ``path`` with the footer record of ``plain``; returns ``path``."""
    with pq.ParquetWriter(path, stored.schema, **compact.parquet_options(stored.schema)) as w:
        w.write_table(stored)
        w.add_key_value_metadata(compact.footer_metadata(plain))
    return path


def test_a_compact_file_missing_a_reference_is_rejected_with_a_problem(tmp_path) -> None:
    table = pa.table({"time_step": [0.0, 0.4], "id": ["human_0", "human_0"], "x": [1.0, 2.0], "speed": [1.0, 1.0],
                      "realized_accel": [0.0, 0.1], "target_accel_with_noise_with_failsafe": [0.0, 0.1]})
    stored = compact.encode(table).drop_columns(["target_accel_with_noise_with_failsafe"])
    path = _write_compact(tmp_path / "broken.parquet", stored, table.schema)
    with pytest.raises(TrajectoryError, match="reference is not in the file"):
        convert_to_parquet(path, tmp_path / "out.parquet")
    assert not (tmp_path / "out.parquet").exists()


def test_result_writer_compact_form_decodes_to_the_plain_one(ring_runs, tmp_path) -> None:
    runs = ring_runs
    with duckdb.connect() as con:
        compute_kpis(runs["plain"], runs["scenario"], con=con)
        n_plain = write_trajectory_energy(con, tmp_path / "plain.parquet")
        n_compact = write_trajectory_energy(con, tmp_path / "compact.parquet", compact=True)
    assert n_plain == n_compact
    key = [("time_step", "ascending"), ("id", "ascending"), ("distribution_id", "ascending")]
    plain = pq.read_table(tmp_path / "plain.parquet").sort_by(key)
    meta = pq.read_metadata(tmp_path / "compact.parquet").metadata
    back = compact.decode(pq.read_table(tmp_path / "compact.parquet"), meta).sort_by(key)
    assert back.schema.equals(plain.schema)
    assert (tmp_path / "compact.parquet").stat().st_size < (tmp_path / "plain.parquet").stat().st_size / 4
    for name, decimals in {**DECIMALS, **ENERGY_DECIMALS}.items():
        x, y = (t[name].to_numpy(zero_copy_only=False) for t in (plain, back))
        scale = 10.0**-decimals
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        assert np.nanmax(np.abs(x - y), initial=0.0) <= 0.5 * scale * (1 + 1e-6), name
    for name in ("id", "model_id", "infeasible"):
        assert back[name].equals(plain[name]), name


def test_a_conformant_compact_file_is_reused_and_its_kpis_are_the_conversions(ring_runs, tmp_path) -> None:
    # Why: the server rewrote every upload, our simulator's compact files too, before the KPIs
    # read it: about a quarter of the time from upload to leaderboard for a full I-210 run.
    runs = ring_runs
    sc, d = runs["scenario"], runs["dir"]
    reused = convert_to_parquet(runs["compact"], d / "reuse.parquet", source_id="r1", run_id="r1", reuse=True)
    assert reused.reused and reused.dst == str(runs["compact"]) and not (d / "reuse.parquet").exists()
    converted = convert_to_parquet(runs["compact"], d / "converted.parquet", source_id="r1", run_id="r1")
    assert not converted.reused and reused.rows == converted.rows and reused.step == converted.step
    # The KPIs of the file read as its conversion (ids set, a first sample's empty acceleration 0)
    # are those of the converted file, to the last bits a double keeps.
    con = duckdb.connect()
    try:
        as_run = compute_kpis(runs["compact"], sc, con=con, as_run="r1")
        assert con.execute("SELECT DISTINCT run_id, source_id FROM trajectory_source").fetchall() == [("r1", "r1")]
        assert con.execute("SELECT count(*) FROM trajectory_source WHERE realized_accel IS NULL").fetchone() == (0,)
    finally:
        con.close()
    reference = compute_kpis(converted.dst, sc).summary
    for key, value in _flat(reference).items():
        got = _flat(as_run.summary)[key]
        if isinstance(value, float):
            assert got == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert got == value, key
    # A plain file is converted as before; the compact file written again unchanged is reused
    # (the control of the cases below, which write it again changed).
    assert not convert_to_parquet(runs["plain"], d / "p.parquet", reuse=True).reused
    assert _rewritten(runs["compact"], tmp_path, lambda t: t).reused


def _rewritten(src, tmp_path, change) -> object:
    """``src`` (compact) with ``change`` applied to its plain table, written compact again, then
    converted with ``reuse``."""
    table = change(compact.decode(pq.read_table(src), pq.read_metadata(src).metadata))
    path = _write_compact(tmp_path / "changed.parquet", compact.encode(table), table.schema)
    return convert_to_parquet(path, tmp_path / "out.parquet", reuse=True)


@pytest.mark.parametrize("change", [
    pytest.param(lambda t: t.set_column(t.schema.get_field_index("y"), "y",
                                        pa.array([None] + [0.0] * (t.num_rows - 1), pa.float64())), id="empty y"),
    pytest.param(lambda t: t.set_column(t.schema.get_field_index("leader_id"), "leader_id",
                                        pa.array([""] + t["leader_id"].to_pylist()[1:], pa.string())), id="empty leader"),
    pytest.param(lambda t: t.set_column(t.schema.get_field_index("realized_accel"), "realized_accel",
                                        pa.array([None] * t.num_rows, pa.float64())), id="empty accelerations"),
    pytest.param(lambda t: t.drop_columns(["distance"]), id="no distance column"),
    pytest.param(lambda t: t.append_column("comment", pa.array(["x"] * t.num_rows)), id="a foreign column"),
])
def test_a_compact_file_that_conversion_changes_is_converted(ring_runs, tmp_path, change) -> None:
    report = _rewritten(ring_runs["compact"], tmp_path, change)
    assert not report.reused and report.dst == str(tmp_path / "out.parquet") and (tmp_path / "out.parquet").exists()
