"""FASTSim vs a reduced family on drive cycles: the paper's Table 1 for ``wavebench energy validate --cycles``.

For every class of a family written by ``wavebench energy fit`` (its ``reduction.vehicle`` names
the FASTSim vehicle) and every cycle, FASTSim runs the vehicle over the cycle, and the family's
model, loaded and evaluated through the registry (``wavebench.energy.families``), is integrated
over the same speed trace with FASTSim's finite difference (``cycles.compare_on_cycle``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from wavebench.energy.families import Family, load_family
from wavebench.energy.fit.cycles import VALIDATION_CYCLES, compare_on_cycle
from wavebench.energy.fit.fastsim_runner import FASTSIM_VERSION, load_vehicle


def _reduction(family: Family, cls: str) -> dict[str, Any]:
    entry = family.raw.get("classes", {}).get(cls, {})
    reduction = entry.get("reduction") if isinstance(entry, dict) else None
    return reduction if isinstance(reduction, dict) else {}


def cycle_table(family: Family | str | Path | dict[str, Any], cycles: Sequence[str] = VALIDATION_CYCLES) -> list[dict[str, Any]]:
    """One row per class and cycle: FASTSim's fuel, the reduced model's, and the relative error.

    Args:
        family: a loaded family, a family file, or its parsed JSON.
        cycles: drive cycle names (``udds``, ``hwfet``, ``us06``, ``wltc``, or any cycle FASTSim ships).

    Returns:
        Rows with ``family``, ``class``, ``model_id``, ``vehicle`` (FASTSim's), ``cycle``, ``fastsim_g``,
        ``model_g``, ``error_pct`` (100 (model - FASTSim) / FASTSim), ``distance_km`` and
        ``trace_miss_mps`` (FASTSim's largest shortfall below the trace; the model projects such
        accelerations onto its a_max instead).

    Raises:
        ValueError: a class has no FASTSim reduction (``classes.<id>.reduction`` with ``tool``
            ``fastsim`` and a ``vehicle``), naming every such class; no cycles.
        KeyError: an unknown cycle.
        FastsimMissing (an ImportError): FASTSim 2.1.5 is not installed.
    """
    fam = family if isinstance(family, Family) else load_family(family)
    cycles = list(cycles)
    if not cycles:
        raise ValueError("no drive cycles given (e.g. udds,hwfet,us06,wltc)")
    lacking = [cls for cls in fam.models
               if _reduction(fam, cls).get("tool") != "fastsim" or not _reduction(fam, cls).get("vehicle")]
    if lacking:
        raise ValueError(f"{fam.origin}: class(es) {', '.join(lacking)} of family {fam.id!r} have no FASTSim "
                         "reduction (classes.<id>.reduction with tool 'fastsim' and a vehicle); only a family "
                         "written by `wavebench energy fit` can be compared with FASTSim")
    versions = {cls: _reduction(fam, cls).get("tool_version") for cls in fam.models}
    other = {cls: v for cls, v in versions.items() if v not in (None, FASTSIM_VERSION)}
    if other:
        raise ValueError(f"{fam.origin}: class(es) reduced with another FASTSim release than {FASTSIM_VERSION}: "
                         + ", ".join(f"{cls} ({v})" for cls, v in other.items()))
    rows = []
    for cls, model in fam.models.items():
        vehicle = load_vehicle(_reduction(fam, cls)["vehicle"])
        for cycle in cycles:
            row = compare_on_cycle(vehicle, cycle, model.fuel_rate)
            rows.append({"family": fam.id, "class": cls, "model_id": model.id, "vehicle": vehicle.name, **row})
    return rows


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:+.2f} %"


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows of :func:`cycle_table` as text: the paper's Table 1 (error per class and cycle,
    its mean, and the mean of |error|), then the grams behind each entry, then the worst entry."""
    if not rows:
        return "(no rows)"
    classes = list(dict.fromkeys(r["class"] for r in rows))
    cycles = list(dict.fromkeys(r["cycle"] for r in rows))
    by = {(r["class"], r["cycle"]): r for r in rows}
    family = rows[0].get("family", "")
    width = max(len("class"), *(len(c) for c in classes))
    cw = max(9, *(len(c) + 1 for c in cycles))
    lines = [f"Reduced model ({family}) vs FASTSim {FASTSIM_VERSION}: relative error of the fuel over each cycle",
             f"{'class':<{width}}" + "".join(f"{c:>{cw}}" for c in cycles) + f"{'mean':>{cw}}{'mean |e|':>{cw + 1}}"]
    for cls in classes:
        errs = [by[(cls, c)]["error_pct"] for c in cycles if (cls, c) in by]
        cells = "".join(f"{_pct(by[(cls, c)]['error_pct']) if (cls, c) in by else '':>{cw}}" for c in cycles)
        mean = sum(errs) / len(errs)
        mean_abs = sum(abs(e) for e in errs) / len(errs)
        lines.append(f"{cls:<{width}}{cells}{_pct(mean):>{cw}}{mean_abs:>{cw - 1}.2f} %")
    lines += ["", f"{'class':<{width}}  {'cycle':<8}{'km':>7}{'FASTSim [g]':>13}{'model [g]':>11}{'error':>10}"
              f"{'trace miss':>12}"]
    for r in rows:
        lines.append(f"{r['class']:<{width}}  {r['cycle']:<8}{r['distance_km']:>7.2f}{r['fastsim_g']:>13.1f}"
                     f"{r['model_g']:>11.1f}{_pct(r['error_pct']):>10}{r['trace_miss_mps']:>9.2f} m/s")
    worst = max(rows, key=lambda r: abs(r["error_pct"]) if math.isfinite(r["error_pct"]) else math.inf)
    lines += ["", f"worst |error| {abs(worst['error_pct']):.2f} % ({worst['class']}, {worst['cycle']}) over "
              f"{len(classes)} class(es) and {len(cycles)} cycle(s)"]
    return "\n".join(lines)
