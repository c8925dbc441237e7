"""Spreadsheet formula injection: text a submitter controls that could reach a CSV someone opens.

Every route whose OpenAPI answer is ``text/csv`` (a run's tables, the leaderboard's entries and
runs, :mod:`wavebench.web.exports`) is fetched for a run whose controller, parameters, notes, file
name, submitter (the token's name) and vehicle ids are formulas: no cell may start with
= + - @, tab or CR unless it is a number, and the text must be there behind one quote. JSON stays
data: the same text comes back byte for byte. A CSV route with a path parameter this test cannot
fill fails it, so that a new export is checked here the day it is added.
"""

from __future__ import annotations

import csv
import io
import json

import httpx
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from adversary import upload
from corpus import SCENARIO

from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX

#: The classic payloads, one per dangerous leading character.
PAYLOADS = {"=": "=cmd|' /C calc'!A0", "+": "+1+cmd|' /C calc'!A0", "-": "-2+3+cmd|' /C calc'!A0",
            "@": "@SUM(1+1)*cmd|' /C calc'!A0", "\t": "\t=1+1", "\r": "\r=1+1"}
DANGEROUS = tuple(PAYLOADS)


@pytest.fixture(scope="module")
def hostile_run(service, valid_table) -> dict:
    """A done run whose every piece of submitted text is a formula; its id and what was sent."""
    token = TokenStore.in_data_dir(service.data_dir).create(PAYLOADS["@"])  # the submitter's name
    ids = pc.binary_join_element_wise(PAYLOADS["-"] + "_", valid_table["id"], "")
    table = valid_table.set_column(valid_table.schema.get_field_index("id"), "id", ids)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    params = {"gain": PAYLOADS["+"], "offset": PAYLOADS["-"], "name": PAYLOADS["@"], "tab": PAYLOADS["\t"]}
    filename = "=SUM(1+1)*cmd!A0.parquet"  # a name may not hold the payloads' "/"
    with httpx.Client(base_url=service.url, timeout=30.0, headers={"Authorization": f"Bearer {token}"}) as mine:
        answer = upload(mine, filename, buf.getvalue(), controller=PAYLOADS["="], params=json.dumps(params),
                        notes=PAYLOADS["@"])
        assert answer.status_code == 202, answer.text
        run_id = answer.json()["run_id"]
        service.pipeline.process_pending(timeout_s=120)
        run = mine.get(f"{API_PREFIX}/runs/{run_id}").json()
    assert run["status"] == "done", run["reasons"]
    return {"run_id": run_id, "run": run, "params": params, "filename": filename, "submitter": PAYLOADS["@"]}


def _csv_routes(spec: dict) -> list[tuple[str, dict]]:
    return [(path, op) for path, item in spec["paths"].items() for method, op in item.items() if method == "get"
            and any("csv" in m for answer in op.get("responses", {}).values() for m in answer.get("content", {}))]


def _urls(path: str, run: dict) -> list[str]:
    """The route's URLs for the hostile run: every table for ``{name}``."""
    values = {"{run_id}": [run["run_id"]], "{scenario_id}": [SCENARIO], "{name}": run["tables"]}
    urls = [path]
    for placeholder, choices in values.items():
        urls = [u.replace(placeholder, c) for u in urls for c in choices] if placeholder in path else urls
    assert all("{" not in u for u in urls), f"{path}: a path parameter this test cannot fill: revisit it"
    return urls


def test_every_csv_route_neutralises_every_formula(client, hostile_run) -> None:
    # Why: a spreadsheet evaluates a cell starting with = + - @ (or tab / CR); our CSV must start such
    # text with ' so that opening an export never runs what a submitter typed.
    routes = _csv_routes(client.get("/openapi.json").json())
    assert {p for p, _ in routes} >= {f"{API_PREFIX}/runs/{{run_id}}/tables/{{name}}",
                                      f"{API_PREFIX}/leaderboard/{{scenario_id}}/entries.csv",
                                      f"{API_PREFIX}/leaderboard/{{scenario_id}}/runs.csv"}, routes
    seen: list[str] = []
    for path, op in routes:
        takes_format = any(p["name"] == "format" for p in op.get("parameters", []))
        for url in _urls(path, hostile_run["run"]):
            answer = client.get(url, params={"format": "csv"} if takes_format else None,
                                headers={"Accept": "text/csv"})
            assert answer.status_code == 200, (url, answer.text)
            assert answer.headers["content-type"].startswith("text/csv"), url
            assert "attachment; filename=" in answer.headers["content-disposition"], url
            cells = [c for row in csv.reader(io.StringIO(answer.text, newline="")) for c in row]
            risky = [c for c in cells if c.startswith(DANGEROUS) and not _number(c)]
            assert not risky, (url, risky[:5])
            seen.extend(cells)
    # The text is all there, behind one quote.
    for text in (PAYLOADS["="], PAYLOADS["@"]):
        assert "'" + text in seen, text
    assert any(c.startswith("'" + PAYLOADS["-"] + "_") for c in seen)  # the vehicle ids


def _number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def test_formula_text_in_controller_params_notes_and_filename_round_trips_as_plain_data(
        client, hostile_run) -> None:
    meta = hostile_run["run"]["metadata"]
    assert (meta["controller"], meta["params"], meta["notes"], meta["filename"], meta["submitter"]) == (
        PAYLOADS["="], hostile_run["params"], PAYLOADS["@"], hostile_run["filename"], hostile_run["submitter"])
    listed = {r["run_id"]: r for r in client.get(f"{API_PREFIX}/runs").json()}
    assert listed[hostile_run["run_id"]]["controller"] == PAYLOADS["="]
    as_json = client.get(f"{API_PREFIX}/runs/{hostile_run['run_id']}/tables/run_kpis", params={"format": "json"})
    assert {r["controller"] for r in as_json.json()} == {PAYLOADS["="]}
    assert client.get("/healthz").json() == {"status": "ok"}
