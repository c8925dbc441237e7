"""Adding a KPI to the leaderboard takes one SQL change and one registry entry (docs/kpis.md).

On a temporary copy of the source tree, the test adds a column to ``sql/kpi/run_summary.sql`` and
an entry to ``pipeline/kpi_columns.py``, nothing else; serves that copy with real uvicorn in its
own process, uploads a run over HTTP, and finds the new column in the leaderboard JSON's run rows,
in the entry JSON's runs and, drawn by the entry page's JavaScript, in the runs table headless
Chromium shows (reached from the leaderboard page's entry link).

The leaderboard's entry columns are the figures :mod:`wavebench.pipeline.entries` summarises with
intervals (its ``MEANS``), so a new KPI reaches the entry rows only once it is one of those.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).parent))

from conftest import CHROMIUM, CHROMIUM_ARGS
from processes import serve_process  # noqa: E402
from trajectories import road_wave, write  # noqa: E402

from wavebench.pipeline.kpi_columns import BY_NAME  # noqa: E402
from wavebench.web.paths import API_PREFIX  # noqa: E402

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "highway-1lane-v1"
NEW = "max_speed_m_per_s"
DEADLINE_S = 120.0

#: The one SQL change: a column of the relation the run's KPI row comes from.
SQL_BEFORE = "    l.lane_changes_per_100_veh\nFROM"
SQL_AFTER = ("    l.lane_changes_per_100_veh,\n"
             "    (SELECT max(speed) FROM measured_samples) AS max_speed_m_per_s\nFROM")
#: The one registry entry.
REGISTRY_BEFORE = "COLUMNS: tuple[KpiColumn, ...] = (\n"
REGISTRY_AFTER = REGISTRY_BEFORE + (
    '    KpiColumn("max_speed_m_per_s", "float64", "m/s", "Top speed", None, "run_summary",\n'
    '              leaderboard="show", doc="highest speed of any measured sample"),\n')


def _edit(path: Path, before: str, after: str) -> None:
    text = path.read_text()
    assert text.count(before) == 1, f"{path}: the anchor of the edit moved"
    path.write_text(text.replace(before, after))


@pytest.fixture(scope="module")
def edited_tree(tmp_path_factory) -> Path:
    """A copy of the sources with the KPI added, laid out as the wheel is (links to the copy)."""
    base = tmp_path_factory.mktemp("added-kpi")
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    copy = base / "src"
    for folder in set(dirs.values()):
        shutil.copytree(ROOT / folder, copy / folder, ignore=shutil.ignore_patterns("__pycache__", "vendor"))
    _edit(copy / "sql" / "kpi" / "run_summary.sql", SQL_BEFORE, SQL_AFTER)
    _edit(copy / "pipeline" / "kpi_columns.py", REGISTRY_BEFORE, REGISTRY_AFTER)
    shutil.copy2(ROOT / "pyproject.toml", copy / "pyproject.toml")
    view = base / "view"
    subprocess.run([sys.executable, str(ROOT / "tests" / "import_view.py"), str(copy), str(view)],
                   check=True, timeout=60)
    return view


def _cli(view: Path, *args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "from wavebench.cli import main; main()", *args],
                          cwd=view, env=env, capture_output=True, text=True, timeout=120, check=True)



@pytest.fixture(scope="module")
def served(edited_tree, tmp_path_factory, pick_port) -> Iterator[tuple[str, str]]:
    """The edited copy served by ``wavebench serve`` in its own process; yields (url, token)."""
    data = tmp_path_factory.mktemp("added-kpi-data")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("WAVEBENCH_", "PYTHON"))}
    env["PYTHONPATH"] = str(edited_tree)  # the copy wins over the checkout's editable install
    token = _cli(edited_tree, "token", "create", "--name", "lab-new", "--data", str(data), env=env).stdout.strip()
    argv = [sys.executable, "-c", "from wavebench.cli import main; main()", "serve", "--data", str(data),
            "--log-level", "warning"]
    with serve_process(argv, port=pick_port(), cwd=edited_tree, env=env, log=data / "server.log",
                       deadline_s=DEADLINE_S) as url:
        yield url, token


@pytest.fixture(scope="module")
def board(served, tmp_path_factory) -> dict:
    url, token = served
    run = tmp_path_factory.mktemp("added-kpi-run") / "run.parquet"
    write(road_wave(SCENARIO, amplitude=2.0, spacing=60.0), run)
    with httpx.Client(base_url=url, timeout=60, headers={"Authorization": f"Bearer {token}"}) as client:
        with run.open("rb") as fh:
            answer = client.post(f"{API_PREFIX}/runs", files={"file": (run.name, fh)},
                                 data={"scenario_id": SCENARIO, "controller": "follower-stopper"})
        assert answer.status_code == 202, answer.text
        run_id = answer.json()["run_id"]
        deadline = time.monotonic() + DEADLINE_S
        while (status := client.get(f"{API_PREFIX}/runs/{run_id}").json()["status"]) in ("queued", "processing"):
            assert time.monotonic() < deadline, f"run {run_id} still {status}"
            time.sleep(0.2)
        assert status == "done", client.get(f"{API_PREFIX}/runs/{run_id}").json()["reasons"]
        return client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()


def test_the_checkout_has_no_such_kpi() -> None:
    assert NEW not in BY_NAME  # so what the served copy shows comes from the two edits


def test_the_new_kpi_is_in_the_leaderboard_json(board) -> None:
    row = board["rows"][0]
    assert 0 < row[NEW] <= 30.0  # [m/s] a measured speed, under the road's 30 m/s limit


def test_the_new_kpi_is_in_the_entry_json(served, board) -> None:
    url, _ = served
    entry = httpx.get(f"{url}{API_PREFIX}/entries/{board['entries'][0]['entry_id']}", timeout=60).json()
    column = next(c for c in entry["run_columns"] if c["name"] == NEW)
    assert column["header"] == "Top speed [m/s]" and column["role"] == "show"
    assert entry["runs"][0]["kpis"][NEW] == pytest.approx(board["rows"][0][NEW])


def test_the_new_kpi_is_a_column_of_the_entry_page(served, board) -> None:
    url, _ = served
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = chromium.new_page()
            page.goto(f"{url}/leaderboard/{SCENARIO}")
            page.wait_for_selector("#leaderboard[data-loaded='1']", timeout=30_000)
            page.locator("#leaderboard a.entry-link").first.click()
            page.wait_for_selector("#entry[data-loaded='1']", timeout=30_000)
            headers = page.locator("#entry-runs thead th").all_inner_texts()
            assert "Top speed [m/s]" in headers
            index = headers.index("Top speed [m/s]")
            cell = page.locator("#entry-runs tbody tr").first.locator("td").nth(index).inner_text()
            assert float(cell) == pytest.approx(board["rows"][0][NEW], abs=0.01)
        finally:
            chromium.close()
