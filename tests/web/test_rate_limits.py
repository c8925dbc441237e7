"""Writes are rate-limited per token and per address; reads never are (web/ratelimit.py)."""

from __future__ import annotations

import httpx
import pytest
from conftest import serving

from wavebench.core.errors import TooManyRequests
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX
from wavebench.web.ratelimit import RateLimiter
from wavebench.web.settings import WebSettings


def test_a_bucket_holds_a_minute_of_writes_and_refills() -> None:
    now = [0.0]
    limiter = RateLimiter(3, "token", clock=lambda: now[0])
    for _ in range(3):
        limiter.take("alice")
    with pytest.raises(TooManyRequests, match="at most 3 per minute per token") as err:
        limiter.take("alice")
    assert err.value.retry_after_s == pytest.approx(20.0)  # one write every 20 s
    limiter.take("bob")  # another key has its own bucket
    now[0] = 20.0
    limiter.take("alice")  # refilled by one
    with pytest.raises(TooManyRequests):
        limiter.take("alice")
    RateLimiter(0, "token").take("anyone")  # 0: no limit


def test_writes_beyond_the_limit_answer_429_and_reads_go_on(tmp_path) -> None:
    settings = WebSettings(data_dir=tmp_path, run_consumer=False, write_limit_per_minute_token=2,
                           write_limit_per_minute_address=5)
    tokens = TokenStore.in_data_dir(tmp_path)
    alice, bob, carol = (tokens.create(n) for n in ("alice", "bob", "carol"))
    with serving(create_app(settings)) as url, httpx.Client(base_url=url, timeout=30) as client:
        def upload(token: str) -> httpx.Response:
            return client.post(f"{API_PREFIX}/runs", headers={"Authorization": f"Bearer {token}"},
                               files={"file": ("run.csv", b"time_step,id\n")}, data={"scenario_id": "ring-22-v1"})

        # The first two are counted whatever their outcome (this body is refused as a trajectory).
        assert [upload(alice).status_code for _ in range(2)] != [429, 429]
        refused = upload(alice)
        assert refused.status_code == 429
        assert refused.json()["error"]["code"] == "too_many_requests"
        assert "at most 2 per minute per token" in refused.json()["error"]["message"]
        assert 1 <= int(refused.headers["Retry-After"]) <= 30
        assert upload(bob).status_code != 429  # bob's own bucket
        assert upload(bob).status_code != 429
        # Five writes from this address so far (the refused one included): carol is over the address's.
        by_address = upload(carol)
        assert by_address.status_code == 429 and "per address" in by_address.json()["error"]["message"]
        for _ in range(20):
            assert client.get(f"{API_PREFIX}/scenarios").status_code == 200
