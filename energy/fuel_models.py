"""Fitted polynomial fuel models (PFM), one per vehicle class, with versioned ids.

Lee et al., "Integrated Framework of Vehicle Dynamics, Instabilities, Energy Models, and Sparse
Flow Smoothing Controllers" (DICPS 2021), section 3: Autonomie vehicle models are reduced to a
capped degree-3 polynomial fuel rate ``f(v, a)`` [g/s] and a fitted feasibility boundary ``g(v)``.
Reported errors against Autonomie over EPA and WLTC cycles are within 4 % (Table 1).

Ids are ``pfm-v1/<class>``; a changed number means a new file ``pfm_v2.json`` and new ids
``pfm-v2/<class>`` so that old leaderboard rows stay comparable. Everything here is vectorised:
inputs are numpy arrays (or scalars) of speed v [m/s] and acceleration a [m/s^2]. The functions
``*_by_model`` evaluate a different model per row. The formulas themselves live in
``wavebench.energy.formula``, which ``wavebench.energy.duckdb`` also turns into the SQL macros: one formula for both.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from types import SimpleNamespace
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from wavebench.energy import formula
from wavebench.energy.coefficients import FeasibilityBoundary, PFMCoefficients, load_coefficient_file
from wavebench.energy.formula import NUMPY
from wavebench.energy.units import UNITS_SOURCE, Fuel, get_fuel, mpg_from_gallons

#: Version tag of the energy models results are computed with (tag result rows with it).
ENERGY_VERSION = "pfm-v1"

#: Coefficient file of each model version.
DATA_FILES: dict[str, str] = {"pfm-v1": "pfm_v1.json"}

#: Vehicle classes in display order, with their titles (seed paper, Table 1).
VEHICLE_CLASSES: dict[str, str] = {
    "compact-sedan": "Compact sedan (SI)",
    "midsize-sedan": "Midsize sedan (SI)",
    "midsize-suv": "Midsize SUV (SI)",
    "light-duty-pickup": "Light-duty pickup (SI)",
    "class3-pnd-truck": "Class 3 pickup-and-delivery truck (CI)",
    "rav4-2019": "2019 Toyota RAV4 (SI)",
    "class8-tractor-trailer": "Class 8 tractor-trailer (CI)",
}

PAPER = "Lee et al. 2021, DICPS, section 3 (fitted polynomial model), Table 1"


class UnknownEnergyModel(KeyError):
    """An energy model id that is not registered; the message lists the known ids."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class EnergyModel:
    """One fitted polynomial fuel model.

    Attributes:
        id: versioned id, ``<version>/<vehicle_class>`` (``pfm-v1/rav4-2019``).
        vehicle_class: the class part of the id.
        title: human-readable name.
        fuel: the fuel it burns, with its unit constants.
        mass_kg: [kg] test mass of the modelled vehicle (load half full).
        coefficients: fuel-rate polynomial.
        boundary: feasibility boundary g(v).
        source_name: name of the coefficient set in the publishing code base.
        reference: where the model comes from.
    """

    id: str
    vehicle_class: str
    title: str
    fuel: Fuel
    mass_kg: float  # [kg]
    coefficients: PFMCoefficients
    boundary: FeasibilityBoundary
    source_name: str = ""
    reference: str = PAPER

    def __post_init__(self) -> None:
        version, _, cls = self.id.partition("/")
        if not (version.startswith("pfm-v") and cls == self.vehicle_class and cls):
            raise ValueError(f"EnergyModel.id must be 'pfm-v<N>/{self.vehicle_class}', got {self.id!r}")
        if not (np.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"EnergyModel.mass_kg must be a finite number > 0, got {self.mass_kg!r}")

    @property
    def version(self) -> str:
        """The version part of the id (``pfm-v1``)."""
        return self.id.partition("/")[0]

    @property
    def gallons_per_gram(self) -> float:
        """[gal/g] of this model's fuel."""
        return self.fuel.gallons_per_gram

    def fuel_rate(self, v: Any, a: Any) -> np.ndarray:
        """Fuel mass rate [g/s] at speed v [m/s] and acceleration a [m/s^2], never below beta0."""
        return _fuel_rate(self.coefficients, _f64(v), _f64(a))

    def feasibility_boundary(self, v: Any) -> np.ndarray:
        """Largest feasible acceleration g(v) [m/s^2] at speed v [m/s]."""
        return _boundary(self.boundary, _f64(v))

    def infeasible(self, v: Any, a: Any) -> np.ndarray:
        """True where (v, a) lies outside the fitted region: v > vm or a > g(v). False for NaN."""
        return _infeasible(self.boundary, _f64(v), _f64(a))

    def power(self, v: Any, a: Any) -> np.ndarray:
        """Fuel power [W]: fuel rate [g/s] times the fuel's lower heating value [J/g].

        This is the chemical energy flow into the engine, not the power at the wheels.
        """
        return self.fuel_rate(v, a) * self.fuel.j_per_g

    def gallons(self, fuel_g: Any) -> np.ndarray:
        """Fuel mass [g] to volume [gal]."""
        return _f64(fuel_g) * self.fuel.gallons_per_gram


def _f64(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


# The formulas live in energy.formula and take their parameters by attribute, so they run
# unchanged on one model's scalar coefficients, on per-row arrays gathered from the table below
# and, in energy.duckdb, as generated SQL: one formula, three uses.
def _fuel_rate(c: Any, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    return formula.fuel_rate(c, v, a, NUMPY)


def _boundary(b: Any, v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return formula.feasibility_boundary(b, v, NUMPY)


def _infeasible(b: Any, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return formula.infeasible(b, v, a, NUMPY)


def _build_registry() -> dict[str, EnergyModel]:
    models: dict[str, EnergyModel] = {}
    reference_units = load_coefficient_file(UNITS_SOURCE)["unit_constants"]
    for version, file_name in DATA_FILES.items():
        data = load_coefficient_file(file_name)
        if data.get("unit_constants", reference_units) != reference_units:
            raise ValueError(f"{file_name}: unit_constants differ from {UNITS_SOURCE}; there is one set of units")
        entries: dict[str, Any] = data["models"]
        order = [c for c in VEHICLE_CLASSES if c in entries] + [c for c in entries if c not in VEHICLE_CLASSES]
        for cls in order:
            entry = entries[cls]
            model = EnergyModel(
                id=f"{version}/{cls}",
                vehicle_class=cls,
                title=VEHICLE_CLASSES.get(cls, cls.replace("-", " ").capitalize()),
                fuel=get_fuel(entry["fuel"]),
                mass_kg=float(entry["mass_kg"]),
                coefficients=PFMCoefficients.from_dict(entry["coefficients"]),
                boundary=FeasibilityBoundary.from_dict(entry["feasibility_boundary"], entry["v_max_fit_mps"]),
                source_name=entry.get("source_name", ""),
            )
            models[model.id] = model
    return models


#: Every registered energy model by id, in display order.
ENERGY_MODELS: dict[str, EnergyModel] = _build_registry()
ENERGY_MODEL_IDS: tuple[str, ...] = tuple(ENERGY_MODELS)


def get_energy_model(model_id: str | EnergyModel) -> EnergyModel:
    """The registered model with this id (a model passes through).

    Raises:
        UnknownEnergyModel: a KeyError whose message lists the known ids.
    """
    if isinstance(model_id, EnergyModel):
        return model_id
    try:
        return ENERGY_MODELS[model_id]
    except (KeyError, TypeError):
        raise UnknownEnergyModel(
            f"unknown energy model id {model_id!r}; known ids: {', '.join(ENERGY_MODEL_IDS)}"
        ) from None


def gallons_per_gram(model: str | EnergyModel) -> float:
    """[gal/g] of the fuel the model burns."""
    return get_energy_model(model).fuel.gallons_per_gram


def mpg(distance_m: Any, fuel_g: Any, model: str | EnergyModel) -> Any:
    """Fuel economy [mile/gal] of distance [m] driven on fuel [g] by one model; vectorised."""
    return mpg_from_gallons(distance_m, _f64(fuel_g) * gallons_per_gram(model))


# Per-row evaluation: one array per parameter, indexed by a model's position in ENERGY_MODEL_IDS.
_TABLE = SimpleNamespace(
    **{name: np.array([getattr(m.coefficients, name) for m in ENERGY_MODELS.values()])
       for name in PFMCoefficients.__dataclass_fields__},
    **{name: np.array([getattr(m.boundary, name) for m in ENERGY_MODELS.values()])
       for name in FeasibilityBoundary.__dataclass_fields__},
    j_per_g=np.array([m.fuel.j_per_g for m in ENERGY_MODELS.values()]),
    gallons_per_gram=np.array([m.fuel.gallons_per_gram for m in ENERGY_MODELS.values()]),
)
_CODE_OF: dict[str, int] = {model_id: k for k, model_id in enumerate(ENERGY_MODEL_IDS)}


def model_codes(model_ids: Any) -> np.ndarray:
    """Position of each id in ``ENERGY_MODEL_IDS`` (int64), -1 where the id is null/None.

    Accepts a pyarrow (chunked, string or dictionary) array, a numpy array, a sequence or a single
    id. Arrow input is the fast path (about 30 ns per row on 5 M rows).

    Raises:
        UnknownEnergyModel: when any non-null id is not registered; the message names them.
    """
    if isinstance(model_ids, str):
        return np.array([_CODE_OF[get_energy_model(model_ids).id]], dtype=np.int64)
    arr = model_ids if isinstance(model_ids, pa.Array | pa.ChunkedArray) else pa.array(np.asarray(model_ids, dtype=object))
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(arr.type.value_type)
    if not pa.types.is_string(arr.type):
        arr = arr.cast(pa.string())
    codes = pc.index_in(arr, options=_id_lookup())
    if codes.null_count == 0:  # the common case: no null, no unknown id
        return codes.to_numpy().astype(np.int64)
    if codes.null_count != arr.null_count:
        unknown = pc.unique(pc.filter(arr, pc.and_(pc.is_null(codes), pc.is_valid(arr)))).to_pylist()
        shown = ", ".join(repr(u) for u in unknown[:5]) + (", ..." if len(unknown) > 5 else "")
        raise UnknownEnergyModel(f"unknown energy model id(s) {shown}; known ids: {', '.join(ENERGY_MODEL_IDS)}")
    return pc.fill_null(codes, -1).to_numpy().astype(np.int64)


@cache
def _id_lookup() -> pc.SetLookupOptions:
    # Built on first use: creating Arrow arrays imports pandas, which ``import energy`` should not.
    return pc.SetLookupOptions(pa.array(ENERGY_MODEL_IDS, type=pa.string()))


def _rows(codes: np.ndarray, names: tuple[str, ...]) -> SimpleNamespace:
    """The named parameters for each row; plain scalars when every row uses one model."""
    valid = codes >= 0
    if codes.size and valid.all() and (codes == codes[0]).all():
        return SimpleNamespace(**{n: float(getattr(_TABLE, n)[codes[0]]) for n in names})
    # Null rows borrow model 0's parameters and are set to NaN by the caller.
    safe = np.where(valid, codes, 0)
    return SimpleNamespace(**{n: getattr(_TABLE, n)[safe] for n in names})


_FUEL_PARAMS = tuple(PFMCoefficients.__dataclass_fields__)
_BOUNDARY_PARAMS = tuple(FeasibilityBoundary.__dataclass_fields__)
_POWER_PARAMS = (*_FUEL_PARAMS, "j_per_g")


#: Rows evaluated per block: the gathered per-row parameters of a block stay in cache, which
#: makes 5 M rows about 2-3x faster than one pass over whole-array temporaries.
_BLOCK_ROWS = 1 << 14


def _per_row(codes: np.ndarray, params: tuple[str, ...], formula: Any, *arrays: Any, dtype: Any = np.float64) -> np.ndarray:
    """Evaluate ``formula(parameters, *arrays)`` with each row's model parameters, block by block."""
    arrays = [_f64(x) for x in arrays]
    if codes.ndim == 1 and codes.size <= _BLOCK_ROWS and all(x.shape == codes.shape for x in arrays):
        return np.asarray(formula(_rows(codes, params), *arrays), dtype=dtype)  # one DuckDB chunk
    codes, *arrays = np.broadcast_arrays(codes, *arrays)
    flat_codes = codes.ravel()
    flat = [x.ravel() for x in arrays]
    out = np.empty(flat_codes.shape, dtype)
    for start in range(0, flat_codes.size, _BLOCK_ROWS):
        sl = slice(start, start + _BLOCK_ROWS)
        out[sl] = formula(_rows(flat_codes[sl], params), *(x[sl] for x in flat))
    return out.reshape(codes.shape)


def _fuel_power(p: Any, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    return formula.power(p, v, a, NUMPY)


def fuel_rate_by_model(model_ids: Any, v: Any, a: Any) -> np.ndarray:
    """Fuel rate [g/s] with each row's own model; NaN where the id is null.

    Args:
        model_ids: one energy model id per row (see ``model_codes`` for accepted types).
        v: [m/s] speeds.
        a: [m/s^2] accelerations (the denoised ones, reference section 1).
    """
    codes = model_codes(model_ids)
    return _null_to_nan(codes, _per_row(codes, _FUEL_PARAMS, _fuel_rate, v, a))


def power_by_model(model_ids: Any, v: Any, a: Any) -> np.ndarray:
    """Fuel power [W] (fuel rate times lower heating value) with each row's own model."""
    codes = model_codes(model_ids)
    return _null_to_nan(codes, _per_row(codes, _POWER_PARAMS, _fuel_power, v, a))


def feasibility_boundary_by_model(model_ids: Any, v: Any) -> np.ndarray:
    """g(v) [m/s^2] with each row's own model; NaN where the id is null."""
    codes = model_codes(model_ids)
    return _null_to_nan(codes, _per_row(codes, _BOUNDARY_PARAMS, _boundary, v))


def infeasible_by_model(model_ids: Any, v: Any, a: Any) -> np.ndarray:
    """Infeasible flag with each row's own model; False where the id is null or v, a are NaN."""
    codes = model_codes(model_ids)
    flags = _per_row(codes, _BOUNDARY_PARAMS, _infeasible, v, a, dtype=bool)
    return flags & np.broadcast_to(codes >= 0, flags.shape)


def gallons_per_gram_by_model(model_ids: Any) -> np.ndarray:
    """[gal/g] of each row's model fuel; NaN where the id is null."""
    codes = model_codes(model_ids)
    return np.where(codes >= 0, _TABLE.gallons_per_gram[np.where(codes >= 0, codes, 0)], np.nan)


def _null_to_nan(codes: np.ndarray, values: np.ndarray) -> np.ndarray:
    if codes.size and codes.min() < 0:
        values[np.broadcast_to(codes < 0, values.shape)] = np.nan
    return values
