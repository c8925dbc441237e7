"""The fast path for cached reads (web/fastpath.py) over real uvicorn: it answers exactly what the
FastAPI routes answer, and stops answering the moment the routes' cache is invalid.

Two servers share one pipeline: the session's (fast reads on, the default) and one with fast
reads off, whose every answer comes from the routes. The fast server's hit counts show which
answers the fast path sent.
"""

from __future__ import annotations

import asyncio
import gzip
import threading
import time

import httpx
import pytest
from conftest import SCENARIO, serving

from wavebench.web.app import create_app
from wavebench.web.cache import RenderCache
from wavebench.web.conditional import wants_current, wire
from wavebench.web.fastpath import CachedRead, FastReads, _only_param
from wavebench.web.paths import API_PREFIX

BOARD = f"{API_PREFIX}/leaderboard/{SCENARIO}"
PAGE = f"/leaderboard/{SCENARIO}"
GZIP = {"Accept-Encoding": "gzip"}
#: Headers uvicorn adds itself, per response.
_SERVER_HEADERS = {"date", "server"}


@pytest.fixture(scope="module")
def plain(settings, pipeline, server):
    """A client of a second server on the same pipeline with the fast path off."""
    app = create_app(settings.model_copy(update={"fast_reads": False, "run_consumer": False}), pipeline=pipeline)
    with serving(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        yield c


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _headers(response: httpx.Response) -> list[tuple[str, str]]:
    return [(k, v) for k, v in response.headers.multi_items() if k not in _SERVER_HEADERS]


def _hits(server) -> int:
    return sum(server.app.state.fast_read_hits.values())


def _fast_get(client, server, url: str, **kwargs) -> httpx.Response:
    """GET answered by the fast path: fails when the route answered instead."""
    before = _hits(server)
    response = client.get(url, **kwargs)
    assert _hits(server) == before + 1, f"{url} was not answered by the fast path"
    return response


def _routed_get(client, server, url: str, **kwargs) -> httpx.Response:
    """GET answered by the routes: fails when the fast path answered instead."""
    before = _hits(server)
    response = client.get(url, **kwargs)
    assert _hits(server) == before, f"{url} was answered by the fast path"
    return response


@pytest.mark.parametrize("url", [BOARD, f"{BOARD}?distribution=all-rav4-2019", PAGE,
                                 f"{PAGE}?distribution=all-rav4-2019"])
@pytest.mark.parametrize(("encoding", "wants_gzip"), [("gzip", True), ("identity", False),
                                                     ("br, gzip;q=0.5", True), ("gzip;q=0", False), ("", False)])
def test_same_status_headers_and_bytes_as_the_routes(client, server, plain, url, encoding, wants_gzip):
    headers = {"Accept-Encoding": encoding}
    client.get(url, headers=headers)  # fills the cache through the route if it is not yet
    fast = _fast_get(client, server, url, headers=headers)
    routed = plain.get(url, headers=headers)
    assert fast.status_code == routed.status_code == 200
    assert _headers(fast) == _headers(routed)
    assert fast.content == routed.content and fast.content
    assert (fast.headers.get("content-encoding") == "gzip") == wants_gzip
    assert fast.headers["vary"] == "Accept-Encoding" and fast.headers["cache-control"] == "no-cache"


def test_gzip_only_when_accepted(client, server):
    client.get(BOARD)
    zipped = _fast_get(client, server, BOARD, headers=GZIP)
    plain_body = _fast_get(client, server, BOARD, headers={"Accept-Encoding": "identity"})
    refused = _fast_get(client, server, BOARD, headers={"Accept-Encoding": "*, gzip;q=0"})
    assert zipped.headers["content-encoding"] == "gzip"
    assert int(zipped.headers["content-length"]) == zipped.num_bytes_downloaded < len(plain_body.content)
    assert "content-encoding" not in plain_body.headers and "content-encoding" not in refused.headers
    assert zipped.content == plain_body.content == refused.content  # httpx decodes the gzip


def test_if_none_match_gets_304_with_the_routes_headers(client, server, plain):
    first = client.get(BOARD, headers=GZIP)
    fast = _fast_get(client, server, BOARD, headers={**GZIP, "If-None-Match": first.headers["etag"]})
    routed = plain.get(BOARD, headers={**GZIP, "If-None-Match": first.headers["etag"]})
    assert fast.status_code == routed.status_code == 304
    assert fast.content == b"" and _headers(fast) == _headers(routed)
    weak = _fast_get(client, server, BOARD, headers={"Accept-Encoding": "identity",
                                                              "If-None-Match": f'"x", W/{first.headers["etag"]}'})
    assert weak.status_code == 304 and weak.headers["etag"] != first.headers["etag"]  # identity's tag
    other = _fast_get(client, server, BOARD, headers={**GZIP, "If-None-Match": '"not-it"'})
    assert other.status_code == 200 and other.headers["etag"] == first.headers["etag"]


def test_errors_and_unusual_requests_are_left_to_the_routes(client, server, plain):
    client.get(BOARD)
    for url in (f"{API_PREFIX}/leaderboard/no-such-scenario", f"{BOARD}?distribution=no-such-mix",
                f"{BOARD}?distribution=", "/leaderboard/no-such-scenario"):
        fast, routed = _routed_get(client, server, url), plain.get(url)
        assert fast.status_code == routed.status_code == 404
        assert fast.json() == routed.json() and set(fast.json()["error"]) == {"code", "message", "problems"}
    # anything but exactly ?distribution=ID is the route's to validate (here: extra parameters)
    extra = _routed_get(client, server, f"{BOARD}?distribution=all-rav4-2019&x=1")
    assert extra.status_code == 400 and "x" in extra.json()["error"]["message"]  # unknown parameters refused
    slash = _routed_get(client, server, f"{BOARD}/", follow_redirects=False)
    assert slash.status_code == plain.get(f"{BOARD}/", follow_redirects=False).status_code
    head, routed_head = client.head(BOARD, headers=GZIP), plain.head(BOARD, headers=GZIP)
    # HEAD is the GET without its body, whoever answers it
    assert head.status_code == routed_head.status_code == 200 and head.content == b"" == routed_head.content
    assert head.headers["etag"] == routed_head.headers["etag"]


def _wait_for_reproduction(pipeline, run_id: str, timeout_s: float = 120.0) -> None:
    """Block until the server's re-simulation check of a done run is recorded (no longer pending)."""
    deadline = time.monotonic() + timeout_s
    while (pipeline.get_run(run_id).reproduction or {}).get("state") in (None, "pending"):
        assert time.monotonic() < deadline, f"run {run_id}: reproduction still pending"
        time.sleep(0.05)


def test_a_processed_run_and_a_delete_invalidate_the_fast_path(client, server, pipeline):
    client.get(BOARD)
    before = _fast_get(client, server, BOARD)
    with (server.seeded.files / "upload.csv").open("rb") as fh:
        response = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token),
                               files={"file": ("upload.csv", fh, "text/csv")},
                               data={"scenario_id": SCENARIO, "controller": "idm", "penetration": "0.03"})
    assert response.status_code == 202, response.text
    run_id = response.json()["run_id"]
    try:
        assert pipeline.wait_until_processed(run_id, timeout_s=120).status == "done"
        _wait_for_reproduction(pipeline, run_id)  # the check after processing moves the revision too
        after = _routed_get(client, server, BOARD, headers={"If-None-Match": before.headers["etag"]})
        assert after.status_code == 200 and run_id in {rid for e in after.json()["entries"] for rid in e["run_ids"]}
        assert _fast_get(client, server, BOARD).content == after.content
    finally:
        assert client.delete(f"{API_PREFIX}/runs/{run_id}", headers=_auth(server.admin_token)).status_code == 204
    gone = _routed_get(client, server, BOARD)
    assert gone.content == before.content and run_id not in gone.text


def test_a_baseline_change_invalidates_the_fast_path(client, server, pipeline):
    seeded = server.seeded
    client.get(BOARD)
    assert _fast_get(client, server, BOARD).json()["baseline"]["run_id"] == seeded.baseline
    try:
        # through the API (the route also clears its cache) ...
        marked = client.post(f"{API_PREFIX}/runs/{seeded.rough}/baseline", headers=_auth(server.admin_token))
        assert marked.status_code == 200, marked.text
        rebased = _routed_get(client, server, BOARD).json()
        assert rebased["baseline"]["run_id"] == seeded.rough
        assert seeded.rough in next(e for e in rebased["entries"] if e["entry_id"] == rebased["baseline_entry_id"])["run_ids"]
        assert _fast_get(client, server, BOARD).json()["baseline"]["run_id"] == seeded.rough
        # ... and behind the app's back, as the CLI would: only the catalog's revision moves
        pipeline.set_baseline(seeded.smooth)
        assert _routed_get(client, server, BOARD).json()["baseline"]["run_id"] == seeded.smooth
    finally:
        pipeline.set_baseline(seeded.baseline)
    assert _routed_get(client, server, BOARD).json()["baseline"]["run_id"] == seeded.baseline
    assert _fast_get(client, server, BOARD).json()["baseline"]["run_id"] == seeded.baseline


def test_cross_origin_reads_get_their_cors_headers(settings, pipeline, server):
    origin = "https://example.org"
    app = create_app(settings.model_copy(update={"cors_origins": [origin], "run_consumer": False}),
                     pipeline=pipeline)
    with serving(app) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        c.get(BOARD)
        same_site = c.get(BOARD)
        assert sum(app.state.fast_read_hits.values()) == 1  # answered by the fast path
        cross = c.get(BOARD, headers={"Origin": origin})  # left to the app's CORS middleware
        assert cross.status_code == 200 and cross.headers["access-control-allow-origin"] == origin
        assert cross.content == same_site.content and sum(app.state.fast_read_hits.values()) == 1
        assert "access-control-allow-origin" not in same_site.headers


def test_the_openapi_schema_still_documents_the_leaderboard(client):
    paths = client.get("/openapi.json").json()["paths"]
    board = paths[API_PREFIX + "/leaderboard/{scenario_id}"]["get"]
    assert {"200", "304", "404"} <= set(board["responses"])
    assert [p["name"] for p in board["parameters"]] == ["scenario_id", "distribution"]


def test_old_entries_are_not_answered_and_wires_are_built_once():
    cache = RenderCache(max_age_s=0)
    rendered = cache.get("k", 1, lambda: b'{"rows": []}')
    assert cache.fresh("k", 1) is None  # past its age: the route refreshes it
    cache = RenderCache(max_age_s=60)
    rendered = cache.get("k", 1, lambda: b'{"rows": []}')
    assert cache.fresh("k", 1) is rendered and cache.fresh("k", 2) is None and cache.fresh("x", 1) is None
    zipped = wire(rendered, True, False, "application/json")
    assert wire(rendered, True, False, "application/json") is zipped
    assert gzip.decompress(zipped.body) == rendered.body and zipped.status == 200
    assert (b"content-encoding", b"gzip") in zipped.headers
    assert wire(rendered, False, True, "application/json").body == b""


def test_query_parsing_matches_what_the_route_reads():
    assert _only_param(b"", "distribution", "d") == "d"
    assert _only_param(b"distribution=a%2Db+c", "distribution", "d") == "a-b c"
    assert _only_param(b"distribution=", "distribution", "d") == ""
    assert _only_param(b"distribution=a&distribution=b", "distribution", "d") is None
    assert _only_param(b"other=a", "distribution", "d") is None


def test_a_failing_fingerprint_leaves_the_request_to_the_route():
    def broken(_scenario: str) -> object:
        raise RuntimeError("catalog unreadable")

    cache = RenderCache()
    cache.get(("s", "d"), 1, lambda: b"{}")
    reads = FastReads([CachedRead(name="x", prefix="/x/", cache=cache, key=lambda s, d: (s, d), fingerprint=broken,
                                  param="distribution", default="d", media_type="application/json")])
    sent = []

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": "GET", "path": "/x/s", "query_string": b"", "headers": []}
    assert asyncio.run(reads.answer(scope, send)) is False and sent == [] and not reads.hits


def test_during_a_re_render_the_fast_path_sends_the_body_it_replaces_unless_told_no_cache():
    cache = RenderCache(max_age_s=60)
    cache.get(("s", "d"), 1, lambda: b'{"old": 1}')
    reads = FastReads([CachedRead(name="x", prefix="/x/", cache=cache, key=lambda s, d: (s, d),
                                  fingerprint=lambda _s: 2, param="distribution", default="d",
                                  media_type="application/json")])
    started, release = threading.Event(), threading.Event()

    def slow() -> bytes:
        started.set()
        assert release.wait(timeout=10)
        return b'{"new": 1}'

    renderer = threading.Thread(target=lambda: cache.get(("s", "d"), 2, slow))
    renderer.start()
    try:
        assert started.wait(timeout=10)

        def ask(headers):
            sent = []

            async def send(message):
                sent.append(message)

            scope = {"type": "http", "method": "GET", "path": "/x/s", "query_string": b"", "headers": headers}
            return asyncio.run(reads.answer(scope, send)), sent

        answered, sent = ask([])
        assert answered and sent[-1]["body"] == b'{"old": 1}'
        for value in (b"no-cache", b"max-age=0, No-Cache"):  # the route waits for revision 2 instead
            assert ask([(b"cache-control", value)]) == (False, [])
        assert ask([(b"cache-control", b"max-age=0")])[0]
    finally:
        release.set()
        renderer.join(timeout=10)
    assert ask([(b"cache-control", b"no-cache")])[1][-1]["body"] == b'{"new": 1}'
    assert not wants_current(None) and not wants_current("no-store") and wants_current(b"no-cache=\"x\"")
