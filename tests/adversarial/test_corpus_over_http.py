"""Every corpus case through the real service: uploaded over HTTP, processed by the pipeline's worker.

For each case: the status it must get, a message that names the problem (limit or rule, file,
row and column where there is one), nothing half-stored, and the service still answering.
"""

from __future__ import annotations

import json

import pytest
from adversary import run_objects, stored, upload
from corpus import CASES, SCENARIO, Refused, Rejected, case_ids

from wavebench.web.paths import API_PREFIX


def _handmade_multipart(name: str, body: bytes) -> tuple[bytes, str]:
    boundary = "adversarial-boundary-7f3a"
    head = (f'--{boundary}\r\nContent-Disposition: form-data; name="scenario_id"\r\n\r\n{SCENARIO}\r\n'
            f'--{boundary}\r\nContent-Disposition: form-data; name="controller"\r\n\r\nidm\r\n'
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{name}"\r\n'
            "Content-Type: text/csv\r\n\r\n").encode()
    return head + body + f"\r\n--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


def _send(client, case):
    body = case.build()
    if case.handmade:
        content, content_type = _handmade_multipart(case.filename, body)
        return client.post(f"{API_PREFIX}/runs", content=content, headers={"Content-Type": content_type})
    if case.query is None:
        return upload(client, case.filename, body)
    params = {"scenario_id": SCENARIO, "controller": "idm", **case.query}
    return client.post(f"{API_PREFIX}/runs", params=params, content=body,
                       headers={"Content-Type": "application/octet-stream"})


def test_the_corpus_covers_every_limit_and_names_a_reason_for_each_case() -> None:
    assert len(set(case_ids())) == len(CASES)
    assert all(c.why.strip() for c in CASES)
    said = " ".join(" ".join(c.expect.says) for c in CASES)
    for setting in ("max_columns", "max_rows", "max_vehicles", "max_xml_depth", "max_line_bytes",
                    "max_decompressed_bytes", "max_filename_chars", "DOCTYPE", "MIN_TIME_STEPS", "MAX_SPEED_M_S"):
        assert setting in said, setting


@pytest.mark.parametrize("case", CASES, ids=case_ids())
def test_a_hostile_upload_is_refused_or_rejected_naming_the_problem(case, service, client) -> None:
    before = stored(service)
    answer = _send(client, case)
    if isinstance(case.expect, Refused):
        assert answer.status_code == case.expect.status, answer.text
        message = answer.json()["error"]["message"]
        for text in case.expect.says:
            assert text in message, message
        assert stored(service) == before  # not one object, not one spool file
    else:
        assert isinstance(case.expect, Rejected)
        assert answer.status_code == 202, answer.text
        run_id = answer.json()["run_id"]
        service.pipeline.process_pending(timeout_s=60)
        run = client.get(f"{API_PREFIX}/runs/{run_id}").json()
        assert run["status"] == "rejected", run
        reasons = run["reasons"]
        assert all(r["file"] == case.filename for r in reasons), reasons  # the submitter's own name
        named = [r for r in reasons if all(text in r["message"] for text in case.expect.says)]
        assert named, reasons
        if case.expect.row is not None:
            assert named[0]["row"] == case.expect.row, named
        if case.expect.column is not None:
            assert named[0]["column"] == case.expect.column, named
        for text in case.expect.never:
            assert text not in json.dumps(reasons), reasons
        objects = run_objects(service, run_id)
        assert not [k for k in objects if k.startswith("results/")], objects  # no result of a rejection
        assert {k.rsplit("/", 1)[-1] for k in objects} >= {"metadata.json", f"run={run_id}.json"}
        assert not [k for k in stored(service) - before if ".tmp-" in k or k.startswith("spool:")]
    assert client.get("/healthz").json() == {"status": "ok"}  # the service answers on
