"""Streaming conversion of large trajectories: throughput and peak memory, against plain pyarrow.

Two cases, each timed in fresh processes so that peak RSS and CPU time are their own:

* **CSV, columns derived**: a synthetic I-210-like run (5 lanes, about 1000 vehicles on the road,
  one entering per 0.4 s step, each staying 1000 steps) as a CSV with only the columns a minimal
  simulator writes (time, id, x, speed, edge, lane), so acceleration, odometer, leaders and gaps
  are all derived. Baseline: plain pyarrow streaming CSV -> Parquet (inferred types, default
  writer, no checks, no derivation).
* **Parquet with every column** (what our simulator writes): by default the CSV case's output,
  or with ``--sim-duration S`` an I-210 run of ``wavebench.sim.run.simulate``. Baseline: plain pyarrow
  Parquet read (batches) + write with the same writer settings as ours, so the ratio is the cost
  of validation alone.

Then the compact form (``wavebench.core.compact``) on the Parquet case's file: our converter
writing compact output against it writing plain output (wall, CPU, bytes per row), and reading
that compact output back as input against reading the plain one.

Prints rows/s of each, wall and CPU time, the ratio against its baseline, and peak RSS. Wall
time on a shared machine varies with the load; CPU time (user + system, all threads) less so.

    .venv/bin/python bench/bench_convert.py                       # 10 M rows
    .venv/bin/python bench/bench_convert.py --rows 2e6
    .venv/bin/python bench/bench_convert.py --case parquet --sim-duration 900
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv

LIFETIME_STEPS = 1000  # steps a vehicle stays on the road
STEP_S = 0.4  # [s]
LANES = 5

# Each child prints: rows, wall and CPU seconds (all threads, imports excluded), peak RSS [KiB].
_REPORT = """
print(rows, time.perf_counter() - t0, time.process_time() - c0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

CSV_BASELINE = """
import resource, sys, time
import pyarrow.csv as pcsv, pyarrow.parquet as pq
src, dst = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
reader = pcsv.open_csv(src, read_options=pcsv.ReadOptions(block_size=16 << 20))
with pq.ParquetWriter(dst, reader.schema) as w:
    rows = 0
    for batch in reader:
        w.write_batch(batch)
        rows += batch.num_rows
""" + _REPORT

PARQUET_BASELINE = """
import resource, sys, time
import pyarrow.parquet as pq
from wavebench.pipeline.readers import PARQUET_OPTIONS, ROW_GROUP_ROWS
from wavebench.pipeline.sources import CHUNK_ROWS
src, dst = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
with pq.ParquetFile(src, pre_buffer=False) as f, pq.ParquetWriter(dst, f.schema_arrow, **PARQUET_OPTIONS) as w:
    rows = 0
    for batch in f.iter_batches(batch_size=ROW_GROUP_ROWS):
        w.write_batch(batch, row_group_size=ROW_GROUP_ROWS)
        rows += batch.num_rows
""" + _REPORT

WAVEBENCH = """
import resource, sys, time
import pandas  # noqa: F401  pyarrow imports it lazily on its first numpy conversion; not a per-file cost
from wavebench.pipeline.readers import convert_to_parquet
src, dst = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
rows = convert_to_parquet(src, dst, source_id="bench", run_id="0").rows
""" + _REPORT


WAVEBENCH_COMPACT = WAVEBENCH.replace('run_id="0")', 'run_id="0", compact=True)')


def generate(path: Path, rows: int) -> int:
    """Write the synthetic run; returns the rows written."""
    written, step = 0, 0
    with pcsv.CSVWriter(path, pa.schema([("time", pa.float64()), ("id", pa.string()), ("x", pa.float64()),
                                         ("speed", pa.float64()), ("edge_id", pa.string()),
                                         ("lane_number", pa.int32())])) as w:
        while written < rows:
            steps = np.arange(step, step + 50)
            # vehicle j is on the road during steps j .. j + LIFETIME_STEPS - 1
            n_on = np.minimum(steps + 1, LIFETIME_STEPS)
            s = np.repeat(steps, n_on)
            j = s - (np.arange(len(s)) - np.repeat(np.cumsum(n_on) - n_on, n_on))
            age = (s - j) * STEP_S
            phase = 0.3 * (j % 7)
            speed = 20.0 + 5.0 * np.sin(0.05 * age + phase)  # [m/s] a slow oscillation
            x = 20.0 * age + 100.0 * (np.cos(phase) - np.cos(0.05 * age + phase)) + j % 3  # its integral
            take = min(len(s), rows - written)
            ids = np.char.add("human_", j[:take].astype(str))
            w.write_table(pa.table({
                "time": np.round(s[:take] * STEP_S, 2), "id": ids, "x": np.round(x[:take], 3),
                "speed": np.round(speed[:take], 3), "edge_id": np.full(take, "main"),
                "lane_number": (j[:take] % LANES).astype(np.int32)}))
            written += take
            step += 50
    return written


def simulated(path: Path, duration: float) -> int:
    """An I-210 baseline run of our simulator; returns its rows."""
    from wavebench.sim.run import simulate

    return simulate("i210-5lane-v1", duration=duration, out=path).rows


def _run(code: str, src: Path, dst: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", code, str(src), str(dst)], check=True, capture_output=True,
                         text=True, timeout=3600, cwd=Path(__file__).resolve().parents[1]).stdout.split()
    return {"rows": int(out[0]), "wall_s": float(out[1]), "cpu_s": float(out[2]), "rss_mib": int(out[3]) / 1024}


def _case(name: str, baseline: str, src: Path, tmp: Path) -> dict:
    base = _run(baseline, src, tmp / f"{name}-base.parquet")
    ours = _run(WAVEBENCH, src, tmp / f"{name}-ours.parquet")
    assert base["rows"] == ours["rows"]
    rows = ours["rows"]
    for label, r in (("baseline ", base), ("wavebench", ours)):
        print(f"{name:7s} {label}: {r['wall_s']:6.2f} s wall {r['cpu_s']:6.2f} s CPU  "
              f"{rows / r['wall_s'] / 1e6:5.2f} M rows/s  peak RSS {r['rss_mib']:5.0f} MiB")
    print(f"{name:7s} ratio (wavebench / baseline): {ours['wall_s'] / base['wall_s']:.2f}x wall, "
          f"{ours['cpu_s'] / base['cpu_s']:.2f}x CPU")
    return {
        "rows": rows,
        "baseline_rows_per_s": round(rows / base["wall_s"]),
        "wavebench_rows_per_s": round(rows / ours["wall_s"]),
        "time_ratio_vs_baseline": round(ours["wall_s"] / base["wall_s"], 2),
        "cpu_ratio_vs_baseline": round(ours["cpu_s"] / base["cpu_s"], 2),
        "baseline_peak_rss_mib": round(base["rss_mib"]),
        "wavebench_peak_rss_mib": round(ours["rss_mib"]),
    }


def _compact_case(full: Path, tmp: Path) -> dict:
    """Compact output against plain output, then compact input against plain input (same rows)."""
    plain_out, compact_out = tmp / "out-plain.parquet", tmp / "out-compact.parquet"
    plain = _run(WAVEBENCH, full, plain_out)
    comp = _run(WAVEBENCH_COMPACT, full, compact_out)
    rows = plain["rows"]
    per_row = {k: p.stat().st_size / rows for k, p in (("plain", plain_out), ("compact", compact_out))}
    for label, r in (("plain out  ", plain), ("compact out", comp)):
        print(f"compact {label}: {r['wall_s']:6.2f} s wall {r['cpu_s']:6.2f} s CPU  "
              f"{rows / r['wall_s'] / 1e6:5.2f} M rows/s  {per_row[label.split()[0]]:6.2f} B/row")
    print(f"compact out ratio (compact / plain): {comp['wall_s'] / plain['wall_s']:.2f}x wall, "
          f"{comp['cpu_s'] / plain['cpu_s']:.2f}x CPU, {per_row['plain'] / per_row['compact']:.1f}x smaller")
    read_plain = _run(WAVEBENCH, plain_out, tmp / "again-plain.parquet")
    read_compact = _run(WAVEBENCH, compact_out, tmp / "again-compact.parquet")
    assert read_plain["rows"] == read_compact["rows"] == rows
    print(f"compact in  ratio (compact input / plain input): {read_compact['wall_s'] / read_plain['wall_s']:.2f}x "
          f"wall, {read_compact['cpu_s'] / read_plain['cpu_s']:.2f}x CPU")
    return {"rows": rows, "plain_bytes_per_row": round(per_row["plain"], 2),
            "compact_bytes_per_row": round(per_row["compact"], 2),
            "compact_out_time_ratio": round(comp["wall_s"] / plain["wall_s"], 2),
            "compact_out_cpu_ratio": round(comp["cpu_s"] / plain["cpu_s"], 2),
            "compact_in_time_ratio": round(read_compact["wall_s"] / read_plain["wall_s"], 2),
            "compact_in_cpu_ratio": round(read_compact["cpu_s"] / read_plain["cpu_s"], 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=float, default=10e6, help="rows to generate (default 10 M)")
    parser.add_argument("--case", choices=("csv", "parquet", "both"), default="both")
    parser.add_argument("--sim-duration", type=float, default=None,
                        help="[s] Parquet case from an I-210 simulation of this length instead")
    args = parser.parse_args()
    result = {}
    with tempfile.TemporaryDirectory(prefix="wavebench-bench-") as name:
        tmp = Path(name)
        src = tmp / "run.csv"
        if args.case != "parquet" or args.sim_duration is None:
            t0 = time.perf_counter()
            rows = generate(src, int(args.rows))
            print(f"generated {rows:,} rows, {src.stat().st_size / 1e6:.0f} MB CSV in {time.perf_counter() - t0:.1f} s")
        if args.case != "parquet":
            result["csv"] = _case("csv", CSV_BASELINE, src, tmp)
        if args.case != "csv":
            full = tmp / "full.parquet"
            t0 = time.perf_counter()
            if args.sim_duration is not None:
                rows = simulated(full, args.sim_duration)
                how = f"simulated I-210 for {args.sim_duration:g} s"
            else:
                rows = _run(WAVEBENCH, src, full)["rows"]  # every column, derived from the CSV
                how = "converted the CSV"
            print(f"{how}: {rows:,} rows, {full.stat().st_size / 1e6:.0f} MB Parquet in "
                  f"{time.perf_counter() - t0:.1f} s")
            result["parquet"] = _case("parquet", PARQUET_BASELINE, full, tmp)
            result["compact"] = _compact_case(full, tmp)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
