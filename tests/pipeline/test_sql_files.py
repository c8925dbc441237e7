"""Every ``.sql`` file is listed in the run order, documented, parameterised, and binds against the
trajectory schema: a misspelt column anywhere fails here."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wavebench.core.scenarios import SCENARIOS
from wavebench.core.trajectory import DENOISED_ACCEL_PREFERENCE, SCHEMA
from wavebench.energy.duckdb import register as register_energy
from wavebench.pipeline import sqlrun
from wavebench.pipeline.kpis import QUERY_VERSION, RUN_ORDER, KpiParams, compute_kpis
from wavebench.pipeline.leaderboard import LEADERBOARD_ORDER
from wavebench.pipeline.leaderboard import rank as leaderboard
from wavebench.pipeline.trajectories import EXPORT_ORDER, write_trajectory_energy

ALL_STEPS = RUN_ORDER + LEADERBOARD_ORDER + EXPORT_ORDER
RUN_KPIS_SCHEMA = pa.schema([
    ("run_id", pa.string()), ("scenario_id", pa.string()), ("distribution_id", pa.string()),
    ("controller", pa.string()), ("is_baseline", pa.bool_()), ("fuel_economy_mpg", pa.float64()),
    ("throughput_veh_per_hour", pa.float64()), ("avg_speed_m_per_s", pa.float64()),
])


@pytest.fixture()
def empty_run(tmp_path) -> Path:
    path = tmp_path / "empty.parquet"
    pq.write_table(SCHEMA.empty_table(), path)
    return path


def test_every_sql_file_is_in_the_run_order_once_and_named_after_its_relation():
    # store/ holds the SQLite catalog and queue as named statements; every other file is a relation.
    on_disk = sorted(p.relative_to(sqlrun.SQL_DIR).as_posix() for p in sqlrun.SQL_DIR.rglob("*.sql")
                     if p.parent.name != "store")
    listed = [s.path for s in ALL_STEPS]
    assert sorted(listed) == on_disk
    assert len(set(s.relation for s in ALL_STEPS)) == len(ALL_STEPS)
    layers = [sqlrun.LAYERS.index(s.layer) for s in RUN_ORDER if s.layer != "staging"]
    assert layers == sorted(layers)


@pytest.mark.parametrize("step", ALL_STEPS, ids=lambda s: s.path)
def test_header_documents_purpose_grain_inputs_and_exactly_the_params_used(step):
    sql = sqlrun.load(step)
    header = "\n".join(line for line in sql.text.splitlines() if line.startswith("--"))
    assert sql.text.startswith(f"-- {step.relation}:")
    for part in ("Purpose:", "Grain:", "Inputs:", "Params:"):
        assert f"-- {part}" in header, f"{step.path}: header lacks {part}"
    params_doc = header.split("-- Params:", 1)[1]
    documented = set(re.findall(r"\$([A-Za-z_][A-Za-z0-9_]*)", params_doc))
    assert documented == set(sql.parameters), f"{step.path}: Params line lists {documented}, uses {sql.parameters}"


@pytest.mark.parametrize("step", ALL_STEPS, ids=lambda s: s.path)
def test_no_formatting_placeholders_energy_constants_or_model_ids_in_sql(step):
    body = re.sub(r"--[^\n]*", "", sqlrun.load(step).text)
    assert "{" not in body and "%s" not in body and "?" not in body
    assert "pfm-" not in body
    for constant in ("1609", "1.268", "1.119", "42360", "42470", "2839"):
        assert constant not in body, f"{step.path}: unit constant {constant} belongs to energy/"


def test_denoised_acceleration_follows_the_schema_preference():
    text = sqlrun.load(RUN_ORDER[2]).text
    match = re.search(r"coalesce\(([^)]*)\) AS accel", text)
    assert match, "measured_samples must define accel with coalesce(...)"
    assert tuple(c.strip() for c in match.group(1).split(",")) == DENOISED_ACCEL_PREFERENCE


def test_parameter_finder_ignores_comments_and_literals():
    assert sqlrun.parameters("SELECT $a, '$b' -- $c\n, $a + $d_1") == ("a", "d_1")


def test_the_whole_chain_runs_on_an_empty_run_and_every_file_explains(empty_run):
    con = duckdb.connect()
    try:
        result = compute_kpis(empty_run, SCENARIOS["i210-5lane-v1"], con=con)
        assert result.summary["n_rows"] == 0 and result.summary["vehicles_counted"] == 0
        assert result.summary["throughput_veh_per_hour"] is None
        values = {**KpiParams.for_scenario(SCENARIOS["i210-5lane-v1"]).bindings(),
                  "distribution_id": "fleet-mix-v1", "dt_s": 0.4}
        for step in RUN_ORDER:
            plan = sqlrun.explain(con, sqlrun.load(step), values)
            assert plan.strip(), step.path
        con.register("run_kpis", RUN_KPIS_SCHEMA.empty_table())
        lb_values = {"scenario_id": "x", "distribution_id": "fleet-mix-v1", "drop_threshold_pct": 10.0}
        assert sqlrun.explain(con, sqlrun.load(LEADERBOARD_ORDER[0]), lb_values).strip()
        assert sqlrun.explain(con, sqlrun.load(EXPORT_ORDER[0]), {"distribution_id": "fleet-mix-v1"}).strip()
    finally:
        con.close()
    assert set(result.tables) >= {"vehicle_energy", "fuel_economy", "time_space", "metrics_by_time", "run_summary"}
    assert result.query_version == QUERY_VERSION and re.fullmatch(r"kpi-[0-9a-f]{12}", QUERY_VERSION)


@pytest.mark.parametrize("step", ALL_STEPS, ids=lambda s: s.path)
def test_a_misspelt_column_in_any_file_fails(tmp_path, empty_run, step):
    broken = tmp_path / "sql"
    shutil.copytree(sqlrun.SQL_DIR, broken)
    path = broken / step.path
    text = path.read_text()
    # Misspell the first column reference after the header: replace the first SELECT's select list
    # start with an unknown column, which must fail at bind time whatever the file does.
    path.write_text(re.sub(r"\bSELECT(\s+DISTINCT)?\b", r"SELECT\1 no_such_column_xyz,", text, count=1))
    with pytest.raises(duckdb.BinderException, match=re.escape(step.path)):
        if step in LEADERBOARD_ORDER:
            con = duckdb.connect()
            try:
                leaderboard(con, RUN_KPIS_SCHEMA.empty_table(), "x", "fleet-mix-v1", sql_dir=broken)
            finally:
                con.close()
        elif step in EXPORT_ORDER:
            con = duckdb.connect()
            try:
                compute_kpis(empty_run, con=con)
                write_trajectory_energy(con, tmp_path / "out.parquet", sql_dir=broken)
            finally:
                con.close()
        else:
            compute_kpis(empty_run, sql_dir=broken)


def test_a_realistic_typo_in_a_schema_column_fails(tmp_path, empty_run):
    broken = tmp_path / "sql"
    shutil.copytree(sqlrun.SQL_DIR, broken)
    safety = broken / "kpi" / "safety.sql"
    safety.write_text(safety.read_text().replace("leader_rel_speed IS NOT NULL", "leader_rel_sped IS NOT NULL"))
    with pytest.raises(duckdb.BinderException, match="leader_rel_sped"):
        compute_kpis(empty_run, sql_dir=broken)


@pytest.mark.parametrize("edited", ["kpi/throughput.sql", "leaderboard/leaderboard.sql",
                                    "export/trajectory_energy.sql"])
def test_the_query_version_changes_with_any_file_a_stored_result_depends_on(tmp_path, edited):
    copy = tmp_path / "sql"
    shutil.copytree(sqlrun.SQL_DIR, copy)
    assert "kpi-" + sqlrun.fingerprint(ALL_STEPS, copy) == QUERY_VERSION
    target = copy / edited
    target.write_text(target.read_text() + "\n")
    assert "kpi-" + sqlrun.fingerprint(ALL_STEPS, copy) != QUERY_VERSION


def test_energy_functions_are_what_the_queries_call():
    con = duckdb.connect()
    try:
        register_energy(con)
        names = {r[0] for r in con.execute("SELECT function_name FROM duckdb_functions()").fetchall()}
    finally:
        con.close()
    used = set()
    for step in ALL_STEPS:
        used |= set(re.findall(r"\b(wb_[a-z_]+)\(", sqlrun.load(step).text))
    assert used and used <= names


def test_a_view_with_parameters_is_refused(tmp_path):
    (tmp_path / "staging").mkdir()
    (tmp_path / "staging" / "bad.sql").write_text("SELECT $x AS x")
    with pytest.raises(ValueError, match="view cannot take parameters"):
        sqlrun.load(sqlrun.Step("staging", "bad", "view"), tmp_path)
    with pytest.raises(KeyError, match=r"\$x"):
        sqlrun.load(sqlrun.Step("staging", "bad"), tmp_path).bind({})


def _vehicles_step():
    return next(s for s in RUN_ORDER if s.relation == "vehicles")


def _measured_and_crossings(con, keys: list[int]) -> None:
    """Two measured samples per key and one domain crossing per id, built by hand."""
    con.execute("CREATE TEMP TABLE measured_samples (vehicle_key UBIGINT, is_av BOOLEAN, time_step DOUBLE, "
                "leader_key UBIGINT, odometer DOUBLE)")
    con.execute("CREATE TEMP TABLE domain_crossings (id VARCHAR, vehicle_key UBIGINT, vehicle_type VARCHAR, "
                "entry_time_s DOUBLE, exit_time_s DOUBLE)")
    for n, key in enumerate(keys):
        con.execute("INSERT INTO measured_samples VALUES (?, false, 0.0, NULL, 0.0), (?, false, 1.0, NULL, 5.0)",
                    [key, key])
        con.execute("INSERT INTO domain_crossings VALUES (?, ?, 'human', 0.0, 1.0)", [f"veh_{n}", key])


def test_vehicles_maps_each_key_back_to_its_id():
    con = duckdb.connect()
    try:
        _measured_and_crossings(con, [11, 22])
        sqlrun.create(con, sqlrun.load(_vehicles_step()), {})
        rows = con.execute("SELECT vehicle_key, id, distance_m FROM vehicles ORDER BY vehicle_key").fetchall()
    finally:
        con.close()
    assert rows == [(11, "veh_0", 5.0), (22, "veh_1", 5.0)]


def test_two_ids_sharing_a_vehicle_key_fail_the_run_naming_the_id():
    # measured_samples stores hash(id); should two ids of a run ever collide, vehicles refuses the
    # run instead of merging two vehicles. A collision is built by hand: both ids get key 7.
    con = duckdb.connect()
    try:
        _measured_and_crossings(con, [7, 7])
        with pytest.raises(duckdb.Error, match=r"vehicle id 'veh_[01]' shares its 64-bit hash"):
            sqlrun.create(con, sqlrun.load(_vehicles_step()), {})
    finally:
        con.close()
