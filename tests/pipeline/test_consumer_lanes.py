"""One slow run holds up only the consumer handling it.

Each receive loop takes one message at a time (``receive_batch`` 1), so the runs queued behind a
slow one are left to the other consumers instead of waiting on its lease; ``wavebench serve``
starts two consumer processes (``server_consumers``). Here a consumer is held in the middle of
its run (the ``hold_fifo`` hook) and the other one must finish every other queued run meanwhile.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "web"))

from trajectories import ring_wave, write  # noqa: E402

from wavebench.pipeline.records import RunMetadata  # noqa: E402
from wavebench.pipeline.service import create_pipeline  # noqa: E402
from wavebench.pipeline.settings import PipelineSettings  # noqa: E402

RUNS = 4


def _queue_runs(tmp_path: Path, settings: PipelineSettings) -> list[str]:
    pipeline = create_pipeline(settings)
    path = tmp_path / "ring.parquet"
    write(ring_wave(amplitude=2.0), path)
    ids = []
    for k in range(RUNS):
        with path.open("rb") as fh:
            ids.append(pipeline.submit(fh, RunMetadata(scenario_id="ring-22-v1", filename="ring.parquet",
                                                       controller="idm", seed=k)).run_id)
    pipeline.close()
    return ids


def _statuses(settings: PipelineSettings, ids: list[str]) -> dict[str, str]:
    pipeline = create_pipeline(settings)
    try:
        return {run_id: pipeline.get_run(run_id).status for run_id in ids}
    finally:
        pipeline.close()


def test_a_held_run_leaves_the_other_queued_runs_to_the_other_consumer(tmp_path, worker_tools) -> None:
    settings = PipelineSettings(data_dir=tmp_path / "data", reproduce=False)
    ids = _queue_runs(tmp_path, settings)
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")} | {"WAVEBENCH_REPRODUCE": "false"}
    args = worker_tools.command("--server-consumer", "--data", str(settings.data_dir))
    held, writer = worker_tools.start_held(args, env, tmp_path / "hold")  # returns once it holds its first run
    other = subprocess.Popen(worker_tools.command("--server-consumer", "--no-housekeeping", "--data", str(settings.data_dir)),
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            statuses = _statuses(settings, ids)
            if sorted(statuses.values()) == ["done"] * (RUNS - 1) + ["processing"]:
                break
            assert other.poll() is None, other.stderr.read()
            assert time.monotonic() < deadline, statuses
            time.sleep(0.1)
        assert held.poll() is None  # still holding its run while the other consumer did the rest
        writer.close()  # let the held run go on
        while (statuses := _statuses(settings, ids)) != dict.fromkeys(ids, "done"):
            assert time.monotonic() < deadline, statuses
            time.sleep(0.1)
    finally:
        writer.close()
        for proc in (held, other):
            proc.terminate()
            proc.wait(30)
