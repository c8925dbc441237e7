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
from functools import cache
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from duckdb import sqltypes

from wavebench.core.units import METERS_PER_MILE
from wavebench.energy.distributions import DISTRIBUTIONS, assign_models
from wavebench.energy.families import REGISTRY
from wavebench.energy.formula import SQL, SqlExpr, literal, sql_result
from wavebench.energy.fuel_models import ENERGY_MODEL_IDS, ENERGY_MODELS, ENERGY_VERSION, EnergyModel

__all__ = ["ENERGY_VERSION", "FUNCTION_NAMES", "RELATION_NAMES", "macro_statements", "register"]

# The macro arguments as the formulas see them: cast once, so that a DECIMAL literal or an
# integer column is evaluated in DOUBLE, like the numpy path.
_V = SqlExpr("CAST(v AS DOUBLE)")
_A = SqlExpr("CAST(a AS DOUBLE)")
_G = SqlExpr("CAST(g AS DOUBLE)")
#: The flat road of the overloads without a grade argument: 0 folds the grade terms away.
_FLAT = 0.0


def _quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _null_guard(args: tuple[str, ...]) -> str:
    return " OR ".join(f"{x} IS NULL" for x in args)


def _per_model(args: tuple[str, ...], body: Callable[[EnergyModel], Any]) -> str:
    """One overload of a macro: a CASE over the registered model ids; null in, null out.

    The null test comes first: DuckDB's ``greatest`` skips a null argument, so a null speed
    would otherwise give ``beta0`` instead of null.
    """
    branches = "\n".join(f"    WHEN model_id = {_quote(m.id)} THEN {sql_result(body(m))}"
                         for m in ENERGY_MODELS.values())
    known = _quote("; known ids: " + ", ".join(ENERGY_MODEL_IDS))
    unknown = f"error('unknown energy model id ''' || model_id || '''' || {known})"
    return (f"({', '.join(args)}) AS CASE\n    WHEN {_null_guard(args)} THEN NULL\n{branches}\n"
            f"    ELSE {unknown}\nEND")


def _macro(name: str, *overloads: str) -> str:
    """``CREATE MACRO name(args) AS ..., (args) AS ...``: DuckDB picks the overload by arity."""
    return f"CREATE OR REPLACE TEMP MACRO {name}" + ",\n".join(overloads)


def _staged(m: EnergyModel, staged: bool) -> Any:
    """The model's a_max as the field of the ``amax`` argument (staged), or None (inline)."""
    return SqlExpr(f"amax[{_quote(m.id)}]") if staged and m.form.stages_max_accel else None


def _sample_energy(args: tuple[str, ...], g: Any) -> str:
    """An overload of ``wb_sample_energy``: fuel rate and infeasible flag under every model at once.

    With a fourth argument ``amax`` (the struct ``wb_sample_max_accel(v, g)`` returns, computed in
    an earlier projection) the forms that use a_max several times read it from there.
    """
    staged = "amax" in args
    fields = ",\n".join(
        f"        {_quote(m.id)}: {{'fuel_rate_gps': "
        f"{sql_result(m.form.fuel_rate(m.params, _V, _A, g, SQL, _staged(m, staged)))}, "
        f"'infeasible': {sql_result(m.form.infeasible(m.params, _V, _A, g, SQL, _staged(m, staged)))}}}"
        for m in ENERGY_MODELS.values())
    guard = _null_guard(tuple(x for x in args if x != "amax"))
    return f"({', '.join(args)}) AS CASE\n    WHEN {guard} THEN NULL\n    ELSE {{\n{fields}\n    }}\nEND"


def _sample_max_accel() -> str:
    """``wb_sample_max_accel(v, g)``: a_max of every model whose form stages it, one struct field each."""
    staged = [m for m in ENERGY_MODELS.values() if m.form.stages_max_accel]
    fields = ", ".join(f"{_quote(m.id)}: {sql_result(_boundary(m, _G))}" for m in staged) or "'none': NULL::DOUBLE"
    return f"(v, g) AS CASE WHEN v IS NULL OR g IS NULL THEN NULL ELSE {{{fields}}} END"


def _fuel(m: EnergyModel, g: Any) -> Any:
    return m.form.fuel_rate(m.params, _V, _A, g, SQL)


def _infeasible(m: EnergyModel, g: Any) -> Any:
    return m.form.infeasible(m.params, _V, _A, g, SQL)


def _boundary(m: EnergyModel, g: Any) -> Any:
    return m.form.max_accel(m.params, _V, g, SQL)


@cache  # the registry is fixed for the process: generate the SQL once, not per connection
def macro_statements() -> tuple[str, ...]:
    """The ``CREATE MACRO`` statements :func:`register` runs, generated from ``wavebench.energy.formula`` and
    the coefficients of the registered models. Each per-sample function has an overload without
    the grade (a flat road) and one with it."""
    va, vag, v, vg = ("model_id", "v", "a"), ("model_id", "v", "a", "g"), ("model_id", "v"), ("model_id", "v", "g")
    return (
        _macro("wb_fuel_rate_gps", _per_model(va, lambda m: _fuel(m, _FLAT)), _per_model(vag, lambda m: _fuel(m, _G))),
        _macro("wb_power_w", _per_model(va, lambda m: _fuel(m, _FLAT) * m.fuel.j_per_g),
               _per_model(vag, lambda m: _fuel(m, _G) * m.fuel.j_per_g)),
        _macro("wb_infeasible", _per_model(va, lambda m: _infeasible(m, _FLAT)),
               _per_model(vag, lambda m: _infeasible(m, _G))),
        _macro("wb_feasibility_boundary", _per_model(v, lambda m: _boundary(m, _FLAT)),
               _per_model(vg, lambda m: _boundary(m, _G))),
        _macro("wb_gallons_per_gram", _per_model(("model_id",), lambda m: m.gallons_per_gram)),
        _macro("wb_sample_energy", _sample_energy(("v", "a"), _FLAT), _sample_energy(("v", "a", "g"), _G),
               _sample_energy(("v", "a", "g", "amax"), _G)),
        _macro("wb_sample_max_accel", _sample_max_accel()),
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
                "wb_gallons_per_gram", "wb_sample_energy", "wb_sample_max_accel", "wb_meters_per_mile",
                "wb_energy_version")

#: The SQL functions ``register`` adds.
FUNCTION_NAMES: tuple[str, ...] = (*_MACRO_NAMES, "wb_assign_model")
#: The relations ``register`` adds.
RELATION_NAMES: tuple[str, ...] = ("energy_models", "energy_distributions", "energy_families")


def _model_rows() -> list[tuple[str, str, str, float, str]]:
    return [(m.id, m.title, m.fuel.name, m.mass_kg, m.family) for m in ENERGY_MODELS.values()]


def _distribution_rows() -> list[tuple[str, str, str]]:
    return [(d.id, d.title, d.family) for d in DISTRIBUTIONS.values()]


def _family_rows() -> list[tuple[str, str, str, str, str]]:
    return [(f.id, f.title, f.form.id, f.content_hash, f.fleet_distribution.id) for f in REGISTRY.families.values()]


# name -> (column definitions, rows). Plain temporary tables filled through bound parameters:
# registering an Arrow table instead would import pandas, about a second per process.
_RELATIONS: dict[str, tuple[str, Callable[[], list[tuple[Any, ...]]]]] = {
    "energy_models": ("model_id VARCHAR, title VARCHAR, fuel VARCHAR, mass_kg DOUBLE, family_id VARCHAR", _model_rows),
    "energy_distributions": ("distribution_id VARCHAR, title VARCHAR, family_id VARCHAR", _distribution_rows),
    "energy_families": ("family_id VARCHAR, title VARCHAR, form VARCHAR, content_hash VARCHAR, "
                        "fleet_distribution_id VARCHAR", _family_rows),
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
