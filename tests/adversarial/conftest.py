"""The service under attack: real uvicorn on 127.0.0.1, a pipeline with small input limits, a token.

The limits are set low (:data:`LIMITS`) so that a file breaking one is a few kilobytes; the
defaults are exercised by the timing measurements in the report, not here. The queue is drained
in the test's own thread (``pipeline.process_pending``), as the web tests do, so a test knows when
its run has been processed without polling.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

_WEB_TESTS = Path(__file__).parents[1] / "web"
sys.path.insert(0, str(_WEB_TESTS))
sys.path.insert(0, str(Path(__file__).parent))

from adversary import Service  # noqa: E402
from corpus import LIMITS, SCENARIO  # noqa: E402
from trajectories import road_wave  # noqa: E402

from wavebench.pipeline.service import create_pipeline  # noqa: E402
from wavebench.web.app import create_app  # noqa: E402
from wavebench.web.auth import TokenStore  # noqa: E402
from wavebench.web.settings import WebSettings  # noqa: E402


def _web_conftest():
    """tests/web/conftest.py under a name of its own, for its ``serving`` helper."""
    spec = importlib.util.spec_from_file_location("adversarial_web_conftest", _WEB_TESTS / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


serving = _web_conftest().serving

@pytest.fixture(scope="session")
def service(tmp_path_factory) -> Iterator[Service]:
    data = tmp_path_factory.mktemp("adversarial-data")
    settings = WebSettings(data_dir=data, run_consumer=False, reproduce=False, poll_interval_s=0.05, wait_time_s=0,
                           write_limit_per_minute_token=0, write_limit_per_minute_address=0, **LIMITS)
    pipeline = create_pipeline(settings)
    tokens = TokenStore.in_data_dir(data)
    submitter, admin = tokens.create("lab-adversary"), tokens.create("admin", admin=True)
    app = create_app(settings, pipeline=pipeline)
    try:
        with serving(app) as url:
            yield Service(url=url, token=submitter, admin_token=admin, pipeline=pipeline, data_dir=data)
    finally:
        pipeline.close()


@pytest.fixture()
def client(service) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=service.url, timeout=30.0,
                      headers={"Authorization": f"Bearer {service.token}"}) as c:
        yield c


@pytest.fixture(scope="session")
def valid_table():
    """A sparse run over the scenario's whole duration (warm-up and horizon), so that it measures
    something: ~26 000 rows."""
    return road_wave(SCENARIO, amplitude=2.0, spacing=400.0)
