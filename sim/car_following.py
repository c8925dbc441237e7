"""Second-order car-following models as pure vectorised functions.

A model is ``accel(gap, v, dv, params) -> array`` with

- ``gap``: [m] bumper-to-bumper distance to the leader (``inf`` without a leader),
- ``v``: [m/s] own speed,
- ``dv``: [m/s] leader speed minus own speed (``leader_rel_speed``; negative when closing in),

all numpy arrays of one shape. Models know nothing about roads or simulators, so they are tested
directly and shared by the numpy engine and the SUMO backend.

Besides the acceleration, a model may register two optional closed forms used by the stability
analysis and the engine's physics tests: the equilibrium gap ``s_e(v)`` (the gap at which
``f(s, v, 0) = 0``) and the partial derivatives at equilibrium. Models without them get numerical
versions (bisection, central differences) from :func:`equilibrium_gap` and ``wavebench.sim.stability``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from wavebench.sim.params import params_from_overrides

AccelFn = Callable[[np.ndarray, np.ndarray, np.ndarray, object], np.ndarray]
#: ``(v, params) -> s_e`` [m]: the equilibrium gap at speed ``v`` [m/s].
EquilibriumGapFn = Callable[[np.ndarray, object], np.ndarray]
#: ``(v, params) -> (df/ds, df/dv, df/d(dv))`` evaluated at ``(s_e(v), v, 0)``.
PartialsFn = Callable[[np.ndarray, object], tuple[np.ndarray, np.ndarray, np.ndarray]]

#: [m] gaps are floored here before dividing by them, so a touching pair brakes hard but finitely.
MIN_GAP = 1e-3


def _check_positive(params: object) -> None:
    """Raise ValueError naming the first field of ``params`` that is not a finite number > 0."""
    for f in fields(params):
        value = getattr(params, f.name)
        if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
            raise ValueError(f"{type(params).__name__}.{f.name} must be a finite number > 0, got {value!r}")


def _no_reversing(v: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """A stopped car does not reverse: negative acceleration at v <= 0 becomes 0 (seed paper, sec. 2)."""
    return np.where((v <= 0.0) & (acc < 0.0), 0.0, acc)


# --------------------------------------------------------------------------------------------- IDM


@dataclass(frozen=True)
class IDMParams:
    """Intelligent Driver Model parameters (Treiber, Hennecke, Helbing 2000).

    Defaults are the seed paper's human driver (Lee et al. 2021, section 2), chosen so that waves
    grow from small perturbations in 10-30 s near the critical density.
    """

    a: float = 1.3  # [m/s^2] maximum acceleration
    b: float = 2.0  # [m/s^2] comfortable deceleration
    v0: float = 30.0  # [m/s] desired speed
    delta: float = 4.0  # [-] free-road acceleration exponent
    T: float = 1.0  # [s] desired time headway
    s0: float = 1.0  # [m] jam distance (gap kept at standstill)

    def __post_init__(self) -> None:
        _check_positive(self)


def idm_accel(gap: np.ndarray, v: np.ndarray, dv: np.ndarray, p: IDMParams) -> np.ndarray:
    """IDM acceleration [m/s^2] (seed paper eq. 2).

    ``s* = s0 + v T + max(0, v (v - v_lead)) / (2 sqrt(a b))``; the acceleration is replaced by 0
    where it is negative at v = 0 (a stopped car does not reverse).
    """
    return _no_reversing(np.asarray(v, dtype=float), idm_accel_unfloored(gap, v, dv, p))


def idm_accel_unfloored(gap: np.ndarray, v: np.ndarray, dv: np.ndarray, p: IDMParams) -> np.ndarray:
    """The IDM formula without the v = 0 floor, for models that add terms before flooring."""
    gap = np.asarray(gap, dtype=float)
    v = np.asarray(v, dtype=float)
    dv = np.asarray(dv, dtype=float)
    s_star = p.s0 + v * p.T + np.maximum(0.0, -v * dv) / (2.0 * np.sqrt(p.a * p.b))
    with np.errstate(divide="ignore", invalid="ignore"):
        interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, MIN_GAP)) ** 2, 0.0)
    return p.a * (1.0 - (v / p.v0) ** p.delta - interaction)


def idm_equilibrium_gap(v: np.ndarray, p: IDMParams) -> np.ndarray:
    """IDM equilibrium gap [m]: ``s_e = (s0 + v T) / sqrt(1 - (v/v0)^delta)``; ``inf`` for v >= v0."""
    v = np.asarray(v, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        free = 1.0 - (np.clip(v, 0.0, None) / p.v0) ** p.delta
        return np.where(free > 0.0, (p.s0 + v * p.T) / np.sqrt(np.where(free > 0, free, 1.0)), np.inf)


def idm_partials(v: np.ndarray, p: IDMParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Partial derivatives of the IDM at equilibrium ``(s_e(v), v, 0)``.

    The ``max(0, .)`` in ``s*`` has a kink at ``dv = 0``; the linearisation uses its closing-in
    branch ``s* = s0 + v T - v dv / (2 sqrt(a b))``, which is Treiber's original smooth form and
    the one the seed paper's stability criterion is derived for.

    Returns:
        ``(df/ds [1/s^2], df/dv [1/s], df/d(dv) [1/s])``.
    """
    v = np.asarray(v, dtype=float)
    s = idm_equilibrium_gap(v, p)
    s_star = p.s0 + v * p.T
    with np.errstate(divide="ignore", invalid="ignore"):
        d_ds = np.where(np.isfinite(s), 2.0 * p.a * s_star**2 / s**3, 0.0)
        d_dv = -p.a * (p.delta * v ** (p.delta - 1.0) / p.v0**p.delta
                       + np.where(np.isfinite(s), 2.0 * s_star * p.T / s**2, 0.0))
        d_ddv = np.where(np.isfinite(s), p.a * s_star * v / (s**2 * np.sqrt(p.a * p.b)), 0.0)
    return d_ds, d_dv, d_ddv


# ---------------------------------------------------------------------------------------- OV-FTL


@dataclass(frozen=True)
class OVFTLParams:
    """Optimal Velocity + Follow-the-Leader parameters.

    ``f = alpha (V(s) - v) + beta dv / s^2`` with Bando's optimal-velocity function
    ``V(s) = v_max (tanh(s/d0 - 2) + tanh 2) / (1 + tanh 2)`` (Bando et al. 1995). The combined
    OV-FTL form and the defaults, fitted to the Sugiyama ring, are those of Cui et al. 2017 and
    Stern et al. 2018; here ``s`` is the bumper-to-bumper gap.
    """

    alpha: float = 0.5  # [1/s] relaxation rate towards the optimal velocity
    beta: float = 20.0  # [m^2/s] follow-the-leader gain on dv / s^2
    v_max: float = 9.72  # [m/s] optimal velocity on an empty road
    d0: float = 2.23  # [m] gap scale of the optimal-velocity function

    def __post_init__(self) -> None:
        _check_positive(self)


_TANH2 = float(np.tanh(2.0))


def optimal_velocity(gap: np.ndarray, p: OVFTLParams) -> np.ndarray:
    """Bando's optimal velocity V(s) [m/s] for gap ``s`` [m]; V(0) = 0, V(inf) = v_max."""
    gap = np.asarray(gap, dtype=float)
    return p.v_max * (np.tanh(gap / p.d0 - 2.0) + _TANH2) / (1.0 + _TANH2)


def ovftl_accel(gap: np.ndarray, v: np.ndarray, dv: np.ndarray, p: OVFTLParams) -> np.ndarray:
    """OV-FTL acceleration [m/s^2]; the follow-the-leader term vanishes without a leader."""
    gap = np.asarray(gap, dtype=float)
    v = np.asarray(v, dtype=float)
    dv = np.asarray(dv, dtype=float)
    s = np.maximum(gap, MIN_GAP)
    with np.errstate(invalid="ignore"):
        ftl = np.where(np.isfinite(gap), p.beta * dv / s**2, 0.0)
    acc = p.alpha * (optimal_velocity(s, p) - v) + ftl
    return _no_reversing(v, acc)


def ovftl_equilibrium_gap(v: np.ndarray, p: OVFTLParams) -> np.ndarray:
    """OV-FTL equilibrium gap [m]: the inverse of V; ``inf`` for v >= v_max."""
    v = np.asarray(v, dtype=float)
    arg = np.clip(v, 0.0, None) * (1.0 + _TANH2) / p.v_max - _TANH2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(arg < 1.0, p.d0 * (2.0 + np.arctanh(np.minimum(arg, 1.0))), np.inf)


def ovftl_partials(v: np.ndarray, p: OVFTLParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OV-FTL partial derivatives at equilibrium: ``(alpha V'(s_e), -alpha, beta / s_e^2)``."""
    s = ovftl_equilibrium_gap(v, p)
    with np.errstate(invalid="ignore"):
        sech2 = np.where(np.isfinite(s), 1.0 - np.tanh(s / p.d0 - 2.0) ** 2, 0.0)
        d_ds = p.alpha * p.v_max * sech2 / (p.d0 * (1.0 + _TANH2))
        d_ddv = np.where(np.isfinite(s), p.beta / s**2, 0.0)
    return d_ds, np.full_like(d_ds, -p.alpha), d_ddv


# -------------------------------------------------------------------------------------- registry


@dataclass(frozen=True)
class ModelSpec:
    """A registered car-following model.

    Attributes:
        name: registry name (``--model``).
        params: frozen parameter dataclass; ``params()`` gives the defaults.
        accel: the vectorised acceleration function.
        reference: the paper(s) the model and its defaults come from.
        equilibrium_gap: optional closed form ``(v, params) -> s_e``; numerical otherwise.
        partials: optional closed-form partial derivatives at equilibrium; numerical otherwise.
    """

    name: str
    params: type
    accel: AccelFn
    reference: str
    equilibrium_gap: EquilibriumGapFn | None = None
    partials: PartialsFn | None = None


MODELS: dict[str, ModelSpec] = {}


def register_model(name: str, params: type, accel: AccelFn, reference: str,
                   equilibrium_gap: EquilibriumGapFn | None = None,
                   partials: PartialsFn | None = None) -> ModelSpec:
    """Register a car-following model under ``name`` (used by ``--model`` and the stability CLI)."""
    if name in MODELS:
        raise ValueError(f"car-following model {name!r} is already registered")
    spec = ModelSpec(name, params, accel, reference, equilibrium_gap, partials)
    MODELS[name] = spec
    return spec


def get_model(name: str) -> ModelSpec:
    """The registered model ``name``; raises KeyError naming the known models."""
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown car-following model {name!r}; known: {', '.join(sorted(MODELS))}") from None


def make_model_params(name: str, overrides: Mapping[str, Any] | None = None) -> Any:
    """Parameters of model ``name`` with ``{"field": value}`` overrides (``--param K=V``).

    Raises:
        KeyError: unknown model. ValueError: unknown field or bad value, naming it.
    """
    return params_from_overrides(get_model(name).params, overrides or {})


def _spec(model: str | ModelSpec) -> ModelSpec:
    return get_model(model) if isinstance(model, str) else model


def free_flow_speed(model: str | ModelSpec, params: object = None) -> float:
    """[m/s] the speed at which ``f(inf, v, 0) = 0``: the top of the equilibrium branch.

    Found by bisection (models accelerate below it and brake above it on an empty road).
    """
    spec = _spec(model)
    p = params if params is not None else spec.params()
    inf, zero = np.array([np.inf]), np.zeros(1)
    hi = 1.0
    for _ in range(20):  # 1 m/s doubled up to ~10^6 m/s: any sane model brakes before that
        if spec.accel(inf, np.array([hi]), zero, p)[0] < 0:
            break
        hi *= 2.0
    else:
        raise ValueError(f"model {spec.name!r} never decelerates on an empty road; no free-flow speed")
    lo = 0.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if spec.accel(inf, np.array([mid]), zero, p)[0] > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def equilibrium_gap(model: str | ModelSpec, v: np.ndarray, params: object = None) -> np.ndarray:
    """Equilibrium gap s_e(v) [m] of a model: the gap with ``f(s_e, v, 0) = 0``.

    Uses the model's closed form when registered, else a vectorised bisection (the acceleration
    grows with the gap). ``inf`` where ``v`` is at or above the free-flow speed. For numerical
    models, ``v`` should be > 0: at standstill every short gap has zero acceleration.

    Args:
        model: registry name or spec.
        v: [m/s] equilibrium speeds.
        params: model parameters; the defaults when None.
    """
    spec = _spec(model)
    p = params if params is not None else spec.params()
    v = np.asarray(v, dtype=float)
    if spec.equilibrium_gap is not None:
        return np.asarray(spec.equilibrium_gap(v, p), dtype=float)
    zero = np.zeros_like(v)
    lo = np.full_like(v, MIN_GAP)
    hi = np.full_like(v, 10.0)
    reachable = np.zeros(v.shape, dtype=bool)
    for _ in range(40):  # doubling from 10 m reaches ~10^13 m
        reachable = spec.accel(hi, v, zero, p) >= 0
        if reachable.all():
            break
        hi = np.where(reachable, hi, 2.0 * hi)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        closer = spec.accel(mid, v, zero, p) < 0
        lo = np.where(closer, mid, lo)
        hi = np.where(closer, hi, mid)
    return np.where(reachable, 0.5 * (lo + hi), np.inf)


register_model(
    "idm", IDMParams, idm_accel,
    "Treiber, Hennecke & Helbing 2000; parameters: Lee et al. 2021",
    equilibrium_gap=idm_equilibrium_gap, partials=idm_partials,
)
register_model(
    "ov-ftl", OVFTLParams, ovftl_accel,
    "Bando et al. 1995 (optimal velocity); OV-FTL form and ring fit: Cui et al. 2017, Stern et al. 2018",
    equilibrium_gap=ovftl_equilibrium_gap, partials=ovftl_partials,
)
