"""Linear string stability of car-following models along their equilibrium branch.

Seed paper (Lee et al. 2021), section 2, after Cui et al. 2017 and Wilson & Ward 2011. Linearising
``vdot = f(s, v, dv)`` around uniform flow ``(s_e(v), v, 0)`` gives

    y_i'' = alpha1 (y_{i-1} - y_i) - alpha2 y_i' + alpha3 y_{i-1}',
    alpha1 = df/ds,  alpha2 = df/d(dv) - df/dv,  alpha3 = df/d(dv),

whose leader-to-follower transfer function is ``F(w) = (alpha1 + alpha3 w) / (alpha1 + alpha2 w +
w^2)``. Perturbations of frequency ``omega`` are amplified by ``|F(i omega)|``; the flow is string
stable iff ``|F(i omega)| <= 1`` for all ``omega``, which is equivalent to

    lambda = alpha2^2 - alpha3^2 - 2 alpha1 >= 0.

(``|F(i w)|^2 - 1 = w^2 (lambda + w^2) / |alpha1 - w^2 + i alpha2 w|^2``, so low frequencies
grow exactly when lambda < 0, up to ``omega = sqrt(-lambda)``.)

:func:`analyze` evaluates this for any registered model: closed-form partial derivatives when
the model provides them, finite differences otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq

from wavebench.sim.car_following import ModelSpec, equilibrium_gap, free_flow_speed, get_model

#: [rad/s] angular frequencies for the numerical amplification check; |F| - 1 ~ omega^2 lambda,
#: so the smallest one resolves unstable lambda down to about -1e-8.
DEFAULT_OMEGA = np.logspace(-4, 2, 600)


@dataclass(frozen=True)
class StabilityReport:
    """String stability of one model and parameter set along its equilibrium branch.

    Attributes:
        model: registry name of the model.
        params: the parameters analysed.
        vehicle_length: [m] used to turn gaps into densities.
        v: [m/s] equilibrium speeds analysed.
        gap: [m] equilibrium gap s_e(v).
        density: [veh/km per lane] ``1000 / (s_e + vehicle_length)``.
        alpha1: [1/s^2] df/ds. alpha2: [1/s] df/d(dv) - df/dv. alpha3: [1/s] df/d(dv).
        lam: [1/s^2] ``alpha2^2 - alpha3^2 - 2 alpha1``; < 0 means string-unstable.
        max_amplification: [-] max over ``omega`` of ``|F(i omega)|`` at each speed.
        unstable_speed_bands: [m/s] every maximal interval of unstable speeds, edges refined.
        unstable_speed_range_m_per_s: [lo, hi] hull of the unstable speeds, [] when stable.
        unstable_density_range_veh_per_km: [lo, hi] the matching densities, [] when stable.
    """

    model: str
    params: Any
    vehicle_length: float
    v: np.ndarray
    gap: np.ndarray
    density: np.ndarray
    alpha1: np.ndarray
    alpha2: np.ndarray
    alpha3: np.ndarray
    lam: np.ndarray
    max_amplification: np.ndarray
    unstable_speed_bands: list[tuple[float, float]] = field(default_factory=list)
    unstable_speed_range_m_per_s: list[float] = field(default_factory=list)
    unstable_density_range_veh_per_km: list[float] = field(default_factory=list)

    @property
    def string_unstable(self) -> bool:
        """Whether any equilibrium speed is string-unstable."""
        return bool(self.unstable_speed_range_m_per_s)

    def to_dict(self, arrays: bool = False) -> dict:
        """JSON-ready summary; with ``arrays`` also the per-speed curves."""
        out: dict[str, Any] = {
            "model": self.model,
            "params": {k: float(v) for k, v in vars(self.params).items()},
            "vehicle_length_m": self.vehicle_length,
            "string_unstable": self.string_unstable,
            "unstable_speed_range_m_per_s": list(self.unstable_speed_range_m_per_s),
            "unstable_density_range_veh_per_km": list(self.unstable_density_range_veh_per_km),
            "unstable_speed_bands_m_per_s": [list(b) for b in self.unstable_speed_bands],
            "min_lambda": float(np.min(self.lam)),
            "max_amplification": float(np.max(self.max_amplification)),
        }
        if arrays:
            for name in ("v", "gap", "density", "alpha1", "alpha2", "alpha3", "lam", "max_amplification"):
                out[name] = [float(x) for x in getattr(self, name)]
        return out


def partial_derivatives(model: str | ModelSpec, v: np.ndarray, params: object = None,
                        numerical: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(df/ds, df/dv, df/d(dv))`` at equilibrium ``(s_e(v), v, 0)``.

    Args:
        model: registry name or spec.
        v: [m/s] equilibrium speeds (> 0, below the free-flow speed).
        params: model parameters; defaults when None.
        numerical: force finite differences even when the model has closed forms.

    Without closed forms: central differences in ``s`` and ``v``, and a one-sided difference on
    the closing-in side in ``dv`` (see below).
    """
    spec = get_model(model) if isinstance(model, str) else model
    p = params if params is not None else spec.params()
    v = np.asarray(v, dtype=float)
    if spec.partials is not None and not numerical:
        return tuple(np.asarray(x, dtype=float) for x in spec.partials(v, p))
    s = equilibrium_gap(spec, v, p)
    zero = np.zeros_like(v)
    # Steps scale with the variable: cbrt(machine eps) balances truncation and round-off.
    eps = np.cbrt(np.finfo(float).eps)
    hs, hv, hdv = eps * np.maximum(s, 1.0), eps * np.maximum(v, 1.0), eps * np.maximum(v, 1.0)
    f = spec.accel
    with np.errstate(invalid="ignore"):  # inf - inf above the free-flow speed; zeroed below
        d_ds = (f(s + hs, v, zero, p) - f(s - hs, v, zero, p)) / (2 * hs)
    d_dv = (f(s, v + hv, zero, p) - f(s, v - hv, zero, p)) / (2 * hv)
    # One-sided (closing-in, dv <= 0) second-order stencil: IDM-like models switch their
    # braking term on only for dv < 0 (the max(0, .) in s*), and a central difference across
    # that kink would average the two branches. For smooth models both stencils agree.
    f0 = f(s, v, zero, p)
    d_ddv = (3 * f0 - 4 * f(s, v, zero - hdv, p) + f(s, v, zero - 2 * hdv, p)) / (2 * hdv)
    # No leader interaction without a finite equilibrium gap (v at or above free flow).
    free = ~np.isfinite(s)
    return np.where(free, 0.0, d_ds), d_dv, np.where(free, 0.0, d_ddv)


def alphas(model: str | ModelSpec, v: np.ndarray, params: object = None,
           numerical: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(alpha1, alpha2, alpha3)`` of the seed paper at equilibrium speeds ``v`` [m/s]."""
    d_ds, d_dv, d_ddv = partial_derivatives(model, v, params, numerical)
    return d_ds, d_ddv - d_dv, d_ddv


def stability_lambda(alpha1: np.ndarray, alpha2: np.ndarray, alpha3: np.ndarray) -> np.ndarray:
    """``lambda = alpha2^2 - alpha3^2 - 2 alpha1`` [1/s^2]; string stable iff >= 0."""
    return np.asarray(alpha2) ** 2 - np.asarray(alpha3) ** 2 - 2 * np.asarray(alpha1)


def amplification(alpha1: np.ndarray, alpha2: np.ndarray, alpha3: np.ndarray,
                  omega: np.ndarray = DEFAULT_OMEGA) -> np.ndarray:
    """``|F(i omega)|`` [-], shape ``alpha.shape + omega.shape``."""
    a1, a2, a3 = (np.asarray(a, dtype=float)[..., None] for a in (alpha1, alpha2, alpha3))
    w = 1j * np.asarray(omega, dtype=float)
    return np.abs((a1 + a3 * w) / (a1 + a2 * w + w**2))


def _bands(v: np.ndarray, unstable: np.ndarray, lam_at) -> list[tuple[float, float]]:
    """Maximal runs of unstable grid speeds, their edges refined by root-finding on lambda."""
    bands = []
    i, n = 0, len(v)
    while i < n:
        if not unstable[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and unstable[j + 1]:
            j += 1
        lo = brentq(lam_at, v[i - 1], v[i], xtol=1e-9) if i > 0 else float(v[i])
        hi = brentq(lam_at, v[j], v[j + 1], xtol=1e-9) if j + 1 < n else float(v[j])
        bands.append((float(lo), float(hi)))
        i = j + 1
    return bands


def analyze(model_name: str = "idm", params: object = None, vehicle_length: float = 5.0,
            v_grid: np.ndarray | None = None, omega: np.ndarray = DEFAULT_OMEGA) -> StabilityReport:
    """String stability of ``model_name`` along its equilibrium branch.

    Args:
        model_name: a registered car-following model.
        params: its parameters; the defaults when None.
        vehicle_length: [m] to convert gaps into densities.
        v_grid: [m/s] equilibrium speeds to evaluate; by default 400 speeds spanning
            (0, free-flow speed) without the end points.
        omega: [rad/s] frequencies for the amplification curve.

    Returns:
        A :class:`StabilityReport`; its ranges are ``[]`` when the model is stable everywhere.
    """
    if not (np.isfinite(vehicle_length) and vehicle_length >= 0):
        raise ValueError(f"vehicle_length must be a finite number >= 0 m, got {vehicle_length!r}")
    spec = get_model(model_name)
    p = params if params is not None else spec.params()
    if v_grid is None:
        v_grid = free_flow_speed(spec, p) * np.linspace(0.0025, 0.9975, 400)
    v = np.asarray(v_grid, dtype=float)
    if v.ndim != 1 or v.size < 2 or np.any(np.diff(v) <= 0) or v[0] <= 0:
        raise ValueError("v_grid must be an increasing 1-D array of at least 2 speeds > 0 m/s")
    gap = equilibrium_gap(spec, v, p)
    a1, a2, a3 = alphas(spec, v, p)
    lam = stability_lambda(a1, a2, a3)
    amp = amplification(a1, a2, a3, omega).max(axis=-1)

    def lam_at(speed: float) -> float:
        b1, b2, b3 = alphas(spec, np.array([speed]), p)
        return float(stability_lambda(b1, b2, b3)[0])

    bands = _bands(v, lam < 0, lam_at)
    speed_range: list[float] = []
    density_range: list[float] = []
    if bands:
        lo, hi = bands[0][0], bands[-1][1]
        speed_range = [lo, hi]
        # Density falls with speed along the branch (s_e grows with v).
        edge_gaps = equilibrium_gap(spec, np.array([hi, lo]), p)
        density_range = [float(x) for x in 1000.0 / (edge_gaps + vehicle_length)]
    with np.errstate(divide="ignore"):
        density = 1000.0 / (gap + vehicle_length)
    return StabilityReport(
        model=spec.name, params=p, vehicle_length=float(vehicle_length), v=v, gap=gap, density=density,
        alpha1=a1, alpha2=a2, alpha3=a3, lam=lam, max_amplification=amp,
        unstable_speed_bands=bands, unstable_speed_range_m_per_s=speed_range,
        unstable_density_range_veh_per_km=density_range,
    )


def plot(report: StabilityReport, path: str | Path) -> Path:
    """Write lambda(v) and max |F(i omega)| against equilibrium speed and density.

    A ``.html`` path gets an interactive Plotly page (plotly.js embedded, no CDN); anything else
    a matplotlib PNG.
    """
    path = Path(path)
    title = f"String stability of {report.model}"
    if path.suffix.lower() == ".html":
        # plotting libraries only for the figure format asked for.
        from plotly.subplots import make_subplots

        fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08,
                            subplot_titles=("lambda(v) [1/s^2]", "max |F(i omega)|"))
        fig.add_scatter(x=report.v, y=report.lam, name="lambda", row=1, col=1)
        fig.add_scatter(x=report.v, y=report.max_amplification, name="max |F|", row=2, col=1)
        fig.add_hline(y=0.0, line_dash="dash", row=1, col=1)
        fig.add_hline(y=1.0, line_dash="dash", row=2, col=1)
        for lo, hi in report.unstable_speed_bands:
            fig.add_vrect(x0=lo, x1=hi, fillcolor="red", opacity=0.12, line_width=0)
        fig.update_xaxes(title_text="equilibrium speed [m/s]", row=2, col=1)
        fig.update_layout(title=title, showlegend=False)
        fig.write_html(path, include_plotlyjs=True, full_html=True)
        return path

    from matplotlib.figure import Figure  # no pyplot: no global figure state, no display needed

    fig = Figure(figsize=(7, 6), layout="constrained")
    ax_lam, ax_amp = fig.subplots(2, 1, sharex=True)
    ax_lam.plot(report.v, report.lam, color="C0")
    ax_lam.axhline(0.0, color="k", lw=0.8, ls="--")
    ax_lam.set_ylabel(r"$\lambda$ [1/s$^2$]")
    ax_amp.plot(report.v, report.max_amplification, color="C1")
    ax_amp.axhline(1.0, color="k", lw=0.8, ls="--")
    ax_amp.set_ylabel(r"max$_\omega$ |F(i$\omega$)|")
    ax_amp.set_xlabel("equilibrium speed [m/s]")
    for ax in (ax_lam, ax_amp):
        for lo, hi in report.unstable_speed_bands:
            ax.axvspan(lo, hi, color="red", alpha=0.12, lw=0)
    if report.string_unstable:
        lo, hi = report.unstable_speed_range_m_per_s
        rho_lo, rho_hi = report.unstable_density_range_veh_per_km
        subtitle = f"unstable for {lo:.2f}-{hi:.2f} m/s ({rho_lo:.1f}-{rho_hi:.1f} veh/km/lane)"
    else:
        subtitle = "string stable at every equilibrium speed"
    fig.suptitle(f"{title}: {subtitle}", fontsize=10)
    fig.savefig(path, dpi=110)
    return path
