"""The JSON API through the real app on uvicorn: reads, uploads, errors and plot data."""

from __future__ import annotations

import gzip
import inspect
import io
import tempfile
from pathlib import Path

import pyarrow.csv as pacsv
import starlette.formparsers
from conftest import MAX_UPLOAD, SCENARIO
from fastapi.routing import APIRoute

from wavebench.core.trajectory import REQUIRED
from wavebench.pipeline.spool import Spool
from wavebench.sim.trajectory import read_table
from wavebench.web.paths import API_PREFIX


def _error(response, status: int, code: str) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"}
    assert set(body["error"]) == {"code", "message", "problems"}
    assert body["error"]["code"] == code
    assert isinstance(body["error"]["message"], str) and body["error"]["message"]
    return body["error"]


def _auth(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def test_healthz_and_openapi_document_every_endpoint(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    for path in ("/runs", "/runs/{run_id}", "/leaderboard/{scenario_id}", "/scenarios",
                 "/runs/{run_id}/plots/timespace", "/runs/{run_id}/plots/histograms",
                 "/runs/{run_id}/plots/telemetry", "/runs/{run_id}/plots/flow",
                 "/runs/{run_id}/plots/regions", "/runs/{run_id}/baseline", "/compare"):
        assert API_PREFIX + path in paths, path
    ok = paths[API_PREFIX + "/leaderboard/{scenario_id}"]["get"]["responses"]["200"]["content"]["application/json"]
    assert ok["schema"]["$ref"].endswith("/Leaderboard")
    assert "ErrorResponse" in schema["components"]["schemas"]
    assert "HTTPBearer" in schema["components"]["securitySchemes"]


def test_error_shape_is_pinned_for_unknown_run_route_and_validation(client):
    err = _error(client.get(f"{API_PREFIX}/runs/r-does-not-exist"), 404, "not_found")
    assert err["problems"] == [] and "r-does-not-exist" in err["message"]
    _error(client.get(f"{API_PREFIX}/nothing-here"), 404, "not_found")
    err = _error(client.get(f"{API_PREFIX}/runs/x/plots/timespace", params={"lane": "abc"}), 400, "invalid_input")
    assert err["problems"][0]["column"] == "lane"
    assert set(err["problems"][0]) == {"message", "file", "row", "column"}
    _error(client.delete("/healthz"), 405, "method_not_allowed")


def test_every_json_route_is_under_the_versioned_prefix_and_old_paths_are_gone(client, server):
    assert API_PREFIX == "/api/v1"
    paths = client.get("/openapi.json").json()["paths"]
    assert len(paths) > 10
    assert [p for p in paths if p != "/healthz" and not p.startswith(f"{API_PREFIX}/")] == []
    _error(client.get("/api/scenarios"), 404, "not_found")
    assert client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").status_code == 200  # now a cache hit
    _error(client.get(f"/api/leaderboard/{SCENARIO}"), 404, "not_found")  # not answered by the fast path
    _error(client.get(f"/api/runs/{server.seeded.smooth}"), 404, "not_found")
    _error(client.post("/api/runs", headers=_auth(server.submit_token), content=b"x"), 404, "not_found")
    _error(client.get("/api/scenarios", headers={"Accept": "text/html"}), 404, "not_found")  # JSON, even so


def _routes(router):
    for route in router.routes:
        if isinstance(route, APIRoute):
            yield route
        if getattr(route, "original_router", None) is not None:  # FastAPI's included router
            yield from _routes(route.original_router)


def _thread_pool_dependencies(dependant) -> list[str]:
    found = []
    for sub in dependant.dependencies:
        call = sub.call
        if call is not None and not (inspect.iscoroutinefunction(call)  # a function, or an instance
                                     or inspect.iscoroutinefunction(type(call).__call__)):  # (HTTPBearer)
            found.append(call.__name__)
        found += _thread_pool_dependencies(sub)
    return found


def test_the_hot_reads_stay_on_the_event_loop(server):
    routes = {(r.endpoint.__module__.rsplit(".", 1)[-1], r.endpoint.__name__): r for r in _routes(server.app.router)}
    on_loop = {key for key, r in routes.items() if inspect.iscoroutinefunction(r.endpoint)}
    assert on_loop == {("api", "healthz"), ("api", "leaderboard"), ("api", "submit"), ("pages", "leaderboard")}
    for key in on_loop - {("api", "submit")}:  # nothing of theirs runs in the thread pool
        assert _thread_pool_dependencies(routes[key].dependant) == [], key
    assert _thread_pool_dependencies(routes[("api", "submit")].dependant) == ["require_submitter"]  # SQLite


def test_scenarios_list_baseline_and_counts(client, server):
    scenarios = {s["id"]: s for s in client.get(f"{API_PREFIX}/scenarios").json()}
    assert {"ring-22-v1", "highway-1lane-v1", "i210-5lane-v1"} <= set(scenarios)
    highway = scenarios[SCENARIO]
    assert highway["n_runs"] >= 3
    assert highway["baseline"]["run_id"] == server.seeded.baseline
    assert highway["lanes"] == 1 and highway["domain"] == [500.0, 2300.0]


def test_leaderboard_ranks_by_fleet_mpg_against_the_baseline(client, server):
    response = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": "fleet-mix-v1"})
    assert response.headers["content-encoding"] == "gzip"  # httpx asks for it; the body is cached compressed
    board = response.json()
    rows = {r["run_id"]: r for r in board["rows"]}
    s = server.seeded
    assert {s.baseline, s.smooth, s.rough} <= set(rows)
    mpgs = [r["fuel_economy_mpg"] for r in board["rows"]]
    assert mpgs == sorted(mpgs, reverse=True)
    assert [r["rank"] for r in board["rows"]][:3] == [1, 2, 3]
    assert board["baseline"]["run_id"] == s.baseline
    base = rows[s.baseline]
    assert base["fuel_saved_pct"] == 0.0 and base["is_baseline"]
    smooth = rows[s.smooth]
    assert smooth["params"] == {"v_des": 5.0} and smooth["submitter"] == "lab-b"
    assert abs(smooth["fuel_saved_pct"] - 100 * (1 - base["fuel_economy_mpg"] / smooth["fuel_economy_mpg"])) < 1e-6
    rough = rows[s.rough]  # 9 m/s against the baseline's 12 m/s: a 25 % speed drop, flagged black
    assert rough["speed_change_pct"] < -10 and rough["speed_drop"]
    assert not smooth["speed_drop"]


def test_leaderboard_distribution_selector_and_unknowns(client):
    other = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": "all-rav4-2019"}).json()
    fleet = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()
    assert other["distribution_id"] == "all-rav4-2019" and fleet["distribution_id"] == "fleet-mix-v1"
    assert {d["id"] for d in fleet["distributions"]} >= {"fleet-mix-v1", "all-rav4-2019"}
    assert other["rows"][0]["fuel_economy_mpg"] != fleet["rows"][0]["fuel_economy_mpg"]
    _error(client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": "nope"}), 404, "not_found")
    _error(client.get(f"{API_PREFIX}/leaderboard/no-such-scenario"), 404, "not_found")


def test_run_shows_status_metadata_and_kpis(client, server):
    run = client.get(f"{API_PREFIX}/runs/{server.seeded.smooth}").json()
    assert run["status"] == "done" and run["metadata"]["controller"] == "follower-stopper"
    assert run["baseline_run_id"] == server.seeded.baseline
    names = {k["name"]: k for k in run["kpis"]}
    assert names["fuel_economy_mpg.fleet-mix-v1"]["unit"] == "mpg"
    assert names["fuel_economy_mpg.fleet-mix-v1"]["value"] == run["summary"]["fuel_economy_mpg"]["fleet-mix-v1"]
    assert names["throughput_veh_per_hour"]["unit"] == "veh/h"
    assert "time_space" in run["tables"] and run["lanes"] == [0]


def test_plot_data_endpoints(client, server):
    rid = server.seeded.rough
    ts = client.get(f"{API_PREFIX}/runs/{rid}/plots/timespace", params={"lane": 0}).json()
    assert len(ts["speed"]) == len(ts["position"]) and all(len(r) == len(ts["time"]) for r in ts["speed"])
    filled = [v for row in ts["speed"] for v in row if v is not None]
    assert filled and 0 < max(filled) <= ts["speed_max"] <= 9.0 + 3.0 + 0.01
    _error(client.get(f"{API_PREFIX}/runs/{rid}/plots/timespace", params={"lane": 3}), 404, "not_found")
    hist = client.get(f"{API_PREFIX}/runs/{rid}/plots/histograms").json()
    mpg = next(h for h in hist["histograms"] if h["name"] == "hist_mpg")
    assert mpg["width"] == 2.0 and abs(sum(mpg["share_pct"]) - 100) < 0.1
    tele = client.get(f"{API_PREFIX}/runs/{rid}/plots/telemetry").json()
    for profile in (tele["by_time"], tele["by_distance"]):
        assert {s["name"] for s in profile["series"]} == {"speed", "accel", "cumulative_energy"}
        assert all(len(s["mean"]) == len(profile["x"]) == len(s["std"]) for s in profile["series"])
    flow = client.get(f"{API_PREFIX}/runs/{rid}/plots/flow").json()
    assert len(flow["time"]) == len(flow["inflow"]) == len(flow["outflow"]) > 0
    regions = client.get(f"{API_PREFIX}/runs/{rid}/plots/regions").json()
    assert len(regions["labels"]) == 4


def test_compare_two_runs(client, server):
    s = server.seeded
    data = client.get(f"{API_PREFIX}/compare", params={"runs": f"{s.smooth},{s.rough}"}).json()
    assert [r["run_id"] for r in data["runs"]] == [s.smooth, s.rough]
    assert any(k["name"] == "avg_speed_m_per_s" for k in data["kpis"])
    _error(client.get(f"{API_PREFIX}/compare", params={"runs": f"{s.smooth},nope"}), 404, "not_found")


def test_multipart_upload_is_processed_and_ranked(client, server, pipeline):
    path = server.seeded.files / "upload.csv"
    with path.open("rb") as fh:
        response = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token),
                               files={"file": ("upload.csv", fh, "text/csv")},
                               data={"scenario_id": SCENARIO, "controller": "pi_saturation",
                                     "params": '{"v_des": 4.5}', "penetration": "0.07"})
    assert response.status_code == 202, response.text
    accepted = response.json()
    assert accepted["status"] == "queued" and response.headers["location"] == accepted["status_url"]
    record = pipeline.wait_until_processed(accepted["run_id"], timeout_s=120)
    assert record.status == "done", record.reasons
    run = client.get(accepted["status_url"]).json()
    assert run["metadata"]["submitter"] == "lab-d" and run["metadata"]["params"] == {"v_des": 4.5}
    board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()
    assert accepted["run_id"] in {r["run_id"] for r in board["rows"]}


def test_raw_body_upload_with_metadata_in_query(client, server, pipeline):
    body = gzip.compress((server.seeded.files / "upload.csv").read_bytes())
    response = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token), content=body,
                           params={"scenario_id": SCENARIO, "controller": "idm", "filename": "run.csv.gz",
                                   "param": ["gamma=0.5", "mode=fast"]})
    assert response.status_code == 202, response.text
    run_id = response.json()["run_id"]
    record = pipeline.wait_until_processed(run_id, timeout_s=120)
    assert record.status == "done", record.reasons
    assert record.metadata.params == {"gamma": 0.5, "mode": "fast"} and record.metadata.filename == "run.csv.gz"
    assert client.delete(f"{API_PREFIX}/runs/{run_id}", headers=_auth(server.admin_token)).status_code == 204


def test_too_large_upload_is_413_and_stores_nothing(client, server, pipeline):
    before = len(pipeline.list_runs())
    big = b"x" * (MAX_UPLOAD + 1)
    err = _error(client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token), content=big,
                             params={"scenario_id": SCENARIO, "controller": "idm"}), 413, "payload_too_large")
    assert str(MAX_UPLOAD) in err["message"]

    def chunks():  # no Content-Length: the limit must hold while streaming
        for _ in range(MAX_UPLOAD // 65536 + 2):
            yield b"y" * 65536

    _error(client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token), content=chunks(),
                       params={"scenario_id": SCENARIO, "controller": "idm"}), 413, "payload_too_large")
    _error(client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token),
                       files={"file": ("big.csv", io.BytesIO(big), "text/csv")},
                       data={"scenario_id": SCENARIO, "controller": "idm"}), 413, "payload_too_large")
    assert len(pipeline.list_runs()) == before


def test_an_upload_is_spooled_once_and_that_spool_is_stored(client, server, pipeline, monkeypatch):
    spools: list[Spool] = []
    make = Spool.__init__

    def recording_init(self, *args, **kwargs):
        make(self, *args, **kwargs)
        spools.append(self)

    stored: list[Path] = []
    put_file = pipeline.store.put_file

    def recording_put(key, path):
        stored.append(Path(path))
        return put_file(key, path)

    other_copies = []  # bytes written to Starlette's own spool of a file part: there must be none

    class Watched(tempfile.SpooledTemporaryFile):
        def write(self, data):
            other_copies.append(len(data))
            return super().write(data)

    monkeypatch.setattr(Spool, "__init__", recording_init)
    monkeypatch.setattr(pipeline.store, "put_file", recording_put)
    monkeypatch.setattr(starlette.formparsers, "SpooledTemporaryFile", Watched)
    body = (server.seeded.files / "upload.csv").read_bytes()
    fields = {"scenario_id": SCENARIO, "controller": "idm"}
    multipart = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token), data=fields,
                            files={"file": ("upload.csv", body, "text/csv")})
    raw = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token), content=body,
                      params={**fields, "filename": "upload.csv"})
    assert multipart.status_code == raw.status_code == 202, (multipart.text, raw.text)
    assert [s.size for s in spools] == [len(body), len(body)]
    assert stored == [s.path for s in spools] and other_copies == []
    assert all(s.closed and not s.path.exists() for s in spools)
    assert list((server.data_dir / "spool").iterdir()) == []
    for accepted in (multipart, raw):
        run_id = accepted.json()["run_id"]
        assert pipeline.wait_until_processed(run_id, timeout_s=120).status == "done"
        assert client.delete(f"{API_PREFIX}/runs/{run_id}", headers=_auth(server.admin_token)).status_code == 204


def test_bad_metadata_names_the_field(client, server):
    def post(**fields):
        return client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token),
                           files={"file": ("a.csv", b"time_step,id,x,speed\n0,human_1,0,1\n", "text/csv")},
                           data=fields)

    err = _error(post(scenario_id="nope-v9", controller="idm"), 400, "invalid_input")
    assert err["problems"][0]["column"] == "scenario_id"
    err = _error(post(scenario_id=SCENARIO, controller="idm", penetration="2"), 400, "invalid_input")
    assert err["problems"][0]["column"] == "penetration"
    err = _error(post(scenario_id=SCENARIO, controller="idm", params="[1, 2]"), 400, "invalid_input")
    assert err["problems"][0]["column"] == "params"
    err = _error(post(scenario_id=SCENARIO, controller="idm", colour="red"), 400, "invalid_input")
    assert err["problems"][0]["column"] == "colour"
    _error(client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token), data={"scenario_id": SCENARIO},
                       files={"other": ("x", b"", "text/plain")}), 400, "invalid_input")


def test_broken_trajectory_is_rejected_with_file_row_column(client, server, pipeline):
    table = read_table(server.seeded.files / "upload.csv").slice(0, 50).drop_columns(["speed"])
    sink = io.BytesIO()
    pacsv.write_csv(table, sink)
    response = client.post(f"{API_PREFIX}/runs", headers=_auth(server.submit_token),
                           files={"file": ("broken.csv", sink.getvalue(), "text/csv")},
                           data={"scenario_id": SCENARIO, "controller": "idm"})
    assert response.status_code == 202, response.text
    run_id = response.json()["run_id"]
    assert pipeline.wait_until_processed(run_id, timeout_s=60).status == "rejected"
    run = client.get(f"{API_PREFIX}/runs/{run_id}").json()
    assert run["status"] == "rejected"
    assert any(r["column"] == "speed" for r in run["reasons"]), run["reasons"]
    assert "speed" in REQUIRED
    _error(client.get(f"{API_PREFIX}/runs/{run_id}/plots/timespace"), 404, "not_found")
    board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()
    assert run_id not in {r["run_id"] for r in board["rows"]}


def test_vendored_libraries_are_served_from_installed_packages(client):
    plotly = client.get("/vendor/plotly.min.js")
    assert plotly.status_code == 200 and plotly.headers["content-type"].startswith("text/javascript")
    assert len(plotly.content) > 1_000_000
    dt = client.get("/vendor/datatables.mjs")
    assert dt.status_code == 200 and b"DataTable" in dt.content
    assert client.get("/vendor/datatables.css").headers["content-type"].startswith("text/css")
    _error(client.get("/vendor/jquery.js"), 404, "not_found")


def test_pages_render_and_errors_render_as_html_for_browsers(client, server):
    home = client.get("/", headers={"Accept": "text/html"})
    assert home.status_code == 200 and "Single-lane highway" in home.text and f'href="{API_PREFIX}/scenarios"' in home.text
    board = client.get(f"/leaderboard/{SCENARIO}")
    assert board.status_code == 200 and f"{API_PREFIX}/leaderboard/{SCENARIO}" in board.text
    assert "cdn" not in board.text.lower()
    run = client.get(f"/runs/{server.seeded.smooth}")
    assert run.status_code == 200 and "/vendor/plotly.min.js" in run.text
    missing = client.get("/runs/nope", headers={"Accept": "text/html"})
    assert missing.status_code == 404 and "text/html" in missing.headers["content-type"] and "nope" in missing.text
    _error(client.get("/runs/nope"), 404, "not_found")
    assert client.get("/compare", params={"runs": "a"}, headers={"Accept": "text/html"}).status_code == 400
