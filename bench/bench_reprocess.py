"""Re-processing benchmark: 100 highway runs processed the first time, then re-processed after an
energy-model change with ``wavebench reprocess --all --workers N``, against the first time and
against one worker, all measured in the same run.

1. Simulates the runs with the project's numpy engine: ``wavebench simulate highway-1lane-v1
   --seeds ... --workers N`` (half all-human, half FollowerStopper at 5 %; every run its own seed,
   so its own entry row, and its provenance in the file). ``wavebench.sim.batch`` steps rings
   only and keeps summaries, not trajectory files, so the simulate command's process pool is the
   fast way to many files here. Runs are shortened to the 600 s warm-up plus 120 s measured
   (``--duration``; the KPIs need some measured time after the warm-up).
2. Submits them into a data directory (``Pipeline.submit``, as the server stores uploads) and
   processes them the first time as whole processes: N ``wavebench worker --once`` side by side
   (the queue hands each up to 10 messages per receive); with ``--first-serial`` also one alone,
   on a copy.
3. Makes every run stale the way an operator does: a new energy-model family file (pfm-v2's
   compact sedan, scaled) in a directory named by ``WAVEBENCH_ENERGY_MODELS``, which changes the
   energy version (the run's results then also carry the new family's distribution, a little
   more work than the first time).
4. Re-processes the processed directory and a copy of it with ``wavebench reprocess --all
   --workers N`` and ``--workers 1``, whole processes, timed from start to exit (the command's own wall time,
   without the interpreter start, is printed too), and checks both give the same results.

What N processes can give on this machine is measured in the same run, before and after: a
pure-Python loop timed alone and in N processes at once (on the shared 2-core development
machine 2 processes got 2.0x when it was idle, 1.15x with other work running). Re-simulation of
done runs (``WAVEBENCH_REPRODUCE``) is off throughout: it is queued work of its own, not
processing. The machine sets ``PYTHONDONTWRITEBYTECODE=1``: the output says whether the modules
were compiled already or every process compiles its imports from source. Copies of a data
directory link the store's objects (they are never changed in place: every write replaces a
file) and copy the SQLite files. About 6 minutes on the idle 2-core machine (8 with
``--first-serial``), twice that with other work running.

    .venv/bin/python bench/bench_reprocess.py [--runs 100] [--workers N] [--duration 720] [--first-serial]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import wavebench.pipeline.handlers as handlers_module
from wavebench.energy.families import ENV_VAR, packaged_family_files
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings

SCENARIO = "highway-1lane-v1"
WAVEBENCH = Path(sys.executable).with_name("wavebench")
LAB = "lab-bench"


def lab_family() -> dict:
    """pfm-v2's compact sedan with its cruising terms scaled by 1.25: a family the package lacks."""
    v2 = next(json.loads(t.read_text()) for origin, t in packaged_family_files() if origin.endswith("pfm-v2.json"))
    cls = v2["classes"]["compact-sedan"]
    for key in ("c0", "c1", "c2", "c3"):
        cls["coefficients"][key] *= 1.25
    return {"family": LAB, "title": "A lab's sedan", "form": "pfm-v2", "source": "bench_reprocess",
            "classes": {"sedan": cls},
            "distributions": [{"id": f"fleet-mix@{LAB}", "title": "Every vehicle the lab's sedan",
                               "human": {"sedan": 1.0}, "av": "sedan", "truck": "sedan"}]}


def env(families: Path | None = None) -> dict[str, str]:
    """This environment without WAVEBENCH_* settings, re-simulation off, no waiting on an empty queue."""
    out = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")}
    out.update(WAVEBENCH_REPRODUCE="false", WAVEBENCH_WAIT_TIME_S="0")
    if families is not None:
        out[ENV_VAR] = str(families)
    return out


def run(args: list[str], environ: dict[str, str]) -> tuple[float, str]:
    """[s] wall time of a whole ``wavebench`` process, and its stdout."""
    t0 = time.perf_counter()
    proc = subprocess.run([str(WAVEBENCH), *args], env=environ, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"wavebench {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return wall, proc.stdout


def workers_side_by_side(data: Path, n: int, environ: dict[str, str]) -> float:
    """[s] from starting ``n`` ``wavebench worker --once`` processes until the last has exited."""
    t0 = time.perf_counter()
    procs = [subprocess.Popen([str(WAVEBENCH), "worker", "--once", "--data", str(data)], env=environ,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(n)]
    for p in procs:
        _, err = p.communicate()
        if p.returncode != 0:
            sys.exit(f"wavebench worker failed ({p.returncode}):\n{err[-3000:]}")
    return time.perf_counter() - t0


def statuses(data: Path) -> dict[str, int]:
    with sqlite3.connect(data / "catalog.sqlite") as con:
        return dict(con.execute("SELECT status, count(*) FROM runs GROUP BY status").fetchall())


def kpi_rows(data: Path) -> list[tuple]:
    with sqlite3.connect(data / "catalog.sqlite") as con:
        return con.execute("SELECT run_id, distribution_id, row FROM run_kpis ORDER BY run_id, distribution_id").fetchall()


def copy_data(src: Path, dst: Path) -> Path:
    """A copy of a data directory: the store's objects hard-linked, everything else copied."""
    def link_or_copy(a: str, b: str) -> None:
        if "/store/" in a:
            os.link(a, b)
        else:
            shutil.copy2(a, b)
    return Path(shutil.copytree(src, dst, copy_function=link_or_copy))


def _burn(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t0


def parallel_capacity(n: int, loops: int = 15_000_000) -> float:
    """How many times one process's CPU work ``n`` processes get done at once here (ideal: ``n``)."""
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(n) as pool:
        pool.map(_burn, [1000] * n)  # start the processes before timing
        alone = pool.apply(_burn, (loops,))
        t0 = time.perf_counter()
        pool.map(_burn, [loops] * n, chunksize=1)
        together = time.perf_counter() - t0
    return n * alone / together


def bytecode_note() -> str:
    compiled = Path(importlib.util.cache_from_source(handlers_module.__file__)).is_file()
    flag = "PYTHONDONTWRITEBYTECODE=1" if sys.flags.dont_write_bytecode else "bytecode written"
    if compiled:
        return f"bytecode: precompiled ({flag}; the modules' .pyc files exist)"
    return f"bytecode: not precompiled ({flag}): every process compiles its imports from source"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100, help="highway runs (half baseline, half FollowerStopper)")
    parser.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)), help="N (default: the CPUs)")
    parser.add_argument("--duration", type=float, default=720.0, help="[s] simulated per run (warm-up is 600 s)")
    parser.add_argument("--first-serial", action="store_true", help="also time the first processing with one worker")
    args = parser.parse_args()
    n = max(2, args.workers)
    print(bytecode_note())
    capacity = [parallel_capacity(n)]
    print(f"this machine: {n} processes do {capacity[0]:.2f}x the CPU work of one (a pure-Python loop)")
    with tempfile.TemporaryDirectory(prefix="wavebench-bench-reprocess-") as tmpdir:
        tmp = Path(tmpdir)
        half = args.runs // 2
        t0 = time.perf_counter()
        for controller, seeds in ((None, f"0-{half - 1}"), ("follower-stopper", f"{half}-{args.runs - 1}")):
            ctrl = ["-c", controller, "-p", "v_des=5"] if controller else []
            run(["simulate", SCENARIO, *ctrl, "--seeds", seeds, "--duration", str(args.duration),
                 "--workers", str(n), "-o", str(tmp / "runs" / f"{controller or 'baseline'}.parquet")], env())
        files = sorted((tmp / "runs").glob("*.parquet"))
        print(f"simulated {len(files)} runs of {SCENARIO} ({args.duration:.0f} s each) in "
              f"{time.perf_counter() - t0:.1f} s with {n} processes")

        first = tmp / "first"
        pipeline = create_pipeline(PipelineSettings(data_dir=first, reproduce=False))
        try:
            for path in files:
                with path.open("rb") as fh:
                    pipeline.submit(fh, RunMetadata(scenario_id=SCENARIO, controller="idm" if "baseline" in path.name
                                                    else "follower-stopper", filename=path.name))
        finally:
            pipeline.close()
        first_1 = copy_data(first, tmp / "first-1") if args.first_serial else None

        t_first_n = workers_side_by_side(first, n, env())
        assert statuses(first) == {"done": len(files)}, statuses(first)
        t_first_1 = None
        if first_1 is not None:
            t_first_1, _ = run(["worker", "--once", "--data", str(first_1)], env())
            assert statuses(first_1) == {"done": len(files)}, statuses(first_1)
            shutil.rmtree(first_1)

        families = tmp / "families"
        families.mkdir()
        (families / f"{LAB}.json").write_text(json.dumps(lab_family(), indent=1))
        again_1 = copy_data(first, tmp / "again-1")
        _, dry = run(["reprocess", "--all", "--dry-run", "--json", "--data", str(first)], env(families))
        assert json.loads(dry)["total"] == len(files), "the new family did not make every run stale"
        t_re_n, out_n = run(["reprocess", "--all", "--workers", str(n), "--json", "--data", str(first)],
                            env(families))
        t_re_1, out_1 = run(["reprocess", "--all", "--workers", "1", "--json", "--data", str(again_1)], env(families))
        doc_1, doc_n = json.loads(out_1), json.loads(out_n)
        for doc in (doc_1, doc_n):
            assert doc["counts"] == {"done": len(files), "rejected": 0, "failed": 0}, doc["counts"]
        same = kpi_rows(again_1) == kpi_rows(first)
    capacity.append(parallel_capacity(n))

    def line(label: str, seconds: float, note: str = "") -> None:
        print(f"{label:44s} {seconds:7.1f} s  {len(files) * 60.0 / seconds:6.1f} runs/min{note}")

    print(f"first time, and again after a new energy family ({doc_1['versions']['energy_version']}); "
          "whole processes:")
    line(f"first time, {n} `wavebench worker`s side by side", t_first_n)
    if t_first_1 is not None:
        line("first time, 1 `wavebench worker`", t_first_1)
    line(f"reprocess --all --workers {n}", t_re_n, f"  (the command's own wall {doc_n['wall_s']:.1f} s)")
    line("reprocess --all --workers 1", t_re_1, f"  (the command's own wall {doc_1['wall_s']:.1f} s)")
    ratios = f"workers {n} vs first time with {n} workers {t_re_n / t_first_n:.2f}x"
    if t_first_1 is not None:
        ratios += f"; workers 1 vs first time with 1 worker {t_re_1 / t_first_1:.2f}x"
    print(f"ratio reprocess / first time (wall time): {ratios}")
    print(f"workers {n} vs 1: {t_re_1 / t_re_n:.2f}x faster; this machine's {n} processes gave "
          f"{min(capacity):.2f}-{max(capacity):.2f}x a pure-Python loop (before, after); "
          f"results identical: {'yes' if same else 'NO'}")
    if not same:
        sys.exit("the parallel re-processing gave other results than the serial one")


if __name__ == "__main__":
    main()
