"""Energy models by id, and their evaluation on arrays with a different model per row.

The models come from the family files (``wavebench.energy.families``): ``pfm-v1/<class>`` are the
fitted polynomial models of Lee et al., "Integrated Framework of Vehicle Dynamics, Instabilities,
Energy Models, and Sparse Flow Smoothing Controllers" (DICPS 2021), section 3 (within 4 % of
Autonomie over EPA and WLTC cycles, Table 1); ``pfm-v2/<class>`` the CIRCLES consortium's 2023
simplified models with road grade; any other family is a file in ``$WAVEBENCH_ENERGY_MODELS``.

Everything here is vectorised: speed v [m/s], acceleration a [m/s^2] and grade g [rad] are numpy
arrays (or scalars). The functions ``*_by_model`` evaluate a different model per row, grouping
the rows by formula (a form and its flags) and evaluating each group with per-row parameters.
The formulas themselves live in ``wavebench.energy.formula``, which ``wavebench.energy.duckdb``
also turns into the SQL macros: one formula for both.
"""

from __future__ import annotations

from functools import cache
from types import SimpleNamespace
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from wavebench.energy.families import REGISTRY, EnergyModel
from wavebench.energy.formula import NUMPY
from wavebench.energy.units import mpg_from_gallons

#: The energy version results are computed with: every loaded family and its content hash.
ENERGY_VERSION = REGISTRY.version


class UnknownEnergyModel(KeyError):
    """An energy model id that is not registered; the message lists the known ids."""

    def __str__(self) -> str:
        return str(self.args[0])


def _f64(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


#: Every registered energy model by id, in display order.
ENERGY_MODELS: dict[str, EnergyModel] = REGISTRY.models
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


# Per-row evaluation. Models that share a kernel (a form and its flags) share one formula and
# differ only in numbers: each kernel has one array per parameter, indexed by a model's position
# in ENERGY_MODEL_IDS (models of other kernels hold 0 there, never read).
@cache
def _kernel_tables() -> tuple[tuple[tuple[Any, SimpleNamespace, tuple[str, ...]], ...], np.ndarray]:
    """``(kernels, kernel_of_code)``: each kernel's form, parameter table and numeric names, and
    the kernel of each model code."""
    groups: dict[tuple, list[int]] = {}
    models = list(ENERGY_MODELS.values())
    for k, m in enumerate(models):
        groups.setdefault(m.form.kernel(m.params), []).append(k)
    kernels = []
    of = np.zeros(len(models), dtype=np.int64)
    for j, members in enumerate(groups.values()):
        first = models[members[0]]
        names = first.form.numeric(first.params)
        table = {name: np.zeros(len(models)) for name in names}
        for k in members:
            of[k] = j
            for name in names:
                table[name][k] = getattr(models[k].params, name)
        flags = {key: value for key, value in vars(first.params).items() if key not in names}
        kernels.append((first.form, SimpleNamespace(table=table, flags=flags), names))
    return tuple(kernels), of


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


def _rows(kernel: SimpleNamespace, codes: np.ndarray, names: tuple[str, ...]) -> SimpleNamespace:
    """The kernel's parameters for each row; plain scalars when every row uses one model."""
    valid = codes >= 0
    if codes.size and valid.all() and (codes == codes[0]).all():
        return SimpleNamespace(**kernel.flags, **{n: float(kernel.table[n][codes[0]]) for n in names})
    # Null rows borrow model 0's parameters and are set to NaN by the caller.
    safe = np.where(valid, codes, 0)
    return SimpleNamespace(**kernel.flags, **{n: kernel.table[n][safe] for n in names})


#: Rows evaluated per block: the gathered per-row parameters of a block stay in cache, which
#: makes 5 M rows about 2-3x faster than one pass over whole-array temporaries.
_BLOCK_ROWS = 1 << 14


def _blocks(kernel: SimpleNamespace, names: tuple[str, ...], evaluate: Any, codes: np.ndarray,
            arrays: list[np.ndarray], dtype: Any) -> np.ndarray:
    """``evaluate(parameters, *arrays)`` over flat arrays of one kernel, block by block."""
    if codes.size <= _BLOCK_ROWS:
        return np.asarray(evaluate(_rows(kernel, codes, names), *arrays), dtype=dtype)
    out = np.empty(codes.shape, dtype)
    for start in range(0, codes.size, _BLOCK_ROWS):
        sl = slice(start, start + _BLOCK_ROWS)
        out[sl] = evaluate(_rows(kernel, codes[sl], names), *(x[sl] for x in arrays))
    return out


def _per_row(codes: np.ndarray, method: str, *arrays: Any, dtype: Any = np.float64) -> np.ndarray:
    """Evaluate the form's ``method`` with each row's model parameters, grouped by kernel."""
    codes, *arrays = np.broadcast_arrays(codes, *(_f64(x) for x in arrays))
    shape = codes.shape
    flat_codes = codes.ravel()
    flat = [x.ravel() for x in arrays]
    kernels, kernel_of_code = _kernel_tables()
    which = kernel_of_code[np.where(flat_codes >= 0, flat_codes, 0)]
    present = np.unique(which) if flat_codes.size else np.array([0])
    with np.errstate(invalid="ignore", divide="ignore"):
        if present.size == 1:
            form, kernel, names = kernels[int(present[0])]
            out = _blocks(kernel, names, _method(form, method), flat_codes, flat, dtype)
        else:
            out = np.empty(flat_codes.shape, dtype)
            for j in present:
                form, kernel, names = kernels[int(j)]
                rows = np.flatnonzero(which == j)
                out[rows] = _blocks(kernel, names, _method(form, method), flat_codes[rows], [x[rows] for x in flat], dtype)
    return out.reshape(shape)


def _method(form: Any, method: str) -> Any:
    if method == "fuel_rate":
        return lambda p, v, a, g: form.fuel_rate(p, v, a, g, NUMPY)
    if method == "power":
        return lambda p, v, a, g: form.fuel_rate(p, v, a, g, NUMPY) * p.j_per_g
    if method == "infeasible":
        return lambda p, v, a, g: form.infeasible(p, v, a, g, NUMPY)
    return lambda p, v, g: form.max_accel(p, v, g, NUMPY)


def fuel_rate_by_model(model_ids: Any, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
    """Fuel rate [g/s] with each row's own model; NaN where the id is null.

    Args:
        model_ids: one energy model id per row (see ``model_codes`` for accepted types).
        v: [m/s] speeds.
        a: [m/s^2] accelerations (the denoised ones, reference section 1).
        g: [rad] road grade (models without a grade input ignore it).
    """
    codes = model_codes(model_ids)
    return _null_to_nan(codes, _per_row(codes, "fuel_rate", v, a, g))


def power_by_model(model_ids: Any, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
    """Fuel power [W] (fuel rate times lower heating value) with each row's own model."""
    codes = model_codes(model_ids)
    return _null_to_nan(codes, _per_row(codes, "power", v, a, g))


def feasibility_boundary_by_model(model_ids: Any, v: Any, g: Any = 0.0) -> np.ndarray:
    """Largest feasible acceleration [m/s^2] with each row's own model; NaN where the id is null."""
    codes = model_codes(model_ids)
    return _null_to_nan(codes, _per_row(codes, "max_accel", v, g))


def infeasible_by_model(model_ids: Any, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
    """Infeasible flag with each row's own model; False where the id is null or v, a are NaN."""
    codes = model_codes(model_ids)
    flags = _per_row(codes, "infeasible", v, a, g, dtype=bool)
    return flags & np.broadcast_to(codes >= 0, flags.shape)


def gallons_per_gram_by_model(model_ids: Any) -> np.ndarray:
    """[gal/g] of each row's model fuel; NaN where the id is null."""
    codes = model_codes(model_ids)
    return np.where(codes >= 0, _gallons_table()[np.where(codes >= 0, codes, 0)], np.nan)


def _null_to_nan(codes: np.ndarray, values: np.ndarray) -> np.ndarray:
    if codes.size and codes.min() < 0:
        values[np.broadcast_to(codes < 0, values.shape)] = np.nan
    return values


@cache
def _gallons_table() -> np.ndarray:
    return np.array([m.fuel.gallons_per_gram for m in ENERGY_MODELS.values()])
