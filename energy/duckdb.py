"""The energy models as SQL functions and tables on a DuckDB connection.

The KPI queries in ``sql/`` never hold a coefficient or a unit constant: they call the functions
registered here (datasette's ``prepare_connection`` idea). Call ``register(con)`` once per
connection before running the queries; calling it again is harmless.

The per-sample functions are native DuckDB macros generated at registration time from the
formulas of ``wavebench.energy.formula`` (the very functions ``wavebench.energy.fuel_models`` evaluates with numpy) and
the registered models' coefficients, read from the package data. A Python function called from
SQL costs 0.1-0.3 us per row whatever it computes; a macro is DuckDB's own vectorised
arithmetic (``bench/bench_energy.py`` compares them). Numbers are written with ``repr`` and the
operations keep the Python order, so both paths agree to rounding. Model assignment stays a
Python function: it runs once per vehicle.

SQL functions (a null argument gives a null result; an unknown id fails the query with a message
that lists the known ids):

- ``wb_fuel_rate_gps(model_id VARCHAR, v DOUBLE, a DOUBLE) -> DOUBLE``: fuel rate [g/s];
- ``wb_power_w(model_id VARCHAR, v DOUBLE, a DOUBLE) -> DOUBLE``: fuel power [W];
- ``wb_infeasible(model_id VARCHAR, v DOUBLE, a DOUBLE) -> BOOLEAN``: v > vm or a > g(v);
- ``wb_feasibility_boundary(model_id VARCHAR, v DOUBLE) -> DOUBLE``: g(v) [m/s^2];
- ``wb_gallons_per_gram(model_id VARCHAR) -> DOUBLE``: [gal/g] of the model's fuel;
- ``wb_sample_energy(v DOUBLE, a DOUBLE) -> STRUCT``: one field per registered model, named by
  its id, each ``STRUCT(fuel_rate_gps DOUBLE, infeasible BOOLEAN)``: every model in one pass over
  the samples (expand it with ``COLUMNS(e.*)``, as ``sql/kpi/vehicle_energy.sql`` does);
- ``wb_assign_model(distribution_id VARCHAR, vehicle_id VARCHAR, vehicle_type VARCHAR) -> VARCHAR``;
- ``wb_meters_per_mile() -> DOUBLE`` and ``wb_energy_version() -> VARCHAR`` (tag results with it).

Relations: ``energy_models(model_id, title, fuel, mass_kg)`` and
``energy_distributions(distribution_id, title)`` (``fleet-mix-v1`` first), both in display
order. The macros and the relations are temporary, local to the connection: a ``con.cursor()`` sees only
``wb_assign_model``, so register the cursor too.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from duckdb import sqltypes

from wavebench.core.units import METERS_PER_MILE
from wavebench.energy import formula
from wavebench.energy.distributions import DISTRIBUTIONS, assign_models
from wavebench.energy.formula import SQL, SqlExpr, literal, sql_result
from wavebench.energy.fuel_models import ENERGY_MODEL_IDS, ENERGY_MODELS, ENERGY_VERSION, EnergyModel

__all__ = ["ENERGY_VERSION", "FUNCTION_NAMES", "RELATION_NAMES", "macro_statements", "register"]

# The macro arguments as the formulas see them: cast once, so that a DECIMAL literal or an
# integer column is evaluated in DOUBLE, like the numpy path.
_V = SqlExpr("CAST(v AS DOUBLE)")
_A = SqlExpr("CAST(a AS DOUBLE)")


def _quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _params(model: EnergyModel) -> SimpleNamespace:
    """One model's parameters by attribute, as the formulas take them."""
    c, b = model.coefficients, model.boundary
    return SimpleNamespace(**{name: getattr(c, name) for name in c.__dataclass_fields__},
                           **{name: getattr(b, name) for name in b.__dataclass_fields__},
                           j_per_g=model.fuel.j_per_g)


def _per_model(name: str, args: tuple[str, ...], body: Callable[[EnergyModel], Any]) -> str:
    """``CREATE MACRO name(args)``: a CASE over the registered model ids; null in, null out.

    The null test comes first: DuckDB's ``greatest`` skips a null argument, so a null speed
    would otherwise give ``beta0`` instead of null.
    """
    branches = "\n".join(f"    WHEN model_id = {_quote(m.id)} THEN {sql_result(body(m))}"
                         for m in ENERGY_MODELS.values())
    known = _quote("; known ids: " + ", ".join(ENERGY_MODEL_IDS))
    return (f"CREATE OR REPLACE TEMP MACRO {name}({', '.join(args)}) AS CASE\n"
            f"    WHEN {' OR '.join(f'{x} IS NULL' for x in args)} THEN NULL\n{branches}\n"
            f"    ELSE error('unknown energy model id ''' || model_id || '''' || {known})\nEND")


def _sample_energy() -> str:
    """``wb_sample_energy(v, a)``: fuel rate and infeasible flag under every model at once."""
    fields = ",\n".join(
        f"        {_quote(m.id)}: {{'fuel_rate_gps': {sql_result(formula.fuel_rate(_params(m), _V, _A, SQL))}, "
        f"'infeasible': {sql_result(formula.infeasible(_params(m), _V, _A, SQL))}}}"
        for m in ENERGY_MODELS.values())
    return ("CREATE OR REPLACE TEMP MACRO wb_sample_energy(v, a) AS CASE\n"
            f"    WHEN v IS NULL OR a IS NULL THEN NULL\n    ELSE {{\n{fields}\n    }}\nEND")


def macro_statements() -> tuple[str, ...]:
    """The ``CREATE MACRO`` statements :func:`register` runs, generated from ``wavebench.energy.formula`` and
    the coefficients of the registered models."""
    va, v = ("model_id", "v", "a"), ("model_id", "v")
    return (
        _per_model("wb_fuel_rate_gps", va, lambda m: formula.fuel_rate(_params(m), _V, _A, SQL)),
        _per_model("wb_power_w", va, lambda m: formula.power(_params(m), _V, _A, SQL)),
        _per_model("wb_infeasible", va, lambda m: formula.infeasible(_params(m), _V, _A, SQL)),
        _per_model("wb_feasibility_boundary", v, lambda m: formula.feasibility_boundary(_params(m), _V, SQL)),
        _per_model("wb_gallons_per_gram", ("model_id",), lambda m: m.gallons_per_gram),
        _sample_energy(),
        f"CREATE OR REPLACE TEMP MACRO wb_meters_per_mile() AS {literal(METERS_PER_MILE)}",
        f"CREATE OR REPLACE TEMP MACRO wb_energy_version() AS {_quote(ENERGY_VERSION)}",
    )


def _assign(distribution_id: pa.ChunkedArray, vehicle_id: pa.ChunkedArray, vehicle_type: pa.ChunkedArray) -> pa.Array:
    dist = distribution_id.combine_chunks()
    ids = vehicle_id.combine_chunks()
    types = vehicle_type.combine_chunks()
    distinct = pc.unique(dist).to_pylist()
    if len(distinct) == 1:
        return pa.array(assign_models(distinct[0], ids, types), type=pa.string())
    out = np.empty(len(ids), dtype=object)
    codes = pc.index_in(dist, value_set=pa.array(distinct, type=pa.string())).to_numpy(zero_copy_only=False)
    for k, dist_id in enumerate(distinct):
        rows = codes == k
        mask = pa.array(rows)
        out[rows] = assign_models(dist_id, ids.filter(mask), types.filter(mask))
    return pa.array(out, type=pa.string())


_MACRO_NAMES = ("wb_fuel_rate_gps", "wb_power_w", "wb_infeasible", "wb_feasibility_boundary",
                "wb_gallons_per_gram", "wb_sample_energy", "wb_meters_per_mile", "wb_energy_version")

#: The SQL functions ``register`` adds.
FUNCTION_NAMES: tuple[str, ...] = (*_MACRO_NAMES, "wb_assign_model")
#: The relations ``register`` adds.
RELATION_NAMES: tuple[str, ...] = ("energy_models", "energy_distributions")


def _model_rows() -> list[tuple[str, str, str, float]]:
    return [(m.id, m.title, m.fuel.name, m.mass_kg) for m in ENERGY_MODELS.values()]


def _distribution_rows() -> list[tuple[str, str]]:
    return [(d.id, d.title) for d in DISTRIBUTIONS.values()]


# name -> (column definitions, rows). Plain temporary tables filled through bound parameters:
# registering an Arrow table instead would import pandas, about a second per process.
_RELATIONS: dict[str, tuple[str, Callable[[], list[tuple[Any, ...]]]]] = {
    "energy_models": ("model_id VARCHAR, title VARCHAR, fuel VARCHAR, mass_kg DOUBLE", _model_rows),
    "energy_distributions": ("distribution_id VARCHAR, title VARCHAR", _distribution_rows),
}


def register(con: duckdb.DuckDBPyConnection) -> None:
    """Add the energy SQL functions and relations to ``con``; idempotent.

    Args:
        con: an open DuckDB connection (or cursor).
    """
    for statement in macro_statements():
        con.execute(statement)
    with contextlib.suppress(duckdb.InvalidInputException):  # not registered here yet
        con.remove_function("wb_assign_model")
    varchar = sqltypes.VARCHAR
    # A cursor shares its parent's functions: there the function already exists, and is this one.
    with contextlib.suppress(duckdb.CatalogException):
        con.create_function("wb_assign_model", _assign, [varchar] * 3, varchar, type="arrow")
    for name, (columns, rows) in _RELATIONS.items():
        values = rows()
        con.execute(f"CREATE OR REPLACE TEMP TABLE {name} ({columns})")
        placeholders = ", ".join("?" * len(values[0]))
        con.executemany(f"INSERT INTO {name} VALUES ({placeholders})", values)
