"""Swagger UI (/docs) and ReDoc (/redoc) in headless Chromium with every request off the host aborted:
both render the operations from installed files, under their content security policy."""

from __future__ import annotations

from urllib.parse import urlsplit

import httpx
import pytest
from conftest import TIMEOUT_MS
from playwright.sync_api import expect

pytestmark = pytest.mark.browser




@pytest.fixture()
def offline(browser, server):
    """A page whose requests anywhere but 127.0.0.1 are aborted (and listed), with CSP violations listed."""
    context = browser.new_context(base_url=server.url, viewport={"width": 1280, "height": 900})
    left: list[str] = []

    def route(r):
        if urlsplit(r.request.url).hostname == "127.0.0.1":
            r.continue_()
        else:
            left.append(r.request.url)
            r.abort()

    context.route("**/*", route)
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    problems: list[str] = []
    page.add_init_script("document.addEventListener('securitypolicyviolation', e => "
                         "console.error('CSP violation: ' + e.violatedDirective + ' ' + e.blockedURI))")
    page.on("console", lambda m: problems.append(m.text) if "CSP violation" in m.text
            or "Content Security Policy" in m.text else None)
    page.on("pageerror", lambda exc: problems.append(str(exc)))
    yield page
    context.close()
    assert left == [], f"requests left the host: {left}"
    # ReDoc's credit line always asks for its logo from its CDN: the policy (img-src 'self') blocks
    # it before any request is made, and ReDoc then leaves the image out. Nothing else may be blocked.
    expected = "https://cdn.redoc.ly/redoc/logo-mini.svg"
    assert [p for p in problems if expected not in p] == [], problems


def _operations(server) -> list[tuple[str, str]]:
    schema = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
    return [(m, p) for p, item in schema["paths"].items() for m in item]


def test_swagger_ui_renders_every_operation_offline_and_can_upload_a_file(offline, server):
    answer = offline.goto("/docs")
    policy = answer.headers["content-security-policy"]
    assert "script-src 'self';" in policy and "unsafe-eval" not in policy
    root = offline.locator("#apidocs")
    expect(root).to_have_attribute("data-rendered", "true")
    expect(offline.locator(".opblock")).to_have_count(len(_operations(server)))
    upload = offline.locator("#operations-runs-submit_api_v1_runs_post")
    upload.locator(".opblock-summary").click()
    upload.get_by_role("button", name="Try it out").click()
    expect(upload.locator('input[type="file"]')).to_have_count(1)  # the multipart body's `file` field
    expect(upload).to_contain_text("scenario_id")


def test_redoc_renders_every_operation_offline_without_google_fonts(offline, server):
    answer = offline.goto("/redoc")
    assert "fonts.googleapis" not in answer.text()
    expect(offline.locator("#apidocs")).to_have_attribute("data-rendered", "true")
    expect(offline.locator('[data-section-id^="operation/"]')).to_have_count(len(_operations(server)))
    expect(offline.locator("#apidocs")).to_contain_text("Upload a trajectory with its metadata")
