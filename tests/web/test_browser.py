"""The pages in headless Chromium (Debian package) driven by Playwright, against uvicorn on loopback.

Screenshots go to ``artifacts/screenshots/`` as test artifacts. The rank-band test ranks hand-built
runs with known fleet mpg (:func:`recorded.record_run`) on ``i210-5lane-v1``, which no other test
of the session's server uses, so the tie it shows is certain.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest
from conftest import SCENARIO, TIMEOUT_MS
from playwright.sync_api import expect
from recorded import AGREEMENT, AGREEMENT_SCENARIO, record_run

from wavebench.sim.run import simulate
from wavebench.web.paths import API_PREFIX

pytestmark = pytest.mark.browser

SHOTS = Path(__file__).resolve().parents[2] / "artifacts" / "screenshots"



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


def _entry_of(server, run_id: str) -> str:
    return httpx.get(f"{server.url}{API_PREFIX}/runs/{run_id}", timeout=30).json()["entry_id"]


def _reproduction_message(pipeline, run_id: str, timeout_s: float = 120.0) -> str:
    """The run's re-simulation outcome once the check has run (the consumer may still have it queued)."""
    deadline = time.monotonic() + timeout_s
    while (outcome := pipeline.get_run(run_id).reproduction or {}).get("state") in (None, "pending"):
        assert time.monotonic() < deadline, f"run {run_id}: reproduction still pending"
        time.sleep(0.05)
    return outcome["message"]


def test_leaderboard_rows_sort_search_and_open_entry_and_run(page, server, pipeline):
    s = server.seeded
    message = _reproduction_message(pipeline, s.smooth)
    page.goto(f"/leaderboard/{SCENARIO}")
    body = page.locator("#leaderboard tbody")
    expect(body.locator("tr")).not_to_have_count(0)
    for run_id in (s.baseline, s.smooth, s.rough):
        entry = _entry_of(server, run_id)
        expect(body.locator(f'tr[data-entry="{entry}"] a[href="/entries/{entry}"]')).not_to_have_count(0)
    expect(body.locator(".flag-black")).not_to_have_count(0)  # the rough run's speed drop
    expect(page.locator("#legend")).to_contain_text("100 (mpg / base − 1)")
    expect(page.locator("#legend")).to_contain_text("100 (1 − base / mpg)")
    expect(page.locator("#legend .drop-threshold").first).to_have_text("10")
    _shot(page, "leaderboard")

    first_rank = body.locator("tr").first.locator("td").first
    expect(first_rank).to_have_text(re.compile(r"^1(–\d+)?$"))
    page.locator("#leaderboard thead th", has_text="Rank").click()  # ascending already: now descending
    expect(first_rank).not_to_have_text(re.compile(r"^1(–\d+)?$"))

    page.get_by_role("searchbox").fill("follower-stopper")
    expect(body.locator("tr")).to_have_count(1)
    expect(body.locator("tr").first).to_contain_text("v_des=5")
    _shot(page, "leaderboard-search")

    entry = _entry_of(server, s.smooth)
    body.locator(f'a.entry-link[href="/entries/{entry}"]').first.click()
    expect(page).to_have_url(f"{server.url}/entries/{entry}")
    expect(page.locator("#entry")).to_have_attribute("data-loaded", "1")
    expect(page.locator(f'#entry-runs tr[data-run="{s.smooth}"]')).to_contain_text(message)
    for family in httpx.get(f"{server.url}{API_PREFIX}/entries/{entry}", timeout=30).json()["by_family"]:
        mean = family["fuel_economy_mpg"]["value"]  # one seed: no interval shown
        expect(page.locator(f'#entry-families tr[data-family="{family["family_id"]}"] td.num')).to_have_text(
            f"{mean:.2f}")
    _shot(page, "entry")
    page.locator(f'#entry-runs a[href="/runs/{s.smooth}"]').click()
    expect(page).to_have_url(f"{server.url}/runs/{s.smooth}")
    expect(page.locator("#run-status")).to_have_text("status: done")
    expect(page.locator(f'#run-reproduction a[href="/entries/{entry}"]')).to_have_count(1)
    expect(page.locator("#run-reproduction")).to_contain_text("Reproduction:")
    expect(page.locator("#kpis")).to_contain_text("Penetration requested / measured")
    expect(page.locator("#timespace .plotly")).to_have_count(1)
    expect(page.locator("#run")).to_have_attribute("data-drawn", "true")
    heatmaps = page.evaluate("document.getElementById('timespace').data.map(t => t.type)")
    assert heatmaps == ["heatmap"]
    z = page.evaluate("document.getElementById('timespace').data[0].z.length")
    assert z > 10
    baseline = page.evaluate("document.getElementById('timespace-baseline').data[0].type")
    assert baseline == "heatmap"
    expect(page.locator("#histograms .plotly")).to_have_count(1)
    y_titles = page.evaluate("(() => { const l = document.getElementById('histograms').layout;"
                             " return Object.keys(l).filter(k => k.startsWith('yaxis')).sort()"
                             ".map(k => l[k].title.text); })()")
    assert y_titles == ["vehicles", "samples", "samples", "samples"]  # fuel economy per vehicle, the rest per sample
    expect(page.locator("#by-time .plotly")).to_have_count(1)
    run = httpx.get(f"{server.url}{API_PREFIX}/runs/{s.smooth}", timeout=30).json()
    assert run["baseline_run_id"] == s.baseline and len(run["by_family"]) >= 2
    for family in run["by_family"]:  # one row per energy-model family, drawn from the JSON's by_family
        row = page.locator(f'#by-family tr[data-family="{family["family_id"]}"]')
        expect(row.locator("td").nth(0)).to_have_text(family["distribution_id"])
        expect(row.locator("td.mpg")).to_have_text(f"{family['fuel_economy_mpg']:.2f}")
        expect(row.locator("td.baseline-mpg")).to_have_text(f"{family['baseline_mpg']:.2f}")
        expect(row.locator("td.change")).to_have_text(_signed(family["mpg_change_pct"]))
    expect(page.locator("#by-family tbody tr")).to_have_count(len(run["by_family"]))
    _shot(page, "run")


def _signed(value: float, digits: int = 2) -> str:
    """What the pages' ``signed`` shows: a + before a positive number."""
    text = f"{value:.{digits}f}"
    return f"+{text}" if value > 0 else text


def test_agreement_table_is_drawn_from_the_leaderboard_json(page, server, agreement_case):
    board = httpx.get(f"{server.url}{API_PREFIX}/leaderboard/{AGREEMENT_SCENARIO}", timeout=30).json()
    rows = board["agreement"]["rows"]
    page.goto(f"/leaderboard/{AGREEMENT_SCENARIO}")
    table = page.locator("#agreement")
    expect(table).to_have_attribute("data-loaded", str(len(rows)))
    expect(page.locator("#agreement-section h2")).to_have_text("Agreement across energy models")
    order = page.eval_on_selector_all("#agreement tbody tr", "trs => trs.map(tr => tr.dataset.distribution)")
    assert order == [r["distribution_id"] for r in rows]  # each family's fleet mix first
    for r in rows:
        tr = table.locator(f'tr[data-distribution="{r["distribution_id"]}"]')
        expect(tr.locator("td").nth(1)).to_have_text(r["family_id"])
        expect(tr.locator("td.tau")).to_have_text("–" if r["tau"] is None else f"{r['tau']:.2f}")
        expect(tr.locator("td.n-entries")).to_have_text(str(r["n_entries"]))
        expect(tr.locator("td.same-top")).to_have_text("yes" if r["same_top"] else re.compile(r"^no: .+ wins$"))
    rav4 = table.locator('tr[data-distribution="all-rav4-2019"]')
    expect(rav4.locator("td.tau")).to_have_text("-1.00")  # the hand-built reversed order
    expect(rav4.locator("td.same-top")).to_have_text(f"no: {AGREEMENT['d'][0]} wins")
    expect(rav4.locator(f'td.same-top a[href="/entries/{agreement_case.entries["d"]}"]')).to_have_count(1)
    expect(table.locator('tr[data-distribution="all-compact-sedan"] td.tau')).to_have_text("0.67")
    expect(table.locator('tr[data-distribution="fleet-mix@pfm-v2"] td.tau')).to_have_text("1.00")
    expect(table.locator('tr[data-distribution="fleet-mix@pfm-v2"] .badge')).to_have_text("fleet mix")
    few = table.locator('tr[data-distribution="all-class8-tractor-trailer@pfm-v2"] td.tau')
    expect(few).to_have_text("–")
    expect(few).to_have_attribute("title", re.compile("tau needs at least 3"))
    _shot(page, "leaderboard-agreement")


#: Hand-built entries of the band test, fleet mpg per seed 1, 2, 3: ``first`` and ``second`` overlap.
TIE_SCENARIO = "i210-5lane-v1"
TIE = {"first": [25.0, 25.6, 24.4], "second": [24.8, 25.4, 24.2], "base": [20.0, 20.1, 19.9]}


@pytest.fixture(scope="module")
def tied(server, pipeline) -> dict[str, str]:
    """Entry id of each of the :data:`TIE` entries (three seeds each, ``base`` the baseline)."""
    controllers = {"first": "follower-stopper", "second": "pi_saturation", "base": "idm"}
    runs = {}
    for name, mpgs in TIE.items():
        runs[name] = [record_run(pipeline, TIE_SCENARIO, controllers[name], seed, mpg, penetration=0.05,
                                 baseline=(name == "base" and seed == 1),
                                 reproduction={"state": "reproduced", "message": "reproduced"})
                      for seed, mpg in zip((1, 2, 3), mpgs, strict=True)]
    return {name: pipeline.get_run(ids[0]).metadata.entry_id for name, ids in runs.items()}


def test_overlapping_intervals_share_a_rank_band_and_intervals_are_shown(page, tied):
    page.goto(f"/leaderboard/{TIE_SCENARIO}")
    expect(page.locator("#leaderboard")).to_have_attribute("data-loaded", "3")
    rows = {name: page.locator(f'#leaderboard tbody tr[data-entry="{entry}"]') for name, entry in tied.items()}
    rank = {name: row.locator("td").first for name, row in rows.items()}
    expect(rank["first"]).to_have_text("1–2")
    expect(rank["second"]).to_have_text("1–2")
    expect(rank["base"]).to_have_text("3")
    mpg = rows["first"].locator("td").nth(4)  # rank, controller, penetration, n, then fleet mpg
    expect(mpg).to_have_text("25.00 [23.5, 26.5]")  # mean ± t(0.975, 2) · 0.6 / √3
    expect(rows["first"].locator("td").nth(3)).to_have_text("3")
    expect(rows["first"]).to_contain_text("3 reproduced")
    expect(rows["first"]).to_contain_text("+25.00 [")  # the mpg change against the 20 mpg baseline
    expect(rows["base"].locator("td").nth(5)).to_have_text("0.00 [0.0, 0.0]")  # paired with itself
    expect(page.locator("#baseline-line")).to_contain_text("20.00 [19.8, 20.2]")
    expect(page.locator("#awaiting")).to_contain_text("No runs awaiting re-processing")
    _shot(page, "leaderboard-bands")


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
    entry = _entry_of(server, run_id)
    expect(page.locator(f'#leaderboard tr[data-entry="{entry}"]')).to_contain_text("browser_controller")


def test_submit_form_reads_the_fields_from_the_file_and_shows_a_contradiction(page, server, pipeline, tmp_path):
    path = tmp_path / "ring-fs-seed11.parquet"
    simulate("ring-22-v1", "follower-stopper", 0.05, {"v_des": 5.0}, seed=11, duration=330.0, out=path)
    page.goto("/submit")
    page.fill("#token", server.submit_token)
    page.fill("#penetration", "0.1")
    page.set_input_files("#file", str(path))
    page.click("#submit-button")
    status = page.locator("#submit-status")
    expect(status).to_have_attribute("data-status", "error")
    expect(status).to_contain_text("penetration 0.1 was declared but the file's wavebench.run record says 0.05")
    page.fill("#penetration", "")
    page.click("#submit-button")
    link = page.locator("#run-link")
    expect(link).to_have_count(1)
    run = pipeline.wait_until_processed(link.inner_text(), timeout_s=120)
    try:
        assert (run.status, run.metadata.scenario_id, run.metadata.controller, run.metadata.seed) == (
            "done", "ring-22-v1", "follower-stopper", 11)
        expect(status).to_have_attribute("data-status", "done", timeout=60_000)
    finally:  # the API tests rank ring-22-v1 runs of their own
        pipeline.delete_run(run.run_id)


def test_submit_form_shows_the_error_of_a_bad_token(page, server):
    page.goto("/submit")
    page.fill("#token", "wb_wrong")
    page.fill("#controller", "x")
    page.set_input_files("#file", str(server.seeded.files / "smooth.parquet"))
    page.click("#submit-button")
    expect(page.locator("#submit-status")).to_contain_text("401")
    expect(page.locator("#submit-status")).to_have_attribute("data-status", "error")


def test_every_page_works_under_its_content_security_policy(page, server):
    """The pages satisfy the policy they are served with: no violation, plots and tables drawn."""
    s = server.seeded
    violations: list[str] = []
    page.add_init_script("document.addEventListener('securitypolicyviolation', e => "
                         "console.error('CSP violation: ' + e.violatedDirective + ' ' + e.blockedURI))")
    page.on("console", lambda msg: violations.append(msg.text) if "CSP violation" in msg.text
            or "Content Security Policy" in msg.text else None)
    entry = _entry_of(server, s.smooth)
    for path, ready in (("/", "tr[data-scenario]"), (f"/leaderboard/{SCENARIO}", "#leaderboard[data-loaded] tbody tr"),
                        (f"/entries/{entry}", "#entry[data-loaded='1']"), (f"/runs/{s.smooth}", ".plotly"),
                        (f"/compare?runs={s.smooth},{s.rough}", "#compare-plots .plotly"), ("/submit", "form")):
        answer = page.goto(path)
        headers = answer.headers
        assert "script-src 'self'" in headers["content-security-policy"], path
        assert "frame-ancestors 'none'" in headers["content-security-policy"], path
        assert headers["x-content-type-options"] == "nosniff" and headers["x-frame-options"] == "DENY", path
        page.wait_for_selector(ready, state="attached")
    assert violations == []
    # A cached read on the fast path carries the headers too.
    for _ in range(2):
        fast = httpx.get(f"{server.url}{API_PREFIX}/leaderboard/{SCENARIO}", timeout=30)
    assert fast.headers["x-content-type-options"] == "nosniff" and "content-security-policy" in fast.headers
