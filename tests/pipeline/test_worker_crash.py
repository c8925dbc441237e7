"""A consumer killed in the middle of a batch holds its messages for at most ``lease_s``.

The worker leases a batch of messages and extends the lease from a heartbeat thread while it
handles them; ``kill -9`` stops the heartbeat, so another worker takes the whole batch up once
the lease has run out, not after the queue's five-minute visibility timeout.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "web"))

from trajectories import ring_wave, write  # noqa: E402

from wavebench.pipeline.records import RunMetadata  # noqa: E402
from wavebench.pipeline.service import create_pipeline  # noqa: E402
from wavebench.pipeline.settings import PipelineSettings  # noqa: E402

WAVEBENCH = Path(sys.executable).with_name("wavebench")
LEASE_S = 3
RUNS = 3


def test_a_killed_worker_gives_its_whole_batch_back_within_the_lease(tmp_path) -> None:
    data = tmp_path / "data"
    settings = PipelineSettings(data_dir=data, reproduce=False)
    pipeline = create_pipeline(settings)
    path = tmp_path / "ring.parquet"
    write(ring_wave(amplitude=2.0), path)
    ids = []
    for k in range(RUNS):
        with path.open("rb") as fh:
            ids.append(pipeline.submit(fh, RunMetadata(scenario_id="ring-22-v1", filename="ring.parquet",
                                                       controller="idm", seed=k)).run_id)
    pipeline.close()

    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")}
    # Batches of 10: the victim leases every queued run, not only the one it is held on.
    env |= {"WAVEBENCH_LEASE_S": str(LEASE_S), "WAVEBENCH_REPRODUCE": "false", "WAVEBENCH_RECEIVE_BATCH": "10"}
    fifo = tmp_path / "hold"
    os.mkfifo(fifo)
    # The hold hook stops the first worker right after it claimed its first run of the batch.
    victim = subprocess.Popen([str(WAVEBENCH), "worker", "--data", str(data)], env=env | {"WAVEBENCH_HOLD_FIFO": str(fifo)},
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    opened: list = []
    opener = threading.Thread(target=lambda: opened.append(open(fifo, "w")), daemon=True)  # noqa: SIM115
    opener.start()
    opener.join(120)  # returns once the held worker has opened its end
    assert opened, "the worker never reached the hold"
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait(30)
    opened[0].close()
    killed_at = time.monotonic()

    rescuer = subprocess.Popen([str(WAVEBENCH), "worker", "--data", str(data)], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    pipeline = create_pipeline(settings)
    try:
        deadline = time.monotonic() + 120
        while (statuses := {run_id: pipeline.get_run(run_id).status for run_id in ids}) != dict.fromkeys(ids, "done"):
            assert rescuer.poll() is None, rescuer.stderr.read()
            assert time.monotonic() < deadline, statuses
            time.sleep(0.1)
        took = time.monotonic() - killed_at
    finally:
        pipeline.close()
        rescuer.terminate()
        rescuer.wait(30)
    # The lease, plus processing three short ring runs and starting a process: far from 300 s.
    assert took < LEASE_S + 60, took
