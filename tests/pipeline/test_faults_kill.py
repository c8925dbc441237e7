"""``kill -9`` of the server during uploads and of a worker at random moments, 20 runs: every
upload answered 2xx is processed exactly once, and an upload left without an answer is either
processed too or leaves nothing listed and nothing stored.

The moments are drawn from a seeded generator, so a failure can be reproduced. The server
(``wavebench serve``, with its embedded consumer) and a ``wavebench worker`` share one data
directory; the lease is 3 s (``WAVEBENCH_LEASE_S``), which bounds how long a killed consumer
holds its messages.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "web"))

from trajectories import ring_wave, write  # noqa: E402

from wavebench.pipeline import keys  # noqa: E402
from wavebench.pipeline.service import create_pipeline  # noqa: E402
from wavebench.pipeline.settings import PipelineSettings  # noqa: E402
from wavebench.web.auth import TokenStore  # noqa: E402
from wavebench.web.paths import API_PREFIX  # noqa: E402

WAVEBENCH = Path(sys.executable).with_name("wavebench")
RUNS = 20
LEASE_S = 3
SEED = 20261218


def start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(argv, env=env, stdout=log.open("a"), stderr=subprocess.STDOUT)


def start_server(data: Path, port: int, env: dict[str, str], log: Path) -> subprocess.Popen:
    server = start([str(WAVEBENCH), "serve", "--data", str(data), "--host", "127.0.0.1", "--port", str(port)],
                   env, log)
    deadline = time.monotonic() + 60
    while True:
        assert server.poll() is None, log.read_text()[-3000:]
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).status_code == 200:
                return server
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, "the server did not answer /healthz"
        time.sleep(0.05)


def kill(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(30)


def test_kill_9_of_server_and_worker_with_twenty_runs_loses_and_doubles_nothing(tmp_path, pick_port) -> None:
    rng = random.Random(SEED)
    data = tmp_path / "data"
    data.mkdir()
    token = TokenStore.in_data_dir(data).create("admin", admin=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")}
    env |= {"WAVEBENCH_LEASE_S": str(LEASE_S), "WAVEBENCH_REPRODUCE": "false", "WAVEBENCH_RETRY_DELAY_S": "0",
            "LIBSUMO_AS_TRACI": "quiet"}
    path = write(ring_wave(amplitude=2.0), tmp_path / "ring.parquet")
    body = path.read_bytes()
    port = pick_port()
    server_log, worker_log = tmp_path / "server.log", tmp_path / "worker.log"
    server = start_server(data, port, env, server_log)
    worker = start([str(WAVEBENCH), "worker", "--data", str(data)], env, worker_log)

    # The worker is killed at three random moments while the uploads and processing go on.
    worker_kills: list[float] = []
    stop = threading.Event()

    def kill_worker_now_and_then() -> None:
        nonlocal worker
        for _ in range(3):
            if stop.wait(rng.uniform(0.5, 3.0)):
                return
            kill(worker)
            worker_kills.append(time.monotonic())
            worker = start([str(WAVEBENCH), "worker", "--data", str(data)], env, worker_log)

    killer = threading.Thread(target=kill_worker_now_and_then, daemon=True)
    killer.start()
    # The server is killed twice, each time a random few milliseconds into an upload.
    server_kills = sorted(rng.sample(range(2, RUNS - 2), 2))
    delays = [rng.uniform(0.0, 0.08) for _ in server_kills]
    accepted: dict[int, str] = {}
    unanswered: list[int] = []
    started = time.monotonic()
    headers = {"Authorization": f"Bearer {token}"}
    try:
        for k in range(RUNS):
            timer = None
            if k in server_kills:
                victim = server
                timer = threading.Timer(delays[server_kills.index(k)], kill, args=(victim,))
                timer.start()
            try:
                answer = httpx.post(f"http://127.0.0.1:{port}{API_PREFIX}/runs", headers=headers, timeout=30,
                                    params={"scenario_id": "ring-22-v1", "controller": "idm", "seed": k,
                                            "filename": "ring.parquet"}, content=body)
                assert answer.status_code == 202, answer.text
                accepted[k] = answer.json()["run_id"]
            except httpx.TransportError:
                unanswered.append(k)
            if timer is not None:
                timer.join()
                server = start_server(data, port, env, server_log)  # recovers the unfinished upload
        killer.join(30)
        stop.set()
        killer.join(30)
        uploads_s = time.monotonic() - started

        check = create_pipeline(PipelineSettings(data_dir=data, reproduce=False))
        try:
            deadline = time.monotonic() + 90
            while True:
                runs = {r.run_id: r for r in check.list_runs()}
                if set(accepted.values()) <= set(runs) and all(r.status == "done" for r in runs.values()):
                    break
                assert server.poll() is None and worker.poll() is None, server_log.read_text()[-3000:]
                assert time.monotonic() < deadline, ({r: x.status for r, x in runs.items()}, accepted)
                time.sleep(0.1)
            settled_s = time.monotonic() - max([started, *worker_kills])
            # Every message was handled and deleted (a last redelivered one may still be in hand).
            while check.queue.counts() != {"visible": 0, "in_flight": 0, "dead": 0}:
                assert time.monotonic() < deadline + LEASE_S * 3, check.queue.counts()
                time.sleep(0.1)
            # Every listed run is one of the 20 uploads, each seed once: accepted ones, and
            # unanswered ones that were stored whole before the kill.
            seeds = sorted(r.metadata.seed for r in runs.values())
            assert len(seeds) == len(set(seeds)) and set(accepted) <= set(seeds) <= set(range(RUNS))
            assert set(seeds) - set(accepted) <= set(unanswered)
            # Exactly once: one result object per table, one catalog row and one leaderboard row
            # per run; nothing stored for a run that is not listed.
            results = [o.key for o in check.store.list(keys.RESULTS)]
            for run_id, run in runs.items():
                tables = [k.split("/")[1] for k in results if f"/run={run_id}/" in k]
                assert len(tables) == len(set(tables)) > 10, (run_id, tables)
                assert run.attempts >= 1 and run.energy_version is not None
            stored = {k.split("/run=")[1].split("/")[0].removesuffix(".json")
                      for k in (o.key for o in check.store.list("")) if "/run=" in k and not k.startswith("deleted/")}
            assert stored == set(runs), stored ^ set(runs)
            assert sorted(r["run_id"] for r in check.leaderboard("ring-22-v1")) == sorted(runs)
            assert list((data / "pending").iterdir()) == []
            # The worker's log line per run: no run was done twice by the workers (a redelivered
            # message of a done run is "current"; the server's consumer does not log at INFO).
            lines = worker_log.read_text().splitlines()
            for run_id in runs:
                assert sum(f"run {run_id} done in " in line for line in lines) <= 1, run_id
            assert any(" done in " in line for line in lines)
        finally:
            check.close()
    finally:
        stop.set()
        for proc in (server, worker):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(30)
    print(f"{len(accepted)} accepted, {len(unanswered)} unanswered ({len(runs) - len(accepted)} of them kept); "
          f"worker killed {len(worker_kills)}x; uploads {uploads_s:.1f} s; all done {settled_s:.1f} s "
          "after the last kill or the start")

