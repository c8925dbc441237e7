"""The energy formulas, written once and evaluated either on numpy arrays or as SQL text.

Each formula is a plain function of its parameters (attributes ``C0 ... beta0`` or ``b1 ... vm``),
its inputs and an *ops* namespace that supplies the three operations ordinary Python operators
cannot express: ``greatest``, ``least`` and ``pow``.

- With :data:`NUMPY` the inputs are arrays and the parameters floats or per-row arrays: this is
  what ``wavebench.energy.fuel_models`` evaluates.
- With :data:`SQL` the inputs are :class:`SqlExpr` column references and the parameters one
  model's floats: the result is a DuckDB expression, which ``wavebench.energy.duckdb`` wraps in a macro.

Both run the same operations in the same order, so the SQL path and the Python path agree to
the last bit on finite inputs (IEEE doubles on both sides; numbers are rendered with ``repr``,
which round-trips exactly). The only difference: the SQL builder drops terms whose coefficient
is exactly 0 (``x + 0 * y`` is ``x`` for finite ``y``), which the fitted models have plenty of.

The formulas are those of Lee et al. 2021 (DICPS), section 3; see ``wavebench.energy.coefficients`` for
the meaning and units of each parameter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

# --- pfm-v1: the seed paper's capped polynomial (Lee et al. 2021, section 3); no grade input -----

def fuel_rate(c: Any, v: Any, a: Any, ops: Any) -> Any:
    """Fuel mass rate [g/s] of the capped degree-3 polynomial at speed v [m/s], acceleration a [m/s^2].

    ``max(C0 + C1 v + C2 v^2 + C3 v^3 + p0 a + p1 a v + p2 a v^2 + q0 a+^2 + q1 a+^2 v, beta0)``
    with ``a+ = max(a, 0)``, evaluated in Horner form.
    """
    ap = ops.greatest(a, 0.0)
    poly = (c.C0 + v * (c.C1 + v * (c.C2 + v * c.C3)) + a * (c.p0 + v * (c.p1 + v * c.p2))
            + ap * ap * (c.q0 + c.q1 * v))
    return ops.greatest(poly, c.beta0)


def feasibility_boundary(b: Any, v: Any, ops: Any) -> Any:
    """Largest feasible acceleration g(v) [m/s^2] at speed v [m/s].

    ``g(v) = b4 v + b5 + b1 r^b2 (1 - r)^b3`` with ``r = v / vm`` clipped to [0, 1]: above vm every
    sample is infeasible anyway and ``(1 - r)^b3`` of a negative base is undefined; at r = 0 the
    bump vanishes (b2 > 0), which is the published ``(v != 0)`` factor.
    """
    r = ops.least(ops.greatest(v / b.vm, 0.0), 1.0)
    return b.b4 * v + b.b5 + b.b1 * (ops.pow(r, b.b2) * ops.pow(1.0 - r, b.b3))


def infeasible(b: Any, v: Any, a: Any, ops: Any) -> Any:
    """True where (v, a) lies outside the fitted region: ``v > vm`` or ``a > g(v)``.

    ``g(v)`` is its linear part plus ``b1`` times a bump that lies in [0, 1], so a sample at or
    below the linear part plus ``min(b1, 0)`` is feasible whatever the bump: SQL then skips the
    two powers (``where`` is a lazy CASE there), which most samples do. The shortcut is exact in
    floating point too, because rounding is monotone: it never changes a flag.
    """
    floor = b.b4 * v + b.b5 + ops.least(b.b1, 0.0)
    return ops.where(v > b.vm, True, ops.where(a <= floor, False, a > feasibility_boundary(b, v, ops)))


# --- pfm-v2: the CIRCLES consortium's 2023 simplified models, with road grade ---------------------
# Inputs: speed v [m/s], acceleration a [m/s^2], road grade g [rad]. Parameters: see
# ``wavebench.energy.coefficients.PFMv2Coefficients``; ``p.engine`` ("si" gasoline, "ci" diesel)
# and ``p.project`` (project infeasible accelerations, the release's default) are plain Python
# values, so each model's SQL holds only the branches it takes.

#: [m/s] speeds are floored at this in the divisions of the form (as the release does).
V_FLOOR = 1e-12
#: [m/s], [m/s^2]: a sample slower than this and with |a| below the second is standing still (idle).
IDLE_SPEED = 0.1
IDLE_ACCEL = 0.01


def max_accel_v2(p: Any, v: Any, g: Any, ops: Any) -> Any:
    """Most acceleration [m/s^2] the vehicle delivers at speed v [m/s] on grade g [rad].

    ``a_max = min(b1, b2 / max(v, 1e-12) - b3 v^2) - min(b4, b5 + b6 v) g``: a traction or power
    limit, lowered uphill by the share of gravity the grade takes.
    """
    return (ops.least(p.b1, p.b2 / ops.greatest(v, V_FLOOR) - p.b3 * (v * v))
            - ops.least(p.b4, p.b5 + p.b6 * v) * g)


def infeasible_v2(p: Any, v: Any, a: Any, g: Any, ops: Any, a_max: Any = None) -> Any:
    """True for a negative speed or an acceleration above ``a_max(v, g)`` (the release's flags 2 and 1).

    ``a_max`` may be given already evaluated (SQL computes it once per sample and model in an
    earlier projection, ``wb_sample_max_accel``); it is the same expression either way.
    """
    if a_max is None:
        a_max = max_accel_v2(p, v, g, ops)
    return ops.where(v < 0.0, True, a > a_max)


def fuel_rate_v2(p: Any, v: Any, a: Any, g: Any, ops: Any, a_max: Any = None) -> Any:
    """Fuel mass rate [g/s] of a 2023 simplified model at (v, a, g); never negative.

    1. Projection (``p.project``): ``a := min(a, a_max(v, g))``; a negative speed counts as 0.
    2. ``a+ = max(a, a*)`` with ``a* = -(p0 + p1 v + p2 v^2) / (2 (q0 + q1 max(v, 1e-12)))``, the
       vertex of the polynomial in a: below it the fitted rate would rise again as a falls.
    3. ``f = c0 + c1 v + c2 v^2 + c3 v^3 + (p0 + p1 v + p2 v^2) a + (q0 + q1 v) a+^2 + (z0 + z1 v + z2 v^2) g``.
    4. Gasoline: at most vc the rate is at least beta0, above vc at least 0, and 0 when braking at
       or below ``a_brake = a0 + a1 v + a2 g + a3 v^2 + a4 v g`` (fuel cut). Diesel: at least
       ``h0 + h1 v``.
    5. Standing still (v < 0.1 m/s, |a| < 0.01 m/s^2): ``f_idle``.

    ``a_max`` may be given already evaluated, as for :func:`infeasible_v2`.
    """
    if p.project:
        a = ops.least(a, max_accel_v2(p, v, g, ops) if a_max is None else a_max)
    v = ops.greatest(v, 0.0)
    linear = p.p0 + v * (p.p1 + v * p.p2)
    vertex = (0.0 - linear) / (2.0 * (p.q0 + p.q1 * ops.greatest(v, V_FLOOR)))
    # a+^2 as pow(., 2): exact on both sides (correctly rounded), and SQL writes a+ once, not twice.
    ap2 = ops.pow(ops.greatest(a, vertex), 2.0)
    f = (p.c0 + v * (p.c1 + v * (p.c2 + v * p.c3)) + a * linear + ap2 * (p.q0 + p.q1 * v)
         + g * (p.z0 + v * (p.z1 + v * p.z2)))
    if p.engine == "si":
        # The floor first, then the cut: the polynomial appears once in the SQL.
        f = ops.greatest(f, ops.where(v <= p.vc, p.beta0, 0.0))
        brake = p.a0 + v * (p.a1 + v * p.a3) + g * (p.a2 + v * p.a4)
        f = ops.where((v > p.vc) & (a <= brake), 0.0, f)
    else:
        f = ops.greatest(f, p.h0 + p.h1 * v)
    standing = (v < IDLE_SPEED) & (a < IDLE_ACCEL) & (a > -IDLE_ACCEL)
    return ops.where(standing, p.f_idle, f)


#: numpy operations (``np.maximum`` and ``np.minimum`` propagate NaN, like the SQL side's null).
NUMPY = SimpleNamespace(greatest=np.maximum, least=np.minimum, pow=np.power, where=np.where)


def literal(x: float) -> str:
    """A DuckDB DOUBLE literal that parses back to exactly ``x`` (``repr`` round-trips).

    Raises:
        ValueError: ``x`` is not finite (coefficients are validated finite before they get here).
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write the non-finite number {x!r} as a SQL literal")
    text = repr(x)
    # An exponent makes DuckDB read the literal as DOUBLE; without one it would be a DECIMAL.
    return text if "e" in text else text + "e0"


@dataclass(frozen=True)
class SqlExpr:
    """A DuckDB expression built with Python operators; every operation is parenthesised, so the
    SQL evaluates in exactly the order the Python formula wrote."""

    text: str

    def __add__(self, other: Any) -> Any:
        return _binary("+", self, other)

    def __radd__(self, other: Any) -> Any:
        return _binary("+", other, self)

    def __sub__(self, other: Any) -> Any:
        return _binary("-", self, other)

    def __rsub__(self, other: Any) -> Any:
        return _binary("-", other, self)

    def __mul__(self, other: Any) -> Any:
        return _binary("*", self, other)

    def __rmul__(self, other: Any) -> Any:
        return _binary("*", other, self)

    def __truediv__(self, other: Any) -> Any:
        return _binary("/", self, other)

    def __rtruediv__(self, other: Any) -> Any:
        return _binary("/", other, self)

    def __gt__(self, other: Any) -> SqlExpr:  # type: ignore[override]
        return SqlExpr(f"({_text(self)} > {_text(other)})")

    def __lt__(self, other: Any) -> SqlExpr:  # type: ignore[override]
        return SqlExpr(f"({_text(self)} < {_text(other)})")

    def __le__(self, other: Any) -> SqlExpr:  # type: ignore[override]
        return SqlExpr(f"({_text(self)} <= {_text(other)})")

    def __ge__(self, other: Any) -> SqlExpr:  # type: ignore[override]
        return SqlExpr(f"({_text(self)} >= {_text(other)})")

    def __and__(self, other: Any) -> SqlExpr:
        return SqlExpr(f"({_text(self)} AND {_text(other)})")

    def __rand__(self, other: Any) -> SqlExpr:
        return SqlExpr(f"({_text(other)} AND {_text(self)})")

    def __or__(self, other: Any) -> SqlExpr:
        return SqlExpr(f"({_text(self)} OR {_text(other)})")

    def __str__(self) -> str:
        return self.text


def _text(x: Any) -> str:
    if isinstance(x, SqlExpr):
        return x.text
    if isinstance(x, bool | np.bool_):
        return "true" if x else "false"
    return literal(x)


def _is_zero(x: Any) -> bool:
    return not isinstance(x, SqlExpr) and float(x) == 0.0


def _binary(op: str, x: Any, y: Any) -> Any:
    """``x op y``: two numbers fold in Python (the same IEEE result DuckDB would get); zero terms drop."""
    if not isinstance(x, SqlExpr) and not isinstance(y, SqlExpr):
        x, y = float(x), float(y)
        return {"+": x + y, "-": x - y, "*": x * y, "/": x / y}[op]
    if op == "+" and _is_zero(x):
        return y
    if op in "+-" and _is_zero(y):
        return x
    if op == "*" and (_is_zero(x) or _is_zero(y)):
        return 0.0
    return SqlExpr(f"({_text(x)} {op} {_text(y)})")


def _function(name: str, fold: Any) -> Any:
    """A SQL function of that name; on plain numbers it folds to ``fold(*args)`` in Python."""
    def call(*args: Any) -> Any:
        if not any(isinstance(x, SqlExpr) for x in args):
            return fold(*(float(x) for x in args))
        return SqlExpr(f"{name}({', '.join(_text(x) for x in args)})")
    return call


def _case(condition: Any, then: Any, otherwise: Any) -> Any:
    # CASE evaluates a branch only on the rows that take it: the point of ``where`` in SQL.
    if isinstance(condition, bool | np.bool_):  # decided when the SQL is written
        return then if condition else otherwise
    return SqlExpr(f"CASE WHEN {_text(condition)} THEN {_text(then)} ELSE {_text(otherwise)} END")


#: SQL operations: DuckDB's ``greatest``, ``least``, ``pow`` and a lazy ``CASE`` as ``where``.
#: ``greatest`` and ``least`` skip a null argument, so callers guard null inputs before the
#: formula (``wavebench.energy.duckdb`` does).
SQL = SimpleNamespace(greatest=_function("greatest", max), least=_function("least", min),
                      pow=_function("pow", math.pow), where=_case)


def sql_result(x: Any) -> str:
    """The SQL text of a formula's result, which may have folded to a plain number."""
    return _text(x)
