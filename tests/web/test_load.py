"""The load of bench/bench_load.py, shortened: uploads in a burst while clients read, nothing lost.

A real ``wavebench serve`` process with its consumer: 8 clients upload at once while 20 read
the leaderboard (JSON and page), the run list and the uploads' own status, until every upload is
processed. Every read must succeed (a 10 s client timeout: a stall is an error), every upload
must be accepted and end done exactly once: listed once, ranked once under every distribution.
The latency figures are the benchmark's (README, "Performance"), not asserted here.
"""

from __future__ import annotations

import concurrent.futures
import os
import sys
import threading
import time
from pathlib import Path

import httpx
from conftest import SCENARIO
from processes import serve_process
from trajectories import road_wave, write

from wavebench.energy.distributions import DISTRIBUTIONS
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.web.auth import TokenStore
from wavebench.web.settings import WebSettings

WAVEBENCH = Path(sys.executable).with_name("wavebench")
UPLOADS, READERS = 8, 20
#: [s] pause of each reader between reads: 20 readers still send hundreds of reads a second.
PACE_S = 0.02
DEADLINE_S = 180.0


def test_an_upload_burst_loses_nothing_and_every_read_answers(tmp_path, pick_port) -> None:
    data = tmp_path / "data"
    pipeline = create_pipeline(WebSettings(data_dir=data, reproduce=False))
    base = write(road_wave(SCENARIO, amplitude=5.0, spacing=60.0), tmp_path / "base.parquet")
    with base.open("rb") as fh:
        pipeline.submit(fh, RunMetadata(scenario_id=SCENARIO, filename=base.name, controller="idm", is_baseline=True))
    pipeline.process_pending(timeout_s=120)
    pipeline.close()
    token = TokenStore.in_data_dir(data).create("lab")
    files = [write(road_wave(SCENARIO, amplitude=1.0 + 0.4 * k, spacing=60.0), tmp_path / f"up{k}.parquet")
             for k in range(UPLOADS)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")} | {
        "WAVEBENCH_REPRODUCE": "false", "WAVEBENCH_POLL_INTERVAL_S": "0.05"}

    with serve_process([str(WAVEBENCH), "serve", "--data", str(data)], port=pick_port(), cwd=tmp_path, env=env,
                       log=tmp_path / "serve.log") as url:
        accepted: list[str] = []
        read_errors: list[str] = []
        reads = [0]
        stop = threading.Event()

        def upload(k: int) -> int:
            with httpx.Client(base_url=url, timeout=60, headers={"Authorization": f"Bearer {token}"}) as c:
                r = c.post("/api/v1/runs", files={"file": (files[k].name, files[k].read_bytes())},
                           data={"scenario_id": SCENARIO, "controller": "follower_stopper", "seed": str(k),
                                 "params": '{"v_des": 5.0}', "penetration": "0.05"})
            if r.status_code == 202:
                accepted.append(r.json()["run_id"])
            return r.status_code

        def read(k: int) -> None:
            paths = [f"/api/v1/leaderboard/{SCENARIO}", f"/leaderboard/{SCENARIO}", "/api/v1/runs?limit=50",
                     "/healthz"]
            with httpx.Client(base_url=url, timeout=10, headers={"Accept-Encoding": "gzip"}) as c:
                n = k
                while not stop.is_set():
                    path = paths[n % len(paths)]
                    n += 1
                    try:
                        status = c.get(path).status_code
                    except httpx.HTTPError as exc:
                        status = repr(exc)
                    reads[0] += 1
                    if status != 200:
                        read_errors.append(f"{path}: {status}")
                    stop.wait(PACE_S)

        with concurrent.futures.ThreadPoolExecutor(UPLOADS + READERS) as pool:
            readers = [pool.submit(read, k) for k in range(READERS)]
            statuses = list(pool.map(upload, range(UPLOADS)))
            deadline = time.monotonic() + DEADLINE_S
            with httpx.Client(base_url=url, timeout=30) as c:
                while time.monotonic() < deadline:
                    status = {r["run_id"]: r["status"] for r in c.get("/api/v1/runs?limit=5000").json()}
                    if all(status.get(run_id) in ("done", "rejected", "failed") for run_id in accepted):
                        break
                    time.sleep(0.2)
            stop.set()
            for reader in readers:
                reader.result(timeout=60)

        assert statuses == [202] * UPLOADS
        assert read_errors == [] and reads[0] > UPLOADS * READERS
        with httpx.Client(base_url=url, timeout=30) as c:
            listed = [r["run_id"] for r in c.get("/api/v1/runs?limit=5000").json()]
            assert all(c.get(f"/api/v1/runs/{run_id}").json()["status"] == "done" for run_id in accepted)
            for distribution in DISTRIBUTIONS:
                # no-cache: the ranking as it is now; after a burst a plain read may be one render behind
                rows = c.get(f"/api/v1/leaderboard/{SCENARIO}", params={"distribution": distribution},
                             headers={"Cache-Control": "no-cache"}).json()["rows"]
                ranked = [row["run_id"] for row in rows]
                assert all(ranked.count(run_id) == 1 for run_id in accepted), distribution
        assert sorted(set(accepted)) == sorted(accepted) and all(listed.count(r) == 1 for r in accepted)
