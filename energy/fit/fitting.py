"""Reduce a FASTSim vehicle to the pfm-v2 form by constrained least squares; write the family file.

The steps (docs/energy-models.md, "Reduction from FASTSim", says why each is done this way):

1. **Sample** FASTSim over the synthetic cycles of a grid (``wavebench.energy.fit.cycles``).
2. **Idle** ``f_idle``: the median rate of the steps at rest (v < 0.1 m/s, |a| < 0.01 m/s^2).
3. **Floor**: FASTSim's conventional vehicles never cut fuel: when the wheels need no power the
   engine still turns the accessories (``aux_kw``) at its low-load efficiency, a constant rate.
   Gasoline: ``beta0`` is that rate, and as no step burns nothing, the fuel cut is off
   (``vc`` = 100 m/s, above any speed; ``a_brake`` is then never consulted). Should a vehicle cut
   fuel (steps moving at zero rate), ``vc`` is the slowest such step and ``a_brake`` a least-squares
   plane through the highest acceleration that still burns nothing, per speed and grade.
   Diesel: ``h0 + h1 v`` is a non-negative least-squares line through the floor steps.
4. **Polynomial** ``c0..c3, p0..p2, q0, q1, z0..z2``: linear least squares
   (``scipy.optimize.lsq_linear``) with ``c*, p*, q* >= 0`` (the seed paper's constraints: cruising,
   linear and quadratic acceleration terms) and the grade terms free, on the steps above the floor
   whose specific tractive power is at most the grid's ``max_specific_power`` (50 W/kg), equal weights.
   The capped form is fitted as a hinge: steps at the floor join the fit (with the floor as target)
   only where the polynomial rises above the floor, and the vertex ``a*`` of ``a+ = max(a, a*)``
   comes from the previous pass; a few passes settle both.
5. **Acceleration limit** ``b1..b6``: ``a_max(v, g) = min(b1, b2/v - b3 v^2) - min(b4, b5 + b6 v) g``
   fitted (``scipy.optimize.least_squares``, bounds >= 0) to the accelerations FASTSim achieved at
   full throttle and wherever it fell short of a ramp.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from wavebench.energy.fit.cycles import (
    VALIDATION_CYCLES,
    Grid,
    Samples,
    compare_on_cycle,
    get_grid,
    sample_vehicle,
)
from wavebench.energy.fit.fastsim_runner import (
    FASTSIM_VERSION,
    FastsimVehicle,
    FastsimVehicleError,
    load_vehicle,
)
from wavebench.energy.units import get_fuel

FORM = "pfm-v2"
REFERENCE = "Lee et al. 2021 (DICPS) section 3; NREL FASTSim 2.1.5"

#: Coefficient keys of the form, common ones then per engine type (``energy/coefficients.py`` agrees).
COMMON_KEYS = ("f_idle", "b1", "b2", "b3", "b4", "b5", "b6", "c0", "c1", "c2", "c3", "p0", "p1", "p2",
               "q0", "q1", "z0", "z1", "z2")
ENGINE_KEYS = {"gasoline": ("vc", "beta0", "a0", "a1", "a2", "a3", "a4"), "diesel": ("h0", "h1")}
#: The linear part of the form, in the column order of the design matrix.
POLY_KEYS = ("c0", "c1", "c2", "c3", "p0", "p1", "p2", "q0", "q1", "z0", "z1", "z2")
#: Which of them are bounded below by 0 (c*, p*, q*; q1 by a hair more, so the vertex a* exists).
_LOWER = np.array([0, 0, 0, 0, 0, 0, 0, 0, 1e-9, -np.inf, -np.inf, -np.inf])

#: [m/s] the fuel-cut speed written when FASTSim never cuts fuel: above any speed the model sees.
NO_FUEL_CUT_VC = 100.0
#: [m/s^2] ``a0`` written then (1 g of braking; unused, as no speed exceeds vc).
NO_FUEL_CUT_A0 = -9.81
#: Form constants (the same as ``wavebench.energy.formula``): speed floor, idle thresholds.
V_FLOOR = 1e-12
IDLE_SPEED = 0.1
IDLE_ACCEL = 0.01
#: Passes of the hinge / vertex iteration of step 4.
HINGE_PASSES = 6
#: (v, a, g) of the check rows written per class, computed by :func:`fuel_rate` here.
CHECK_POINTS = ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (20.0, 0.5, 0.0), (15.0, -1.0, 0.0), (25.0, 1.0, 0.02),
                (30.0, 0.3, -0.03), (5.0, 4.0, 0.0))


# --- the form, evaluated here (the fit's own numpy evaluation; the registry has its own) ------------

def max_accel(c: Mapping[str, float], v: Any, g: Any = 0.0) -> np.ndarray:
    """``a_max(v, g) = min(b1, b2 / max(v, 1e-12) - b3 v^2) - min(b4, b5 + b6 v) g`` [m/s^2]."""
    v, g = np.asarray(v, dtype=float), np.asarray(g, dtype=float)
    return (np.minimum(c["b1"], c["b2"] / np.maximum(v, V_FLOOR) - c["b3"] * v * v)
            - np.minimum(c["b4"], c["b5"] + c["b6"] * v) * g)


def fuel_rate(c: Mapping[str, float], fuel: str, v: Any, a: Any, g: Any = 0.0, project: bool = True) -> np.ndarray:
    """The pfm-v2 fuel rate [g/s] at speed v [m/s], acceleration a [m/s^2], grade g [rad].

    Written from the form's statement (../shared/reference/README.md section 3), independently of
    ``wavebench.energy.formula``, so that the family's check rows test the registry's evaluation.
    """
    v, a, g = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (v, a, g)))
    with np.errstate(invalid="ignore", divide="ignore"):
        if project:
            a = np.minimum(a, max_accel(c, v, g))
        v = np.maximum(v, 0.0)
        lin = c["p0"] + c["p1"] * v + c["p2"] * v * v
        a_star = -lin / (2.0 * (c["q0"] + c["q1"] * np.maximum(v, V_FLOOR)))
        ap = np.maximum(a, a_star)
        f = (c["c0"] + c["c1"] * v + c["c2"] * v ** 2 + c["c3"] * v ** 3 + lin * a
             + (c["q0"] + c["q1"] * v) * ap * ap + (c["z0"] + c["z1"] * v + c["z2"] * v * v) * g)
        if fuel == "gasoline":
            f = np.maximum(f, np.where(v <= c["vc"], c["beta0"], 0.0))
            brake = c["a0"] + c["a1"] * v + c["a2"] * g + c["a3"] * v * v + c["a4"] * v * g
            f = np.where((v > c["vc"]) & (a <= brake), 0.0, f)
        elif fuel == "diesel":
            f = np.maximum(f, c["h0"] + c["h1"] * v)
        else:
            raise ValueError(f"fuel must be gasoline or diesel, got {fuel!r}")
        return np.where((v < IDLE_SPEED) & (np.abs(a) < IDLE_ACCEL), c["f_idle"], f)


# --- the fit ------------------------------------------------------------------------------------------

def _design(v: np.ndarray, a: np.ndarray, g: np.ndarray, a_star: np.ndarray) -> np.ndarray:
    ap = np.maximum(a, a_star)
    ap2 = ap * ap
    return np.column_stack([np.ones_like(v), v, v ** 2, v ** 3, a, a * v, a * v ** 2, ap2, ap2 * v, g, g * v, g * v ** 2])


def _vertex(x: np.ndarray, v: np.ndarray) -> np.ndarray:
    c = dict(zip(POLY_KEYS, x, strict=True))
    return -(c["p0"] + c["p1"] * v + c["p2"] * v * v) / (2.0 * (c["q0"] + c["q1"] * np.maximum(v, V_FLOOR)))


def _fit_floor(s: Samples, fuel: str) -> tuple[dict[str, float], np.ndarray]:
    """Step 3: the floor coefficients and the floor rate [g/s] of every sample."""
    moving = (s.v >= IDLE_SPEED) | (np.abs(s.a) >= IDLE_ACCEL)
    top = float(np.max(s.fuel)) if len(s) else 1.0
    cut = moving & (s.v >= IDLE_SPEED) & (s.fuel <= 1e-9 * top)
    burning = moving & ~cut
    f_min = float(np.min(s.fuel[burning]))
    at_floor = burning & (s.fuel <= f_min * (1 + 1e-3) + 1e-9)
    if fuel == "diesel":
        v_f = s.v[at_floor]
        sol = lsq_linear(np.column_stack([np.ones_like(v_f), v_f]), s.fuel[at_floor], bounds=([0, 0], [np.inf, np.inf]))
        out = {"h0": float(sol.x[0]), "h1": float(sol.x[1])}
        return out, out["h0"] + out["h1"] * s.v
    out = {"beta0": f_min}
    if not cut.any():
        out.update(vc=NO_FUEL_CUT_VC, a0=NO_FUEL_CUT_A0, a1=0.0, a2=0.0, a3=0.0, a4=0.0)
    else:
        out.update(_fit_fuel_cut(s, cut))
    floor = np.where(s.v <= out["vc"], f_min, 0.0)
    return out, floor


def _fit_fuel_cut(s: Samples, cut: np.ndarray) -> dict[str, float]:
    """vc and a_brake from the steps that burn nothing (step 3, for a vehicle that cuts fuel)."""
    vc = float(np.min(s.v[cut]))
    keys = np.round(s.v[cut]).astype(int) * 1000 + np.round(s.g[cut] * 1000).astype(int)
    rows, target = [], []
    for key in np.unique(keys):
        pick = keys == key
        k = int(np.argmax(s.a[cut][pick]))
        v, g = s.v[cut][pick][k], s.g[cut][pick][k]
        rows.append([1.0, v, g, v * v, v * g])
        target.append(s.a[cut][pick][k])
    sol = lsq_linear(np.array(rows), np.array(target))
    return {"vc": vc, **dict(zip(("a0", "a1", "a2", "a3", "a4"), map(float, sol.x), strict=True))}


def specific_power(s: Samples) -> np.ndarray:
    """[W/kg] specific tractive power of each step without drag and rolling: ``(a + 9.81 sin g) v``."""
    return (s.a + 9.81 * np.sin(s.g)) * s.v


def _fit_polynomial(s: Samples, floor: np.ndarray, max_specific_power: float) -> np.ndarray:
    """Step 4: the hinge / vertex passes of constrained linear least squares."""
    moving = (s.v >= IDLE_SPEED) | (np.abs(s.a) >= IDLE_ACCEL)
    burns = s.fuel > floor * (1 + 1e-3) + 1e-9
    above = moving & burns & (specific_power(s) <= max_specific_power)
    at_floor = moving & ~burns
    a_star = np.zeros_like(s.v)
    active = above.copy()
    x = np.zeros(len(POLY_KEYS))
    for _ in range(HINGE_PASSES):
        X = _design(s.v[active], s.a[active], s.g[active], a_star[active])
        sol = lsq_linear(X, s.fuel[active], bounds=(_LOWER, np.full(len(POLY_KEYS), np.inf)),
                         method="bvls")
        x = sol.x
        a_star = _vertex(x, s.v)
        poly = _design(s.v, s.a, s.g, a_star) @ x
        new_active = above | (at_floor & (poly > floor))
        if np.array_equal(new_active, active):
            break
        active = new_active
    return x


def _a_max_residual(b: np.ndarray, v: np.ndarray, g: np.ndarray, a: np.ndarray) -> np.ndarray:
    c = dict(zip(("b1", "b2", "b3", "b4", "b5", "b6"), b, strict=True))
    return max_accel(c, v, g) - a


def _fit_a_max(s: Samples) -> dict[str, float]:
    """Step 5: a_max(v, g) through the accelerations achieved at the vehicle's limit."""
    lim = (s.kind == "full-throttle") & s.limited & (s.v > 0.5) & (s.a > 0)
    v, g, a = s.v[lim], s.g[lim], s.a[lim]
    b0 = np.array([max(float(np.max(a)), 0.1), float(np.max(a * v)), 1e-4, 9.81, 9.81, 0.0])
    fit = least_squares(_a_max_residual, b0, args=(v, g, a), bounds=(np.zeros(6), np.full(6, np.inf)),
                        loss="soft_l1", f_scale=0.1)
    return dict(zip(("b1", "b2", "b3", "b4", "b5", "b6"), map(float, fit.x), strict=True))


def fit_samples(s: Samples, fuel: str, max_specific_power: float = 50.0) -> tuple[dict[str, float], dict[str, Any]]:
    """Steps 2-5 on gathered samples: ``(coefficients, statistics)``.

    Statistics: ``rmse_gps`` and ``r2`` of the fitted model against every sample (idle and floor
    included, the acceleration projected as the family evaluates it), ``samples``, ``limited``
    (steps at the vehicle's limit), ``max_abs_err_gps``.
    """
    idle = (s.v < IDLE_SPEED) & (np.abs(s.a) < IDLE_ACCEL)
    coefficients: dict[str, float] = {"f_idle": float(np.median(s.fuel[idle])) if idle.any() else float(np.min(s.fuel))}
    floor_c, floor = _fit_floor(s, fuel)
    coefficients.update(_fit_a_max(s))
    x = _fit_polynomial(s, floor, max_specific_power)
    coefficients.update({k: float(v) for k, v in zip(POLY_KEYS, x, strict=True)})
    coefficients.update(floor_c)
    ordered = {k: coefficients[k] for k in (*COMMON_KEYS, *ENGINE_KEYS[fuel])}
    pred = fuel_rate(ordered, fuel, s.v, s.a, s.g)
    resid = pred - s.fuel
    ss_tot = float(np.sum((s.fuel - s.fuel.mean()) ** 2))
    stats = {"samples": len(s), "limited": int(s.limited.sum()),
             "rmse_gps": float(np.sqrt(np.mean(resid ** 2))),
             "r2": 1.0 - float(np.sum(resid ** 2)) / ss_tot if ss_tot > 0 else 1.0,
             "max_abs_err_gps": float(np.max(np.abs(resid)))}
    return ordered, stats


# --- one vehicle, one family ------------------------------------------------------------------------

_SLUG = re.compile(r"[^a-z0-9]+")


def class_id_for(vehicle: FastsimVehicle) -> str:
    """The class id of a vehicle: its title in lower case, '-' between words, a leading year moved
    to the end (``2016 TOYOTA Corolla 4cyl 2WD`` -> ``toyota-corolla-4cyl-2wd-2016``), at most 48 characters."""
    slug = _SLUG.sub("-", vehicle.title.lower()).strip("-") or _SLUG.sub("-", Path(vehicle.name).stem.lower()).strip("-")
    m = re.match(r"(\d+)-(.*)", slug)
    if m:
        slug = f"{m.group(2)}-{m.group(1)}"
    if not slug or not slug[0].isalpha():
        slug = f"v-{slug}"
    return slug[:48].rstrip("-")


@dataclass
class ClassFit:
    """One vehicle reduced: its class entry for the family file, and what the fit measured.

    Attributes:
        class_id: the class id in the family.
        vehicle: the FASTSim vehicle.
        coefficients: the fitted pfm-v2 coefficients.
        stats: fit statistics (``fit_samples``).
        cycles: per validation cycle, ``compare_on_cycle`` with this module's evaluation.
        grid: the grid sampled.
        seconds: wall time of sampling plus fitting (not the cycle comparison).
    """

    class_id: str
    vehicle: FastsimVehicle
    coefficients: dict[str, float]
    stats: dict[str, Any]
    cycles: list[dict[str, Any]]
    grid: Grid
    seconds: float
    timings: dict[str, float] = field(default_factory=dict)

    def entry(self) -> dict[str, Any]:
        """The class's object in the family file."""
        fuel = get_fuel(self.vehicle.fuel)
        return {
            "title": f"{self.vehicle.title} (FASTSim {FASTSIM_VERSION}, {'SI' if self.vehicle.fuel == 'gasoline' else 'CI'})",
            "fuel": self.vehicle.fuel,
            "mass_kg": round(self.vehicle.mass_kg, 3),
            "gs_to_kw": fuel.j_per_g / 1000.0,
            "coefficients": dict(self.coefficients),
            "reduction": {
                "tool": "fastsim", "tool_version": FASTSIM_VERSION, "vehicle": self.vehicle.name,
                "vehicle_title": self.vehicle.title, "grid": self.grid.to_dict(),
                "fit": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.stats.items()},
                "cycles": {r["cycle"]: {"fastsim_g": round(r["fastsim_g"], 3), "model_g": round(r["model_g"], 3),
                                        "error_pct": round(r["error_pct"], 3)} for r in self.cycles},
            },
        }

    def fuel_rate(self, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
        return fuel_rate(self.coefficients, self.vehicle.fuel, v, a, g)


def fit_vehicle(name_or_file: str | Path, grid: Grid | str = "fine", cycles: Sequence[str] = VALIDATION_CYCLES,
                progress: Callable[[str], None] | None = None) -> ClassFit:
    """Reduce one FASTSim vehicle (a shipped name or a vehicle file) to the pfm-v2 form.

    Raises:
        FastsimMissing: FASTSim 2.1.5 is not installed.
        FastsimVehicleError: unknown vehicle, or one that is not conventional (hybrids and electric
            vehicles have a battery state the form does not model).
    """
    grid = get_grid(grid) if isinstance(grid, str) else grid
    vehicle = load_vehicle(name_or_file)
    if not vehicle.conventional:
        raise FastsimVehicleError(f"{vehicle.name}: a {vehicle.powertrain} vehicle; the pfm-v2 form models "
                                  "conventional vehicles only (FASTSim veh_pt_type 'Conv')")
    say = progress or (lambda _msg: None)
    say(f"{vehicle.name}: {vehicle.title}, {vehicle.fuel}, {vehicle.mass_kg:.0f} kg, {vehicle.fc_max_kw:.0f} kW")
    t0 = time.perf_counter()
    samples = sample_vehicle(vehicle, grid)
    t1 = time.perf_counter()
    say(f"{vehicle.name}: {len(samples)} FASTSim steps on the {grid.name} grid in {t1 - t0:.2f} s")
    coefficients, stats = fit_samples(samples, vehicle.fuel, grid.max_specific_power)
    t2 = time.perf_counter()
    say(f"{vehicle.name}: fitted in {t2 - t1:.2f} s: rmse {stats['rmse_gps']:.4f} g/s, r2 {stats['r2']:.4f}")
    fit = ClassFit(class_id_for(vehicle), vehicle, coefficients, stats, [], grid, t2 - t0,
                   {"sample_s": t1 - t0, "fit_s": t2 - t1})
    fit.cycles = [compare_on_cycle(vehicle, c, fit.fuel_rate) for c in cycles]
    for r in fit.cycles:
        say(f"{vehicle.name}: {r['cycle']}: FASTSim {r['fastsim_g']:.1f} g, model {r['model_g']:.1f} g, "
            f"{r['error_pct']:+.2f} %")
    return fit


def default_family_id(fits: Sequence[ClassFit]) -> str:
    """``fastsim-<class>`` for one vehicle, ``fastsim-<first class>-and-<n-1>`` for several (at most 48 characters)."""
    base = f"fastsim-{fits[0].class_id}"
    if len(fits) > 1:
        tail = f"-and-{len(fits) - 1}"
        return base[:48 - len(tail)].rstrip("-") + tail
    return base[:48].rstrip("-")


def build_family(fits: Sequence[ClassFit], family_id: str | None = None, command: str = "") -> dict[str, Any]:
    """The family file (a dict) of the fitted classes.

    Its fleet mix ``fleet-mix@<family>`` gives human vehicles equal shares of the classes, CAVs the
    first class and trucks the heaviest.

    Raises:
        ValueError: no fits, two vehicles with the same class id, or a bad family id.
    """
    if not fits:
        raise ValueError("no vehicle fitted")
    ids = [f.class_id for f in fits]
    if len(set(ids)) != len(ids):
        raise ValueError(f"two vehicles give the same class id: {ids}")
    family_id = family_id or default_family_id(fits)
    if not re.fullmatch(r"[a-z][a-z0-9-]{0,47}", family_id):
        raise ValueError(f"family id {family_id!r}: lower-case letters, digits and '-', starting with a letter, "
                         "at most 48 characters")
    names = ", ".join(f"'{f.vehicle.name}'" for f in fits)
    heaviest = max(fits, key=lambda f: f.vehicle.mass_kg).class_id
    checks = []
    for f in fits:
        for v, a, g in CHECK_POINTS:
            checks.append({"class": f.class_id, "v": v, "a": a, "g": g,
                           "fuel_rate_gps": float(f.fuel_rate(v, a, g))})
    return {
        "family": family_id,
        "title": f"Reduced from FASTSim {FASTSIM_VERSION}: " + "; ".join(f.vehicle.title for f in fits),
        "form": FORM,
        "source": f"reduced from FASTSim {FASTSIM_VERSION} vehicle{'s' if len(fits) > 1 else ''} {names} by "
                  f"wavebench energy fit {command}".rstrip(),
        "reference": REFERENCE,
        "options": {"project": True},
        "classes": {f.class_id: f.entry() for f in fits},
        "distributions": [{"id": f"fleet-mix@{family_id}",
                           "title": f"Equal shares of the {len(fits)} FASTSim vehicle{'s' if len(fits) > 1 else ''}",
                           "human": {f.class_id: 1.0 / len(fits) for f in fits},
                           "av": fits[0].class_id, "truck": heaviest}],
        "checks": checks,
    }


def write_family(family: dict[str, Any], path: str | Path) -> Path:
    """Write a family dict as JSON (numbers written with ``repr``, so they round-trip exactly)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(family, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def check_rows_match(family: dict[str, Any], tol: float = 1e-9) -> list[str]:
    """Check rows whose value this module's evaluation does not reproduce (empty when all do)."""
    bad = []
    for row in family.get("checks", []):
        entry = family["classes"][row["class"]]
        got = float(fuel_rate(entry["coefficients"], entry["fuel"], row["v"], row["a"], row.get("g", 0.0),
                              project=bool(family.get("options", {}).get("project", True))))
        if not math.isclose(got, row["fuel_rate_gps"], rel_tol=tol, abs_tol=tol):
            bad.append(f"{row['class']} at {row['v']}, {row['a']}, {row.get('g', 0.0)}: {got!r} != {row['fuel_rate_gps']!r}")
    return bad
