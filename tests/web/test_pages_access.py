"""The pages for every reader: rejection reasons with file, row and column (escaped), a colour-blind-safe
time-space colormap, flags told apart without colour, named compare checkboxes, and the leaderboard
on a 390 px wide phone. Headless Chromium against uvicorn on loopback."""

from __future__ import annotations

import io

import httpx
import pyarrow as pa
import pyarrow.csv as pacsv
import pytest
from conftest import SCENARIO, TIMEOUT_MS
from playwright.sync_api import expect

from wavebench.sim.trajectory import read_table
from wavebench.web.paths import API_PREFIX

pytestmark = pytest.mark.browser

HOSTILE = "<b>fast</b>"  # a speed that is not a number, and would be bold if parsed as HTML



def _page(browser, server, width: int = 1400, height: int = 1000):
    context = browser.new_context(base_url=server.url, viewport={"width": width, "height": height})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    return context, page, errors


@pytest.fixture()
def page(browser, server):
    context, pg, errors = _page(browser, server)
    yield pg
    context.close()
    assert not errors, f"JavaScript errors: {errors}"


def test_a_rejected_upload_shows_file_row_and_column_on_the_submit_and_run_pages(page, server, pipeline, tmp_path):
    table = read_table(server.seeded.files / "upload.csv").slice(0, 40)
    speeds = [str(v) for v in table.column("speed").to_pylist()]
    speeds[6] = HOSTILE
    table = table.set_column(table.schema.get_field_index("speed"), "speed", pa.array(speeds))
    sink = io.BytesIO()
    pacsv.write_csv(table, sink)
    path = tmp_path / "bad-speed.csv"
    path.write_bytes(sink.getvalue())
    page.goto("/submit")
    page.fill("#token", server.submit_token)
    page.select_option("#scenario_id", SCENARIO)
    page.fill("#controller", "idm")
    page.set_input_files("#file", str(path))
    page.click("#submit-button")
    expect(page.locator("#run-link")).to_have_count(1)
    run_id = page.locator("#run-link").inner_text()
    assert pipeline.wait_until_processed(run_id, timeout_s=60).status == "rejected"
    reasons = httpx.get(f"{server.url}{API_PREFIX}/runs/{run_id}", timeout=30).json()["reasons"]
    bad = next(r for r in reasons if r["column"] == "speed" and r["row"] is not None)
    where = f"file bad-speed.csv, row {bad['row']}, column speed"
    status = page.locator("#submit-status")
    expect(status).to_have_attribute("data-status", "rejected")
    expect(status.locator(".problem .where").first).to_have_text(where)
    expect(status).to_contain_text(HOSTILE)  # as text, never as markup
    expect(status.locator("b")).to_have_count(0)
    page.goto(f"/runs/{run_id}")
    run_status = page.locator("#run-status")
    expect(run_status).to_have_attribute("data-status", "rejected")
    expect(run_status.locator(".problem")).to_have_count(len(reasons))
    expect(run_status.locator(".problem").first).to_contain_text(where)
    expect(run_status).not_to_contain_text("[object Object]")
    expect(run_status).to_contain_text(HOSTILE)
    expect(run_status.locator("b")).to_have_count(0)
    pipeline.delete_run(run_id)


def test_the_time_space_diagram_uses_a_colour_blind_safe_colormap(page, server):
    page.goto(f"/runs/{server.seeded.smooth}")
    expect(page.locator("#timespace .plotly")).to_have_count(1)
    scale = page.evaluate("document.getElementById('timespace')._fullData[0].colorscale")
    ends = [scale[0][1].lower(), scale[-1][1].lower()]  # Viridis: dark purple (slow) to yellow (fast)
    assert ends in (["#440154", "#fde725"], ["rgb(68, 1, 84)", "rgb(253, 231, 37)"]), scale
    assert not any(c[1].lower() in ("#b2182b", "#1a9850") for c in scale)  # the old red-to-green scale


def test_flags_differ_in_shape_and_words_and_compare_boxes_are_named(page, server):
    page.goto(f"/leaderboard/{SCENARIO}")
    body = page.locator("#leaderboard tbody")
    expect(body.locator("tr")).not_to_have_count(0)
    legend = page.locator("#flag-legend .flag")
    expect(legend).to_have_count(2)
    marks = [legend.nth(i).inner_text() for i in range(2)]
    assert marks == ["▼ inflow drop", "◆ speed drop"], marks
    speed = body.locator('.flag[data-flag="speed_drop"]').first  # the rough run's speed drop
    expect(speed).to_contain_text("speed drop")
    assert speed.inner_text().strip()[0] in "◆◇"
    boxes = page.locator(".compare-pick")
    labels = boxes.evaluate_all("bs => bs.map(b => b.getAttribute('aria-label'))")
    assert len(labels) == len(set(labels)) >= 3 and all(label.startswith("Compare ") for label in labels), labels
    run = httpx.get(f"{server.url}{API_PREFIX}/runs/{server.seeded.smooth}", timeout=30).json()
    box = page.get_by_role("checkbox", name=f"Compare follower-stopper v_des=5, entry {run['entry_id']}")
    expect(box).to_have_count(1)
    expect(box).to_have_attribute("value", server.seeded.smooth)


def test_the_leaderboard_fits_a_390px_phone_and_its_table_scrolls_sideways(browser, server):
    context, page, errors = _page(browser, server, 390, 844)
    try:
        page.goto(f"/leaderboard/{SCENARIO}")
        expect(page.locator("#leaderboard[data-loaded] tbody tr")).not_to_have_count(0)
        expect(page.locator("#agreement[data-loaded]")).to_have_count(1)
        overflow = page.evaluate("document.documentElement.scrollWidth - document.documentElement.clientWidth")
        assert overflow <= 0, f"the page is {overflow} px wider than the screen"
        box = page.locator("#leaderboard").locator("xpath=..")
        sizes = box.evaluate("b => [b.scrollWidth, b.clientWidth, getComputedStyle(b).overflowX]")
        assert sizes[0] > sizes[1] and sizes[2] == "auto", sizes  # 14 columns do not fit: they scroll
        moved = box.evaluate("b => { b.scrollLeft = 200; return b.scrollLeft; }")
        assert moved > 0
        assert page.evaluate("window.scrollX") == 0
        page.screenshot(path=str(server.data_dir / "leaderboard-390.png"), full_page=True)
    finally:
        context.close()
    assert not errors, errors
