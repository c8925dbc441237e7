"""Model reduction from FASTSim: the seed paper's Table 1 for three FASTSim vehicles, and the cost of a fit.

Fits the pfm-v2 form to three conventional FASTSim 2.1.5 vehicles on the fine grid (a compact car,
a midsize SUV, a pickup; ``--with-truck`` adds the diesel Class 4 truck), writes them as one family,
loads it through the registry, and prints FASTSim's fuel, the reduced model's and the relative error
on UDDS, HWFET, US06 and WLTC (``wavebench.energy.fit.validate``), the worst error against the
paper's 4 %, and the wall time of each fit (sampling FASTSim + least squares) against a baseline
measured in the same run: one FASTSim run of the vehicle over UDDS (best of 5).

Run: ``.venv/bin/python bench/bench_fit.py [--grid fine|coarse] [--with-truck] [--out family.json]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from wavebench.energy.families import load_family
from wavebench.energy.fit.cycles import VALIDATION_CYCLES
from wavebench.energy.fit.fastsim_runner import load_cycle, load_vehicle, run_cycle
from wavebench.energy.fit.fitting import build_family, fit_vehicle, write_family
from wavebench.energy.fit.validate import cycle_table, format_table

VEHICLES = ("2016_TOYOTA_Corolla_4cyl_2WD", "2017_Toyota_Highlander_3.5_L", "2017_Ford_F-150_Ecoboost")
TRUCK = "Class_4_Box_Truck"
#: [%] the seed paper's claim for its reductions of Autonomie (Table 1).
GOAL_PCT = 4.0


def udds_run_s(name: str, repeats: int = 5) -> float:
    """Fastest wall time [s] of one FASTSim run of the vehicle over UDDS."""
    vehicle, udds = load_vehicle(name), load_cycle("udds")
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_cycle(vehicle, udds)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", default="fine", choices=("fine", "coarse"))
    parser.add_argument("--with-truck", action="store_true", help=f"also fit {TRUCK} (diesel)")
    parser.add_argument("--out", type=Path, default=None, help="keep the family file here")
    args = parser.parse_args()
    names = [*VEHICLES, *([TRUCK] if args.with_truck else [])]

    fits, timing = [], []
    for name in names:
        base = udds_run_s(name)
        t0 = time.perf_counter()
        fit = fit_vehicle(name, args.grid, cycles=())
        wall = time.perf_counter() - t0
        fits.append(fit)
        timing.append((fit.class_id, fit.stats["samples"], wall, base))
    doc = build_family(fits, "fastsim-bench", command=" ".join(f"--vehicle {n}" for n in names) + f" --grid {args.grid}")
    with tempfile.TemporaryDirectory() as tmp:
        path = write_family(doc, args.out or Path(tmp) / "fastsim-bench.json")
        family = load_family(path)  # the registry's evaluation, not the fit's own
        t0 = time.perf_counter()
        rows = cycle_table(family, list(VALIDATION_CYCLES))
        validate_s = time.perf_counter() - t0

    print(format_table(rows))
    worst = max(abs(r["error_pct"]) for r in rows)
    print(f"\nworst |error| {worst:.2f} % on the {args.grid} grid; goal (the paper's Table 1) within {GOAL_PCT:g} %: "
          f"{'met' if worst <= GOAL_PCT else 'NOT met'}")
    print(f"\nfit wall time per vehicle ({args.grid} grid: sampling FASTSim + least squares), against one FASTSim "
          "UDDS run of the same vehicle (best of 5) in this run:")
    for cls, samples, wall, base in timing:
        print(f"  {cls:<32} {samples:7d} steps  {wall:6.2f} s  = {wall / base:6.0f}x one UDDS run ({1000 * base:.1f} ms)")
    print(f"validation: {len(rows)} cycle comparisons (FASTSim run + model) in {validate_s:.2f} s")


if __name__ == "__main__":
    main()
