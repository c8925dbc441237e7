"""Adding an energy-model family takes one file and no code (docs/energy-models.md, "Family files").

``wavebench serve`` runs in its own process with ``WAVEBENCH_ENERGY_MODELS`` set to an empty
directory; runs are uploaded over HTTP and processed. Then, as an operator would: the server
stops, a family file is dropped into the directory, ``wavebench reprocess --all`` recomputes the
stale runs in its own process, and the server starts again. The new family's distributions rank
the same runs on the leaderboard JSON, its models' fuel follows the file's numbers, and headless
Chromium finds the new distribution in the leaderboard page's selector.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).parent))

from conftest import CHROMIUM, CHROMIUM_ARGS
from processes import serve_process  # noqa: E402
from trajectories import road_wave, write  # noqa: E402

from wavebench.energy.families import ENV_VAR, REGISTRY, load_registry  # noqa: E402
from wavebench.web.paths import API_PREFIX  # noqa: E402

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "highway-1lane-v1"
DEADLINE_S = 180.0
SCALE = 1.25  # the lab's sedan burns 25 % more than the 2023 compact sedan when cruising
LAB = "lab-sedan"


def lab_family() -> dict:
    """The 2023 compact sedan with its cruising terms scaled: a family nobody's code knows."""
    v2 = json.loads((ROOT / "energy" / "data" / "families" / "pfm-v2.json").read_text())
    cls = v2["classes"]["compact-sedan"]
    for key in ("c0", "c1", "c2", "c3"):
        cls["coefficients"][key] *= SCALE
    return {"family": LAB, "title": "A lab's sedan", "form": "pfm-v2", "source": "a test",
            "classes": {"sedan": cls},
            "distributions": [{"id": f"fleet-mix@{LAB}", "title": "Every vehicle the lab's sedan",
                               "human": {"sedan": 1.0}, "av": "sedan", "truck": "sedan"}]}


def _env(families: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")}
    env[ENV_VAR] = str(families)
    return env


def _cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wavebench.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def serving(data: Path, env: dict[str, str], port: int):
    argv = [sys.executable, "-m", "wavebench.cli", "serve", "--data", str(data), "--log-level", "warning"]
    return serve_process(argv, port=port, cwd=ROOT, env=env, log=data / f"server-{port}.log", deadline_s=DEADLINE_S)


def _wait_done(client: httpx.Client, run_ids: list[str]) -> None:
    deadline = time.monotonic() + DEADLINE_S
    for run_id in run_ids:
        while (status := client.get(f"{API_PREFIX}/runs/{run_id}").json()["status"]) in ("queued", "processing"):
            assert time.monotonic() < deadline, f"run {run_id} still {status}"
            time.sleep(0.2)
        assert status == "done", client.get(f"{API_PREFIX}/runs/{run_id}").json()["reasons"]


@pytest.fixture(scope="module")
def story(tmp_path_factory, pick_port) -> dict:
    base = tmp_path_factory.mktemp("added-family")
    data, families = base / "data", base / "families"
    data.mkdir()
    families.mkdir()
    env = _env(families)
    token = _cli("token", "create", "--name", "lab", "--admin", "--data", str(data), env=env)
    assert token.returncode == 0, token.stderr
    headers = {"Authorization": f"Bearer {token.stdout.strip()}"}
    runs = []
    for k, (controller, amplitude) in enumerate((("idm", 4.0), ("follower-stopper", 1.0), ("pi-saturation", 2.0))):
        path = base / f"run{k}.parquet"
        write(road_wave(SCENARIO, amplitude=amplitude, spacing=60.0, duration=900.0), path)
        runs.append((controller, path))
    with serving(data, env, pick_port()) as url, httpx.Client(base_url=url, timeout=60, headers=headers) as client:
        ids = []
        for controller, path in runs:
            with path.open("rb") as fh:
                answer = client.post(f"{API_PREFIX}/runs", files={"file": (path.name, fh)},
                                     data={"scenario_id": SCENARIO, "controller": controller})
            assert answer.status_code == 202, answer.text
            ids.append(answer.json()["run_id"])
        _wait_done(client, ids)
        before = {"distributions": [d["id"] for d in client.get(f"{API_PREFIX}/distributions").json()],
                  "version": client.get(f"{API_PREFIX}/runs/{ids[0]}").json()["energy_version"]}
        unknown = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": f"fleet-mix@{LAB}"})

    (families / f"{LAB}.json").write_text(json.dumps(lab_family(), indent=2))
    # The option, not the environment, tells this command where the families are.
    plain = {k: v for k, v in env.items() if k != ENV_VAR}
    reprocess = _cli("reprocess", "--all", "--data", str(data), "--energy-models", str(families), env=plain)
    assert reprocess.returncode == 0, reprocess.stdout + reprocess.stderr

    with serving(data, env, pick_port()) as url, httpx.Client(base_url=url, timeout=60, headers=headers) as client:
        _wait_done(client, ids)
        after = {
            "distributions": [d["id"] for d in client.get(f"{API_PREFIX}/distributions").json()],
            "runs": [client.get(f"{API_PREFIX}/runs/{run_id}").json() for run_id in ids],
            "lab": client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": f"fleet-mix@{LAB}"}).json(),
            "v2": client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}",
                             params={"distribution": "all-compact-sedan@pfm-v2"}).json(),
        }
        with sync_playwright() as pw:
            chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = chromium.new_page()
                page.goto(f"{url}/leaderboard/{SCENARIO}")
                page.wait_for_selector("#leaderboard[data-loaded='3']", timeout=30_000)
                after["options"] = page.locator("#distribution option").evaluate_all("os => os.map(o => o.value)")
                page.select_option("#distribution", f"fleet-mix@{LAB}")
                page.wait_for_selector("#leaderboard[data-loaded='3'] tbody tr", timeout=30_000)
                after["rows_drawn"] = page.locator("#leaderboard tbody tr").count()
            finally:
                chromium.close()
    return {"ids": ids, "before": before, "unknown": unknown, "reprocess": reprocess, "after": after,
            "families": families}


def test_before_the_file_the_family_is_unknown(story) -> None:
    assert f"fleet-mix@{LAB}" not in story["before"]["distributions"]
    assert story["before"]["version"] == REGISTRY.version
    assert story["unknown"].status_code == 404 and f"fleet-mix@{LAB}" in story["unknown"].text


def test_reprocess_recomputes_every_run_with_the_new_version(story) -> None:
    assert story["reprocess"].returncode == 0, story["reprocess"].stderr
    version = load_registry(story["families"]).version
    assert version.startswith(REGISTRY.version + f"_{LAB}.")
    for run in story["after"]["runs"]:
        assert run["status"] == "done" and run["energy_version"] == version and not run["stale"]


def test_the_new_family_ranks_the_same_runs(story) -> None:
    after = story["after"]
    assert f"fleet-mix@{LAB}" in after["distributions"] and f"all-sedan@{LAB}" in after["distributions"]
    lab, v2 = after["lab"], after["v2"]
    assert not lab["awaiting"] and len(lab["entries"]) == 3
    mpg_lab = {e["entry_id"]: e["fuel_economy_mpg"]["value"] for e in lab["entries"]}
    mpg_v2 = {e["entry_id"]: e["fuel_economy_mpg"]["value"] for e in v2["entries"]}
    assert mpg_lab.keys() == mpg_v2.keys()
    for entry_id, mpg in mpg_lab.items():
        # More fuel per mile when cruising, less mpg: between 1/SCALE (pure cruise) and 1 of the sedan's.
        assert mpg_v2[entry_id] / SCALE * 0.99 < mpg < mpg_v2[entry_id], entry_id


def test_the_page_offers_and_draws_the_new_distribution(story) -> None:
    assert f"fleet-mix@{LAB}" in story["after"]["options"]
    assert story["after"]["rows_drawn"] == 3


def test_the_new_family_joins_the_agreement_and_the_run_page(story) -> None:
    after = story["after"]
    agreement = after["lab"]["agreement"]
    assert agreement == after["v2"]["agreement"]  # the same whichever distribution is shown
    rows = agreement["rows"]
    fleet = [r["distribution_id"] for r in rows if r["is_fleet_mix"]]
    assert fleet == ["fleet-mix@pfm-v2", f"fleet-mix@{LAB}"] and [r["distribution_id"] for r in rows[:2]] == fleet
    assert rows[-1]["distribution_id"] == f"all-sedan@{LAB}" and rows[-1]["family_id"] == LAB
    assert {r["n_entries"] for r in rows} == {3} and all(r["tau"] is not None for r in rows)
    for run in after["runs"]:
        by_family = {f["family_id"]: f for f in run["by_family"]}
        assert list(by_family) == ["pfm-v1", "pfm-v2", LAB]
        lab = by_family[LAB]
        assert lab["distribution_id"] == f"fleet-mix@{LAB}"
        assert lab["fuel_economy_mpg"] == run["summary"]["fuel_economy_mpg"][f"fleet-mix@{LAB}"]
