"""Pipeline benchmark: upload-to-leaderboard latency of the simulator's full I-210 run through a real
``wavebench serve`` over loopback HTTP (embedded default, and a moto S3 + SQS server), with the
seconds of each stage, and runs per minute with a queue of 20 runs.

The latency's baseline, measured in the same run, is the bare KPI time: ``compute_kpis`` on the
converted file (the issue's goal: upload to leaderboard within 2x of it embedded, 3x on S3 + SQS).
The throughput's is converting a file plus ``compute_kpis`` on it. Ratios show what storage, events, queueing
and result writing add on top.

    .venv/bin/python bench/bench_pipeline.py            # full: I-210-sized latency run
    .venv/bin/python bench/bench_pipeline.py --quick    # a smaller road run, for a smoke check
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.pipeline import keys  # noqa: E402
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


def simulated_i210(path: Path, duration_s: float | None) -> int:
    """The simulator's own I-210 run (FollowerStopper at 5 %), as ``wavebench simulate`` writes it."""
    cmd = [str(Path(sys.executable).with_name("wavebench")), "simulate", "i210-5lane-v1", "-c", "follower-stopper",
           "--penetration", "0.05", "-p", "v_des=5", "--out", str(path)]
    if duration_s is not None:
        cmd += ["--duration", str(duration_s)]
    subprocess.run(cmd, check=True, capture_output=True)
    return pq.read_metadata(path).num_rows


def http_latency(settings_env: dict[str, str], data_dir: Path, path: Path, read_status,
                 warm: tuple[Path, str], poll_s: float = 0.5) -> tuple[float, float, dict]:
    """[s] upload-to-done of one run through a real ``wavebench serve`` over loopback HTTP, [s] of
    its upload (until the 202), and the seconds of each processing stage (its ``stages_s``).
    The ``warm`` run (file, scenario) goes first, untimed: the consumers have started and
    imported what they use when the timed upload begins. The run's status is polled every
    ``poll_s`` seconds, as ``wavebench submit --wait`` polls it (0.5 s): so the figure may be up to
    that much late. Polling faster costs the server (and on S3, the object store) a status read
    each time, which on two shared cores slows the run it waits for."""
    from bench_web import start_server

    from wavebench.client import Client
    from wavebench.web.auth import TokenStore

    data_dir.mkdir(parents=True, exist_ok=True)
    token = TokenStore.in_data_dir(data_dir).create("bench", admin=False)
    saved = {k: os.environ.get(k) for k in settings_env}
    os.environ.update(settings_env)
    try:
        proc, url = start_server(data_dir, consumer=True)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    try:
        with Client(url, token, timeout_s=1800) as client:
            first = client.submit(warm[0], scenario=warm[1], controller="idm", wait=True, timeout_s=600)
            assert first["status"] == "done", first
            t0 = time.perf_counter()
            accepted = client.submit(path)
            uploaded = time.perf_counter() - t0
            run = client.wait(accepted["run_id"], timeout_s=1800, poll_s=poll_s)
            total = time.perf_counter() - t0
            assert run["status"] == "done", run
            return total, uploaded, read_status(accepted["run_id"]).get("stages_s", {})
    finally:
        proc.terminate()
        proc.wait(60)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 900 s I-210 run instead of the full horizon")
    parser.add_argument("--queue", type=int, default=20, help="runs in the throughput queue")
    parser.add_argument("--poll", type=float, default=0.5, help="[s] between status reads of the timed run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="wavebench-bench-") as tmpdir:
        tmp = Path(tmpdir)
        big_scenario = "i210-5lane-v1"
        big = tmp / "i210.parquet"
        rows = simulated_i210(big, 900.0 if args.quick else None)
        small_scenario = "highway-1lane-v1"
        small = [tmp / f"hw{k}.parquet" for k in range(args.queue)]
        for k, p in enumerate(small):
            synthetic_road_run(p, small_scenario, duration_s=900.0, seed=k)
        small_rows = pq.read_metadata(small[0]).num_rows
        print(f"I-210 run of the simulator: {rows:,} rows ({big.stat().st_size / 1e6:.1f} MB Parquet, "
              f"{big.stat().st_size / rows:.1f} B/sample); queue: {args.queue} single-lane highway runs of "
              f"{small_rows:,} rows")

        bare(small[0], small_scenario, tmp)  # warm imports and DuckDB before timing anything
        converted = tmp / "converted.parquet"
        t_convert, _ = timed(convert_to_parquet, big, converted)
        t_kpis = min(timed(compute_kpis, converted, get_scenario(big_scenario))[0] for _ in range(2))
        t_bare_small = bare(small[0], small_scenario, tmp)
        print(f"bare: I-210 compute_kpis {t_kpis:.2f} s (convert_to_parquet {t_convert:.2f} s); "
              f"highway convert+compute_kpis {t_bare_small:.2f} s = {60.0 / t_bare_small:.1f} runs/min")

        base_env = {"WAVEBENCH_REPRODUCE": "false"}
        local_dir = tmp / "embedded-http"

        def local_status(run_id: str) -> dict:
            (found,) = (local_dir / "store").glob(f"*/status/run={run_id}.json")
            return json.loads(found.read_text())

        latencies = {"embedded (HTTP)": http_latency(base_env, local_dir, big, local_status,
                                                    (small[1], small_scenario), args.poll)}

        server, endpoint = start_moto()
        try:
            settings = moto_settings(endpoint, tmp / "moto-http")
            moto_env = base_env | {"WAVEBENCH_STORE": "s3", "WAVEBENCH_BUCKET": settings.bucket,
                                   "WAVEBENCH_S3_ENDPOINT_URL": endpoint, "WAVEBENCH_QUEUE_URL": settings.queue_url,
                                   "WAVEBENCH_WAIT_TIME_S": "1"}
            reader = create_pipeline(settings)
            try:
                latencies["moto S3+SQS (HTTP)"] = http_latency(
                    moto_env, tmp / "moto-http", big,
                    lambda run_id: json.loads(reader.store.get_bytes(keys.status_key(run_id))),
                    (small[1], small_scenario), args.poll)
            finally:
                reader.close()

            throughput = {}
            p = create_pipeline(PipelineSettings(data_dir=tmp / "embedded", wait_time_s=1, reproduce=False))
            try:
                p.start_consumer()
                latency(p, small[0], small_scenario)  # warm the pipeline's own code paths too
                throughput["embedded"] = runs_per_minute(p, small, small_scenario)
            finally:
                p.close()
            p = create_pipeline(moto_settings(endpoint, tmp / "moto").model_copy(update={"reproduce": False}))
            try:
                p.start_consumer()
                throughput["moto S3+SQS"] = runs_per_minute(p, small, small_scenario)
            finally:
                p.close()
        finally:
            server.stop()

        goals = {"embedded (HTTP)": 2.0, "moto S3+SQS (HTTP)": 3.0}
        for name, (total, uploaded, stages) in latencies.items():
            staged = sum(stages.values())
            parts = ", ".join(f"{k} {v:.2f}" for k, v in stages.items())
            print(f"{name:20s} upload to leaderboard {total:6.2f} s = {total / t_kpis:4.2f}x bare KPIs "
                  f"(goal <= {goals[name]:.0f}x: {'met' if total / t_kpis <= goals[name] else 'NOT met'})")
            print(f"{'':20s}   upload {uploaded:.2f} s; {parts}; queue, status and catalog "
                  f"{total - uploaded - staged:.2f} s")
        for name, rpm in throughput.items():
            print(f"{name:20s} throughput {rpm:6.1f} runs/min  ({rpm / (60.0 / t_bare_small):4.2f}x bare, in-process "
                  "consumer)")


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
