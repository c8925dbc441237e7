"""Fitted polynomial model (PFM) coefficients, read from the package data files.

The numbers live only in ``energy/data/pfm_v<N>.json`` (version 1 are the Autonomie-fitted models
of Lee et al. 2021, section 3, Table 1, as published by the CIRCLES consortium). This module turns
one model's entry into validated, frozen parameter objects; it holds no number itself.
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
def load_coefficient_file(name: str) -> dict[str, Any]:
    """Parse ``energy/data/<name>`` (package data, works from a wheel or a checkout).

    The parsed dict is cached and shared: treat it as read-only.

    Raises:
        FileNotFoundError: when no such data file ships with the package.
    """
    path = resources.files(DATA_PACKAGE).joinpath("data", name)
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
    def from_dict(cls, data: dict[str, Any], vm: float) -> FeasibilityBoundary:
        """Build from a file's ``feasibility_boundary`` object and its ``v_max_fit_mps``."""
        return cls(**{name: float(data[name]) for name in ("b1", "b2", "b3", "b4", "b5")}, vm=float(vm))
