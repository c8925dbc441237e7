"""Pipeline benchmark: upload-to-results latency of an I-210-sized run, and runs per minute with a
queue of 20 runs, on the embedded default and on a moto S3/SQS server over HTTP.

The baseline, measured in the same run, is the bare work of a run: converting the file
(``convert_to_parquet``) plus ``compute_kpis`` on it. Ratios show what storage, events, queueing
and result writing add on top.

    .venv/bin/python bench/bench_pipeline.py            # full: I-210-sized latency run
    .venv/bin/python bench/bench_pipeline.py --quick    # a smaller road run, for a smoke check
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.pipeline.records import RunMetadata  # noqa: E402
from wavebench.pipeline.service import create_pipeline  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wavebench.core.scenarios import get_scenario  # noqa: E402
from wavebench.pipeline.kpis import compute_kpis  # noqa: E402
from wavebench.pipeline.readers import convert_to_parquet  # noqa: E402
from wavebench.pipeline.settings import PipelineSettings  # noqa: E402


def synthetic_road_run(path: Path, scenario_id: str = "i210-5lane-v1", *, duration_s: float | None = None,
                       seed: int = 0) -> int:
    """Write a road run shaped like the scenario: its inflow per lane, its step and duration, and
    stop-and-go waves travelling upstream at 5 m/s. Returns the number of rows."""
    sc = get_scenario(scenario_id)
    rng = np.random.default_rng(seed)
    dt, duration = sc.dt, duration_s or sc.duration
    headway_s = 3600.0 / sc.inflow_veh_per_hour_per_lane
    starts = np.cumsum([0.0, *[s.length for s in sc.segments]])
    t_grid = np.arange(0.0, duration + 1e-9, dt)
    # Vehicles enter each lane every headway_s, lanes staggered; av every 20th vehicle.
    entries = [(lane, t0) for lane in range(sc.lanes)
               for t0 in np.arange(lane * headway_s / sc.lanes, duration, headway_s)]
    entries.sort(key=lambda e: e[1])
    enter_t = np.array([t0 for _, t0 in entries])
    lane_of = np.array([lane for lane, _ in entries], dtype=np.int32)
    n = len(entries)
    x = np.zeros(n)
    active = np.zeros(n, dtype=bool)
    exited = np.zeros(n, dtype=bool)
    v_prev = np.full(n, sc.entry_speed)
    cols: dict[str, list] = {k: [] for k in ("time_step", "idx", "x", "speed", "accel")}
    for t in t_grid:
        active |= (enter_t <= t) & ~exited
        idx = np.flatnonzero(active)
        phase = 2 * np.pi * (x[idx] + 5.0 * t) / 400.0
        v = np.clip(15.0 + 9.0 * np.sin(phase) + rng.normal(0, 0.1, idx.size), 0.5, 30.0)
        cols["time_step"].append(np.full(idx.size, round(t, 2)))
        cols["idx"].append(idx)
        cols["x"].append(x[idx].copy())
        cols["speed"].append(v)
        cols["accel"].append((v - v_prev[idx]) / dt)
        v_prev[idx] = v
        x[idx] += v * dt
        done = idx[x[idx] >= starts[-1]]
        exited[done], active[done] = True, False
    idx = np.concatenate(cols["idx"])
    xs = np.concatenate(cols["x"])
    edge_names = np.array([s.id for s in sc.segments])
    seg = np.clip(np.searchsorted(starts, xs, side="right") - 1, 0, len(sc.segments) - 1)
    ids = np.array([f"av_{k}" if k % 20 == 0 else f"human_{k}" for k in range(n)])
    table = pa.table({
        "time_step": np.concatenate(cols["time_step"]), "id": ids[idx], "x": xs,
        "speed": np.concatenate(cols["speed"]), "realized_accel": np.concatenate(cols["accel"]),
        "edge_id": edge_names[seg], "lane_id": lane_of[idx], "relative_position": xs - starts[seg],
    })
    pq.write_table(table, path)
    return table.num_rows


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t0, out


def bare(path: Path, scenario_id: str, tmp: Path) -> float:
    """[s] convert + compute_kpis, no storage: the baseline."""
    dst = tmp / f"bare-{time.monotonic_ns()}.parquet"
    t_conv, _ = timed(convert_to_parquet, path, dst)
    t_kpis, _ = timed(compute_kpis, dst, get_scenario(scenario_id))
    dst.unlink()
    return t_conv + t_kpis


def submit(pipeline, path: Path, scenario_id: str):
    with open(path, "rb") as f:
        return pipeline.submit(f, RunMetadata(scenario_id=scenario_id, controller="idm", filename=path.name,
                                              engine="synthetic"))


def latency(pipeline, path: Path, scenario_id: str) -> float:
    """[s] from the start of the upload until the run is done, consumer running in-process."""
    t0 = time.perf_counter()
    record = submit(pipeline, path, scenario_id)
    run = pipeline.wait_until_processed(record.run_id, timeout_s=1800)
    assert run.status == "done", run.reasons
    return time.perf_counter() - t0


def runs_per_minute(pipeline, paths: list[Path], scenario_id: str) -> float:
    """Runs per minute: enqueue all uploads at once, then time until the last is done."""
    pipeline.stop_consumer()
    t0 = time.perf_counter()
    records = [submit(pipeline, p, scenario_id) for p in paths]
    pipeline.start_consumer()
    for r in records:
        assert pipeline.wait_until_processed(r.run_id, timeout_s=1800).status == "done"
    return len(paths) * 60.0 / (time.perf_counter() - t0)


def start_moto():
    import logging
    import socket

    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    for k, v in {"AWS_ACCESS_KEY_ID": "bench", "AWS_SECRET_ACCESS_KEY": "bench",
                 "AWS_DEFAULT_REGION": "us-east-1"}.items():
        os.environ.setdefault(k, v)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    return server, f"http://127.0.0.1:{port}"


def moto_settings(endpoint: str, data_dir: Path) -> PipelineSettings:
    from wavebench.pipeline.factories import s3_client, sqs_client
    from wavebench.pipeline.provision import provision

    base = PipelineSettings(data_dir=data_dir, store="s3", bucket="wavebench-bench", s3_endpoint_url=endpoint,
                            queue_url=f"{endpoint}/000000000000/wavebench-bench", wait_time_s=1)
    res = provision(s3_client(base), sqs_client(base), bucket=base.bucket, queue_name="wavebench-bench")
    return base.model_copy(update={"queue_url": res.queue_url})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 300 s road run instead of the full 1920 s")
    parser.add_argument("--queue", type=int, default=20, help="runs in the throughput queue")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="wavebench-bench-") as tmpdir:
        tmp = Path(tmpdir)
        big_scenario = "i210-5lane-v1"
        big = tmp / "i210.parquet"
        rows = synthetic_road_run(big, big_scenario, duration_s=300.0 if args.quick else None)
        small_scenario = "highway-1lane-v1"
        small = [tmp / f"hw{k}.parquet" for k in range(args.queue)]
        for k, p in enumerate(small):
            synthetic_road_run(p, small_scenario, duration_s=900.0, seed=k)
        small_rows = pq.read_metadata(small[0]).num_rows
        print(f"I-210-sized run: {rows:,} rows ({big.stat().st_size / 1e6:.1f} MB Parquet); "
              f"queue: {args.queue} single-lane highway runs of {small_rows:,} rows")

        bare(small[0], small_scenario, tmp)  # warm imports and DuckDB before timing anything
        t_bare_big = bare(big, big_scenario, tmp)
        t_bare_small = bare(small[0], small_scenario, tmp)
        print(f"baseline convert+compute_kpis: I-210 {t_bare_big:.2f} s; highway run {t_bare_small:.2f} s "
              f"= {60.0 / t_bare_small:.1f} runs/min")

        results = {}
        p = create_pipeline(PipelineSettings(data_dir=tmp / "embedded", wait_time_s=1))
        try:
            p.start_consumer()
            latency(p, small[0], small_scenario)  # warm the pipeline's own code paths too
            results["embedded"] = (latency(p, big, big_scenario), runs_per_minute(p, small, small_scenario))
        finally:
            p.close()

        server, endpoint = start_moto()
        try:
            p = create_pipeline(moto_settings(endpoint, tmp / "moto"))
            try:
                p.start_consumer()
                results["moto S3+SQS"] = (latency(p, big, big_scenario), runs_per_minute(p, small, small_scenario))
            finally:
                p.close()
        finally:
            server.stop()

        for name, (lat, rpm) in results.items():
            print(f"{name:12s} latency {lat:7.2f} s  ({lat / t_bare_big:4.2f}x bare)   "
                  f"throughput {rpm:6.1f} runs/min  ({rpm / (60.0 / t_bare_small):4.2f}x bare)")


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
