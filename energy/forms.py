"""The forms an energy-model family can take: how a class's coefficients become a fuel rate.

A family file names its form (``"form": "pfm-v2"``); the form says which coefficients a class
must give, validates them, and evaluates the formulas of ``wavebench.energy.formula`` with numpy
or as SQL (one formula, two evaluations). Two forms exist:

- ``pfm-v1``: the capped polynomial of the seed paper (Lee et al. 2021, DICPS, section 3) with its
  feasibility boundary g(v); no grade input.
- ``pfm-v2``: the CIRCLES consortium's 2023 simplified models, with road grade, projection of
  infeasible accelerations, the vertex a+, the gasoline fuel cut, the diesel floor and idle.

Adding a family of an existing form needs no code at all; a new form is a new class here.
Every form evaluates ``fuel_rate(p, v, a, g, ops)`` [g/s], ``infeasible(p, v, a, g, ops)`` and
``max_accel(p, v, g, ops)`` [m/s^2] with v [m/s], a [m/s^2] and the grade g [rad].
"""

from __future__ import annotations

import math
from dataclasses import fields
from types import SimpleNamespace
from typing import Any

from wavebench.energy import formula
from wavebench.energy.coefficients import FeasibilityBoundary, PFMCoefficients, PFMv2Coefficients
from wavebench.energy.units import Fuel


class PFMv1:
    """The seed paper's fitted polynomial (``f = max(poly(v, a), beta0)``, boundary g(v))."""

    id = "pfm-v1"
    title = "Capped degree-3 polynomial in speed and acceleration (Lee et al. 2021, section 3)"
    uses_grade = False
    #: Whether SQL evaluates ``max_accel`` once per sample in an earlier projection and passes it on.
    stages_max_accel = False
    options: dict[str, Any] = {}
    _NAMES = (*(f.name for f in fields(PFMCoefficients)), *(f.name for f in fields(FeasibilityBoundary)))

    def coefficient_names(self, fuel: Fuel) -> tuple[str, ...]:
        """The keys of a class's ``coefficients`` object."""
        return self._NAMES

    def parse(self, coefficients: dict[str, Any], fuel: Fuel, options: dict[str, Any]) -> tuple[Any, Any, SimpleNamespace]:
        """``(coefficients, boundary, params)``: the typed objects and the namespace the formulas read."""
        c = PFMCoefficients.from_dict(coefficients)
        b = FeasibilityBoundary.from_dict(coefficients)
        params = SimpleNamespace(**{n: getattr(c, n) for n in c.__dataclass_fields__},
                                 **{n: getattr(b, n) for n in b.__dataclass_fields__}, j_per_g=fuel.j_per_g)
        return c, b, params

    def kernel(self, params: SimpleNamespace) -> tuple[Any, ...]:
        """Models with the same kernel share one formula and differ only in numbers."""
        return (self.id,)

    def numeric(self, params: SimpleNamespace) -> tuple[str, ...]:
        return (*self._NAMES, "j_per_g")

    def fuel_rate(self, p: Any, v: Any, a: Any, g: Any, ops: Any, a_max: Any = None) -> Any:
        return formula.fuel_rate(p, v, a, ops)

    def infeasible(self, p: Any, v: Any, a: Any, g: Any, ops: Any, a_max: Any = None) -> Any:
        return formula.infeasible(p, v, a, ops)

    def max_accel(self, p: Any, v: Any, g: Any, ops: Any) -> Any:
        return formula.feasibility_boundary(p, v, ops)


class PFMv2:
    """The 2023 simplified models (``wavebench.energy.formula.fuel_rate_v2``)."""

    id = "pfm-v2"
    title = "2023 simplified models: polynomial with grade, projection, fuel cut, diesel floor, idle"
    uses_grade = True
    #: a_max appears in the projection, the fuel cut and the flag: SQL evaluates it once per sample
    #: and model in a projection of its own (2-3x faster than inlining it everywhere).
    stages_max_accel = True
    #: Family options and their defaults: project infeasible accelerations onto a_max (the release's default).
    options: dict[str, Any] = {"project": True}
    ENGINE_OF_FUEL = {"gasoline": "si", "diesel": "ci"}

    def coefficient_names(self, fuel: Fuel) -> tuple[str, ...]:
        return PFMv2Coefficients.parameter_names(self.ENGINE_OF_FUEL[fuel.name])

    def parse(self, coefficients: dict[str, Any], fuel: Fuel, options: dict[str, Any]) -> tuple[Any, Any, SimpleNamespace]:
        engine = self.ENGINE_OF_FUEL[fuel.name]
        c = PFMv2Coefficients.from_dict(coefficients, engine)
        names = PFMv2Coefficients.parameter_names(engine)
        project = options.get("project", self.options["project"])
        if not isinstance(project, bool):
            raise ValueError(f"option 'project' must be true or false, got {project!r}")
        params = SimpleNamespace(**{n: getattr(c, n) for n in names}, engine=engine, project=project,
                                 j_per_g=fuel.j_per_g)
        return c, None, params

    def kernel(self, params: SimpleNamespace) -> tuple[Any, ...]:
        return (self.id, params.engine, params.project)

    def numeric(self, params: SimpleNamespace) -> tuple[str, ...]:
        return (*PFMv2Coefficients.parameter_names(params.engine), "j_per_g")

    def fuel_rate(self, p: Any, v: Any, a: Any, g: Any, ops: Any, a_max: Any = None) -> Any:
        return formula.fuel_rate_v2(p, v, a, g, ops, a_max)

    def infeasible(self, p: Any, v: Any, a: Any, g: Any, ops: Any, a_max: Any = None) -> Any:
        return formula.infeasible_v2(p, v, a, g, ops, a_max)

    def max_accel(self, p: Any, v: Any, g: Any, ops: Any) -> Any:
        return formula.max_accel_v2(p, v, g, ops)


#: Every form by id.
FORMS: dict[str, Any] = {form.id: form for form in (PFMv1(), PFMv2())}


def get_form(form_id: str) -> Any:
    """The form with this id.

    Raises:
        KeyError: for an unknown form; the message lists the known ones.
    """
    try:
        return FORMS[form_id]
    except (KeyError, TypeError):
        raise KeyError(f"unknown energy-model form {form_id!r}; known forms: {', '.join(FORMS)}") from None


def power_factor_matches(gs_to_kw: float, fuel: Fuel) -> bool:
    """Whether a file's ``gs_to_kw`` [kW per g/s] is the fuel's lower heating value [J/g] / 1000."""
    return math.isclose(float(gs_to_kw) * 1000.0, fuel.j_per_g, rel_tol=1e-9)
