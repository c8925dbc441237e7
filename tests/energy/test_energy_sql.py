"""The DuckDB functions and relations run the same code as the Python path."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pytest

from wavebench.energy import duckdb as energy_sql
from wavebench.energy import formula
from wavebench.energy.distributions import DISTRIBUTION_IDS, DISTRIBUTIONS, assign_models
from wavebench.energy.fuel_models import (
    ENERGY_MODEL_IDS,
    ENERGY_MODELS,
    ENERGY_VERSION,
    feasibility_boundary_by_model,
    fuel_rate_by_model,
    gallons_per_gram_by_model,
    infeasible_by_model,
    mpg,
    power_by_model,
)

REPO = Path(__file__).resolve().parents[2]
RAW = json.loads((REPO / "energy" / "data" / "families" / "pfm-v1.json").read_text())

# Test queries, with every value bound as a parameter: on a flat road, and on the sample's grade.
PER_ROW = """
SELECT wb_fuel_rate_gps(model_id, v, a) AS fuel, wb_power_w(model_id, v, a) AS power,
       wb_infeasible(model_id, v, a) AS infeasible, wb_feasibility_boundary(model_id, v) AS g,
       wb_gallons_per_gram(model_id) AS gpg
FROM samples ORDER BY i
"""
PER_ROW_GRADE = """
SELECT wb_fuel_rate_gps(model_id, v, a, grade) AS fuel, wb_power_w(model_id, v, a, grade) AS power,
       wb_infeasible(model_id, v, a, grade) AS infeasible, wb_feasibility_boundary(model_id, v, grade) AS g,
       wb_gallons_per_gram(model_id) AS gpg
FROM samples ORDER BY i
"""


@pytest.fixture
def con():
    connection = duckdb.connect()
    energy_sql.register(connection)
    yield connection
    connection.close()


def random_samples(n: int, seed: int = 0) -> pa.Table:
    rng = np.random.default_rng(seed)
    return pa.table({
        "i": np.arange(n),
        "model_id": pa.array(np.array(ENERGY_MODEL_IDS, dtype=object)[rng.integers(0, len(ENERGY_MODEL_IDS), n)]),
        "v": rng.uniform(0.0, 45.0, n),  # past vm = 40 m/s too
        "a": rng.uniform(-4.0, 4.0, n),
        "grade": rng.uniform(-0.08, 0.08, n),  # [rad]
    })


@pytest.mark.parametrize("with_grade", [False, True], ids=["flat", "grade"])
def test_sql_path_equals_python_path_on_random_samples(con, with_grade: bool) -> None:
    samples = random_samples(10_000)
    con.register("samples", samples)
    out = con.sql(PER_ROW_GRADE if with_grade else PER_ROW).to_arrow_table()
    ids, v, a = samples["model_id"], samples["v"].to_numpy(), samples["a"].to_numpy()
    g = samples["grade"].to_numpy() if with_grade else 0.0
    fuel = out["fuel"].to_numpy()
    np.testing.assert_allclose(fuel, fuel_rate_by_model(ids, v, a, g), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out["power"].to_numpy(), power_by_model(ids, v, a, g), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out["g"].to_numpy(), feasibility_boundary_by_model(ids, v, g), rtol=1e-12)
    np.testing.assert_allclose(out["gpg"].to_numpy(), gallons_per_gram_by_model(ids), rtol=1e-12)
    flags = out["infeasible"].to_numpy(zero_copy_only=False)
    np.testing.assert_array_equal(flags, infeasible_by_model(ids, v, a, g))
    assert 0.05 < flags.mean() < 0.95
    # And against each model object, so the per-row table cannot hide a mix-up.
    g = np.broadcast_to(g, v.shape)
    for model_id, model in ENERGY_MODELS.items():
        rows = (samples["model_id"].to_numpy(zero_copy_only=False) == model_id)
        np.testing.assert_allclose(fuel[rows], model.fuel_rate(v[rows], a[rows], g[rows]), rtol=1e-12, atol=1e-15)
    # The 2023 models see the grade (uphill burns more), the paper's do not.
    if with_grade:
        flat = con.sql(PER_ROW).to_arrow_table()["fuel"].to_numpy()
        ids_np = samples["model_id"].to_numpy(zero_copy_only=False)
        v1 = np.char.startswith(ids_np.astype(str), "pfm-v1/")
        np.testing.assert_array_equal(fuel[v1], flat[v1])
        assert (fuel[~v1] != flat[~v1]).mean() > 0.5


@pytest.mark.parametrize("row", RAW["checks"], ids=lambda r: r["class"])
def test_check_values_through_sql(con, row: dict) -> None:
    model_id = f"pfm-v1/{row['class']}"
    fuel, flag, gallons = con.execute(
        "SELECT wb_fuel_rate_gps($m, $v, $a), wb_infeasible($m, $v, $a), wb_fuel_rate_gps($m, $v, $a) * wb_gallons_per_gram($m)",
        {"m": model_id, "v": float(row["v"]), "a": float(row["a"])}).fetchall()[0]
    assert fuel == pytest.approx(row["fuel_rate_gps"], abs=5e-7)
    assert flag is row.get("infeasible", False)
    if "mpg" in row:
        sql_mpg = con.execute("SELECT $d / wb_meters_per_mile() / $g", {"d": float(row["v"]), "g": gallons}).fetchall()[0][0]
        assert sql_mpg == pytest.approx(row["mpg"], abs=0.005)
        assert sql_mpg == pytest.approx(float(mpg(row["v"], fuel, model_id)), rel=1e-12)


def test_assign_model_in_sql_equals_python(con) -> None:
    ids = [f"human_{i}" for i in range(400)] + [f"av_{i}" for i in range(20)] + [f"truck_{i}" for i in range(10)]
    types = ["human"] * 400 + ["av"] * 20 + ["truck"] * 10
    con.register("vehicles", pa.table({"k": np.arange(len(ids)), "id": ids, "vehicle_type": types}))
    rows = con.sql("""
        SELECT d.distribution_id, v.id, wb_assign_model(d.distribution_id, v.id, v.vehicle_type) AS model_id
        FROM energy_distributions d CROSS JOIN vehicles v ORDER BY d.distribution_id, v.k
    """).to_arrow_table()
    assert rows.num_rows == len(ids) * len(DISTRIBUTIONS)
    for dist_id in DISTRIBUTION_IDS:
        got = rows.filter(pa.compute.equal(rows["distribution_id"], dist_id))["model_id"].to_pylist()
        assert got == list(assign_models(dist_id, ids, types))


def test_relations_list_the_registries(con) -> None:
    dists = con.execute("SELECT distribution_id, title, family_id FROM energy_distributions").fetchall()
    assert [d for d, _, _ in dists] == list(DISTRIBUTION_IDS) and dists[0][0] == "fleet-mix-v1"
    assert [f for _, _, f in dists] == [d.family for d in DISTRIBUTIONS.values()]
    models = con.execute("SELECT model_id, title, fuel, mass_kg, family_id FROM energy_models").fetchall()
    assert models == [(m.id, m.title, m.fuel.name, m.mass_kg, m.family) for m in ENERGY_MODELS.values()]
    families = con.execute("SELECT family_id, form, fleet_distribution_id FROM energy_families").fetchall()
    assert families == [("pfm-v1", "pfm-v1", "fleet-mix-v1"), ("pfm-v2", "pfm-v2", "fleet-mix@pfm-v2")]
    assert con.execute("SELECT wb_energy_version(), wb_meters_per_mile()").fetchall() == [(ENERGY_VERSION, 1609.344)]
    assert energy_sql.ENERGY_VERSION == ENERGY_VERSION


def test_register_is_idempotent(con) -> None:
    energy_sql.register(con)
    energy_sql.register(con)
    assert con.execute("SELECT count(*) FROM energy_models").fetchall()[0][0] == len(ENERGY_MODELS)
    names = {r[0] for r in con.execute(
        "SELECT DISTINCT function_name FROM duckdb_functions() WHERE function_name LIKE 'wb_%'").fetchall()}
    assert names == set(energy_sql.FUNCTION_NAMES)
    assert con.execute("SELECT wb_fuel_rate_gps('pfm-v1/rav4-2019', 0.0, 0.0)").fetchall()[0][0] == pytest.approx(
        RAW["classes"]["rav4-2019"]["coefficients"]["C0"], rel=1e-15)


def test_nulls_give_nulls(con) -> None:
    row = con.execute("""
        SELECT wb_fuel_rate_gps(NULL, 1.0, 1.0), wb_fuel_rate_gps('pfm-v1/rav4-2019', NULL, 1.0),
               wb_power_w('pfm-v1/rav4-2019', 1.0, NULL), wb_infeasible(NULL, 50.0, 1.0),
               wb_feasibility_boundary('pfm-v1/rav4-2019', NULL), wb_gallons_per_gram(NULL),
               wb_assign_model(NULL, 'human_0', 'human'), wb_assign_model('fleet-mix-v1', 'human_0', NULL)
    """).fetchall()
    assert row == [(None,) * 8]
    mixed = pa.table({"m": ["pfm-v1/rav4-2019", None, "pfm-v1/compact-sedan"], "v": [5.0, 5.0, None], "a": [0.0, 0.0, 0.0]})
    con.register("mixed", mixed)
    got = con.execute("SELECT wb_fuel_rate_gps(m, v, a) FROM mixed").fetchall()
    assert got[1:] == [(None,), (None,)] and got[0][0] == pytest.approx(float(fuel_rate_by_model(["pfm-v1/rav4-2019"], 5.0, 0.0)[0]))


@pytest.mark.parametrize("query, names", [
    ("SELECT wb_fuel_rate_gps('rav4-2019', 1.0, 1.0)", ("'rav4-2019'", "pfm-v1/rav4-2019")),
    ("SELECT wb_gallons_per_gram('pfm-v2/rav4-2019')", ("'pfm-v2/rav4-2019'", "pfm-v1/compact-sedan", "pfm-v2/midsize-suv")),
    ("SELECT wb_assign_model('fleet-mix', 'human_0', 'human')", ("'fleet-mix'", "fleet-mix-v1")),
    ("SELECT wb_assign_model('fleet-mix-v1', 'car_0', 'car')", ("'car'", "human, av, truck")),
])
def test_unknown_ids_fail_the_query_naming_the_known_ones(con, query: str, names: tuple[str, ...]) -> None:
    with pytest.raises(duckdb.Error) as err:
        con.execute(query).fetchall()
    assert all(n in str(err.value) for n in names)


def test_per_sample_functions_are_native_macros_and_assignment_a_python_function(con) -> None:
    kinds = dict(con.execute(
        "SELECT function_name, function_type FROM duckdb_functions() WHERE function_name LIKE 'wb_%'").fetchall())
    per_sample = ("wb_fuel_rate_gps", "wb_power_w", "wb_infeasible", "wb_feasibility_boundary",
                  "wb_gallons_per_gram", "wb_sample_energy")
    assert {name: kinds[name] for name in per_sample} == dict.fromkeys(per_sample, "macro")
    assert kinds["wb_assign_model"] == "scalar"


def test_macros_take_every_coefficient_from_the_package_data() -> None:
    fuel = next(s for s in energy_sql.macro_statements() if "MACRO wb_fuel_rate_gps(" in s)
    boundary = next(s for s in energy_sql.macro_statements() if "MACRO wb_feasibility_boundary(" in s)
    for model_id, model in ENERGY_MODELS.items():
        if model.boundary is None:
            continue  # the 2023 form's numbers are checked by tests/energy/test_pfm_v2.py
        fuel_branch = fuel.split(f"WHEN model_id = '{model_id}' THEN ")[1].split("\n")[0]
        for name, value in dataclasses.asdict(model.coefficients).items():
            # Zero terms are left out; beta0 = 0 stays as the floor of greatest().
            if value != 0.0 or name == "beta0":
                assert formula.literal(value) in fuel_branch, (model_id, name)
        boundary_branch = boundary.split(f"WHEN model_id = '{model_id}' THEN ")[1].split("\n")[0]
        for name, value in dataclasses.asdict(model.boundary).items():
            assert formula.literal(value) in boundary_branch, (model_id, name)


def test_sample_energy_gives_every_model_at_once_equal_to_the_python_path(con) -> None:
    samples = random_samples(5_000, seed=3)
    con.register("samples", samples)
    rel = con.sql("SELECT wb_sample_energy(v, a) AS e FROM samples ORDER BY i")
    rows = rel.to_arrow_table()["e"]
    assert [f.name for f in rows.type] == list(ENERGY_MODEL_IDS)
    v, a = samples["v"].to_numpy(), samples["a"].to_numpy()
    n = len(v)
    for model_id in ENERGY_MODEL_IDS:
        field = rows.combine_chunks().field(model_id)
        np.testing.assert_allclose(field.field("fuel_rate_gps").to_numpy(), fuel_rate_by_model([model_id] * n, v, a),
                                   rtol=1e-12)
        np.testing.assert_array_equal(field.field("infeasible").to_numpy(zero_copy_only=False),
                                      infeasible_by_model([model_id] * n, v, a))
    assert con.execute("SELECT wb_sample_energy(NULL, 1.0), wb_sample_energy(1.0, NULL)").fetchall() == [(None, None)]
    one = con.execute("SELECT wb_sample_energy(20, 0)").fetchall()[0][0]
    assert one["pfm-v1/compact-sedan"]["fuel_rate_gps"] == pytest.approx(RAW["checks"][0]["fuel_rate_gps"], abs=5e-7)
    g = samples["grade"].to_numpy()
    graded = con.sql("SELECT wb_sample_energy(v, a, grade) AS e FROM samples ORDER BY i").to_arrow_table()["e"]
    # The staged overload takes a_max from an earlier projection, as sql/kpi/vehicle_energy.sql does.
    staged = con.sql("SELECT wb_sample_energy(v, a, grade, amax) AS e FROM "
                     "(SELECT i, v, a, grade, wb_sample_max_accel(v, grade) AS amax FROM samples) ORDER BY i")
    staged = staged.to_arrow_table()["e"]
    for model_id in ENERGY_MODEL_IDS:
        for table in (graded, staged):
            field = table.combine_chunks().field(model_id)
            np.testing.assert_allclose(field.field("fuel_rate_gps").to_numpy(),
                                       fuel_rate_by_model([model_id] * n, v, a, g), rtol=1e-12, atol=1e-15)
            np.testing.assert_array_equal(field.field("infeasible").to_numpy(zero_copy_only=False),
                                          infeasible_by_model([model_id] * n, v, a, g))


def test_a_cursor_can_be_registered_too(con) -> None:
    cursor = con.cursor()
    energy_sql.register(cursor)
    row = cursor.execute("SELECT wb_fuel_rate_gps('pfm-v1/rav4-2019', 0.0, 0.0), count(*) FROM energy_models").fetchall()
    assert row == [(pytest.approx(RAW["classes"]["rav4-2019"]["coefficients"]["C0"], rel=1e-15), len(ENERGY_MODELS))]
    assert cursor.execute("SELECT wb_assign_model('fleet-mix-v1', 'av_1', 'av')").fetchall() == [("pfm-v1/rav4-2019",)]
