"""The JSON API through the real app on uvicorn: reads, uploads, entries, errors and plot data.

The entry tests rank hand-built runs with known KPI values (:func:`recorded.record_run`, the run-state path
the handler takes when it finishes a run) on ``ring-22-v1``, a scenario no other test of the
session's server uses, so their ranks and intervals are known exactly.
"""

from __future__ import annotations

import gzip
import inspect
import io
import math
import tempfile
from pathlib import Path

import pyarrow.csv as pacsv
import pytest
import starlette.formparsers
from conftest import MAX_UPLOAD, SCENARIO
from fastapi.routing import APIRoute
from recorded import (
    AGREEMENT,
    AGREEMENT_SCENARIO,
    OTHER_DISTRIBUTIONS,
    SEED_OFFSETS,
    agreement_mpgs,
    record_run,
)
from scipy import stats as scipy_stats

from wavebench.core.trajectory import REQUIRED
from wavebench.energy.distributions import DISTRIBUTIONS
from wavebench.energy.families import REGISTRY
from wavebench.pipeline.spool import Spool
from wavebench.sim.trajectory import read_table
from wavebench.web.paths import API_PREFIX

ENTRIES_SCENARIO = "ring-22-v1"


def _outcome(state: str, message: str | None = None) -> dict:
    return {"state": state, "message": message or state, "checked_at": "2026-12-12T00:30:00+00:00"}


def _t_half_width(values: list[float]) -> float:
    n = len(values)
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return float(scipy_stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)


#: The hand-built entries: fleet mpg per seed (1, 2, 3).
BASE_MPG = [20.0, 20.2, 19.8]
SMOOTH_MPG = [22.0, 22.4, 21.6]
NOT_REPRODUCED = "not reproduced (fleet mpg 21.60 submitted, 21.03 re-simulated)"


@pytest.fixture(scope="module")
def fixed(server, pipeline) -> dict[str, list[str]]:
    """Entries with known figures on ENTRIES_SCENARIO: ``base`` (3 seeds), ``smooth`` (3 seeds, 10 %
    better, 15 % slower), ``single`` (one seed, 20.4 mpg: tied with the baseline), ``stale`` (one run
    computed with an older energy model)."""
    def run(controller, seed, mpg, **kw):
        return record_run(pipeline, ENTRIES_SCENARIO, controller, seed, mpg, **kw)

    base = [run("idm", s, m, baseline=(s == 1)) for s, m in zip((1, 2, 3), BASE_MPG, strict=True)]
    smooth_outcomes = [_outcome("reproduced"), _outcome("reproduced"), _outcome("not reproduced", NOT_REPRODUCED)]
    smooth = [run("follower-stopper", s, m, params={"v_des": 5.0}, penetration=0.05, measured=1 / 22, speed=8.5,
                  reproduction=o)
              for s, m, o in zip((1, 2, 3), SMOOTH_MPG, smooth_outcomes, strict=True)]
    single = [run("pi_saturation", 1, 20.4, penetration=0.05, reproduction=_outcome("pending", "queued"))]
    stale = [run("idm_relaxation", 1, 25.0, energy_version="energy-v0-old")]
    return {"base": base, "smooth": smooth, "single": single, "stale": stale}


def _board(client, scenario: str = ENTRIES_SCENARIO, **params) -> dict:
    response = client.get(f"{API_PREFIX}/leaderboard/{scenario}", params=params)
    assert response.status_code == 200, response.text
    return response.json()


def _by_run(board: dict) -> dict[str, dict]:
    return {rid: e for e in board["entries"] for rid in e["run_ids"]}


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
    for path in ("/runs", "/runs/{run_id}", "/leaderboard/{scenario_id}", "/entries/{entry_id}", "/scenarios",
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


def test_leaderboard_ranks_entries_by_fleet_mpg_against_the_baseline(client, server):
    response = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": "fleet-mix-v1"})
    assert response.headers["content-encoding"] == "gzip"  # httpx asks for it; the body is cached compressed
    board = response.json()
    s = server.seeded
    entries = _by_run(board)
    assert {s.baseline, s.smooth, s.rough} <= set(entries)
    mpgs = [e["fuel_economy_mpg"]["value"] for e in board["entries"]]
    assert mpgs == sorted(mpgs, reverse=True)
    assert [e["rank"] for e in board["entries"]] == list(range(1, len(board["entries"]) + 1))
    base = entries[s.baseline]
    assert board["baseline_entry_id"] == base["entry_id"] and base["is_baseline"]
    assert board["baseline"]["run_id"] == s.baseline  # the baseline run's KPI row
    assert base["fuel_saved_pct"]["value"] == 0.0 and base["mpg_change_pct"]["value"] == 0.0
    smooth = entries[s.smooth]
    assert smooth["params"] == {"v_des": 5.0} and smooth["submitters"] == ["lab-b"] and smooth["n"] == 1
    assert smooth["fuel_economy_mpg"]["low"] is None and smooth["fuel_economy_mpg"]["method"] == "none"  # one seed
    base_mpg, mpg = base["fuel_economy_mpg"]["value"], smooth["fuel_economy_mpg"]["value"]
    assert smooth["fuel_saved_pct"]["value"] == pytest.approx(100 * (1 - base_mpg / mpg))
    assert smooth["mpg_change_pct"]["value"] == pytest.approx(100 * (mpg / base_mpg - 1))
    rough = entries[s.rough]  # 9 m/s against the baseline's 12 m/s: a 25 % speed drop, flagged
    assert rough["speed_change_pct"]["value"] < -10 and rough["speed_drop"] and not rough["speed_drop_uncertain"]
    assert not smooth["speed_drop"]
    assert {c["name"] for c in board["columns"]} >= {"fuel_economy_mpg", "mpg_change_pct", "fuel_saved_pct",
                                                      "throughput_change_pct", "speed_change_pct", "inflow_drop"}
    assert board["drop_threshold_pct"] == 10.0 and board["level"] == 0.95
    assert {r["run_id"] for r in board["rows"]} == set(entries)


def test_entries_have_intervals_bands_reproduction_and_awaiting_runs(client, fixed):
    board = _board(client)
    entries = _by_run(board)
    smooth, single, base = (entries[fixed[k][0]] for k in ("smooth", "single", "base"))
    assert [e["entry_id"] for e in board["entries"]] == [smooth["entry_id"], single["entry_id"], base["entry_id"]]
    assert (smooth["band_label"], single["band_label"], base["band_label"]) == ("1", "2\u20133", "2\u20133")
    assert single["band"] == base["band"] == [2, 3] and smooth["band"] == [1, 1]
    assert board["baseline_entry_id"] == base["entry_id"] and base["is_baseline"] and not smooth["is_baseline"]

    mpg = smooth["fuel_economy_mpg"]
    h = _t_half_width(SMOOTH_MPG)
    assert (mpg["value"], mpg["n"], mpg["method"]) == (pytest.approx(22.0), 3, "t")
    assert (mpg["low"], mpg["high"]) == (pytest.approx(22.0 - h), pytest.approx(22.0 + h))
    change = smooth["mpg_change_pct"]  # paired by seed: differences 2.0, 2.2, 1.8 mpg on a 20 mpg baseline
    hd = _t_half_width([2.0, 2.2, 1.8])
    assert change["method"] == "paired" and change["value"] == pytest.approx(10.0)
    assert (change["low"], change["high"]) == (pytest.approx(100 * (2 - hd) / 20), pytest.approx(100 * (2 + hd) / 20))
    saved = smooth["fuel_saved_pct"]
    assert saved["value"] == pytest.approx(100 * (1 - 1 / 1.1))
    assert saved["low"] == pytest.approx(100 * (1 - 1 / (1 + change["low"] / 100)))
    assert smooth["speed_change_pct"]["value"] == pytest.approx(-15.0)
    assert smooth["speed_drop"] is True and smooth["speed_drop_uncertain"] is False and smooth["inflow_drop"] is False
    assert smooth["measured_penetration"]["value"] == pytest.approx(1 / 22) and smooth["penetration"] == 0.05
    assert smooth["seeds"] == [1, 2, 3] and smooth["run_ids"] == fixed["smooth"]
    assert smooth["reproduction"] == {"reproduced": 2, "not_reproduced": 1, "not_checked": 0, "pending": 0}
    assert base["reproduction"] == {"reproduced": 0, "not_reproduced": 0, "not_checked": 3, "pending": 0}

    assert single["n"] == 1 and single["fuel_economy_mpg"]["low"] is None  # one seed: no interval of its own
    assert single["mpg_change_pct"]["method"] == "welch" and single["mpg_change_pct"]["low"] is not None
    assert single["reproduction"]["pending"] == 1

    stale = fixed["stale"][0]
    assert stale not in entries and stale not in {r["run_id"] for r in board["rows"]}
    [awaiting] = board["awaiting"]
    assert awaiting["run_id"] == stale and awaiting["note"] == "awaiting re-processing"
    assert awaiting["controller"] == "idm_relaxation" and awaiting["seed"] == 1
    assert awaiting["energy_version"] == "energy-v0-old"

    other = _board(client, distribution="all-rav4-2019")
    assert other["entries"][0]["fuel_economy_mpg"]["value"] == pytest.approx(22.0 * OTHER_DISTRIBUTIONS)


def test_entry_json_lists_its_runs_with_reproduction(client, fixed):
    board = _board(client)
    smooth = _by_run(board)[fixed["smooth"][0]]
    response = client.get(f"{API_PREFIX}/entries/{smooth['entry_id']}")
    assert response.status_code == 200, response.text
    entry = response.json()
    assert entry["entry_id"] == smooth["entry_id"] and entry["scenario_id"] == ENTRIES_SCENARIO
    assert entry["controller"] == "follower-stopper" and entry["params"] == {"v_des": 5.0}
    assert entry["n_entries"] == 3 and entry["baseline_entry_id"] == board["baseline_entry_id"]
    assert entry["ranked"] == smooth  # the same entry the leaderboard shows
    assert [r["run_id"] for r in entry["runs"]] == fixed["smooth"] and [r["seed"] for r in entry["runs"]] == [1, 2, 3]
    assert [r["fuel_economy_mpg"] for r in entry["runs"]] == SMOOTH_MPG
    assert all(r["status"] == "done" and r["measured_penetration"] == pytest.approx(1 / 22) for r in entry["runs"])
    assert [r["reproduction_message"] for r in entry["runs"]] == ["reproduced", "reproduced", NOT_REPRODUCED]
    assert entry["runs"][2]["reproduction"]["state"] == "not reproduced"
    assert entry["reproduction"] == smooth["reproduction"]
    assert {c["name"] for c in entry["columns"]} == {c["name"] for c in board["columns"]}

    rav4 = client.get(f"{API_PREFIX}/entries/{smooth['entry_id']}", params={"distribution": "all-rav4-2019"}).json()
    assert rav4["runs"][0]["fuel_economy_mpg"] == pytest.approx(SMOOTH_MPG[0] * OTHER_DISTRIBUTIONS)

    stale = client.get(f"{API_PREFIX}/entries/{_stale_entry(client, fixed)}").json()
    assert stale["ranked"] is None and stale["runs"][0]["stale"]
    assert stale["runs"][0]["reproduction_message"].startswith("not checked")
    _error(client.get(f"{API_PREFIX}/entries/e000000000000"), 404, "not_found")
    _error(client.get(f"{API_PREFIX}/entries/{smooth['entry_id']}", params={"distribution": "nope"}), 404, "not_found")


def _stale_entry(client, fixed) -> str:
    return client.get(f"{API_PREFIX}/runs/{fixed['stale'][0]}").json()["entry_id"]


def _agreement_row(tau, p_value, n, top, same_top, reason=None) -> dict:
    return {"tau": tau if tau is None else pytest.approx(tau), "p_value": p_value if p_value is None
            else pytest.approx(p_value), "n_entries": n, "top_entry_id": top, "same_top": same_top, "reason": reason}


def test_leaderboard_agreement_across_energy_models_is_kendalls_tau(client, agreement_case):
    e = agreement_case.entries
    board = _board(client, AGREEMENT_SCENARIO)
    assert [x["entry_id"] for x in board["entries"]] == [e[n] for n in AGREEMENT]  # a, b, c, d under fleet-mix-v1
    assert [x["fuel_economy_mpg"]["value"] for x in board["entries"]] == pytest.approx([m for _, m in AGREEMENT.values()])
    agreement = board["agreement"]
    assert (agreement["reference"], agreement["reference_top_entry_id"], agreement["min_entries"]) == (
        "fleet-mix-v1", e["a"], 3)
    families = list(REGISTRY.families.values())
    fleet = [f.fleet_distribution.id for f in families if f.fleet_distribution.id != "fleet-mix-v1"]
    per_class = [d.id for f in families for d in f.distributions[1:]]
    rows = {r["distribution_id"]: r for r in agreement["rows"]}
    assert list(rows) == fleet + per_class  # each family's fleet mix first, the reference left out
    assert len(rows) == len(DISTRIBUTIONS) - 1 and fleet[0] == "fleet-mix@pfm-v2"
    assert [r["is_fleet_mix"] for r in rows.values()] == [d in fleet for d in rows]
    assert rows["fleet-mix@pfm-v2"]["family_id"] == "pfm-v2" and rows["all-rav4-2019"]["family_id"] == "pfm-v1"
    assert rows["all-rav4-2019"]["title"] == DISTRIBUTIONS["all-rav4-2019"].title

    def fields(row):
        return {k: row[k] for k in ("tau", "p_value", "n_entries", "top_entry_id", "same_top", "reason")}

    # Four entries without ties: p is exact, from the 4! = 24 orders (2 as extreme as the same or the
    # reversed order; 8 at least as extreme as one swap, both tails).
    assert fields(rows["fleet-mix@pfm-v2"]) == _agreement_row(1.0, 2 / 24, 4, e["a"], True)
    assert fields(rows["all-rav4-2019"]) == _agreement_row(-1.0, 2 / 24, 4, e["d"], False)  # reversed
    assert fields(rows["all-compact-sedan"]) == _agreement_row(2 / 3, 8 / 24, 4, e["a"], True)  # (5 - 1) / 6
    two = rows["all-class8-tractor-trailer@pfm-v2"]  # only a and b have a value: no tau
    assert fields(two) == _agreement_row(None, None, 2, e["b"], False, two["reason"])
    assert two["reason"] == "2 entries with a fleet mpg under both distributions; tau needs at least 3"
    for dist in set(rows) - {"all-rav4-2019", "all-compact-sedan", "all-class8-tractor-trailer@pfm-v2"}:
        assert fields(rows[dist]) == _agreement_row(1.0, 2 / 24, 4, e["a"], True), dist  # AGREEMENT_SHARE of each

    other = _board(client, AGREEMENT_SCENARIO, distribution="all-rav4-2019")
    assert [x["entry_id"] for x in other["entries"]] == [e[n] for n in "dcba"]  # ranked by its own distribution
    assert other["agreement"] == agreement  # the same agreement whichever distribution is shown
    three = _board(client)["agreement"]["rows"]  # ENTRIES_SCENARIO: 3 entries, all in the same order
    assert {r["n_entries"] for r in three} == {3} and all(r["tau"] == pytest.approx(1.0) for r in three)


def test_agreement_is_documented_in_the_openapi_models(client):
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    assert "Agreement" in str(schemas["Leaderboard"]["properties"]["agreement"])
    assert "agreement" in schemas["Leaderboard"]["required"]
    row = schemas["AgreementRow"]["properties"]
    assert {"distribution_id", "family_id", "title", "is_fleet_mix", "tau", "p_value", "n_entries", "top_entry_id",
            "same_top", "reason"} <= set(row)
    assert "Kendall" in row["tau"]["description"] and "-1 = reversed" in row["tau"]["description"]
    assert "FamilyFleetMpg" in str(schemas["RunView"]["properties"]["by_family"])
    assert "FamilyEntryMpg" in str(schemas["EntryDetail"]["properties"]["by_family"])


def test_run_and_entry_json_list_every_family_fleet_mix(client, agreement_case):
    runs = agreement_case.runs
    run = client.get(f"{API_PREFIX}/runs/{runs['a'][1]}").json()
    assert run["baseline_run_id"] == runs["d"][1]
    families = list(REGISTRY.families.values())
    by_family = run["by_family"]
    assert [(f["family_id"], f["distribution_id"]) for f in by_family] == [
        (f.id, f.fleet_distribution.id) for f in families]
    assert [f["family_title"] for f in by_family] == [f.title for f in families]
    mpg, others = agreement_mpgs("a", 1)
    base, base_others = agreement_mpgs("d", 1)
    mine = {"fleet-mix-v1": mpg, **others}
    theirs = {"fleet-mix-v1": base, **base_others}
    for f in by_family:
        d = f["distribution_id"]
        assert f["fuel_economy_mpg"] == pytest.approx(mine[d]) and f["baseline_mpg"] == pytest.approx(theirs[d])
        assert f["fuel_economy_mpg"] == pytest.approx(run["summary"]["fuel_economy_mpg"][d])  # as the run's KPIs
        assert f["mpg_change_pct"] == pytest.approx(100 * (mine[d] / theirs[d] - 1))
    assert by_family[0]["mpg_change_pct"] == pytest.approx(100 * (24.2 / 21.2 - 1))
    assert by_family[1]["mpg_change_pct"] == pytest.approx(100 * (26.2 / 20.2 - 1))  # fleet-mix@pfm-v2
    itself = client.get(f"{API_PREFIX}/runs/{runs['d'][1]}").json()["by_family"]  # the baseline against itself
    assert [f["mpg_change_pct"] for f in itself] == [0.0] * len(families)

    entry = client.get(f"{API_PREFIX}/entries/{agreement_case.entries['a']}").json()
    assert [f["distribution_id"] for f in entry["by_family"]] == [f.fleet_distribution.id for f in families]
    h = _t_half_width([24.0 + o for o in SEED_OFFSETS.values()])
    for f, mean in zip(entry["by_family"], (24.0, 26.0), strict=False):
        assert f["fuel_economy_mpg"]["value"] == pytest.approx(mean) and f["fuel_economy_mpg"]["n"] == 2
        assert f["fuel_economy_mpg"]["high"] - f["fuel_economy_mpg"]["value"] == pytest.approx(h)
    assert entry["by_family"][0]["fuel_economy_mpg"] == entry["ranked"]["fuel_economy_mpg"]  # as ranked


def test_run_json_names_its_entry_reproduction_and_measured_penetration(client, fixed):
    smooth = _by_run(_board(client))[fixed["smooth"][0]]
    run = client.get(f"{API_PREFIX}/runs/{fixed['smooth'][2]}").json()
    assert run["entry_id"] == smooth["entry_id"]
    assert run["reproduction"]["state"] == "not reproduced" and run["reproduction"]["message"] == NOT_REPRODUCED
    assert run["metadata"]["penetration"] == 0.05 and run["measured_penetration"] == pytest.approx(1 / 22)
    briefs = {b["run_id"]: b for b in client.get(f"{API_PREFIX}/runs", params={"scenario": ENTRIES_SCENARIO}).json()}
    assert briefs[fixed["smooth"][2]]["entry_id"] == smooth["entry_id"] and briefs[fixed["smooth"][2]]["seed"] == 3


def test_entry_page_renders_with_its_json_twin(client, fixed):
    run = client.get(f"{API_PREFIX}/runs/{fixed['smooth'][0]}").json()
    page = client.get(f"/entries/{run['entry_id']}")
    assert page.status_code == 200 and "follower-stopper" in page.text
    assert f'href="{API_PREFIX}/entries/{run["entry_id"]}?distribution=fleet-mix-v1"' in page.text
    missing = client.get("/entries/e000000000000", headers={"Accept": "text/html"})
    assert missing.status_code == 404 and "text/html" in missing.headers["content-type"]


def test_run_shows_status_metadata_and_kpis(client, server):
    run = client.get(f"{API_PREFIX}/runs/{server.seeded.smooth}").json()
    assert run["status"] == "done" and run["metadata"]["controller"] == "follower-stopper"
    assert run["baseline_run_id"] == server.seeded.baseline
    assert run["entry_id"] == client.get(f"{API_PREFIX}/runs/{server.seeded.smooth}").json()["metadata"]["entry_id"]
    assert "reproduction" in run and "measured_penetration" in run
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
    counts = {h["name"]: h["counts"] for h in hist["histograms"]}  # what each y axis counts, as the SQL does
    assert counts == {"hist_mpg": "vehicles", "hist_speed": "samples", "hist_space_gap": "samples",
                      "hist_time_gap": "samples"}
    vehicles = client.get(f"{API_PREFIX}/runs/{rid}").json()["summary"]["vehicles_counted"]
    speed = next(h for h in hist["histograms"] if h["name"] == "hist_speed")
    assert sum(mpg["count"]) <= vehicles < sum(speed["count"])  # a vehicle is many samples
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
    assert accepted["run_id"] in _by_run(board)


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
    assert run_id not in _by_run(board) and run_id not in {a["run_id"] for a in board["awaiting"]}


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
