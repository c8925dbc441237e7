"""Every operation of the service's OpenAPI document, fuzzed by schemathesis over a real socket.

The schema is read from the running service (``/openapi.json``), and each operation gets a bounded
number of generated requests (schemathesis's pytest loader from a fixture does not run under this
pytest, so the operations are walked here, each under hypothesis), sent with a submitter's token (so the write routes get past the
token check) and again with an admin's. Checked: no answer is a 5xx, and every answer's status,
content type and body conform to what the document promises.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import checks

#: What every answer must satisfy; the schemathesis defaults beyond these probe how strictly the
#: service refuses input the schema allows, which it is free to refuse (a 400 naming the field).
CHECKS = [checks.not_a_server_error, checks.status_code_conformance, checks.content_type_conformance,
          checks.response_schema_conformance]


BOUNDED = settings(max_examples=20, deadline=None, derandomize=True, database=None,
                   suppress_health_check=list(HealthCheck))


def _fuzz(service, token: str) -> tuple[list[str], list[str]]:
    """Every operation of the live schema with ``token``: the operations run, and the failures."""
    schema = schemathesis.openapi.from_url(f"{service.url}/openapi.json")
    headers = {"Authorization": f"Bearer {token}"}
    ran, failures = [], []
    for result in schema.get_all_operations():
        operation = result.ok()

        @BOUNDED
        @given(case=operation.as_strategy())
        def call(case) -> None:
            case.call_and_validate(base_url=service.url, headers=headers, checks=CHECKS)

        ran.append(operation.label)
        try:
            call()
        except Exception as exc:  # every operation is tried; each failure is reported below
            failures.append(f"{operation.label}: {exc}")
    return ran, failures


@pytest.mark.parametrize("role", ["submitter", "admin"])
def test_no_operation_answers_5xx_or_off_its_schema(service, role) -> None:
    ran, failures = _fuzz(service, service.token if role == "submitter" else service.admin_token)
    assert "POST /api/v1/runs" in ran and "DELETE /api/v1/runs/{run_id}" in ran, ran
    assert len(ran) >= 15, ran
    assert not failures, "\n\n".join(failures)
