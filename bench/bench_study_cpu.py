"""Where a paper-study run's CPU goes: one full I-210 run (FollowerStopper at 5 %, seed 0), stage by
stage, each against the baseline it replaces, measured in the same process one after another.

``wavebench study paper`` keeps both cores busy from start to end (its wall time is its CPU time
over the cores), so a study gets faster only when each run needs less CPU. The stages:

- **simulate**: the numpy engine writing the compact trajectory (what the study writes), against
  the same run written plain (the compact writer's cost);
- **validate**: the pipeline's pass over the compact upload, which is then read as it is
  (``convert_to_parquet(reuse=True)``), against converting it (what the server did before);
- **energy + KPIs**: ``compute_kpis`` on the upload with DuckDB's default threads, against one
  thread (the CPU that parallel execution adds).

CPU is this process's user + system time (``resource.getrusage``), which counts the writer's and
DuckDB's threads. The figure is the CPU of one run's simulate + validate + KPIs, and the study's
lower bound it implies: 31 runs of it over the machine's cores. Imports are paid before anything
is timed (a first, short run of each stage); the bytecode is the environment's as installed.

Run: ``.venv/bin/python bench/bench_study_cpu.py``
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import duckdb

from wavebench.core.scenarios import get_scenario
from wavebench.pipeline.kpis import compute_kpis
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.sim.run import simulate

SCENARIO_ID = "i210-5lane-v1"
#: Runs of the paper study (``wavebench study paper`` without options).
STUDY_RUNS = 31


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def timed(fn, *args, **kwargs) -> tuple[float, float, object]:
    """(wall [s], CPU [s], result) of one call."""
    wall, cpu = time.perf_counter(), _cpu()
    result = fn(*args, **kwargs)
    return time.perf_counter() - wall, _cpu() - cpu, result


def main() -> None:
    scenario = get_scenario(SCENARIO_ID)
    run = dict(controller="follower-stopper", penetration=0.05, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        # Pay the imports and first-call costs on a short run of every stage.
        simulate(SCENARIO_ID, duration=60.0, out=d / "warm.parquet", compact=True, **run)
        convert_to_parquet(d / "warm.parquet", d / "warm-out.parquet", source_id="w", run_id="w", reuse=True)
        compute_kpis(d / "warm.parquet", scenario, as_run="w")

        plain = timed(simulate, SCENARIO_ID, out=d / "plain.parquet", compact=False, **run)
        comp = timed(simulate, SCENARIO_ID, out=d / "run.parquet", compact=True, **run)
        src = d / "run.parquet"
        converted = timed(convert_to_parquet, src, d / "converted.parquet", source_id="r", run_id="r", work_file=True)
        validated = timed(convert_to_parquet, src, d / "unused.parquet", source_id="r", run_id="r", work_file=True,
                          reuse=True)
        if not validated[2].reused:
            raise SystemExit("the simulator's compact file was not reused: the validate figure would be a conversion")
        kpis = timed(compute_kpis, src, scenario, as_run="r")
        con = duckdb.connect(config={"threads": 1})
        try:
            single = timed(compute_kpis, src, scenario, con=con, as_run="r")
        finally:
            con.close()

    cores = os.cpu_count() or 1
    print(f"one full {SCENARIO_ID} run (FollowerStopper 5 %, seed 0); machine: {cores} cores, "
          f"load average {os.getloadavg()[0]:.1f}")
    rows = [("simulate, compact", comp, "written plain", plain),
            ("validate (read as it is)", validated, "converting it", converted),
            ("energy + KPIs", kpis, "one DuckDB thread", single)]
    for name, (wall, cpu, _), base_name, (base_wall, base_cpu, _) in rows:
        print(f"  {name:26s} {wall:6.2f} s wall {cpu:6.2f} s CPU = {cpu / base_cpu:4.2f}x the CPU of {base_name} "
              f"({base_wall:.2f} s wall, {base_cpu:.2f} s CPU)")
    per_run = comp[1] + validated[1] + kpis[1]
    print(f"CPU per run: {per_run:.2f} s; {STUDY_RUNS} runs on {cores} cores: at least {STUDY_RUNS * per_run / cores:.0f} s "
          f"of wall time (goal 180 s: {'within' if STUDY_RUNS * per_run / cores <= 180 else 'beyond'} reach "
          f"at this CPU)")


if __name__ == "__main__":
    main()
