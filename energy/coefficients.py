"""Energy-model parameters, validated and frozen, one dataclass per form.

The numbers live only in the family files (``energy/data/families/<family>.json`` and any
directory named by ``WAVEBENCH_ENERGY_MODELS``): ``pfm-v1`` holds the Autonomie-fitted models of
Lee et al. 2021, section 3, Table 1; ``pfm-v2`` the CIRCLES consortium's 2023 simplified models
with road grade. This module turns one class's ``coefficients`` object into a parameter object;
it holds no number itself.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from functools import cache
from importlib import resources
from typing import Any

#: Package that ships the coefficient files (``energy/data``).
DATA_PACKAGE = "wavebench.energy"


@cache
def load_data_file(name: str) -> dict[str, Any]:
    """Parse ``energy/data/<name>`` (package data, works from a wheel or a checkout).

    The parsed dict is cached and shared: treat it as read-only.

    Raises:
        FileNotFoundError: when no such data file ships with the package.
    """
    path = resources.files(DATA_PACKAGE).joinpath("data", *name.split("/"))
    if not path.is_file():
        raise FileNotFoundError(f"energy data file {name!r} is not shipped in {DATA_PACKAGE}/data")
    return json.loads(path.read_text(encoding="utf-8"))


def _check_finite(owner: object, *, non_negative: tuple[str, ...] = (), positive: tuple[str, ...] = ()) -> None:
    label = type(owner).__name__
    for f in fields(owner):  # type: ignore[arg-type]
        value = getattr(owner, f.name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"{label}.{f.name} must be a finite number, got {value!r}")
        if f.name in non_negative and value < 0:
            raise ValueError(f"{label}.{f.name} must be >= 0, got {value!r}")
        if f.name in positive and value <= 0:
            raise ValueError(f"{label}.{f.name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class PFMCoefficients:
    """Coefficients of the capped degree-3 fuel-rate polynomial (seed paper, section 3).

    ``f(v, a) = max(C0 + C1 v + C2 v^2 + C3 v^3 + p0 a + p1 a v + p2 a v^2 + q0 a+^2 + q1 a+^2 v, beta0)``
    with ``a+ = max(a, 0)``; v in [m/s], a in [m/s^2], f in [g/s]. The fit constrains all ten
    parameters to be non-negative, which is checked here.
    """

    C0: float  # [g/s] fuel rate at rest (idle)
    C1: float  # [g/s per m/s]
    C2: float  # [g/s per (m/s)^2]
    C3: float  # [g/s per (m/s)^3] aerodynamic-like growth at speed
    p0: float  # [g/s per m/s^2]
    p1: float  # [g/s per (m/s^2 * m/s)] inertial power term a*v
    p2: float  # [g/s per (m/s^2 * (m/s)^2)]
    q0: float  # [g/s per (m/s^2)^2] acceleration-only quadratic term
    q1: float  # [g/s per ((m/s^2)^2 * m/s)]
    beta0: float  # [g/s] minimum fuel rate (fuel-cut floor; not necessarily 0)

    def __post_init__(self) -> None:
        _check_finite(self, non_negative=tuple(f.name for f in fields(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PFMCoefficients:
        """Build from a coefficient file's ``coefficients`` object (all ten keys required)."""
        return cls(**{f.name: float(data[f.name]) for f in fields(cls)})


@dataclass(frozen=True)
class FeasibilityBoundary:
    """Fitted upper acceleration limit ``g(v)`` of the feasible (v, a) region (seed paper, section 3).

    ``g(v) = b4 v + b5 + [v != 0] b1 (v/vm)^b2 (1 - v/vm)^b3``; a sample is infeasible when
    ``v > vm`` or ``a > g(v)``.
    """

    b1: float  # [m/s^2] amplitude of the low-speed bump
    b2: float  # [-] rising exponent of the bump
    b3: float  # [-] falling exponent of the bump
    b4: float  # [m/s^2 per m/s] slope of the linear part
    b5: float  # [m/s^2] intercept of the linear part
    vm: float  # [m/s] top speed of the fit (v_max_fit_mps)

    def __post_init__(self) -> None:
        _check_finite(self, positive=("b2", "b3", "vm"))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FeasibilityBoundary:
        """Build from a class's ``coefficients`` object (``b1`` ... ``b5`` and ``vm``)."""
        return cls(**{f.name: float(data[f.name]) for f in fields(cls)})


@dataclass(frozen=True)
class PFMv2Coefficients:
    """Parameters of a 2023 simplified model (CIRCLES-ENERGY-MODELS 1.0; form in
    ``wavebench.energy.formula.fuel_rate_v2``). Inputs v [m/s], a [m/s^2], grade g [rad]; rate [g/s].

    Gasoline models (``engine`` "si") carry the fuel cut ``vc, beta0, a0 ... a4``; diesel models
    ("ci") the floor ``h0, h1``; the other group is absent (None). The cruising, linear and
    quadratic acceleration terms and the floors are non-negative, as the fit constrains them.
    """

    engine: str  # "si" (gasoline: fuel cut) or "ci" (diesel: floor H(v))
    f_idle: float  # [g/s] fuel rate standing still
    b1: float  # [m/s^2] traction limit of the acceleration
    b2: float  # [m^2/s^3] power limit: b2 / v
    b3: float  # [1/m] drag share of the limit: b3 v^2
    b4: float  # [m/s^2 per rad] cap of the grade's effect on the limit
    b5: float  # [m/s^2 per rad] grade effect at rest
    b6: float  # [m/s^2 per rad per m/s] growth of the grade effect with speed
    c0: float  # [g/s] cruising rate at v = 0
    c1: float  # [g/s per m/s]
    c2: float  # [g/s per (m/s)^2]
    c3: float  # [g/s per (m/s)^3]
    p0: float  # [g/s per m/s^2]
    p1: float  # [g/s per (m/s^2 * m/s)]
    p2: float  # [g/s per (m/s^2 * (m/s)^2)]
    q0: float  # [g/s per (m/s^2)^2]
    q1: float  # [g/s per ((m/s^2)^2 * m/s)]
    z0: float  # [g/s per rad]
    z1: float  # [g/s per (rad * m/s)]
    z2: float  # [g/s per (rad * (m/s)^2)]
    vc: float | None = None  # [m/s] fuel-cut speed (si)
    beta0: float | None = None  # [g/s] floor at or below vc (si)
    a0: float | None = None  # [m/s^2] fuel-cut acceleration a_brake(v, g) = a0 + a1 v + a2 g + a3 v^2 + a4 v g (si)
    a1: float | None = None  # [1/s]
    a2: float | None = None  # [m/s^2 per rad]
    a3: float | None = None  # [1/m]
    a4: float | None = None  # [1/s per rad]
    h0: float | None = None  # [g/s] floor H(v) = h0 + h1 v (ci)
    h1: float | None = None  # [g/s per m/s]

    #: Parameters of each engine type.
    COMMON = ("f_idle", "b1", "b2", "b3", "b4", "b5", "b6", "c0", "c1", "c2", "c3", "p0", "p1", "p2",
              "q0", "q1", "z0", "z1", "z2")
    ENGINE = {"si": ("vc", "beta0", "a0", "a1", "a2", "a3", "a4"), "ci": ("h0", "h1")}
    NON_NEGATIVE = ("f_idle", "b1", "b2", "b3", "b4", "b5", "b6", "c0", "c1", "c2", "c3", "p0", "p1", "p2",
                    "q0", "q1", "vc", "beta0", "h0", "h1")

    def __post_init__(self) -> None:
        label = "PFMv2Coefficients"
        if self.engine not in self.ENGINE:
            raise ValueError(f"{label}.engine must be one of {', '.join(self.ENGINE)}, got {self.engine!r}")
        wanted = (*self.COMMON, *self.ENGINE[self.engine])
        for name in (n for group in self.ENGINE.values() for n in group):
            value = getattr(self, name)
            if name not in wanted and value is not None:
                raise ValueError(f"{label}.{name} belongs to the other engine type, not {self.engine!r}")
        for name in wanted:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{label}.{name} must be a finite number, got {value!r}")
            if name in self.NON_NEGATIVE and value < 0:
                raise ValueError(f"{label}.{name} must be >= 0, got {value!r}")
        if self.q0 == 0 and self.q1 == 0:
            raise ValueError(f"{label}: q0 and q1 are both 0, so the vertex a* of the polynomial in a is undefined")

    @classmethod
    def parameter_names(cls, engine: str) -> tuple[str, ...]:
        """The coefficient keys a class with this engine type must give."""
        return (*cls.COMMON, *cls.ENGINE[engine])

    @classmethod
    def from_dict(cls, data: dict[str, Any], engine: str) -> PFMv2Coefficients:
        """Build from a class's ``coefficients`` object: exactly the keys of its engine type."""
        return cls(engine=engine, **{name: float(data[name]) for name in cls.parameter_names(engine)})
