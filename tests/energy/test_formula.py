"""The formulas are written once: numpy and the generated SQL evaluate the same operations."""

from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa
import pytest

from wavebench.energy import formula
from wavebench.energy.coefficients import FeasibilityBoundary
from wavebench.energy.formula import NUMPY, SQL, SqlExpr, literal, sql_result
from wavebench.energy.fuel_models import ENERGY_MODELS


@pytest.fixture
def con():
    connection = duckdb.connect()
    yield connection
    connection.close()


def test_literals_are_doubles_that_parse_back_exactly(con) -> None:
    rng = np.random.default_rng(1)
    values = [0.0, -0.0, 1.0, 40.0, 1e-300, 2.5e-05, 7321.5, *rng.normal(0, 1e3, 50), *rng.uniform(0, 1e-6, 20)]
    sql = ", ".join(literal(x) for x in values)
    got = con.execute(f"SELECT [{sql}], typeof({literal(0.1)})").fetchall()[0]
    assert got[0] == values and got[1] == "DOUBLE"
    with pytest.raises(ValueError, match="non-finite"):
        literal(float("nan"))


def test_the_builder_parenthesises_and_drops_only_zero_terms() -> None:
    v, a = SqlExpr("v"), SqlExpr("a")
    assert (0.0 + v * 2.0).text == "(v * 2.0e0)"
    assert (v + a * 0.0).text == "v"
    assert (1.5 - v / 4.0).text == "(1.5e0 - (v / 4.0e0))"
    assert (v > 40.0).text == "(v > 40.0e0)" and (v <= a).text == "(v <= a)"
    assert ((v > 1.0) | (a < 2.0)).text == "((v > 1.0e0) OR (a < 2.0e0))"
    assert SQL.least(3.0, 0.0) == 0.0 and SQL.greatest(v, 0.0).text == "greatest(v, 0.0e0)"
    assert SQL.where(v > 1.0, True, a).text == "CASE WHEN (v > 1.0e0) THEN true ELSE a END"
    assert sql_result(2.0 * 3.0) == "6.0e0"


@pytest.mark.parametrize("model_id", list(ENERGY_MODELS))
def test_sql_evaluation_of_each_formula_equals_numpy(con, model_id: str) -> None:
    model = ENERGY_MODELS[model_id]
    form, p = model.form, model.params
    rng = np.random.default_rng(5)
    v = np.concatenate([rng.uniform(-1.0, 45.0, 4000), [0.0, 40.0, 39.999, 40.001, 0.05, 0.0]])
    a = np.concatenate([rng.uniform(-4.0, 4.0, 4000), [0.0, 1.0, -1.0, 5.0, 0.005, -3.0]])
    g = np.concatenate([rng.uniform(-0.08, 0.08, 4000), [0.0, 0.0, 0.03, -0.03, 0.0, -0.05]])
    con.register("samples", pa.table({"i": np.arange(v.size), "v": v, "a": a, "g": g}))
    sv, sa, sg = SqlExpr("v"), SqlExpr("a"), SqlExpr("g")
    query = (f"SELECT {sql_result(form.fuel_rate(p, sv, sa, sg, SQL))} AS fuel, "
             f"{sql_result(form.max_accel(p, sv, sg, SQL))} AS g, "
             f"{sql_result(form.infeasible(p, sv, sa, sg, SQL))} AS flag FROM samples ORDER BY i")
    out = con.sql(query).to_arrow_table()
    with np.errstate(invalid="ignore", divide="ignore"):
        fuel = form.fuel_rate(p, v, a, g, NUMPY)
        boundary = form.max_accel(p, v, g, NUMPY)
        flags = form.infeasible(p, v, a, g, NUMPY)
    # Both sides run the same IEEE operations in the same order (pow() may come from different
    # maths libraries, hence the tolerance on the pfm-v1 boundary).
    np.testing.assert_allclose(out["fuel"].to_numpy(), fuel, rtol=1e-12, atol=0)
    np.testing.assert_allclose(out["g"].to_numpy(), boundary, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(out["flag"].to_numpy(zero_copy_only=False), flags)
    assert np.isfinite(fuel).all() and (fuel >= 0).all()


@pytest.mark.parametrize("b1", [7321.5, 0.0, -0.75])
def test_the_feasibility_shortcut_never_changes_a_flag(b1: float) -> None:
    b = FeasibilityBoundary(b1=b1, b2=3.37, b3=13.26, b4=-0.0842, b5=4.1367, vm=40.0)
    v = np.repeat(np.linspace(-1.0, 42.0, 431), 201)
    g = b.b4 * v + b.b5 + b.b1 * np.clip(v / b.vm, 0, 1) ** b.b2 * (1 - np.clip(v / b.vm, 0, 1)) ** b.b3
    # Accelerations right at and around the boundary and the linear floor, where a shortcut would slip.
    offsets = np.tile(np.linspace(-1e-9, 1e-9, 201), 431)
    for a in (g + offsets, b.b4 * v + b.b5 + min(b1, 0.0) + offsets, np.nextafter(g, np.inf)):
        full = (v > b.vm) | (a > formula.feasibility_boundary(b, v, NUMPY))
        np.testing.assert_array_equal(formula.infeasible(b, v, a, NUMPY), full)
    assert formula.infeasible(b, np.array([41.0]), np.array([-9.0]), NUMPY).all()
