"""The pages in headless Chromium (Debian package) driven by Playwright, against uvicorn on loopback.

Screenshots go to ``artifacts/screenshots/`` as test artifacts.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import SCENARIO
from playwright.sync_api import expect, sync_playwright

from wavebench.web.paths import API_PREFIX

pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
SHOTS = Path(__file__).resolve().parents[2] / "artifacts" / "screenshots"
TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture()
def page(browser, server):
    context = browser.new_context(base_url=server.url, viewport={"width": 1400, "height": 1000})
    errors: list[str] = []
    pg = context.new_page()
    pg.set_default_timeout(TIMEOUT_MS)
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    outside: list[str] = []
    pg.on("request", lambda req: outside.append(req.url) if not req.url.startswith(server.url) else None)
    yield pg
    context.close()
    assert not errors, f"JavaScript errors: {errors}"
    assert not outside, f"requests left the app (CDN?): {outside}"


def _shot(page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=True)


def test_home_lists_scenarios_with_baseline(page, server):
    page.goto("/")
    row = page.locator(f'tr[data-scenario="{SCENARIO}"]')
    expect(row).to_contain_text("idm")
    expect(page.locator("a.json-twin")).to_have_attribute("href", f"{API_PREFIX}/scenarios")
    _shot(page, "home")


def test_leaderboard_rows_sort_search_and_open_run(page, server):
    s = server.seeded
    page.goto(f"/leaderboard/{SCENARIO}")
    body = page.locator("#leaderboard tbody")
    expect(body.locator("tr")).not_to_have_count(0)
    for run_id in (s.baseline, s.smooth, s.rough):
        expect(body.locator(f'a[href="/runs/{run_id}"]')).to_have_count(1)
    expect(body.locator(".flag-black")).not_to_have_count(0)
    _shot(page, "leaderboard")

    first_rank = body.locator("tr").first.locator("td").first
    expect(first_rank).to_have_text("1")
    page.locator("#leaderboard thead th", has_text="Rank").click()  # ascending already: now descending
    expect(first_rank).not_to_have_text("1")

    page.get_by_role("searchbox").fill("follower-stopper")
    expect(body.locator("tr")).to_have_count(1)
    expect(body.locator("tr").first).to_contain_text("v_des=5")
    _shot(page, "leaderboard-search")

    body.locator(f'a[href="/runs/{s.smooth}"]').click()
    expect(page).to_have_url(f"{server.url}/runs/{s.smooth}")
    expect(page.locator("#run-status")).to_have_text("status: done")
    expect(page.locator("#timespace .plotly")).to_have_count(1)
    expect(page.locator("#run")).to_have_attribute("data-drawn", "true")
    heatmaps = page.evaluate("document.getElementById('timespace').data.map(t => t.type)")
    assert heatmaps == ["heatmap"]
    z = page.evaluate("document.getElementById('timespace').data[0].z.length")
    assert z > 10
    baseline = page.evaluate("document.getElementById('timespace-baseline').data[0].type")
    assert baseline == "heatmap"
    expect(page.locator("#histograms .plotly")).to_have_count(1)
    expect(page.locator("#by-time .plotly")).to_have_count(1)
    _shot(page, "run")


def test_distribution_selector_reloads_the_table(page, server):
    page.goto(f"/leaderboard/{SCENARIO}")
    body = page.locator("#leaderboard tbody")
    expect(body.locator("tr")).not_to_have_count(0)
    before = body.locator("tr").first.locator("td").nth(4).inner_text()
    with page.expect_response(lambda r: "distribution=all-class8-tractor-trailer" in r.url):
        page.select_option("#distribution", "all-class8-tractor-trailer")
    expect(body.locator("tr").first.locator("td").nth(4)).not_to_have_text(before)
    assert "distribution=all-class8-tractor-trailer" in page.url


def test_compare_page_draws_each_run(page, server):
    s = server.seeded
    page.goto(f"/leaderboard/{SCENARIO}")
    page.locator(f'.compare-pick[value="{s.smooth}"]').check()
    page.click("#compare-button")
    expect(page.locator("#compare-hint")).to_contain_text("two or more")
    page.locator(f'.compare-pick[value="{s.rough}"]').check()
    page.click("#compare-button")
    expect(page).to_have_url(f"{server.url}/compare?runs={s.smooth},{s.rough}")
    expect(page.locator("#compare-plots .plotly")).to_have_count(2)
    expect(page.locator("#compare-kpis thead th")).to_have_count(3)
    _shot(page, "compare")


def test_submit_form_uploads_and_follows_the_run(page, server, pipeline):
    page.goto("/submit")
    page.fill("#token", server.submit_token)
    page.select_option("#scenario_id", SCENARIO)
    page.fill("#controller", "browser_controller")
    page.fill("#params", '{"v_des": 6.5}')
    page.fill("#penetration", "0.05")
    page.set_input_files("#file", str(server.seeded.files / "smooth.parquet"))
    page.click("#submit-button")
    link = page.locator("#run-link")
    expect(link).to_have_count(1)
    run_id = link.inner_text()
    expect(page.locator("#upload-progress")).to_have_attribute("value", "100")
    pipeline.wait_until_processed(run_id, timeout_s=120)
    expect(page.locator("#submit-status")).to_have_attribute("data-status", "done", timeout=60_000)
    _shot(page, "submit")
    page.goto(f"/leaderboard/{SCENARIO}")
    expect(page.locator(f'#leaderboard a[href="/runs/{run_id}"]')).to_have_count(1)
    expect(page.locator("#leaderboard tbody")).to_contain_text("browser_controller")


def test_submit_form_shows_the_error_of_a_bad_token(page, server):
    page.goto("/submit")
    page.fill("#token", "wb_wrong")
    page.fill("#controller", "x")
    page.set_input_files("#file", str(server.seeded.files / "smooth.parquet"))
    page.click("#submit-button")
    expect(page.locator("#submit-status")).to_contain_text("401")
    expect(page.locator("#submit-status")).to_have_attribute("data-status", "error")
