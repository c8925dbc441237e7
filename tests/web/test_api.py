"""The JSON API through the real app on uvicorn: reads, uploads, errors and plot data."""

from __future__ import annotations

import gzip
import io

import pyarrow.csv as pacsv
from conftest import MAX_UPLOAD, SCENARIO

from wavebench.core.trajectory import REQUIRED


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
    for path in ("/api/runs", "/api/runs/{run_id}", "/api/leaderboard/{scenario_id}", "/api/scenarios",
                 "/api/runs/{run_id}/plots/timespace", "/api/runs/{run_id}/plots/histograms",
                 "/api/runs/{run_id}/plots/telemetry", "/api/runs/{run_id}/plots/flow",
                 "/api/runs/{run_id}/plots/regions", "/api/runs/{run_id}/baseline", "/api/compare"):
        assert path in paths, path
    ok = paths["/api/leaderboard/{scenario_id}"]["get"]["responses"]["200"]["content"]["application/json"]
    assert ok["schema"]["$ref"].endswith("/Leaderboard")
    assert "ErrorResponse" in schema["components"]["schemas"]
    assert "HTTPBearer" in schema["components"]["securitySchemes"]


def test_error_shape_is_pinned_for_unknown_run_route_and_validation(client):
    err = _error(client.get("/api/runs/r-does-not-exist"), 404, "not_found")
    assert err["problems"] == [] and "r-does-not-exist" in err["message"]
    _error(client.get("/api/nothing-here"), 404, "not_found")
    err = _error(client.get("/api/runs/x/plots/timespace", params={"lane": "abc"}), 400, "invalid_input")
    assert err["problems"][0]["column"] == "lane"
    assert set(err["problems"][0]) == {"message", "file", "row", "column"}
    _error(client.delete("/healthz"), 405, "method_not_allowed")


def test_scenarios_list_baseline_and_counts(client, server):
    scenarios = {s["id"]: s for s in client.get("/api/scenarios").json()}
    assert {"ring-22-v1", "highway-1lane-v1", "i210-5lane-v1"} <= set(scenarios)
    highway = scenarios[SCENARIO]
    assert highway["n_runs"] >= 3
    assert highway["baseline"]["run_id"] == server.seeded.baseline
    assert highway["lanes"] == 1 and highway["domain"] == [500.0, 2300.0]


def test_leaderboard_ranks_by_fleet_mpg_against_the_baseline(client, server):
    response = client.get(f"/api/leaderboard/{SCENARIO}", params={"distribution": "fleet-mix-v1"})
    assert response.headers["content-encoding"] == "gzip"  # httpx asks for it; the body is cached compressed
    board = response.json()
    rows = {r["run_id"]: r for r in board["rows"]}
    s = server.seeded
    assert {s.baseline, s.smooth, s.rough} <= set(rows)
    mpgs = [r["fleet_mpg"] for r in board["rows"]]
    assert mpgs == sorted(mpgs, reverse=True)
    assert [r["rank"] for r in board["rows"]][:3] == [1, 2, 3]
    assert board["baseline"]["run_id"] == s.baseline
    base = rows[s.baseline]
    assert base["improvement_pct"] == 0.0 and base["is_baseline"]
    smooth = rows[s.smooth]
    assert smooth["params"] == {"v_des": 5.0} and smooth["submitter"] == "lab-b"
    assert abs(smooth["improvement_pct"] - 100 * (1 - base["fleet_mpg"] / smooth["fleet_mpg"])) < 1e-6
    rough = rows[s.rough]  # 9 m/s against the baseline's 12 m/s: a 25 % speed drop, flagged black
    assert rough["speed_change_pct"] < -10 and rough["speed_flag"]
    assert not smooth["speed_flag"]


def test_leaderboard_distribution_selector_and_unknowns(client):
    other = client.get(f"/api/leaderboard/{SCENARIO}", params={"distribution": "all-rav4-2019"}).json()
    fleet = client.get(f"/api/leaderboard/{SCENARIO}").json()
    assert other["distribution_id"] == "all-rav4-2019" and fleet["distribution_id"] == "fleet-mix-v1"
    assert {d["id"] for d in fleet["distributions"]} >= {"fleet-mix-v1", "all-rav4-2019"}
    assert other["rows"][0]["fleet_mpg"] != fleet["rows"][0]["fleet_mpg"]
    _error(client.get(f"/api/leaderboard/{SCENARIO}", params={"distribution": "nope"}), 404, "not_found")
    _error(client.get("/api/leaderboard/no-such-scenario"), 404, "not_found")


def test_run_shows_status_metadata_and_kpis(client, server):
    run = client.get(f"/api/runs/{server.seeded.smooth}").json()
    assert run["status"] == "done" and run["metadata"]["controller"] == "follower-stopper"
    assert run["baseline_run_id"] == server.seeded.baseline
    names = {k["name"]: k for k in run["kpis"]}
    assert names["fuel_economy_mpg.fleet-mix-v1"]["unit"] == "mpg"
    assert names["fuel_economy_mpg.fleet-mix-v1"]["value"] == run["summary"]["fuel_economy_mpg"]["fleet-mix-v1"]
    assert names["throughput_veh_per_hour"]["unit"] == "veh/h"
    assert "time_space" in run["tables"] and run["lanes"] == [0]


def test_plot_data_endpoints(client, server):
    rid = server.seeded.rough
    ts = client.get(f"/api/runs/{rid}/plots/timespace", params={"lane": 0}).json()
    assert len(ts["speed"]) == len(ts["position"]) and all(len(r) == len(ts["time"]) for r in ts["speed"])
    filled = [v for row in ts["speed"] for v in row if v is not None]
    assert filled and 0 < max(filled) <= ts["speed_max"] <= 9.0 + 3.0 + 0.01
    _error(client.get(f"/api/runs/{rid}/plots/timespace", params={"lane": 3}), 404, "not_found")
    hist = client.get(f"/api/runs/{rid}/plots/histograms").json()
    mpg = next(h for h in hist["histograms"] if h["name"] == "hist_mpg")
    assert mpg["width"] == 2.0 and abs(sum(mpg["share_pct"]) - 100) < 0.1
    tele = client.get(f"/api/runs/{rid}/plots/telemetry").json()
    for profile in (tele["by_time"], tele["by_distance"]):
        assert {s["name"] for s in profile["series"]} == {"speed", "accel", "cumulative_energy"}
        assert all(len(s["mean"]) == len(profile["x"]) == len(s["std"]) for s in profile["series"])
    flow = client.get(f"/api/runs/{rid}/plots/flow").json()
    assert len(flow["time"]) == len(flow["inflow"]) == len(flow["outflow"]) > 0
    regions = client.get(f"/api/runs/{rid}/plots/regions").json()
    assert len(regions["labels"]) == 4


def test_compare_two_runs(client, server):
    s = server.seeded
    data = client.get("/api/compare", params={"runs": f"{s.smooth},{s.rough}"}).json()
    assert [r["run_id"] for r in data["runs"]] == [s.smooth, s.rough]
    assert any(k["name"] == "avg_speed_m_per_s" for k in data["kpis"])
    _error(client.get("/api/compare", params={"runs": f"{s.smooth},nope"}), 404, "not_found")


def test_multipart_upload_is_processed_and_ranked(client, server, pipeline):
    path = server.seeded.files / "upload.csv"
    with path.open("rb") as fh:
        response = client.post("/api/runs", headers=_auth(server.submit_token),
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
    board = client.get(f"/api/leaderboard/{SCENARIO}").json()
    assert accepted["run_id"] in {r["run_id"] for r in board["rows"]}


def test_raw_body_upload_with_metadata_in_query(client, server, pipeline):
    body = gzip.compress((server.seeded.files / "upload.csv").read_bytes())
    response = client.post("/api/runs", headers=_auth(server.submit_token), content=body,
                           params={"scenario_id": SCENARIO, "controller": "idm", "filename": "run.csv.gz",
                                   "param": ["gamma=0.5", "mode=fast"]})
    assert response.status_code == 202, response.text
    run_id = response.json()["run_id"]
    record = pipeline.wait_until_processed(run_id, timeout_s=120)
    assert record.status == "done", record.reasons
    assert record.metadata.params == {"gamma": 0.5, "mode": "fast"} and record.metadata.filename == "run.csv.gz"
    assert client.delete(f"/api/runs/{run_id}", headers=_auth(server.admin_token)).status_code == 204


def test_too_large_upload_is_413_and_stores_nothing(client, server, pipeline):
    before = len(pipeline.list_runs())
    big = b"x" * (MAX_UPLOAD + 1)
    err = _error(client.post("/api/runs", headers=_auth(server.submit_token), content=big,
                             params={"scenario_id": SCENARIO, "controller": "idm"}), 413, "payload_too_large")
    assert str(MAX_UPLOAD) in err["message"]

    def chunks():  # no Content-Length: the limit must hold while streaming
        for _ in range(MAX_UPLOAD // 65536 + 2):
            yield b"y" * 65536

    _error(client.post("/api/runs", headers=_auth(server.submit_token), content=chunks(),
                       params={"scenario_id": SCENARIO, "controller": "idm"}), 413, "payload_too_large")
    _error(client.post("/api/runs", headers=_auth(server.submit_token),
                       files={"file": ("big.csv", io.BytesIO(big), "text/csv")},
                       data={"scenario_id": SCENARIO, "controller": "idm"}), 413, "payload_too_large")
    assert len(pipeline.list_runs()) == before


def test_bad_metadata_names_the_field(client, server):
    def post(**fields):
        return client.post("/api/runs", headers=_auth(server.submit_token),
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
    _error(client.post("/api/runs", headers=_auth(server.submit_token), data={"scenario_id": SCENARIO},
                       files={"other": ("x", b"", "text/plain")}), 400, "invalid_input")


def test_broken_trajectory_is_rejected_with_file_row_column(client, server, pipeline):
    table = pacsv.read_csv(server.seeded.files / "upload.csv").slice(0, 50).drop_columns(["speed"])
    sink = io.BytesIO()
    pacsv.write_csv(table, sink)
    response = client.post("/api/runs", headers=_auth(server.submit_token),
                           files={"file": ("broken.csv", sink.getvalue(), "text/csv")},
                           data={"scenario_id": SCENARIO, "controller": "idm"})
    assert response.status_code == 202, response.text
    run_id = response.json()["run_id"]
    assert pipeline.wait_until_processed(run_id, timeout_s=60).status == "rejected"
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "rejected"
    assert any(r["column"] == "speed" for r in run["reasons"]), run["reasons"]
    assert "speed" in REQUIRED
    _error(client.get(f"/api/runs/{run_id}/plots/timespace"), 404, "not_found")
    board = client.get(f"/api/leaderboard/{SCENARIO}").json()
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
    assert home.status_code == 200 and "Single-lane highway" in home.text and 'href="/api/scenarios"' in home.text
    board = client.get(f"/leaderboard/{SCENARIO}")
    assert board.status_code == 200 and f"/api/leaderboard/{SCENARIO}" in board.text
    assert "cdn" not in board.text.lower()
    run = client.get(f"/runs/{server.seeded.smooth}")
    assert run.status_code == 200 and "/vendor/plotly.min.js" in run.text
    missing = client.get("/runs/nope", headers={"Accept": "text/html"})
    assert missing.status_code == 404 and "text/html" in missing.headers["content-type"] and "nope" in missing.text
    _error(client.get("/runs/nope"), 404, "not_found")
    assert client.get("/compare", params={"runs": "a"}, headers={"Accept": "text/html"}).status_code == 400
