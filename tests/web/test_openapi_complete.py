"""The OpenAPI document tells the truth: the upload's body, the 400 of request validation, the runs
list's filters and paging, unknown query parameters refused, and HEAD on every GET route."""

from __future__ import annotations

import re

import httpx
import pytest
from conftest import SCENARIO
from starlette.routing import Route

from wavebench.web.paths import API_PREFIX
from wavebench.web.submission import FIELDS

ERROR_REF = "#/components/schemas/ErrorResponse"


@pytest.fixture(scope="module")
def schema(server) -> dict:
    return httpx.get(f"{server.url}/openapi.json", timeout=30).json()


def _operations(schema: dict):
    for path, item in schema["paths"].items():
        for method, operation in item.items():
            yield method, path, operation


def _error(response: httpx.Response, status: int) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "problems"}
    return body["error"]


def test_no_operation_declares_422_and_validation_answers_the_declared_400(client, server, schema):
    operations = list(_operations(schema))
    assert len(operations) >= 15
    for method, path, operation in operations:
        assert "422" not in operation["responses"], (method, path)
        if method == "get" or operation.get("parameters") or operation.get("requestBody"):
            declared = operation["responses"].get("400")
            assert declared, (method, path)
            assert declared["content"]["application/json"]["schema"]["$ref"] == ERROR_REF, (method, path)
    assert not {"HTTPValidationError", "ValidationError"} & set(schema["components"]["schemas"])
    err = _error(client.get(f"{API_PREFIX}/runs", params={"limit": 0}), 400)
    assert err["code"] == "invalid_input" and err["problems"][0]["column"] == "limit"
    err = _error(client.post(f"{API_PREFIX}/reprocess", json={"all": "many"},
                             headers={"Authorization": f"Bearer {server.admin_token}"}), 400)  # a body too
    assert err["code"] == "invalid_input"


def test_the_upload_declares_its_multipart_and_raw_bodies(schema):
    upload = schema["paths"][f"{API_PREFIX}/runs"]["post"]
    content = upload["requestBody"]["content"]
    form = content["multipart/form-data"]["schema"]
    assert form["required"] == ["file"]
    assert form["properties"]["file"] == {"type": "string", "format": "binary", "description": "the trajectory file"}
    assert set(form["properties"]) == {"file", *FIELDS}  # every field submission accepts, and no other
    assert form["properties"]["param"]["type"] == "array"
    assert content["application/octet-stream"]["schema"]["format"] == "binary"
    query = {p["name"]: p for p in upload["parameters"]}
    assert set(query) == set(FIELDS) and all(p["in"] == "query" and not p["required"] for p in query.values())
    assert upload["responses"]["400"]["content"]["application/json"]["schema"]["$ref"] == ERROR_REF
    assert {"202", "401", "403", "413", "429", "503"} <= set(upload["responses"])


def test_runs_are_filtered_paged_and_counted(client, server, schema):
    s = server.seeded
    url = f"{API_PREFIX}/runs"
    mine = client.get(url, params={"submitter": "lab-b"})
    assert mine.status_code == 200 and [r["run_id"] for r in mine.json()] == [s.smooth]
    assert mine.headers["x-total-count"] == "1"
    everything = client.get(url, params={"scenario": SCENARIO, "status": "done", "limit": 5000})
    ids = [r["run_id"] for r in everything.json()]
    assert {s.baseline, s.smooth, s.rough} <= set(ids)
    assert all(r["scenario_id"] == SCENARIO and r["status"] == "done" for r in everything.json())
    total = int(everything.headers["x-total-count"])
    assert total == len(ids)
    pages = [client.get(url, params={"scenario": SCENARIO, "status": "done", "limit": 2, "offset": o})
             for o in range(0, total, 2)]
    assert all(p.headers["x-total-count"] == str(total) and len(p.json()) <= 2 for p in pages)
    assert [r["run_id"] for p in pages for r in p.json()] == ids  # newest first, page after page
    assert client.get(url, params={"offset": total + 10, "scenario": SCENARIO, "status": "done"}).json() == []
    assert client.get(url, params={"submitter": "nobody"}).headers["x-total-count"] == "0"
    err = _error(client.get(url, params={"status": "bogus"}), 400)
    assert err["problems"][0]["column"] == "status"
    err = _error(client.get(url, params={"scenaro": SCENARIO, "colour": "red"}), 400)
    assert [p["column"] for p in err["problems"]] == ["colour", "scenaro"] and "scenaro" in err["message"]
    ok = schema["paths"][url]["get"]["responses"]["200"]
    assert "X-Total-Count" in ok["headers"]
    params = {p["name"]: p for p in schema["paths"][url]["get"]["parameters"]}
    assert {"scenario", "status", "submitter", "limit", "offset"} == set(params)


def _get_routes(router):
    for route in router.routes:
        if isinstance(route, Route) and "GET" in (route.methods or ()):
            yield route
        if getattr(route, "original_router", None) is not None:  # FastAPI's included router
            yield from _get_routes(route.original_router)


def _get_urls(server, client) -> list[str]:
    """A concrete URL of every GET route of the app (API, pages, vendor, docs), and a static file."""
    s = server.seeded
    run = client.get(f"{API_PREFIX}/runs/{s.smooth}").json()
    values = {"scenario_id": SCENARIO, "run_id": s.smooth, "entry_id": run["entry_id"], "job_id": "j-none",
              "name": next(iter(run["tables"]))}
    query = {f"{API_PREFIX}/compare": f"?runs={s.smooth},{s.rough}", "/compare": f"?runs={s.smooth},{s.rough}"}
    urls = []
    for route in _get_routes(server.app.router):
        path = "/vendor/plotly.min.js" if route.path == "/vendor/{name}" else route.path
        urls.append(re.sub(r"{(\w+)}", lambda m: values[m.group(1)], path) + query.get(route.path, ""))
    return [*urls, "/static/app.css"]


def test_head_answers_every_get_route_with_its_headers_and_no_body(client, server):
    urls = _get_urls(server, client)
    assert len(urls) >= 25 and "/docs" in urls and f"{API_PREFIX}/runs" in urls
    for url in urls:
        got, head = client.get(url), client.head(url)
        assert got.status_code != 405 and head.status_code == got.status_code, (url, got.status_code, head.text)
        assert head.content == b"", url
        assert _end_to_end(head.headers) == _end_to_end(got.headers), url


def _end_to_end(headers: httpx.Headers) -> dict[str, str]:
    # Date moves; Transfer-Encoding is the connection's framing of a streamed body, which uvicorn
    # leaves out when there is no body to frame.
    return {k: v for k, v in headers.items() if k not in ("date", "transfer-encoding")}


def test_every_api_get_route_refuses_unknown_query_parameters(client, server):
    api = [u for u in _get_urls(server, client) if u.startswith(f"{API_PREFIX}/") or u == "/healthz"]
    assert len(api) >= 15
    for url in api:
        err = _error(client.get(url + ("&" if "?" in url else "?") + "bogus_param=1"), 400)
        assert [p["column"] for p in err["problems"]] == ["bogus_param"], url
    # The fast path sends a leaderboard read with any other parameter on to the route.
    leaderboard = f"{API_PREFIX}/leaderboard/{SCENARIO}"
    for _ in range(2):
        assert client.get(leaderboard).status_code == 200
    _error(client.get(leaderboard, params={"distributon": "fleet-mix-v1"}), 400)
