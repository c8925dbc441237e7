"""Fuels and the one set of unit constants every energy figure goes through.

The predecessor converted grams to gallons with two different constants (1.268 gal/h per g/s in
its leaderboard SQL, 1.119 for every fuel in its Python), so simulation-side and leaderboard mpg
disagreed. Here the constants are read once from ``energy/data/units.json`` and
every path (Python, DuckDB functions, KPI queries) converts through this module:

- gasoline: 1 g/s = 1.268 gal/h (about 2839 g per gallon), lower heating value 42 360 J/g;
- diesel: 1 g/s = 1.119 gal/h (about 3217 g per gallon), lower heating value 42 470 J/g;
- 1 mile = 1609.344 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from wavebench.core.units import METERS_PER_MILE, SECONDS_PER_HOUR
from wavebench.energy.coefficients import load_data_file

#: The data file that defines the project's units.
UNITS_SOURCE = "units.json"


@dataclass(frozen=True)
class Fuel:
    """A fuel's conversion constants.

    Attributes:
        name: ``gasoline`` or ``diesel``.
        gal_per_h_per_g_per_s: [gal/h per g/s] volume rate of one gram per second.
        j_per_g: [J/g] lower heating value (chemical energy per gram burnt).
    """

    name: str
    gal_per_h_per_g_per_s: float  # [gal/h per g/s]
    j_per_g: float  # [J/g] lower heating value

    def __post_init__(self) -> None:
        for field_name in ("gal_per_h_per_g_per_s", "j_per_g"):
            value = getattr(self, field_name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"Fuel {self.name!r}: {field_name} must be a finite number > 0, got {value!r}")

    @property
    def gallons_per_gram(self) -> float:
        """[gal/g] volume of one gram of this fuel."""
        return self.gal_per_h_per_g_per_s / SECONDS_PER_HOUR

    @property
    def grams_per_gallon(self) -> float:
        """[g/gal] mass of one gallon of this fuel."""
        return SECONDS_PER_HOUR / self.gal_per_h_per_g_per_s


def _load_fuels() -> dict[str, Fuel]:
    constants: dict[str, Any] = load_data_file(UNITS_SOURCE)
    if float(constants["meters_per_mile"]) != METERS_PER_MILE:
        raise ValueError(f"{UNITS_SOURCE}: meters_per_mile {constants['meters_per_mile']!r} is not the "
                         f"international mile, {METERS_PER_MILE} m")
    return {
        name: Fuel(name, float(constants[f"{name}_gal_per_h_per_g_per_s"]), float(constants[f"{name}_J_per_g"]))
        for name in ("gasoline", "diesel")
    }


#: Fuel name -> constants.
FUELS = _load_fuels()


def get_fuel(name: str) -> Fuel:
    """The fuel called ``name``.

    Raises:
        KeyError: for an unknown fuel; the message lists the known ones.
    """
    try:
        return FUELS[name]
    except KeyError:
        raise KeyError(f"unknown fuel {name!r}; known fuels: {', '.join(sorted(FUELS))}") from None


def miles(distance_m: Any) -> Any:
    """Distance [m] to [mile]; vectorised."""
    return np.asarray(distance_m, dtype=float) / METERS_PER_MILE


def mpg_from_gallons(distance_m: Any, gallons: Any) -> Any:
    """Fuel economy [mile/gal] from distance [m] and volume [gal]; vectorised, inf for zero gallons."""
    with np.errstate(divide="ignore", invalid="ignore"):
        result = miles(distance_m) / np.asarray(gallons, dtype=float)
    return result[()] if isinstance(result, np.ndarray) and result.ndim == 0 else result
