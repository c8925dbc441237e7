"""Simulation speed: the numpy engine against the SUMO backend, and batched rings against one ring.

1. ``i210-5lane-v1`` warm-up + horizon (1920 s) on the numpy engine, writing the trajectory to
   Parquet with the plain writer and with the compact one (``wavebench.core.compact``), in turns
   (``--repeat`` times each, best wall time kept); prints wall time and bytes per vehicle-sample of
   each and the ratio of wall times (goal: compact / plain <= 1, and <= 12 B/sample). Then, when
   ``wavebench.sim.sumo`` can run here, the same scenario on the SUMO backend in the same process;
   prints vehicle-updates/s of each and the ratio (goal: numpy >= 10x SUMO).
2. ``ring-22-v1``: one ring stepped by the engine (no output) as the baseline, then ``B`` rings in
   one batch array; prints vehicle-updates/s of each and the ratio (goal: batch > 5 M/s).

Run: ``.venv/bin/python bench/bench_sim.py [--duration S] [--repeat N] [--rings B] [--no-sumo]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from wavebench.sim.batch import simulate_batch
from wavebench.sim.run import RunInfo, simulate


def bench_writers(duration: float | None, repeat: int, workdir: Path) -> RunInfo:
    """The plain and the compact writer on the same run, in turns; returns the fastest compact run."""
    best: dict[str, tuple[RunInfo, int]] = {}
    for _ in range(repeat):
        for form in ("plain", "compact"):
            out = workdir / f"numpy-{form}.parquet"
            run = simulate("i210-5lane-v1", duration=duration, out=out, seed=0, compact=form == "compact")
            if form not in best or run.wall_s < best[form][0].wall_s:
                best[form] = (run, out.stat().st_size)
            out.unlink()
    for form, (run, size) in best.items():
        print(f"i210-5lane-v1 numpy {form:7s}: {run.duration:.0f} s simulated, {run.vehicle_updates:,} "
              f"vehicle-updates in {run.wall_s:.2f} s = {run.updates_per_s / 1e6:.2f} M vehicle-updates/s; "
              f"{run.rows:,} rows, {size / 1e6:.1f} MB = {size / run.rows:.2f} B/sample")
    (plain, plain_size), (comp, comp_size) = best["plain"], best["compact"]
    print(f"ratio compact / plain wall time: {comp.wall_s / plain.wall_s:.2f} (goal <= 1); "
          f"size {plain_size / comp_size:.1f}x smaller (goal <= 12 B/sample)")
    return comp


def bench_i210(duration: float | None, with_sumo: bool, workdir: Path, repeat: int = 2) -> None:
    numpy_run = bench_writers(duration, repeat, workdir)
    np_rate = numpy_run.updates_per_s
    if not with_sumo:
        return
    from wavebench.sim import sumo

    if not sumo.available():
        print("i210-5lane-v1 sumo  : not installed (pip install wavebench[sumo]); no ratio")
        return
    sumo_run = sumo.run("i210-5lane-v1", duration=duration, out=workdir / "sumo.parquet", seed=0, compact=True)
    sumo_rate = sumo_run.vehicle_updates / sumo_run.wall_s
    print(f"i210-5lane-v1 sumo  : {sumo_run.vehicle_updates:,} vehicle-updates in {sumo_run.wall_s:.2f} s = "
          f"{sumo_rate / 1e6:.2f} M vehicle-updates/s")
    print(f"ratio numpy / sumo  : {np_rate / sumo_rate:.1f}x (goal >= 10x)")


def bench_batch(rings: int, duration: float) -> None:
    single = simulate("ring-22-v1", duration=duration, out=None, seed=0)
    batch = simulate_batch("ring-22-v1", seeds=range(rings), duration=duration)
    print(f"ring-22-v1 single   : {single.updates_per_s / 1e6:.3f} M vehicle-updates/s")
    print(f"ring-22-v1 batch    : {rings} rings x 22 vehicles, {batch.vehicle_updates:,} vehicle-updates in "
          f"{batch.wall_s:.2f} s = {batch.updates_per_s / 1e6:.2f} M vehicle-updates/s (goal > 5 M)")
    print(f"ratio batch / single: {batch.updates_per_s / single.updates_per_s:.0f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="[s] I-210 duration (default 1920 s)")
    parser.add_argument("--repeat", type=int, default=2, help="runs of each writer (best wall time kept)")
    parser.add_argument("--rings", type=int, default=2000, help="rings in the batch")
    parser.add_argument("--ring-duration", type=float, default=120.0, help="[s] simulated per ring")
    parser.add_argument("--no-sumo", action="store_true", help="skip the SUMO backend")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="wavebench-bench-") as tmp:
        bench_i210(args.duration, not args.no_sumo, Path(tmp), args.repeat)
    bench_batch(args.rings, args.ring_duration)


if __name__ == "__main__":
    main()
