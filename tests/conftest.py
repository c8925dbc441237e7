"""Shared fixtures: a real moto server over HTTP, S3/SQS resources on it, small trajectories."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

#: Credentials moto accepts; set for the whole session so boto3 (and worker subprocesses
#: started with ``os.environ``) never look for real ones.
FAKE_AWS_ENV = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_SESSION_TOKEN": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
    "AWS_EC2_METADATA_DISABLED": "true",
}


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def pick_port() -> Callable[[], int]:
    """:func:`free_port`, for tests that start a server process of their own."""
    return free_port


@pytest.fixture(scope="session")
def moto_endpoint() -> Iterator[str]:
    """URL of a moto server (S3 + SQS) on 127.0.0.1, started for the session and stopped after."""
    import logging

    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one log line per request otherwise

    saved = {k: os.environ.get(k) for k in FAKE_AWS_ENV}
    os.environ.update(FAKE_AWS_ENV)
    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def provisioned(settings, *, max_receives: int = 3, visibility_timeout_s: int | None = None):
    """``settings`` (S3 mode: bucket, endpoint and a queue URL naming the queue) with their bucket,
    queue, dead-letter queue and ``raw/`` notification made on the endpoint, and the queue URL it
    answered; the queue's visibility timeout is the settings' unless given. Returns
    ``(settings, provision result)``."""
    from wavebench.pipeline.factories import s3_client, sqs_client
    from wavebench.pipeline.provision import provision

    res = provision(s3_client(settings), sqs_client(settings), bucket=settings.bucket,
                    queue_name=settings.queue_url.rstrip("/").rsplit("/", 1)[-1], max_receives=max_receives,
                    visibility_timeout_s=visibility_timeout_s or settings.visibility_timeout_s)
    return settings.model_copy(update={"queue_url": res.queue_url}), res


@pytest.fixture
def s3_settings(moto_endpoint: str, tmp_path: Path):
    """Pipeline settings in S3 mode on a fresh bucket, queue and dead-letter queue of the moto server.

    The bucket notifies the queue on ``raw/`` (moto delivers real S3 → SQS notifications); short
    visibility and retry times keep redelivery tests quick.
    """
    from wavebench.pipeline.settings import PipelineSettings

    name = f"wb-{uuid.uuid4().hex[:12]}"
    base = PipelineSettings(data_dir=tmp_path / "data", store="s3", bucket=name, s3_endpoint_url=moto_endpoint,
                            queue_url=f"{moto_endpoint}/000000000000/{name}", max_receives=3,
                            visibility_timeout_s=2, retry_delay_s=0, wait_time_s=1, poll_interval_s=0.1)
    return provisioned(base)[0]


@pytest.fixture
def local_settings(tmp_path: Path):
    """Pipeline settings for the embedded default in a fresh data directory."""
    from wavebench.pipeline.settings import PipelineSettings

    return PipelineSettings(data_dir=tmp_path / "data", max_receives=3, visibility_timeout_s=2, retry_delay_s=0,
                            wait_time_s=1, poll_interval_s=0.1)


def ring_trajectory_csv(path: Path, *, n_vehicles: int = 22, duration_s: float = 420.0, dt: float = 0.4,
                        seed: int = 0, n_av: int = 1) -> Path:
    """Write a ring-road run in the emission-CSV form: vehicles circling 230 m with a speed wave.

    Speeds follow a travelling sine (a stop-and-go wave of ~20 s period) so the KPIs have
    something to measure; positions are its integral, so speed, x and distance agree.
    """
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0.0, duration_s + 1e-9, dt), 2)
    i = np.arange(n_vehicles)
    phase = 2 * np.pi * (t[:, None] / 20.0 + i[None, :] / n_vehicles)
    speed = np.clip(6.0 + 2.0 * np.sin(phase) + rng.normal(0, 0.05, phase.shape), 0.0, None)
    distance = np.vstack([np.zeros(n_vehicles), np.cumsum(speed[:-1] * dt, axis=0)])
    x = (distance + i[None, :] * 230.0 / n_vehicles) % 230.0
    accel = np.vstack([np.zeros(n_vehicles), np.diff(speed, axis=0) / dt])
    ids = [f"av_{k}" if k < n_av else f"human_{k}" for k in range(n_vehicles)]
    with open(path, "w") as f:
        f.write("time,id,x,speed,realized_accel,distance,lane_number,edge_id\n")
        for r in range(len(t)):
            for k in range(n_vehicles):
                f.write(f"{t[r]:.2f},{ids[k]},{x[r, k]:.3f},{speed[r, k]:.4f},{accel[r, k]:.4f},"
                        f"{distance[r, k]:.3f},0,ring\n")
    return path


@pytest.fixture
def ring_csv(tmp_path: Path) -> Path:
    """A valid ring-22-v1 run (warm-up included) as an emission CSV."""
    return ring_trajectory_csv(tmp_path / "ring run.csv")


@pytest.fixture
def make_ring_csv(tmp_path: Path) -> Callable[..., Path]:
    """Factory: ``make_ring_csv(name, seed=...)`` writes another ring run."""
    def make(name: str = "ring.csv", **kwargs) -> Path:
        return ring_trajectory_csv(tmp_path / name, **kwargs)
    return make


@pytest.fixture
def malformed_csv(tmp_path: Path) -> Path:
    """A CSV that breaks the contract: a speed that is not a number in data row 3."""
    path = tmp_path / "broken.csv"
    path.write_text("time,id,x,speed\n0.0,human_0,0.0,5.0\n0.0,human_1,10.0,5.0\n0.4,human_0,2.0,fast\n")
    return path


def worker_command(*args: str) -> list[str]:
    """The ``wavebench worker`` command line with this interpreter."""
    import sys

    return [sys.executable, "-m", "wavebench.cli", "worker", *args]


def settings_env(settings) -> dict[str, str]:
    """``os.environ`` plus ``WAVEBENCH_*`` variables carrying these pipeline settings."""
    env = dict(os.environ)
    for name, value in settings.model_dump().items():
        if value is not None:
            env[f"WAVEBENCH_{name.upper()}"] = str(value)
    env.setdefault("LIBSUMO_AS_TRACI", "quiet")
    return env


def start_held_worker(args: list[str], env: dict[str, str], fifo: Path, timeout_s: float = 120.0):
    """Start a worker subprocess that will block mid-run; return once it is blocked there.

    The worker gets ``WAVEBENCH_HOLD_FIFO=fifo``: after claiming a run its handler opens the FIFO
    and reads until the writer closes. Opening the write end returns exactly when the worker has
    opened the read end, so when this returns the run is claimed and the worker is stuck until
    killed: the kill is deterministic, no sleeps.

    Returns:
        ``(process, writer)``: close ``writer`` after killing the process.
    """
    import subprocess
    import threading

    os.mkfifo(fifo)
    proc = subprocess.Popen(args, env=dict(env, WAVEBENCH_HOLD_FIFO=str(fifo)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    opened: list = []
    opener = threading.Thread(target=lambda: opened.append(open(fifo, "w")), daemon=True)  # noqa: SIM115
    opener.start()
    opener.join(timeout_s)
    if not opened:
        # Unblock our own open before failing, so no thread is left behind.
        os.close(os.open(fifo, os.O_RDONLY | os.O_NONBLOCK))
        opener.join(5)
        proc.kill()
        out = proc.communicate(timeout=30)[0].decode(errors="replace")
        raise AssertionError(f"worker never reached the hold within {timeout_s} s; output:\n{out[-3000:]}")
    return proc, opened[0]


@pytest.fixture(scope="session")
def worker_tools():
    """Helpers for tests that run ``wavebench worker`` subprocesses: ``command(*args)``,
    ``env(settings)``, ``start_held(args, env, fifo)`` (see :func:`start_held_worker`) and
    ``provisioned(settings, ...)`` (S3 mode on the moto server, :func:`provisioned`)."""
    from types import SimpleNamespace

    return SimpleNamespace(command=worker_command, env=settings_env, start_held=start_held_worker,
                           provisioned=provisioned)
