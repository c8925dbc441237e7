"""Fixtures: a data directory with a few processed runs, tokens, and the app on uvicorn over loopback.

The runs are processed by the real pipeline once per session; the server is real uvicorn on a
socket bound to 127.0.0.1 before the server thread starts, so clients may connect at once (the
kernel queues them until uvicorn accepts) and no readiness polling is needed.
"""

from __future__ import annotations

import socket
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import uvicorn

sys.path.insert(0, str(Path(__file__).parent))

from recorded import AgreementCase, record_agreement_case  # noqa: E402
from trajectories import road_wave, write  # noqa: E402

from wavebench.pipeline.records import RunMetadata  # noqa: E402
from wavebench.pipeline.service import create_pipeline  # noqa: E402
from wavebench.web.app import create_app  # noqa: E402
from wavebench.web.auth import TokenStore  # noqa: E402
from wavebench.web.settings import WebSettings  # noqa: E402

SCENARIO = "highway-1lane-v1"

#: Upload limit of the test server [bytes]: small, so the 413 test needs only a small body.
MAX_UPLOAD = 16 * 1024 * 1024

#: Debian's Chromium, headless, without the background services this machine's closed network refuses.
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
#: [ms] Playwright's default wait in the browser tests.
TIMEOUT_MS = 30_000


@dataclass
class Seeded:
    """The processed runs of the session: the baseline and two controllers."""

    baseline: str
    smooth: str
    rough: str
    files: Path


@dataclass
class Server:
    url: str
    admin_token: str
    submit_token: str
    seeded: Seeded
    data_dir: Path
    app: object  # the FastAPI app it serves (its state: caches, fast-read hit counts)


def _submit(pipeline, path: Path, **meta) -> str:
    with path.open("rb") as fh:
        record = pipeline.submit(fh, RunMetadata(scenario_id=SCENARIO, filename=path.name, **meta))
    return record.run_id


@pytest.fixture(scope="session")
def settings(tmp_path_factory) -> WebSettings:
    data = tmp_path_factory.mktemp("wavebench-data")
    return WebSettings(data_dir=data, max_upload_bytes=MAX_UPLOAD, poll_interval_s=0.05)


@pytest.fixture(scope="session")
def trajectory_files(tmp_path_factory) -> Path:
    files = tmp_path_factory.mktemp("trajectories")
    write(road_wave(SCENARIO, amplitude=5.0, spacing=60.0), files / "baseline.parquet")
    write(road_wave(SCENARIO, amplitude=1.0, spacing=60.0), files / "smooth.parquet")
    write(road_wave(SCENARIO, amplitude=3.0, mean_speed=9.0, spacing=60.0), files / "rough.parquet")
    write(road_wave(SCENARIO, amplitude=2.0, spacing=60.0), files / "upload.csv")
    return files


@pytest.fixture(scope="session")
def pipeline(settings, trajectory_files):
    pipe = create_pipeline(settings)
    yield pipe
    pipe.close()


@pytest.fixture(scope="session")
def seeded(pipeline, trajectory_files) -> Seeded:
    f = trajectory_files
    baseline = _submit(pipeline, f / "baseline.parquet", controller="idm", is_baseline=True,
                       submitter="lab-a", engine="numpy")
    smooth = _submit(pipeline, f / "smooth.parquet", controller="follower-stopper",
                     params={"v_des": 5.0}, penetration=0.05, submitter="lab-b", engine="numpy")
    rough = _submit(pipeline, f / "rough.parquet", controller="idm_relaxation",
                    params={"v_des": 3.0, "gamma": 0.5}, penetration=0.1, submitter="lab-c", engine="numpy")
    pipeline.process_pending(timeout_s=120)
    for run_id in (baseline, smooth, rough):
        assert pipeline.get_run(run_id).status == "done", pipeline.get_run(run_id).reasons
    return Seeded(baseline=baseline, smooth=smooth, rough=rough, files=f)


@pytest.fixture(scope="session")
def agreement_case(pipeline) -> AgreementCase:
    """The entries whose rankings across energy models are known (:data:`recorded.AGREEMENT`), recorded
    once for the API and the browser tests."""
    return record_agreement_case(pipeline)


@contextmanager
def serving(app) -> Iterator[str]:
    """Run ``app`` on uvicorn on a loopback socket in a thread; yields its base URL."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    port = sock.getsockname()[1]
    uv = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=uv.run, kwargs={"sockets": [sock]}, daemon=True, name="uvicorn")
    thread.start()
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        uv.should_exit = True
        thread.join(timeout=30)
        sock.close()
    assert not thread.is_alive(), "uvicorn did not stop"


@pytest.fixture(scope="session")
def server(settings, pipeline, seeded) -> Server:
    tokens = TokenStore.in_data_dir(settings.data_dir)
    admin, submitter = tokens.create("admin", admin=True), tokens.create("lab-d")
    app = create_app(settings, pipeline=pipeline)
    with serving(app) as url:
        yield Server(url=url, admin_token=admin, submit_token=submitter, seeded=seeded, data_dir=settings.data_dir,
                     app=app)


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium driven by Playwright, one per test module."""
    from playwright.sync_api import sync_playwright  # only the browser tests load Playwright

    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture()
def client(server) -> httpx.Client:
    with httpx.Client(base_url=server.url, timeout=60.0) as c:
        yield c
