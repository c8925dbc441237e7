"""Spreadsheet formula injection: text a submitter controls that could reach a CSV someone opens.

The service has no CSV export (no route answers ``text/csv``; the only CSV writers are the study
commands, which write the study's own plan, not submitted text). So the guarantees here are that
such text is accepted as plain data, processed, and handed back byte for byte as JSON strings,
never evaluated, and that no CSV export appears without this file being revisited.
"""

from __future__ import annotations

import io
import json

import pyarrow.parquet as pq
from adversary import upload

from wavebench.web.paths import API_PREFIX

#: The classic payloads, one per dangerous leading character.
PAYLOADS = {"=": "=cmd|' /C calc'!A0", "+": "+1+cmd|' /C calc'!A0", "-": "-2+3+cmd|' /C calc'!A0",
            "@": "@SUM(1+1)*cmd|' /C calc'!A0"}


def test_no_route_serves_csv_so_no_cell_can_be_a_formula(client) -> None:
    # Why: a CSV export of submitted text must neutralise leading = + - @ (prefix with ');
    # this fails the day one is added, so that it is written with that escaping and tested.
    spec = client.get("/openapi.json").json()
    media = {m for path in spec["paths"].values() for op in path.values() if isinstance(op, dict)
             for answer in op.get("responses", {}).values() for m in answer.get("content", {})}
    assert media and not {m for m in media if "csv" in m or "excel" in m or "spreadsheet" in m}, media


def test_formula_text_in_controller_params_notes_and_filename_round_trips_as_plain_data(
        service, client, valid_table) -> None:
    buf = io.BytesIO()
    pq.write_table(valid_table, buf)
    params = {"gain": PAYLOADS["+"], "offset": PAYLOADS["-"], "name": PAYLOADS["@"]}
    filename = "=SUM(1+1)*cmd!A0.parquet"  # a name may not hold the payloads' "/"
    answer = upload(client, filename, buf.getvalue(), controller=PAYLOADS["="], params=json.dumps(params),
                    notes=PAYLOADS["@"])
    assert answer.status_code == 202, answer.text
    run_id = answer.json()["run_id"]
    service.pipeline.process_pending(timeout_s=120)
    run = client.get(f"{API_PREFIX}/runs/{run_id}").json()
    assert run["status"] == "done", run["reasons"]
    meta = run["metadata"]
    assert (meta["controller"], meta["params"], meta["notes"], meta["filename"]) == (
        PAYLOADS["="], params, PAYLOADS["@"], filename)
    listed = {r["run_id"]: r for r in client.get(f"{API_PREFIX}/runs").json()}
    assert listed[run_id]["controller"] == PAYLOADS["="]
    assert client.get("/healthz").json() == {"status": "ok"}
